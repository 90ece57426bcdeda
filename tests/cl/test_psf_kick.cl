#line 2 "test_psf_kick.cl"
/* Test-only wrappers around kernels/psf_kick.cl (tests/test_psf_kick.py). */
#ifndef RETINACL_TEST_PSF_KICK_CL
#define RETINACL_TEST_PSF_KICK_CL
#include "psf_kick.cl"

/* PSF samples, PACKET_WIDTH per work-item (the packet form the render kernel runs):
   out = (delta.x, delta.y, covered, aim_r) per sample. */
__kernel void test_psf_kick_sample(__global const PsfKickHeader* header, __global const float* data,
                                   __global const float* u, __global const float* vergence, int band,
                                   __global const float* xi, __global float* out)
{
    int i0 = PACKET_WIDTH * get_global_id(0);
    PsfKickHeader h = *header;
    floatP uu, vv, x0, x1, dx, dy;
    for (int k = 0; k < PACKET_WIDTH; ++k) {
        set_laneP(&uu, k, u[i0 + k]);
        set_laneP(&vv, k, vergence[i0 + k]);
        set_laneP(&x0, k, xi[2 * (i0 + k)]);
        set_laneP(&x1, k, xi[2 * (i0 + k) + 1]);
    }
    floatP aim;
    intP ok = psf_kick_sample_packet(uu, vv, (intP)(band), x0, x1, (intP)(-1), &h, data, &dx, &dy, &aim);
    for (int k = 0; k < PACKET_WIDTH; ++k)
        vstore4((float4)(laneP(dx, k), laneP(dy, k), lane_intP(ok, k) ? 1.0f : 0.0f, laneP(aim, k)), i0 + k, out);
}

/* Zone data, source point and chief direction, PACKET_WIDTH inputs per work-item (the packet forms
   the render kernel runs): out = (aim_r, G, q.xyz, dir.xyz) per input. */
__kernel void test_psf_kick_geometry(__global const PsfKickHeader* header, __global const float* data,
                                     __global const float* u, int band, __global const float* p,
                                     __global const float* n, __global const float* radial,
                                     __global const float* delta, __global float* out)
{
    int i0 = PACKET_WIDTH * get_global_id(0);
    PsfKickHeader h = *header;
    vec3P pp, nn;
    floatP rx, ry, dx, dy, aim;
    for (int k = 0; k < PACKET_WIDTH; ++k) {
        int i = i0 + k;
        set_lane3P(&pp, k, vload3(i, p));
        set_lane3P(&nn, k, vload3(i, n));
        set_laneP(&rx, k, radial[2 * i]);
        set_laneP(&ry, k, radial[2 * i + 1]);
        set_laneP(&dx, k, delta[2 * i]);
        set_laneP(&dy, k, delta[2 * i + 1]);
        set_laneP(&aim, k, psf_kick_zone(u[i], band, &h, data).x);
    }
    vec3P q = psf_kick_source_point_packet(pp, nn, rx, ry, dx, dy);
    vec3P d = psf_kick_chief_direction_packet(q, aim, h.aim_plane_z);
    for (int k = 0; k < PACKET_WIDTH; ++k) {
        __global float* o = out + 8 * (i0 + k);
        float2 z = psf_kick_zone(u[i0 + k], band, &h, data);
        o[0] = z.x;
        o[1] = z.y;
        vstore3(lane3P(q, k), 0, o + 2);
        vstore3(lane3P(d, k), 0, o + 5);
    }
}
/* Density of the interpolated PSF at (u, V, band) at delta: out = density. */
__kernel void test_psf_kick_density(__global const PsfKickHeader* header, __global const float* data,
                                    __global const float* u, __global const float* vergence, int band,
                                    __global const float* delta, __global float* out)
{
    int i = get_global_id(0);
    PsfKickHeader h = *header;
    out[i] = psf_kick_density(u[i], vergence[i], band, vload2(i, delta), &h, data);
}

__kernel void test_psf_kick_header_layout(__global int* out)
{
    out[0] = (int)sizeof(PsfKickHeader);
    out[1] = (int)__builtin_offsetof(PsfKickHeader, off_cdf);
    out[2] = (int)__builtin_offsetof(PsfKickHeader, aim_plane_z);
}
#endif
