#line 2 "eye_trace64.cl"
/* The float64 sequential eye trace on the device: the host's wave optics (the diffraction
   rule's pupil grids and geometric spots, the PSF-kick tables' passing sets) trace tens of
   thousands of rays per call, where numpy spends ~400 ns per ray and surface on temporaries.

   Twin of retinacl/eye_trace.trace_reference (and conicoid.intersect / conicoid.normal /
   refract.refract) for what the wave optics trace: homogeneous media at one wavelength,
   centred untilted conicoids with optional even-asphere terms, the iris, the retina. Each
   statement keeps numpy's order of operations and the program contracts nothing into FMAs,
   so that, IEEE double arithmetic being correctly rounded, results equal the numpy twin's bit
   for bit; only the asphere terms' powers (pown against libm's pow) may differ in the last
   bits (tests/test_trace64.py). One ray per work-item, scalar double.

   Surface rows: SURFACE64_STRIDE doubles (retinacl/trace64.py packs them):
   c, conic, z_vertex, semi_diameter2, n_before, n_after, decenter_x, decenter_y,
   cos_extent, kind, n_asphere, a4, a6, a8, a10. */
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#pragma OPENCL FP_CONTRACT OFF

#define SURFACE64_STRIDE 16
#define T_MIN64 (-1e-4)
#define TANGENT_TOLERANCE64 (9.5367431640625e-07)   /* 8 float32 epsilons, as the numpy twin */
#define ASPHERE_NEWTON_STEPS64 8
#define ASPHERE_TOLERANCE64 1e-4

typedef struct {
    double c, conic, z_vertex, sd2, n_before, n_after, dec_x, dec_y, cos_extent;
    int kind, n_asphere;
    double a[4];
} Surface64;

inline Surface64 surface64(__global const double* rows, int i)
{
    __global const double* r = rows + SURFACE64_STRIDE * i;
    Surface64 s;
    s.c = r[0]; s.conic = r[1]; s.z_vertex = r[2]; s.sd2 = r[3]; s.n_before = r[4]; s.n_after = r[5];
    s.dec_x = r[6]; s.dec_y = r[7]; s.cos_extent = r[8]; s.kind = (int)r[9]; s.n_asphere = (int)r[10];
    for (int k = 0; k < 4; ++k)
        s.a[k] = r[11 + k];
    return s;
}

/* conicoid.quadratic_roots: both roots, cancellation-free, ordered, +inf where absent. */
inline void roots64(double3 p, double3 d, const Surface64* s, double* lo, double* hi, double* A_out)
{
    double c = s->c, Q = s->conic;
    double A = c * (1.0 + Q * d.z * d.z);
    double b = c * (p.x * d.x + p.y * d.y + p.z * d.z + Q * p.z * d.z) - d.z;
    double C = c * (p.x * p.x + p.y * p.y + p.z * p.z + Q * p.z * p.z) - 2.0 * p.z;
    double disc = b * b - A * C;
    bool real = disc > -TANGENT_TOLERANCE64 * (b * b + fabs(A * C));
    double sq = sqrt(disc > 0.0 ? disc : 0.0);
    double q = -(b + (b >= 0.0 ? sq : -sq));
    double t1 = (real && q != 0.0) ? C / q : INFINITY;
    double t2 = (real && A != 0.0) ? q / A : INFINITY;
    *lo = t1 < t2 ? t1 : t2;
    *hi = t1 < t2 ? t2 : t1;
    *A_out = A;
}

/* conicoid._refine: one re-solve from the hit point. */
inline double refine64(double3 p, double3 d, const Surface64* s, double A, double t)
{
    bool finite = isfinite(t);
    double tt = finite ? t : 0.0;
    double3 h = (double3)(p.x + tt * d.x, p.y + tt * d.y, p.z + tt * d.z);
    double c = s->c, Q = s->conic;
    double b1 = c * (h.x * d.x + h.y * d.y + h.z * d.z + Q * h.z * d.z) - d.z;
    double C1 = c * (h.x * h.x + h.y * h.y + h.z * h.z + Q * h.z * h.z) - 2.0 * h.z;
    double disc1 = b1 * b1 - A * C1;
    double sq = sqrt(disc1 > 0.0 ? disc1 : 0.0);
    double q1 = -(b1 + (b1 >= 0.0 ? sq : -sq));
    double delta = q1 != 0.0 ? C1 / q1 : 0.0;
    return (finite && disc1 >= 0.0) ? t + delta : t;
}

/* conicoid._sag_and_slope */
inline double2 sag_slope64(double rho, const Surface64* s)
{
    double arg = 1.0 - (1.0 + s->conic) * s->c * s->c * rho;
    double root = sqrt(arg > 1e-30 ? arg : 1e-30);
    double z = s->c * rho / (1.0 + root);
    double dz = s->c / (2.0 * root);
    for (int k = 0; k < s->n_asphere; ++k) {
        z = z + s->a[k] * pown(rho, k + 2);
        dz = dz + (double)(k + 2) * s->a[k] * pown(rho, k + 1);
    }
    return (double2)(z, dz);
}

/* conicoid._asphere_newton */
inline double asphere_newton64(double3 p, double3 d, const Surface64* s, double t0)
{
    bool start = isfinite(t0);
    double t = start ? t0 : 0.0;
    for (int k = 0; k < ASPHERE_NEWTON_STEPS64; ++k) {
        double3 h = (double3)(p.x + t * d.x, p.y + t * d.y, p.z + t * d.z);
        double rho = h.x * h.x + h.y * h.y;
        double2 sd = sag_slope64(rho, s);
        double g = h.z - sd.x;
        double dg = d.z - sd.y * 2.0 * (h.x * d.x + h.y * d.y);
        t = t - g / (fabs(dg) > 1e-12 ? dg : 1e-12);
    }
    double3 h = (double3)(p.x + t * d.x, p.y + t * d.y, p.z + t * d.z);
    double rho = h.x * h.x + h.y * h.y;
    double2 sd = sag_slope64(rho, s);
    bool converged = start && fabs(h.z - sd.x) < ASPHERE_TOLERANCE64
                     && 1.0 - (1.0 + s->conic) * s->c * s->c * rho >= 0.0;
    return converged ? t : INFINITY;
}

/* conicoid._root_valid */
inline bool root_valid64(double3 h, const Surface64* s)
{
    if (s->kind == SURFACE_RETINA && s->cos_extent > -1.5) {
        double zc = 1.0 / ((1.0 + s->conic) * s->c);
        double dz = h.z - zc;
        double length = sqrt(h.x * h.x + h.y * h.y + dz * dz);
        double sign_zc = zc > 0.0 ? 1.0 : (zc < 0.0 ? -1.0 : 0.0);
        double cos_alpha = -dz * sign_zc / (length > 1e-300 ? length : 1e-300);
        return cos_alpha >= s->cos_extent;
    }
    double ex = h.x - s->dec_x, ey = h.y - s->dec_y;
    double rr = ex * ex + ey * ey;
    return ((1.0 + s->conic) * s->c * h.z < 1.0) && rr <= s->sd2;
}

inline bool ahead64(double t) { return isfinite(t) && t > T_MIN64; }

inline double3 along64(double3 p, double t, double3 d)
{
    return (double3)(p.x + t * d.x, p.y + t * d.y, p.z + t * d.z);
}

/* conicoid.intersect: the status, and the hit distance in *t_hit (0 where none). */
inline int intersect64(double3 p, double3 d, const Surface64* s, double* t_hit)
{
    double lo, hi, A;
    roots64(p, d, s, &lo, &hi, &A);
    lo = refine64(p, d, s, A, lo);
    hi = refine64(p, d, s, A, hi);
    if (s->n_asphere > 0) {
        bool ahead_lo = ahead64(lo), ahead_hi = ahead64(hi);
        double start = ahead_lo ? lo : (ahead_hi ? hi : -p.z / (d.z != 0.0 ? d.z : 1.0));
        double r1 = asphere_newton64(p, d, s, start);
        bool ahead1 = ahead64(r1);
        bool valid1 = ahead1 && root_valid64(along64(p, ahead1 ? r1 : 0.0, d), s);
        double r2 = asphere_newton64(p, d, s, (!valid1 && ahead_lo && ahead_hi) ? hi : INFINITY);
        lo = r1;
        hi = r2;
    }
    *t_hit = 0.0;
    bool reached = false;
    double roots[2] = {lo, hi};
    for (int k = 0; k < 2; ++k) {
        double t = roots[k];
        bool ahead = ahead64(t);
        if (ahead && root_valid64(along64(p, t, d), s)) {
            *t_hit = t;
            return STATUS_OK;
        }
        reached = reached || ahead;
    }
    if (reached && s->kind == SURFACE_STOP)
        return STATUS_BLOCKED;
    if (reached && s->kind == SURFACE_RETINA)
        return STATUS_RETINA_MISS;
    return STATUS_MISSED;
}

inline double norm64(double3 v) { return sqrt(v.x * v.x + v.y * v.y + v.z * v.z); }

inline double3 unit64(double3 v)
{
    double n = norm64(v);
    return (double3)(v.x / n, v.y / n, v.z / n);
}

/* conicoid.normal: unit normal at local point h, toward -z at the vertex. */
inline double3 normal64(double3 h, const Surface64* s)
{
    if (s->n_asphere > 0) {
        double ds = sag_slope64(h.x * h.x + h.y * h.y, s).y;
        return unit64((double3)(2.0 * h.x * ds, 2.0 * h.y * ds, -1.0));
    }
    return unit64((double3)(s->c * h.x, s->c * h.y, (1.0 + s->conic) * s->c * h.z - 1.0));
}

/* refract.refract: *d refracted from n1 into n2; false on total internal reflection (d kept). */
inline bool refract64(double3* d, double3 n, double n1, double n2)
{
    double cos_i = -(d->x * n.x + d->y * n.y + d->z * n.z);
    if (cos_i < 0.0)
        n = (double3)(-n.x, -n.y, -n.z);
    cos_i = fabs(cos_i);
    double eta = n1 / n2;
    double k = (1.0 - eta) * (1.0 + eta) + eta * eta * (cos_i * cos_i);
    if (k < 0.0)
        return false;
    double f = eta * cos_i - sqrt(k);
    *d = unit64((double3)(eta * d->x + f * n.x, eta * d->y + f * n.y, eta * d->z + f * n.z));
    return true;
}

inline void store3(__global double* a, size_t i, double3 v)
{
    a[3 * i] = v.x;
    a[3 * i + 1] = v.y;
    a[3 * i + 2] = v.z;
}

inline double3 load3(__global const double* a, size_t i)
{
    return (double3)(a[3 * i], a[3 * i + 1], a[3 * i + 2]);
}

/* eye_trace.trace_reference: rays forward (object space -> retina) through rows 0..n-1 or in
   reverse (retina -> cornea) through rows n-2..0. With record_path, path[k] (n_steps + 1 of
   them, (k * n + ray) * 3) holds each ray's point after its k-th step, the start at k = 0; a
   ray that failed keeps the point where it failed. */
/* One output buffer, so that the host reads it back in one command (each read costs PoCL
   ~0.1 ms, as much as a small launch): positions (3 n), directions (3 n), statuses (n, as
   doubles), then, with record_path, the path ((steps + 1) x 3 n). */
__kernel void trace_eye_rays64(__global const double* origins, __global const double* directions,
                               __global const double* rows, int n_rows, int reverse, int n, int record_path,
                               __global double* out)
{
    size_t i = get_global_id(0);
    if (i >= (size_t)n)
        return;
    __global double* out_o = out;
    __global double* out_d = out + 3 * (size_t)n;
    __global double* out_status = out + 6 * (size_t)n;
    __global double* path = out + 7 * (size_t)n;
    double3 o = load3(origins, i);
    double3 d = unit64(load3(directions, i));
    int status = STATUS_OK;
    int steps = reverse ? n_rows - 1 : n_rows;
    if (record_path)
        store3(path, i, o);
    for (int k = 0; k < steps; ++k) {
        int row = reverse ? n_rows - 2 - k : k;
        if (status == STATUS_OK) {
            Surface64 s = surface64(rows, row);
            double3 vertex = (double3)(0.0, 0.0, s.z_vertex);
            double3 p = (double3)(o.x - vertex.x, o.y - vertex.y, o.z - vertex.z);
            double t;
            int st = intersect64(p, d, &s, &t);
            if (st == STATUS_OK) {
                double3 h = along64(p, t, d);
                o = (double3)(h.x + vertex.x, h.y + vertex.y, h.z + vertex.z);
                if (s.kind == SURFACE_REFRACT) {
                    double n1 = reverse ? s.n_after : s.n_before;
                    double n2 = reverse ? s.n_before : s.n_after;
                    if (!refract64(&d, normal64(h, &s), n1, n2))
                        status = STATUS_TIR;
                }
            } else {
                status = st;
            }
        }
        if (record_path)
            store3(path, (size_t)(k + 1) * (size_t)n + i, o);
    }
    store3(out_o, i, o);
    store3(out_d, i, d);
    out_status[i] = (double)status;
}
