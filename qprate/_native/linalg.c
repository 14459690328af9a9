/*
 * Small dense linear algebra of the compiled rate-QP step (see kernel.h). Written out where
 * LAPACK's dispatch costs more than the arithmetic at this size; the SVD is LAPACK's
 * one-sided Jacobi dgesvj (high relative accuracy for small singular values).
 */
#include "kernel.h"

#include <float.h>
#include <math.h>
#include <string.h>

dgesvj_t qprate_dgesvj = NULL;
dgesvd_t qprate_dgesvd = NULL;

/* The same outputs as svd_rows by LAPACK's dgesvd (QR iteration), for the rare matrix on which
 * the one-sided Jacobi method does not converge (an exactly rank-deficient Jacobian). */
static int svd_rows_qr(const double *jcol, int m, double *s, double *vt, double *u, double *work, int lwork) {
    const int k = m < 6 ? m : 6;
    char jobu = 'S', jobvt = 'S';
    int rows = 6, cols = m, lda = 6, ldu = 6, ldvt = k, info = 0;
    double *a = work, *uu = a + 6 * m, *w = uu + 36;
    int lw = lwork - (int)(w - work);
    memcpy(a, jcol, sizeof(double) * 6 * m);
    qprate_dgesvd(&jobu, &jobvt, &rows, &cols, a, &lda, s, uu, &ldu, vt, &ldvt, w, &lw, &info);
    if (info != 0) return info;
    if (u != NULL) memcpy(u, uu, sizeof(double) * 6 * k);
    return 0;
}

int all_finite(const double *v, int n) {
    for (int i = 0; i < n; i++)
        if (!isfinite(v[i])) return 0;
    return 1;
}

/* Cholesky factorisation A = L L^T of a 6 x 6 symmetric matrix (column-major, lower part
 * read; L overwrites it, the reciprocals of its diagonal go to `inv`). Returns 0, or -1 when
 * a pivot is not positive and finite (A is not positive definite to working precision). */
int chol6(double *a, double *inv) {
    for (int j = 0; j < 6; j++) {
        double d = a[j + 6 * j];
        for (int p = 0; p < j; p++) d -= a[j + 6 * p] * a[j + 6 * p];
        if (!(d > 0.0) || !isfinite(d)) return -1;
        d = sqrt(d);
        a[j + 6 * j] = d;
        const double r = 1.0 / d;
        inv[j] = r;
        for (int i = j + 1; i < 6; i++) {
            double v = a[i + 6 * j];
            for (int p = 0; p < j; p++) v -= a[i + 6 * p] * a[j + 6 * p];
            a[i + 6 * j] = v * r;
        }
    }
    return 0;
}

/* Forward substitution L Y = B in place for B of 6 x nrhs (column-major, leading dimension 6). */
void chol6_forward(const double *l, const double *inv, double *b, int nrhs) {
    for (int c = 0; c < nrhs; c++) {
        double *y = b + 6 * c;
        for (int i = 0; i < 6; i++) {
            double v = y[i];
            for (int p = 0; p < i; p++) v -= l[i + 6 * p] * y[p];
            y[i] = v * inv[i];
        }
    }
}

/* Whether the m x m diagonal block at h (row-major, leading dimension ld) is positive definite
 * with every Cholesky pivot above rel * max_i h_ii: a Hessian closer to singular than rounding
 * (zero task weights with no damping) makes the QP's minimiser non-unique, and is left to the
 * general path. l: (m, m) scratch, the factor on return (row-major, lower). */
int positive_definite(const double *h, int ld, double *l, int m, double rel) {
    double dmax = 0.0;
    for (int i = 0; i < m; i++) dmax = h[i * ld + i] > dmax ? h[i * ld + i] : dmax;
    const double floor_ = rel * (dmax > 1e-300 ? dmax : 1e-300);
    for (int j = 0; j < m; j++) {
        double d = h[j * ld + j];
        for (int p = 0; p < j; p++) d -= l[j * m + p] * l[j * m + p];
        if (!(d > floor_) || !isfinite(d)) return 0;
        d = sqrt(d);
        l[j * m + j] = d;
        const double r = 1.0 / d;
        for (int i = j + 1; i < m; i++) {
            double v = h[i * ld + j];
            for (int p = 0; p < j; p++) v -= l[i * m + p] * l[j * m + p];
            l[i * m + j] = v * r;
        }
    }
    return 1;
}

/* Eq. 2 by Gaussian elimination with partial pivoting: solve A x = b for a 6 x 6 A (row-major).
 * Returns 0, or -1 for a zero pivot. */
int lu6_solve(const double *a_rowmajor, const double *b, double *x) {
    double a[36], r[6];
    memcpy(a, a_rowmajor, sizeof(a));
    memcpy(r, b, sizeof(r));
    for (int c = 0; c < 6; c++) {
        int p = c;
        double best = fabs(a[6 * c + c]);
        for (int i = c + 1; i < 6; i++)
            if (fabs(a[6 * i + c]) > best) { best = fabs(a[6 * i + c]); p = i; }
        if (!(best > 0.0)) return -1;
        if (p != c) {
            for (int j = 0; j < 6; j++) { double t = a[6 * c + j]; a[6 * c + j] = a[6 * p + j]; a[6 * p + j] = t; }
            double t = r[c]; r[c] = r[p]; r[p] = t;
        }
        for (int i = c + 1; i < 6; i++) {
            const double f = a[6 * i + c] / a[6 * c + c];
            if (f == 0.0) continue;
            for (int j = c; j < 6; j++) a[6 * i + j] -= f * a[6 * c + j];
            r[i] -= f * r[c];
        }
    }
    for (int i = 5; i >= 0; i--) {
        double v = r[i];
        for (int j = i + 1; j < 6; j++) v -= a[6 * i + j] * x[j];
        x[i] = v / a[6 * i + i];
    }
    return 0;
}

/* One-sided Jacobi (Hestenes) on the r x c column-major matrix b, in place: rotates
 * pairs of columns until every pair is orthogonal to working precision, accumulating the c x c
 * rotations in v (column-major). Then b = U S (orthogonal columns of norms s_i) and the input is
 * b_in = U S V^T. Returns 0, or 1 when 30 sweeps did not converge. The method has high relative
 * accuracy and, written out, costs a few thousand flops at this size. */
static int jacobi_columns(double *b, int r, int c, double *v) {
    for (int i = 0; i < c * c; i++) v[i] = 0.0;
    for (int i = 0; i < c; i++) v[i + c * i] = 1.0;
    const double tol = (double)r * DBL_EPSILON;
    double fro = 0.0;
    for (int i = 0; i < r * c; i++) fro += b[i] * b[i];
    /* a column below rounding of the whole matrix is zero: it needs no rotation */
    const double negligible = tol * tol * fro;
    for (int sweep = 0; sweep < 30; sweep++) {
        int rotated = 0;
        for (int p = 0; p < c - 1; p++)
            for (int q = p + 1; q < c; q++) {
                double *bp = b + r * p, *bq = b + r * q;
                double alpha = 0.0, beta = 0.0, gamma = 0.0;
                for (int i = 0; i < r; i++) {
                    alpha += bp[i] * bp[i];
                    beta += bq[i] * bq[i];
                    gamma += bp[i] * bq[i];
                }
                if (gamma == 0.0 || alpha <= negligible || beta <= negligible ||
                    fabs(gamma) <= tol * sqrt(alpha * beta))
                    continue;
                rotated = 1;
                const double zeta = (beta - alpha) / (2.0 * gamma);
                const double t = (zeta >= 0.0 ? 1.0 : -1.0) / (fabs(zeta) + sqrt(1.0 + zeta * zeta));
                const double cs = 1.0 / sqrt(1.0 + t * t), sn = cs * t;
                for (int i = 0; i < r; i++) {
                    const double x = bp[i], y = bq[i];
                    bp[i] = cs * x - sn * y;
                    bq[i] = sn * x + cs * y;
                }
                double *vp = v + c * p, *vq = v + c * q;
                for (int i = 0; i < c; i++) {
                    const double x = vp[i], y = vq[i];
                    vp[i] = cs * x - sn * y;
                    vq[i] = sn * x + cs * y;
                }
            }
        if (!rotated) return 0;
    }
    return 1;
}

/* Singular values s (descending, k = min(6, m) of them), right singular vectors (rows of vt,
 * k x m column-major, ldvt = k) and, when u is not NULL, left singular vectors (6 x k,
 * column-major) of the 6 x m matrix jcol (column-major, not modified). One-sided Jacobi on the
 * m columns of J: J V = U S, with V the accumulated rotations, orthonormal to working precision
 * whatever the singular values (so the null-space projector built from it is exact), and U the
 * normalised columns. Where Jacobi does not converge, LAPACK's dgesvd. Returns 0 or its info. */
int svd_rows(const double *jcol, int m, double *s, double *vt, double *u, double *work, int lwork) {
    const int k = m < 6 ? m : 6;
    double *a = work, *v = work + 6 * m, norms[64];
    int order[64];
    if (m > 64) return svd_rows_qr(jcol, m, s, vt, u, work, lwork);
    memcpy(a, jcol, sizeof(double) * 6 * m);
    if (jacobi_columns(a, 6, m, v)) return svd_rows_qr(jcol, m, s, vt, u, work, lwork);
    for (int i = 0; i < m; i++) {
        double acc = 0.0;
        for (int r = 0; r < 6; r++) acc += a[r + 6 * i] * a[r + 6 * i];
        norms[i] = sqrt(acc);
        order[i] = i;
    }
    for (int i = 1; i < m; i++) /* insertion sort, descending */
        for (int j = i; j > 0 && norms[order[j]] > norms[order[j - 1]]; j--) {
            int t = order[j];
            order[j] = order[j - 1];
            order[j - 1] = t;
        }
    for (int i = 0; i < k; i++) {
        const int c = order[i];
        const double sc = norms[c], inv = sc > 0.0 ? 1.0 / sc : 0.0;
        s[i] = sc;
        for (int j = 0; j < m; j++) vt[i + k * j] = v[j + m * c];
        if (u != NULL)
            for (int r = 0; r < 6; r++) u[r + 6 * i] = a[r + 6 * c] * inv;
    }
    return 0;
}

/* Bind dgesvj from SciPy's LAPACK (scipy.linalg.cython_lapack exports its function pointers). */
int bind_lapack(void) {
    PyObject *mod = PyImport_ImportModule("scipy.linalg.cython_lapack");
    if (mod == NULL) return -1;
    PyObject *capi = PyObject_GetAttrString(mod, "__pyx_capi__");
    Py_DECREF(mod);
    if (capi == NULL) return -1;
    const char *names[2] = {"dgesvj", "dgesvd"};
    void *ptrs[2] = {NULL, NULL};
    for (int i = 0; i < 2; i++) {
        PyObject *cap = PyDict_GetItemString(capi, names[i]); /* borrowed */
        if (cap == NULL) {
            Py_DECREF(capi);
            PyErr_Format(PyExc_ImportError, "scipy.linalg.cython_lapack exports no %s", names[i]);
            return -1;
        }
        ptrs[i] = PyCapsule_GetPointer(cap, PyCapsule_GetName(cap));
        if (ptrs[i] == NULL) { Py_DECREF(capi); return -1; }
    }
    Py_DECREF(capi);
    qprate_dgesvj = (dgesvj_t)ptrs[0];
    qprate_dgesvd = (dgesvd_t)ptrs[1];
    return 0;
}


/* sigma_above(J, t2, relative): 1 when the Cholesky factorisation of J J^T - t2 I (t2 times
 * trace(J J^T) when relative) exists, which proves sigma_min(J) > sqrt(t2) (relative: sigma_min^2 >
 * t2 trace(J J^T) >= t2 sigma_max^2); 0 when it does not (nothing proven, also for fewer than 6
 * columns); -1 when J is no native float64 (6, m) array. The proof assemble_block makes for the
 * singular threshold. */
PyObject *sigma_above(PyObject *Py_UNUSED(mod), PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 3) { PyErr_SetString(PyExc_TypeError, "sigma_above(J, t2, relative)"); return NULL; }
    double t2 = PyFloat_AsDouble(args[1]);
    if (t2 == -1.0 && PyErr_Occurred()) return NULL;
    const int relative = PyObject_IsTrue(args[2]);
    if (relative < 0) return NULL;
    if (!PyArray_Check(args[0]) || PyArray_NDIM((PyArrayObject *)args[0]) != 2) return PyLong_FromLong(-1);
    const Py_ssize_t m = PyArray_DIMS((PyArrayObject *)args[0])[1];
    In2 a;
    if (get_in(args[0], 6, m, &a)) return PyLong_FromLong(-1);
    if (m < 6) return PyLong_FromLong(0);
    double g[36], inv[6];
    for (int r = 0; r < 6; r++)
        for (int c = r; c < 6; c++) {
            double acc = 0.0;
            for (Py_ssize_t j = 0; j < m; j++) acc += at2(&a, r, j) * at2(&a, c, j);
            g[r + 6 * c] = g[c + 6 * r] = acc;
        }
    if (relative) t2 *= g[0] + g[7] + g[14] + g[21] + g[28] + g[35];
    for (int r = 0; r < 6; r++) g[7 * r] -= t2;
    return PyLong_FromLong(chol6(g, inv) == 0 ? 1 : 0);
}
