#line 2 "render_diffraction.cl"
/* Diffraction in the render kernel (HAVE_DIFFRACTION): the wave-PSF kick of each sample and
   the depth probe that picks its object vergence. Host stage: retinacl/render_diffraction.py;
   the sampler and its float64 twin: psf_kick.cl / retinacl/psf_kick.py (whose docstring
   derives the estimator); render.cl calls diffraction_pixel_begin once per work-item and
   diffraction_kick_packet once per packet, between the pupil sample and the eye trace.

   Per pixel and launch (diffraction_pixel_begin): no block of the sample sequence's
   "diffraction" pair and, when the tables have more than one object vergence, the depth
   probe: the chief ray of the pixel centre's retina point, traced out of the eye and into
   the scene; V = 1 / t_hit, t_hit in metres from where the ray leaves the cornea (the distance
   the tables' vergences are measured along); 0 for a miss (the background is at infinity) or
   a trace that fails. One chief ray per pixel and launch.

   Per packet (diffraction_kick_packet), lanes `eligible` (live, on the retina): delta drawn
   from the wave PSF of (u(p), V, the lane's band) by the pair's 2-D sample; where the tables
   cover, the lane's origin becomes q = p - delta on p's tangent plane, its direction the chief
   ray's from q (toward the chief rays' aim point on the exit-pupil plane), its weight the
   caller's kicked weight (the filter weight times G(p) or eq. 3's factor), its status OK: the
   PSF holds the aberrations, so the pupil sample is not used. Elsewhere (outside the zones or
   the vergence nodes) the pupil sample stays: the tables stop where the rule says geometric
   optics is within tolerance. The band index is per lane (0: the only band until the
   spectral renderer passes each lane's).

   After the scene hit (diffraction_depth_weight_packet): a kicked lane whose ray met an object at
   another vergence than the probe's is reweighted to that object's PSF (importance sampling). */
#ifndef RETINACL_RENDER_DIFFRACTION_CL
#define RETINACL_RENDER_DIFFRACTION_CL

#include "psf_kick.cl"

/* Within a quarter of a vergence node step (0.05 waves of peak defocus) of the probe's depth the
   PSFs differ by < 0.005 in MTF (the mixture between nodes errs by up to 0.02): no reweighting,
   which there would only add noise (a slanted surface's gentle change of depth across a PSF). */
#define DIFFRACTION_SAME_VERGENCE 0.25f

typedef struct {
    PsfKickHeader h;
    __global const float* data;
    SequenceBlock seq;           /* the "diffraction" pair's samples of block `block` */
    uint block;                  /* (0xffffffff: none yet) */
    float vergence;              /* object vergence of the pixel (D): the depth probe */
    intP kicked, band;           /* the last packet's kicked lanes, their bands, */
    floatP u, dx, dy;            /* retinal positions and offsets (for diffraction_depth_weight_packet) */
} DiffractionPixel;

/* Object vergence (D) along the chief ray of the retina point p (normal n): the depth probe. */
inline float diffraction_probe_vergence(float3 p, const DiffractionPixel* dif, const Surface* retina,
                                        __global const Surface* surfaces, int n_surfaces, const EyePoseDev* pose
#ifdef HAVE_SCENE
                                        , const SceneDev* sc
#endif
                                        )
{
    float2 radial;
    float u = retina_param_of_point(p, retina, dif->h.param_kind, &radial);
    float2 zone = psf_kick_zone(u, 0, &dif->h, dif->data);
    float3 dc = psf_kick_chief_direction(p, zone.x, dif->h.aim_plane_z);
    vec3P o = vec3P_make((floatP)(p.x), (floatP)(p.y), (floatP)(p.z));
    vec3P d = vec3P_make((floatP)(dc.x), (floatP)(dc.y), (floatP)(dc.z));
    intP status = (intP)(STATUS_MISSED);
    set_lane_intP(&status, 0, STATUS_OK);
    trace_eye_packet(&o, &d, &status, surfaces, n_surfaces, true);
    if (lane_intP(status, 0) != STATUS_OK)
        return 0.0f;
#ifdef HAVE_SCENE
    /* the binary tree's packet traversal, one live lane (the 8-wide tree is built only for shadow rays) */
    vec3P org = rotate_to_world_packet(pose, scale3P((floatP)(MM_TO_M), o));
    org.x += pose->t.x;
    org.y += pose->t.y;
    org.z += pose->t.z;
    vec3P dir = rotate_to_world_packet(pose, d);
    floatP t_hit, hu, hv;
    intP tri;
    intP live = (intP)(0);
    set_lane_intP(&live, 0, -1);
    bvh_closest_hit_packet(sc->nodes, sc->tris, org, dir, live, (floatP)(0.0f), (floatP)(INFINITY), &t_hit, &tri,
                           &hu, &hv);
    float t = laneP(t_hit, 0);
    if (lane_intP(tri, 0) >= 0 && t > 0.0f && t < INFINITY)
        return 1.0f / t;
#endif
    return 0.0f;
}

/* The pixel's state: no block of samples yet, and its vergence (the probe where the tables have
   more than one vergence node; a single node covers every vergence). */
inline void diffraction_pixel_begin(DiffractionPixel* dif, __global const PsfKickHeader* header,
                                    __global const float* data, uint2 key, uint pixel, float2 centre,
                                    const RenderParams* rp, const RetinaOrtho* ortho, const RetinaAngular* angular,
                                    __global const float* angular_table, const Surface* retina,
                                    __global const Surface* surfaces, const EyePoseDev* pose
#ifdef HAVE_SCENE
                                    , const SceneDev* sc
#endif
                                    )
{
    dif->h = *header;
    dif->data = data;
    dif->block = 0xffffffffu;
    dif->vergence = data[dif->h.off_vergence];
    if (dif->h.n_vergences == 1)
        return;
    float3 pc, nc;
    int st = rp->projection == RENDER_PROJECTION_EQUIDISTANT
           ? retina_from_pixel_angular(centre, angular, retina, angular_table, &pc, &nc)
           : retina_from_pixel_ortho(centre, ortho, retina, &pc, &nc);
    dif->vergence = st == STATUS_OK ? diffraction_probe_vergence(pc, dif, retina, surfaces, rp->n_surfaces, pose
#ifdef HAVE_SCENE
                                                                 , sc
#endif
                                                                 )
                                    : 0.0f;
}

/* Kick the packet's eligible lanes where the tables cover them (see the file's comment):
   origins *o (retina points p, normals nr), directions *d, weights *weight and statuses
   *status are replaced lane by lane. Returns the kicked lanes. */
inline intP diffraction_kick_packet(DiffractionPixel* dif, uint2 key, uint pixel, uint block, uint k0, uint bs,
                                    uint sampler, intP eligible, intP band, const Surface* retina,
                                    vec3P* o, vec3P nr, vec3P* d, floatP* weight, intP* status, floatP kicked_weight)
{
    if (dif->block != block) {     /* the pair's block of samples, as the other pairs' (sample.cl) */
        sequence_block_begin(&dif->seq, key, pixel, SAMPLE_DIM_DIFFRACTION, block, bs, sampler);
        dif->block = block;
    }
    floatP x0, x1, rx, ry;
    sequence_block_sample_2d_packet(&dif->seq, k0, &x0, &x1);
    floatP u = retina_param_of_point_packet(*o, retina, dif->h.param_kind, &rx, &ry);
    floatP dx, dy, aim_r;
    intP kicked = psf_kick_sample_packet(u, (floatP)(dif->vergence), band, x0, x1, eligible, &dif->h, dif->data,
                                         &dx, &dy, &aim_r);
    dif->dx = dx;
    dif->dy = dy;
    if (anyP(kicked)) {
        vec3P q = psf_kick_source_point_packet(*o, nr, rx, ry, dx, dy);
        vec3P dq = psf_kick_chief_direction_packet(q, aim_r, dif->h.aim_plane_z);
        *o = select3P(*o, q, kicked);
        *d = select3P(*d, dq, kicked);
    }
    *weight = kicked ? kicked_weight : *weight;
    *status = kicked ? (intP)(STATUS_OK) : *status;
    dif->kicked = kicked;
    dif->band = band;
    dif->u = u;
    return kicked;
}

/* After the scene hit (t_hit metres along the kicked chief ray; INFINITY: the background): each
   kicked lane's weight times h_V(q)(delta) / h_V(p)(delta), the PSF of the depth its ray met over
   the probed depth's PSF it was drawn from. Light then spreads by its own object's PSF (the
   scatter form of layered depth of field, occlusion within a PSF ignored), where drawing from the
   probe's PSF alone would spread an in-focus object's light by the blurrier background's PSF
   across a silhouette (measured on the chart's edge against the background at infinity). With
   one tabulated vergence there is nothing to correct. */
inline void diffraction_depth_weight_packet(const DiffractionPixel* dif, floatP t_hit, floatP* weight)
{
    if (dif->h.n_vergences == 1 || !anyP(dif->kicked))
        return;
    __global const float* vg = dif->data + dif->h.off_vergence;
    float same = DIFFRACTION_SAME_VERGENCE * (vg[dif->h.n_vergences - 1] - vg[0]) / (float)(dif->h.n_vergences - 1);
    for (int k = 0; k < PACKET_WIDTH; ++k) {
        float t = laneP(t_hit, k);
        float vq = t > 0.0f && t < INFINITY ? 1.0f / t : 0.0f;
        if (!lane_intP(dif->kicked, k) || fabs(vq - dif->vergence) <= same)
            continue;                    /* the probe's own depth (DIFFRACTION_SAME_VERGENCE) */
        float2 delta = (float2)(laneP(dif->dx, k), laneP(dif->dy, k));
        int b = lane_intP(dif->band, k);
        float u = laneP(dif->u, k);
        float drawn = psf_kick_density(u, dif->vergence, b, delta, &dif->h, dif->data);
        float own = psf_kick_density(u, vq, b, delta, &dif->h, dif->data);
        set_laneP(weight, k, drawn > 0.0f ? laneP(*weight, k) * (own / drawn) : 0.0f);
    }
}

#endif
