#line 2 "psf_kick.cl"
/* Wave-PSF kick: an offset on the retina's tangent plane drawn from the wave PSF of a retina
   point's zone, wavelength band and object vergence, float32 (host twin and the tables:
   retinacl/psf_kick.py, whose docstring gives the estimator and the data layout).

   Use (one sample): delta ~ h (psf_kick_sample_packet), q = p - delta on the tangent plane at p
   (psf_kick_source_point_packet), one ray from q toward the chief rays' aim point
   (psf_kick_chief_direction), traced out of the eye and shaded; weight n_v^2 G(p)
   (psf_kick_zone). The ray from q gathers the object point whose image spreads, by h, onto p.

   Sampling: the zone interval of u and the vergence interval of V (binary searches) give two
   linear weights; the table is one of the four neighbours, chosen with those weights by the
   first uniform xi.x, which is then rescaled into [0, 1) (a mixture: an exact sample of the
   linearly interpolated PSF, no extra random dimension). Then the row by the marginal CDF
   (xi.x), the column by that row's conditional CDF (xi.y), the fractional positions in the
   chosen cells as the offset within them on the sinh grid x = x0 sinh(A s): an exact warp of
   the tabulated piecewise-uniform (in s) density. */
#ifndef RETINACL_PSF_KICK_CL
#define RETINACL_PSF_KICK_CL

#include "packet.cl"

#define PSF_KICK_ONE_MINUS_EPS 0x1.fffffep-1f

/* Interval k of v in the increasing x[0..n-1] (x[k] <= v < x[k+1]; the last node is in the
   last interval), its weight t in [0, 1]; false outside [x[0], x[n-1]] (and for NaN). A single
   node (n = 1) covers every v: one table for the whole axis (a fixed focus distance, or one
   zone for a small image). */
inline bool psf_kick_interval(__global const float* x, int n, float v, int* k, float* t)
{
    bool ok = v >= x[0] && v <= x[n - 1];
    if (n == 1) {
        *k = 0;
        *t = 0.0f;
        return v == v;
    }
    int lo = 0;                 /* branch-free: the last lo in [0, n-2] with x[lo] <= v (0 if none) */
    for (int len = n - 1; len > 1;) {
        int step = len >> 1;
        lo += x[lo + step] <= v ? step : 0;
        len -= step;
    }
    *k = lo;
    float w = (v - x[lo]) / (x[lo + 1] - x[lo]);
    w = w < 0.0f ? 0.0f : (w > 1.0f ? 1.0f : w);      /* compares, not clamp: PoCL calls out for it */
    *t = ok ? w : 0.0f;
    return ok;
}

/* data[i] of every lane (eight scalar loads, independent of one another). */
inline floatP gatherP(__global const float* data, intP i)
{
    return (floatP)(data[i.s0], data[i.s1], data[i.s2], data[i.s3], data[i.s4], data[i.s5], data[i.s6], data[i.s7]);
}

/* psf_kick_interval lane by lane (the same search and arithmetic); the lanes' ok mask. */
inline intP psf_kick_interval_packet(__global const float* x, int n, floatP v, intP* k, floatP* t)
{
    intP ok = (v >= x[0]) & (v <= x[n - 1]);
    if (n == 1) {
        *k = (intP)(0);
        *t = (floatP)(0.0f);
        return v == v;
    }
    intP lo = (intP)(0);
    for (int len = n - 1; len > 1;) {
        int step = len >> 1;
        lo += (gatherP(x, lo + step) <= v) & (intP)(step);
        len -= step;
    }
    *k = lo;
    floatP x_lo = gatherP(x, lo);
    floatP w = (v - x_lo) / (gatherP(x, lo + 1) - x_lo);
    w = w < 0.0f ? (floatP)(0.0f) : (w > 1.0f ? (floatP)(1.0f) : w);
    *t = ok ? w : (floatP)(0.0f);
    return ok;
}

/* Node k (probability 1 - t) or k + 1 (probability t), xi rescaled into [0, 1); lane by lane. */
inline intP psf_kick_choose_packet(intP k, floatP t, floatP* xi)
{
    floatP keep = 1.0f - t;
    floatP x = *xi;
    intP hi = x >= keep;
    x = hi ? (x - keep) / (t > 0.0f ? t : (floatP)(1.0f)) : x / (keep > 0.0f ? keep : (floatP)(1.0f));
    *xi = x < PSF_KICK_ONE_MINUS_EPS ? x : (floatP)(PSF_KICK_ONE_MINUS_EPS);
    return k - hi;             /* hi is -1 where true */
}

/* First i with x < cdf[i] in each lane's CDF (data + base, n entries, cdf[n-1] = 1 > x) and the
   fraction of x within [cdf[i-1], cdf[i]). Branch-free: the loop count depends on n only. A
   step's eight loads are independent of one another: lane by lane they were one chain of
   dependent loads each (the scalar sampler cost ~0.25 s of the default render's kernel). */
inline intP psf_kick_search_packet(__global const float* data, intP base, int n, floatP x, floatP* frac)
{
    intP at = (intP)(0);
    for (int len = n; len > 1;) {
        int step = len >> 1;
        at += (gatherP(data, base + at + step - 1) <= x) & (intP)(step);
        len -= step;
    }
    intP i = at - (gatherP(data, base + at) <= x);           /* the mask is -1 where true */
    intP before = i > 0 ? i - 1 : (intP)(0);                 /* no read before the table */
    floatP below = i > 0 ? gatherP(data, base + before) : (floatP)(0.0f);
    floatP above = gatherP(data, base + i);
    floatP f = (x - below) / (above > below ? above - below : (floatP)(1.0f));
    *frac = f < 0.0f ? (floatP)(0.0f) : (f > 1.0f ? (floatP)(1.0f) : f);
    return i;
}

/* Offsets (mm; dx along e_s, dy along e_m) of PSF samples for retinal positions u, object
   vergences V (D), bands and uniforms (xi0, xi1) in [0, 1)^2, in the lanes `eligible`, and the
   zones' aim radius at u (psf_kick_zone's first value, from the same zone interval); returns the
   lanes the tables cover (elsewhere delta = 0 and aim_r = 0: the caller samples the pupil there). */
inline intP psf_kick_sample_packet(floatP u, floatP vergence, intP band, floatP xi0, floatP xi1, intP eligible,
                                   const PsfKickHeader* h, __global const float* data, floatP* dx, floatP* dy,
                                   floatP* aim_r)
{
    intP kz, kv;
    floatP tz, tv;
    intP ok = psf_kick_interval_packet(data + h->off_zone_u, h->n_zones, u, &kz, &tz);
    ok &= psf_kick_interval_packet(data + h->off_vergence, h->n_vergences, vergence, &kv, &tv) & eligible;
    *dx = (floatP)(0.0f);
    *dy = (floatP)(0.0f);
    *aim_r = (floatP)(0.0f);
    if (!anyP(ok))
        return ok;
    /* covered lanes lie within the zones, where psf_kick_zone's clamp leaves u as it is */
    intP k1 = kz + 1 < h->n_zones ? kz + 1 : (intP)(h->n_zones - 1);
    intP base = ok ? band * h->n_zones : (intP)(0);
    floatP a = gatherP(data, h->off_zone + 4 * (base + kz)), b = gatherP(data, h->off_zone + 4 * (base + k1));
    *aim_r = ok ? (1.0f - tz) * a + tz * b : (floatP)(0.0f);
    floatP x = xi0;
    kz = psf_kick_choose_packet(kz, tz, &x);
    kv = psf_kick_choose_packet(kv, tv, &x);
    intP table = ok ? (band * h->n_zones + kz) * h->n_vergences + kv : (intP)(0);   /* in range in every lane */
    int n = h->size;
    intP cdf = h->off_cdf + table * h->stride;
    floatP x0 = gatherP(data, h->off_warp + 2 * table);     /* the warp: x0 (mm), A */
    floatP A = gatherP(data, h->off_warp + 2 * table + 1);
    floatP fy, fx;
    intP row = psf_kick_search_packet(data, cdf, n, x, &fy);
    intP col = psf_kick_search_packet(data, cdf + n + row * n, n, xi1, &fx);
    floatP sx = A * (2.0f * (convert_float8(col) + fx) / (float)n - 1.0f);
    floatP sy = A * (2.0f * (convert_float8(row) + fy) / (float)n - 1.0f);
    /* x0 sinh(s) from one exp: (e^s - e^-s) / 2; its absolute error near s = 0 (~1e-7 x0,
       below 1e-9 mm) is what the offset sees */
    floatP ex = exp(sx), ey = exp(sy);
    *dx = ok ? (0.5f * x0) * (ex - 1.0f / ex) : (floatP)(0.0f);
    *dy = ok ? (0.5f * x0) * (ey - 1.0f / ey) : (floatP)(0.0f);
    return ok;
}

/* Density (per mm^2 of the tangent plane) of one table's sampled offsets at delta: uniform in
   the sinh coordinates within a cell, so mass / the cell's area in mm; 0 outside the window.
   The masses are differences of neighbouring float32 CDF values (exact in float32: Sterbenz),
   i.e. exactly what psf_kick_sample_packet draws. */
inline float psf_kick_table_density(int table, float2 delta, const PsfKickHeader* h, __global const float* data)
{
    int n = h->size;
    float2 warp = vload2(table, data + h->off_warp);    /* x0 (mm), A */
    float2 s = asinh(delta / warp.x) / warp.y;          /* in [-1, 1] inside the window */
    float2 c = (s + 1.0f) * (0.5f * (float)n);
    if (!(c.x >= 0.0f && c.x < (float)n && c.y >= 0.0f && c.y < (float)n))
        return 0.0f;
    int col = (int)c.x, row = (int)c.y;
    __global const float* cdf = data + h->off_cdf + table * h->stride;
    __global const float* cond = cdf + n + row * n;
    float p_row = cdf[row] - (row > 0 ? cdf[row - 1] : 0.0f);
    float p_col = cond[col] - (col > 0 ? cond[col - 1] : 0.0f);
    float ds = 2.0f / (float)n;
    float2 s0 = -1.0f + ds * (float2)((float)col, (float)row);
    float2 width = warp.x * (sinh(warp.y * (s0 + ds)) - sinh(warp.y * s0));
    return p_row * p_col / (width.x * width.y);
}

/* Density of the linearly interpolated PSF at (u, V, band) - the mixture psf_kick_sample_packet draws
   from - at delta; V is clamped to the tabulated vergences (an object beyond them takes the end
   node's PSF); 0 where u is outside the zones. */
inline float psf_kick_density(float u, float vergence, int band, float2 delta, const PsfKickHeader* h,
                              __global const float* data)
{
    __global const float* vg = data + h->off_vergence;
    float v = vergence < vg[0] ? vg[0] : (vergence > vg[h->n_vergences - 1] ? vg[h->n_vergences - 1] : vergence);
    int kz, kv;
    float tz, tv;
    bool ok = psf_kick_interval(data + h->off_zone_u, h->n_zones, u, &kz, &tz);
    psf_kick_interval(vg, h->n_vergences, v, &kv, &tv);
    if (!ok)
        return 0.0f;
    float total = 0.0f;
    for (int a = 0; a < 2; ++a) {
        for (int b = 0; b < 2; ++b) {
            float w = (a ? tz : 1.0f - tz) * (b ? tv : 1.0f - tv);
            if (w > 0.0f) {
                int table = (band * h->n_zones + kz + a) * h->n_vergences + kv + b;
                total += w * psf_kick_table_density(table, delta, h, data);
            }
        }
    }
    return total;
}

/* (aim_r mm, G sr) at retinal position u: linear in u between zones (the nearest zone outside). */
inline float2 psf_kick_zone(float u, int band, const PsfKickHeader* h, __global const float* data)
{
    int k;
    float t;
    __global const float* zone_u = data + h->off_zone_u;
    psf_kick_interval(zone_u, h->n_zones, clamp(u, zone_u[0], zone_u[h->n_zones - 1]), &k, &t);
    int k1 = min(k + 1, h->n_zones - 1);
    int base = band * h->n_zones;
    float4 a = vload4(base + k, data + h->off_zone);
    float4 b = vload4(base + k1, data + h->off_zone);
    return (float2)((1.0f - t) * a.x + t * b.x, (1.0f - t) * a.y + t * b.y);
}

/* q = p - delta on the tangent plane at p (normal n into the eye, radial unit vector r of p):
   e_s = z x r, e_m = -r projected on the plane. The retina's sag across a PSF window
   (delta^2 / 2R: 0.1 um at 50 um on a 12 mm sphere) is left out. For a packet (the render
   kernel's form: the same formulas lane by lane; the kick's lane loop spent ~0.3 s of the
   default render's 1.25 s kernel on this and the chief direction in scalar code, writing lanes
   through memory). */
inline vec3P psf_kick_source_point_packet(vec3P p, vec3P n, floatP rx, floatP ry, floatP dx, floatP dy)
{
    vec3P m = vec3P_make(-rx, -ry, (floatP)(0.0f));
    vec3P e = sub3P(m, scale3P(dot3P(m, n), n));
    floatP len = sqrt(dot3P(e, e));
    vec3P e_m = vec3P_make(e.x / len, e.y / len, e.z / len);
    /* e_s = (-ry, rx, 0) */
    return vec3P_make(p.x - dx * (-ry) - dy * e_m.x, p.y - dx * rx - dy * e_m.y, p.z - dy * e_m.z);
}

/* Unit direction from retina point q toward the chief rays' aim point (aim_r along q's radial
   direction on the plane z = aim_z): the chief ray's vitreous segment, out of the eye. */
inline float3 psf_kick_chief_direction(float3 q, float aim_r, float aim_z)
{
    float rho = hypot(q.x, q.y);
    float2 radial = rho > 0.0f ? (float2)(q.x, q.y) / rho : (float2)(1.0f, 0.0f);
    float3 to = (float3)(aim_r * radial.x, aim_r * radial.y, aim_z) - q;
    return normalize(to);
}

/* psf_kick_chief_direction for a packet (hypot written out as sqrt(x^2 + y^2)). */
inline vec3P psf_kick_chief_direction_packet(vec3P q, floatP aim_r, float aim_z)
{
    floatP rho = sqrt(q.x * q.x + q.y * q.y);
    intP off = rho > 0.0f;
    floatP safe = off ? rho : (floatP)(1.0f);
    floatP cx = off ? q.x / safe : (floatP)(1.0f);
    floatP cy = off ? q.y / safe : (floatP)(0.0f);
    vec3P to = vec3P_make(aim_r * cx - q.x, aim_r * cy - q.y, (floatP)(aim_z) - q.z);
    floatP len = sqrt(dot3P(to, to));
    return vec3P_make(to.x / len, to.y / len, to.z / len);
}

#endif
