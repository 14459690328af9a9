/*
 * Pinocchio's and NumPy's small SE3 / SO3 operations in C, for motion.c: the same floating-point
 * operations in the same order as the code they replace (Eigen: separate multiply and add, its
 * packet and unrolled-reduction orders; NumPy's 3 x 3 products: OpenBLAS's fused multiply-adds),
 * so that the results agree to the last bit (tests/test_motion_kernel.py). Matrices are row-major
 * double[9], m[3 i + j] = M(i, j).
 */
#ifndef QPRATE_SE3_OPS_H
#define QPRATE_SE3_OPS_H

#include <math.h>

#define EPS 2.220446049250313080847263336181640625e-16
#define PI_D 3.14159265358979323846264338327950288


static double sqn3(const double *v) { return (v[0] * v[0] + v[1] * v[1]) + v[2] * v[2]; }

static void cross3(const double *a, const double *b, double *c) {
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}

/* Eigen's 3 x 3 product c = a b (separate multiply and add): rows 0 and 1 as one packet, k ascending; row 2 by
 * Eigen's unrolled reduction, a0 b0 + (a1 b1 + a2 b2) */
static void mul33(const double *a, const double *b, double *c) {
    for (int i = 0; i < 2; i++)
        for (int j = 0; j < 3; j++) c[3 * i + j] = (a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j]) + a[3 * i + 2] * b[6 + j];
    for (int j = 0; j < 3; j++) c[6 + j] = a[6] * b[j] + (a[7] * b[3 + j] + a[8] * b[6 + j]);
}

/* Eigen's a^T b */
static void mul33t(const double *a, const double *b, double *c) {
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) c[3 * i + j] = (a[i] * b[j] + a[3 + i] * b[3 + j]) + a[6 + i] * b[6 + j];
}

static void mv33(const double *a, const double *v, double *c) {
    for (int i = 0; i < 2; i++) c[i] = (a[3 * i] * v[0] + a[3 * i + 1] * v[1]) + a[3 * i + 2] * v[2];
    c[2] = a[6] * v[0] + (a[7] * v[1] + a[8] * v[2]);
}

/* numpy's matrix-vector product: an accumulator from +0, separate multiply and add, k ascending */
static void np_mv33(const double *a, const double *v, double *c) {
    for (int i = 0; i < 3; i++) c[i] = ((0.0 + a[3 * i] * v[0]) + a[3 * i + 1] * v[1]) + a[3 * i + 2] * v[2];
}

static void mv33t(const double *a, const double *v, double *c) {
    for (int i = 0; i < 3; i++) c[i] = (a[i] * v[0] + a[3 + i] * v[1]) + a[6 + i] * v[2];
}

/* numpy's (OpenBLAS) 3 x 3 products: each entry an accumulator from +0 with fused multiply-adds, k ascending,
 * fma(a2, b2, fma(a1, b1, fma(a0, b0, 0))) (so never -0) */
static double np_dot3(double a0, double b0, double a1, double b1, double a2, double b2) {
    return fma(a2, b2, fma(a1, b1, fma(a0, b0, 0.0)));
}

static void np_mul33(const double *a, const double *b, double *c) {
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            c[3 * i + j] = np_dot3(a[3 * i], b[j], a[3 * i + 1], b[3 + j], a[3 * i + 2], b[6 + j]);
}

static void np_mul33t(const double *a, const double *b, double *c) {
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) c[3 * i + j] = np_dot3(a[i], b[j], a[3 + i], b[3 + j], a[6 + i], b[6 + j]);
}

static void unskew(const double *m, double *v) {
    v[0] = 0.5 * (m[7] - m[5]);
    v[1] = 0.5 * (m[2] - m[6]);
    v[2] = 0.5 * (m[3] - m[1]);
}

/* Eigen's unrolled reduction of the diagonal: d0 + (d1 + d2) */
static double trace33(const double *m) { return m[0] + (m[4] + m[8]); }

/* Pinocchio's internal::compute_theta_axis<i0> */
static void theta_axis(int i0, double val, const double *r, double *angle, double *axis) {
    int i1 = (i0 + 1) % 3, i2 = (i0 + 2) % 3;
    double s = sqrt((val + EPS) + EPS * EPS) * (r[3 * i2 + i1] >= r[3 * i1 + i2] ? 1.0 : -1.0);
    axis[i0] = s / 2.0;
    axis[i1] = 1.0 / (2.0 * s) * (r[3 * i1 + i0] + r[3 * i0 + i1]);
    axis[i2] = 1.0 / (2.0 * s) * (r[3 * i2 + i0] + r[3 * i0 + i2]);
    double w = 1.0 / (2.0 * s) * (r[3 * i2 + i1] - r[3 * i1 + i2]);
    double n = sqrt(sqn3(axis));
    *angle = 2.0 * atan2(n, w);
    axis[0] /= n;
    axis[1] /= n;
    axis[2] /= n;
}

/* Pinocchio's log3 (with renormalize_rotation_matrix); theta out */
static void log3(const double *r_in, double *out, double *theta) {
    static double prec = 0.0;
    if (prec == 0.0) prec = pow(EPS, 1.0 / 3.0);
    double c0[3], c1[3], c2[3], r[9];
    double n0 = sqrt((r_in[0] * r_in[0] + r_in[3] * r_in[3]) + r_in[6] * r_in[6]);
    double n1 = sqrt((r_in[1] * r_in[1] + r_in[4] * r_in[4]) + r_in[7] * r_in[7]);
    for (int i = 0; i < 3; i++) {
        c0[i] = r_in[3 * i] / n0;
        c1[i] = r_in[3 * i + 1] / n1;
    }
    cross3(c0, c1, c2);
    cross3(c1, c2, c0);
    for (int i = 0; i < 3; i++) {
        r[3 * i] = c0[i];
        r[3 * i + 1] = c1[i];
        r[3 * i + 2] = c2[i];
    }
    double tr = trace33(r);
    double cos_value = (tr - 1.0) / 2.0;
    double vs[3], ax[3][3], th[3];
    for (int k = 0; k < 3; k++) vs[k] = (2.0 * r[4 * k] - tr) + 1.0;
    for (int k = 0; k < 3; k++) theta_axis(k, vs[k], r, &th[k], ax[k]);
    int pick = vs[0] >= vs[1] ? (vs[0] >= vs[2] ? 0 : 2) : (vs[1] >= vs[2] ? 1 : 2);
    double theta_singular = th[pick];
    double acos_expansion = sqrt(2.0 * (1.0 - cos_value) + EPS * EPS);
    double theta_nominal = tr <= 3.0 - prec ? (tr >= -1.0 + prec ? acos(cos_value) : PI_D - acos_expansion)
                                            : acos_expansion;
    double anti[3];
    unskew(r, anti);
    double n2 = sqn3(anti);
    double t = theta_nominal >= prec ? theta_nominal / sin(theta_nominal)
                                     : (1.0 + n2 / 6.0) + n2 * n2 * 3.0 / 40.0;
    int nominal = cos_value >= -1.0 + prec;
    *theta = nominal ? theta_nominal : theta_singular;
    for (int k = 0; k < 3; k++) out[k] = nominal ? t * anti[k] : theta_singular * ax[pick][k];
}

/* Pinocchio's exp3 */
static void exp3(const double *v, double *res) {
    static double prec = 0.0;
    if (prec == 0.0) prec = pow(EPS, 1.0 / 4.0);
    double t2 = sqn3(v) + EPS * EPS;
    double t = sqrt(t2);
    double st = sin(t), ct = cos(t);
    double a_vxvx = t > prec ? (1 - ct) / t2 : 1.0 / 2.0 - t2 / 24;
    double a_vx = t > prec ? st / t : 1.0 - t2 / 6;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) res[3 * i + j] = a_vxvx * v[i] * v[j];
    res[1] -= a_vx * v[2];
    res[3] += a_vx * v[2];
    res[2] += a_vx * v[1];
    res[6] -= a_vx * v[1];
    res[5] -= a_vx * v[0];
    res[7] += a_vx * v[0];
    ct = t > prec ? ct : 1.0 - t2 / 2;
    res[0] += ct;
    res[4] += ct;
    res[8] += ct;
}

/* Pinocchio's log6 of (R, p): out = (linear, angular) */
static void log6(const double *r, const double *p, double *out) {
    static double prec = 0.0;
    if (prec == 0.0) prec = pow(EPS, 1.0 / 3.0);
    double anti[3], w[3], theta, c[3];
    unskew(r, anti);
    double t2 = sqn3(anti);
    double tr = trace33(r);
    log3(r, w, &theta);
    double st = sin(theta), ct = cos(theta);
    int small = tr >= 3.0 - prec;
    double alpha = small ? (1.0 - t2 / 12.0) - t2 * t2 / 720.0 : theta * st / (2.0 * (1.0 - ct));
    double beta = small ? 1.0 / 12.0 + t2 / 720.0 : 1.0 / (theta * theta) - st / (2.0 * theta * (1.0 - ct));
    cross3(w, p, c);
    double d = beta * ((w[0] * p[0] + w[1] * p[1]) + w[2] * p[2]);
    for (int i = 0; i < 3; i++) {
        out[i] = (alpha * p[i] - 0.5 * c[i]) + d * w[i];
        out[3 + i] = w[i];
    }
}

/* Pinocchio's exp6 of (v, w) = nu: rotation r, translation p */
static void exp6(const double *nu, double *r, double *p) {
    static double prec = 0.0;
    if (prec == 0.0) prec = pow(EPS, 1.0 / 4.0);
    const double *v = nu, *w = nu + 3;
    double t2 = sqn3(w) + EPS * EPS;
    double t = sqrt(t2);
    double st = sin(t), ct = cos(t);
    double inv_t2 = 1.0 / t2;
    int small = t < prec;
    double a_wxv = small ? 1.0 / 2.0 - t2 / 24 : (1.0 - ct) * inv_t2;
    double a_v = small ? 1.0 - t2 / 6 : st / t;
    double a_w = small ? 1.0 / 6.0 - t2 / 120 : (1.0 - a_v) * inv_t2;
    double diag = small ? 1.0 - t2 / 2 : ct;
    double c[3];
    cross3(w, v, c);
    double d = a_w * ((w[0] * v[0] + w[1] * v[1]) + w[2] * v[2]);
    for (int i = 0; i < 3; i++) p[i] = (a_v * v[i] + d * w[i]) + a_wxv * c[i];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) r[3 * i + j] = a_wxv * w[i] * w[j];
    r[1] -= a_v * w[2];
    r[3] += a_v * w[2];
    r[2] += a_v * w[1];
    r[6] -= a_v * w[1];
    r[5] -= a_v * w[0];
    r[7] += a_v * w[0];
    r[0] += diag;
    r[4] += diag;
    r[8] += diag;
}

/* Pinocchio's SE3 product (ra, pa) (rb, pb) */
static void se3_mul(const double *ra, const double *pa, const double *rb, const double *pb, double *r, double *p) {
    double t[3];
    mul33(ra, rb, r);
    mv33(ra, pb, t);
    for (int i = 0; i < 3; i++) p[i] = pa[i] + t[i];
}

#endif
