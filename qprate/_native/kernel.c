/*
 * qprate._native._kernel: the per-step rate QP of qprate.resolvers.FastQPResolver in one call.
 *
 * One RateKernel object per arm, or per cell of arms: the cell's stacked QP is block-diagonal,
 * one (n_b, n_b) block per arm, with a box, so its blocks are solved one by one inside the
 * same call. Each call of RateKernel.step
 *
 *   1. validates every input (shapes, finiteness, dt > 0) and returns a negative code,
 *      writing nothing, when one is malformed;
 *   2. forms each block's task in the requested axes: J = blockdiag(R, R) J_W and the Eq. 1 wrist
 *      twist X = X_M + [ (R r) x w_M ; 0 ] (R = k_R_World, r = World_R_Wrist t, t = the
 *      wrist -> MRF origin in Wrist axes);
 *   3. forms the joint-rate box of qprate.limits.JointBounds (position limits integrated over
 *      dt, velocity limits, optional acceleration limits, with the same relaxations);
 *   4. conditioning: a Cholesky factorisation of J J^T - threshold^2 I proves sigma_min
 *      above the threshold (no damping) and the range-space projector is then
 *      J^T (J J^T)^-1 J; otherwise one LAPACK SVD (one-sided Jacobi dgesvj, scipy's LAPACK
 *      through the function pointers scipy.linalg.cython_lapack exports) gives sigma_min,
 *      the damping and V_k^T V_k with qprate.resolvers.analyse's rank rule;
 *   5. assembles H = J^T W J + (lambda^2 - mu) V_k^T V_k + (mu + rho) I and
 *      g = -J^T W X - mu (z - V_k^T V_k z) into buffers owned by the caller;
 *   6. solves  min 1/2 x^T H x + g^T x  s.t.  lb <= x <= ub  with DAQP (vendored C sources,
 *      one workspace per block set up once, working set carried over as a warm start; the
 *      stacked QP of a cell is block-diagonal with a box, so its blocks are solved apart);
 *   7. verifies the answer exactly as qprate.solvers.verify does for a box QP (finite, box
 *      violation <= verify_tol, KKT stationarity and multiplier signs within
 *      1e-6 max(1, |g|_inf)) and, if accepted, writes qdot = clip(x, lb, ub), the active-bound
 *      flags, the task residual and (optionally) q_out = q + qdot dt.
 *
 * A rejected answer or a Hessian that is not positive definite is reported by the return
 * code; the caller then takes the straightforward path for that step. No memory is
 * allocated per call.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>

#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "api.h"
#include "constants.h"
#include "types.h"
#include "utils.h"

/* ------------------------------------------------------------------ return codes */
#define K_OK 0           /* verified QP answer used */
#define K_REJECTED 1     /* solver answer rejected (see fail_kind); nothing written */
#define K_NOT_PD 2       /* a block's Hessian is not positive definite (info[:, 5]); nothing written */
#define K_ERR_SHAPE (-1) /* an argument has the wrong size or type (see bad_arg, bad_block) */
#define K_ERR_NONFINITE (-2)
#define K_ERR_DT (-3)
#define K_ERR_EMPTY_BOX (-4)
#define K_ERR_SVD (-5)

/* fail_kind of K_REJECTED */
#define F_NONE 0
#define F_NONFINITE 1
#define F_BOX 2
#define F_KKT 3
#define F_STATUS 4

/* argument indices reported in bad_arg */
enum { A_J = 0, A_R, A_RW, A_T, A_XDOT, A_Z, A_Q, A_DT, A_QDOT_PREV, A_Q_OUT, N_ARGS };

/* columns of the caller-owned (n_blocks, 6) info array */
enum { I_SIGMA = 0, I_DAMPING, I_TASK_ERROR, I_KEPT, I_DEFERRED, I_STATUS, N_INFO };

#define MAX_BLOCKS 64

typedef void (*dgesvj_t)(char *, char *, char *, int *, int *, double *, int *, double *, int *, double *, int *,
                         double *, int *, int *);
static dgesvj_t lapack_dgesvj = NULL;

typedef struct {
    PyObject_HEAD
    int n;                       /* total number of joints */
    int nb;                      /* number of blocks (arms) */
    int off[MAX_BLOCKS + 1];     /* first joint of each block */
    int poff[MAX_BLOCKS + 1];    /* offset of each block's (n_b, n_b) scratch */
    int width[MAX_BLOCKS];       /* number of columns of each block's Jacobian argument */
    int *cols;                   /* (n,): column of joint off[b] + j in block b's Jacobian argument */
    int has_acc;                 /* acceleration limits given */
    int uniform_w;
    double w[6];
    double mu, rho, thr, verify_tol;
    double *q_min, *q_max, *v_max, *a_max;
    /* scratch; block b's (6, n_b) pieces start at 6 off[b], its (n_b, n_b) pieces at poff[b] */
    double *jt;    /* task Jacobians, row-major (6, n_b) */
    double *jcol;  /* the same, column-major (6, n_b) */
    double *y;     /* L^-1 J (J J^T = L L^T) on the Cholesky path */
    double *vt;    /* right singular vectors (k_b, n_b), column-major, ldvt = k_b */
    double *proj;  /* V_k^T V_k */
    double *hchol; /* positive-definiteness check */
    double *work;
    int lwork;
    double *qs, *qdp, *zs, *x, *lam, *grad;
    double target[6 * MAX_BLOCKS];
    unsigned char *rec, *drop;
    int *sense;
    /* caller-owned buffers (kept for the kernel's lifetime) */
    Py_buffer qdot_buf, lb_buf, ub_buf, h_buf, g_buf, flags_buf, info_buf;
    int bufs_held;
    double *qdot, *lb, *ub, *H, *g, *info;
    unsigned char *flags; /* (4, n): active_lower, active_upper, recovering, dropped */
    /* DAQP */
    DAQPWorkspace *daqp[MAX_BLOCKS]; /* one DAQP workspace per block (the QP is block-diagonal) */
    DAQPProblem qp[MAX_BLOCKS];
    double *hblk;                    /* each block's Hessian, contiguous, for DAQP */
    /* diagnostics of the last call */
    double fail_value, fail_limit;
    int iterations, solver_flag, fail_kind, fail_block, bad_arg, bad_block;
} RateKernel;

/* ------------------------------------------------------------------ buffer helpers */

/* A read-only view of a float64 numpy array of exactly `rows` x `cols` (cols = 0: 1-D of `rows`),
 * read through the numpy C API (no buffer export per call). */
typedef struct {
    const char *base;
    Py_ssize_t s0, s1;
} In2;

static int get_in(PyObject *obj, Py_ssize_t rows, Py_ssize_t cols, In2 *out) {
    if (!PyArray_Check(obj)) return -1;
    PyArrayObject *a = (PyArrayObject *)obj;
    if (PyArray_TYPE(a) != NPY_DOUBLE) return -1;
    const npy_intp *dims = PyArray_DIMS(a), *st = PyArray_STRIDES(a);
    if (cols == 0) {
        if (PyArray_NDIM(a) != 1 || dims[0] != rows) return -1;
        out->s0 = st[0];
        out->s1 = 0;
    } else {
        if (PyArray_NDIM(a) != 2 || dims[0] != rows || dims[1] != cols) return -1;
        out->s0 = st[0];
        out->s1 = st[1];
    }
    out->base = (const char *)PyArray_DATA(a);
    return 0;
}

static inline double at1(const In2 *a, Py_ssize_t i) { return *(const double *)(a->base + i * a->s0); }
static inline double at2(const In2 *a, Py_ssize_t i, Py_ssize_t j) {
    return *(const double *)(a->base + i * a->s0 + j * a->s1);
}

/* Cholesky factorisation A = L L^T of a 6 x 6 symmetric matrix (column-major, lower part
 * read; L overwrites it, the reciprocals of its diagonal go to `inv`). Returns 0, or -1 when
 * a pivot is not positive and finite (A is not positive definite to working precision).
 * Written out because LAPACK's dispatch costs more than the arithmetic at this size. */
static int chol6(double *a, double *inv) {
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

/* Whether the m x m diagonal block at h (row-major, leading dimension ld) is positive definite
 * with every Cholesky pivot above rel * max_i h_ii: a Hessian closer to singular than rounding
 * (zero task weights with no damping) makes the QP's minimiser non-unique, and is left to the
 * general path. l: (m, m) scratch. */
static int positive_definite(const double *h, int ld, double *l, int m, double rel) {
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

/* Forward substitution L Y = B in place for B of 6 x nrhs (column-major, leading dimension 6). */
static void chol6_forward(const double *l, const double *inv, double *b, int nrhs) {
    for (int c = 0; c < nrhs; c++) {
        double *y = b + 6 * c;
        for (int i = 0; i < 6; i++) {
            double v = y[i];
            for (int p = 0; p < i; p++) v -= l[i + 6 * p] * y[p];
            y[i] = v * inv[i];
        }
    }
}

static int all_finite(const double *v, int n) {
    for (int i = 0; i < n; i++)
        if (!isfinite(v[i])) return 0;
    return 1;
}

/* A writable, C-contiguous buffer of `size` elements of `itemsize` bytes and format `fmt`. */
static int get_out(PyObject *obj, Py_ssize_t size, Py_ssize_t itemsize, const char *fmt, Py_buffer *view,
                   const char *name) {
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) != 0) {
        PyErr_Format(PyExc_TypeError, "%s must be a writable C-contiguous buffer", name);
        return -1;
    }
    int ok = view->itemsize == itemsize && view->len == size * itemsize && view->format != NULL &&
             strchr(fmt, view->format[0]) != NULL && view->format[1] == '\0';
    if (!ok) {
        PyBuffer_Release(view);
        PyErr_Format(PyExc_TypeError, "%s must hold %zd items of format %s", name, size, fmt);
        return -1;
    }
    return 0;
}

/* Singular values s (descending, k = min(6, m) of them) and right singular vectors (rows of vt,
 * k x m column-major, ldvt = k) of the 6 x m matrix jcol (column-major, not modified), by
 * LAPACK's one-sided Jacobi dgesvj (high relative accuracy for small singular values; its
 * few level-1 BLAS calls cost far less than a bidiagonalising SVD's at this size). Returns LAPACK's
 * info (0 on success). */
static int svd_rows(const double *jcol, int m, double *s, double *vt, double *work, int lwork) {
    const int k = m < 6 ? m : 6;
    char joba = 'G', jobu, jobv;
    int info = 0, mv = 0, ldv, rows, cols, lda, lw;
    double *a = work, *v, *w;
    double sva[6];
    if (m >= 6) { /* A = J^T (m x 6) = U S V^T: J's right singular vectors are U's columns */
        rows = m, cols = 6, lda = m, ldv = 1;
        for (int i = 0; i < 6; i++)
            for (int j = 0; j < m; j++) a[j + m * i] = jcol[i + 6 * j];
        v = a + 6 * m;
        w = v + 1;
        jobu = 'U', jobv = 'N';
    } else { /* A = J (6 x m) = U S V^T: J's right singular vectors are V's columns */
        rows = 6, cols = m, lda = 6, ldv = m;
        memcpy(a, jcol, sizeof(double) * 6 * m);
        v = a + 6 * m;
        w = v + m * m;
        jobu = 'N', jobv = 'V';
    }
    lw = lwork - (int)(w - work);
    lapack_dgesvj(&joba, &jobu, &jobv, &rows, &cols, a, &lda, sva, &mv, v, &ldv, w, &lw, &info);
    if (info != 0) return info;
    const double scale = w[0];
    int order[6];
    for (int i = 0; i < k; i++) order[i] = i;
    for (int i = 1; i < k; i++) /* insertion sort, descending */
        for (int j = i; j > 0 && sva[order[j]] > sva[order[j - 1]]; j--) {
            int t = order[j];
            order[j] = order[j - 1];
            order[j - 1] = t;
        }
    for (int i = 0; i < k; i++) {
        const int c = order[i];
        s[i] = scale * sva[c];
        for (int j = 0; j < m; j++) vt[i + k * j] = m >= 6 ? a[j + m * c] : v[j + m * c];
    }
    return 0;
}

/* ------------------------------------------------------------------ life cycle */

static void kernel_free_memory(RateKernel *self) {
    void *ptrs[] = {self->q_min, self->q_max, self->v_max, self->a_max, self->jt, self->jcol, self->y, self->vt,
                    self->proj, self->hchol, self->work, self->qs, self->qdp, self->zs, self->x,
                    self->lam, self->grad, self->rec, self->drop, self->sense, self->cols};
    for (size_t i = 0; i < sizeof(ptrs) / sizeof(ptrs[0]); i++) free(ptrs[i]);
    self->q_min = self->q_max = self->v_max = self->a_max = NULL;
    self->jt = self->jcol = self->y = self->vt = self->proj = self->hchol = self->work = NULL;
    self->qs = self->qdp = self->zs = self->x = self->lam = self->grad = NULL;
    self->sense = self->cols = NULL;
    self->rec = self->drop = NULL;
    for (int b = 0; b < MAX_BLOCKS; b++)
        if (self->daqp[b] != NULL) {
            free_daqp_workspace(self->daqp[b]);
            free_daqp_ldp(self->daqp[b]);
            free(self->daqp[b]);
            self->daqp[b] = NULL;
        }
    free(self->hblk);
    self->hblk = NULL;
    if (self->bufs_held) {
        PyBuffer_Release(&self->qdot_buf); PyBuffer_Release(&self->lb_buf); PyBuffer_Release(&self->ub_buf);
        PyBuffer_Release(&self->h_buf); PyBuffer_Release(&self->g_buf); PyBuffer_Release(&self->flags_buf);
        PyBuffer_Release(&self->info_buf);
        self->bufs_held = 0;
    }
}

static void kernel_dealloc(RateKernel *self) {
    kernel_free_memory(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int copy_vector(PyObject *obj, int n, double **dst, const char *name) {
    In2 a;
    if (get_in(obj, n, 0, &a) != 0) {
        PyErr_Format(PyExc_ValueError, "%s must be a float64 vector of length %d", name, n);
        return -1;
    }
    *dst = malloc(sizeof(double) * n);
    if (*dst == NULL) { PyErr_NoMemory(); return -1; }
    for (int i = 0; i < n; i++) (*dst)[i] = at1(&a, i);
    return 0;
}

static int kernel_init(RateKernel *self, PyObject *args, PyObject *kwds) {
    static char *kwlist[] = {"sizes", "q_min", "q_max", "v_max", "a_max", "weights", "mu", "rho", "threshold",
                             "verify_tol", "max_iter", "qdot", "lb", "ub", "H", "g", "flags", "info", "columns", NULL};
    int max_iter;
    PyObject *sizes_o, *qmin_o, *qmax_o, *vmax_o, *amax_o, *w_o, *qdot_o, *lb_o, *ub_o, *h_o, *g_o, *flags_o,
        *info_o, *cols_o = Py_None;
    double mu, rho, thr, vtol;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOOOOddddiOOOOOOO|O", kwlist, &sizes_o, &qmin_o, &qmax_o,
                                     &vmax_o, &amax_o, &w_o, &mu, &rho, &thr, &vtol, &max_iter, &qdot_o, &lb_o,
                                     &ub_o, &h_o, &g_o, &flags_o, &info_o, &cols_o))
        return -1;
    kernel_free_memory(self);
    if (!PyTuple_Check(sizes_o) || PyTuple_GET_SIZE(sizes_o) < 1 || PyTuple_GET_SIZE(sizes_o) > MAX_BLOCKS) {
        PyErr_Format(PyExc_ValueError, "sizes must be a tuple of 1 to %d block sizes", MAX_BLOCKS);
        return -1;
    }
    const int nb = (int)PyTuple_GET_SIZE(sizes_o);
    int n = 0, pn = 0, maxb = 0;
    for (int b = 0; b < nb; b++) {
        long m = PyLong_AsLong(PyTuple_GET_ITEM(sizes_o, b));
        if (m < 1 || m > 1024) {
            if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "block sizes must be in [1, 1024]; got %ld", m);
            return -1;
        }
        self->off[b] = n;
        self->poff[b] = pn;
        n += (int)m;
        pn += (int)(m * m);
        maxb = (int)m > maxb ? (int)m : maxb;
    }
    self->off[nb] = n;
    self->poff[nb] = pn;
    self->n = n;
    self->nb = nb;
    /* columns: None (block b's Jacobian has exactly its n_b columns), or per block a tuple of
     * (width, c_0, ..., c_{n_b - 1}): the Jacobian argument has `width` columns, joint j's is c_j */
    self->cols = malloc(sizeof(int) * n);
    if (!self->cols) { PyErr_NoMemory(); return -1; }
    for (int b = 0; b < nb; b++) {
        const int m = self->off[b + 1] - self->off[b];
        self->width[b] = m;
        for (int j = 0; j < m; j++) self->cols[self->off[b] + j] = j;
    }
    if (cols_o != Py_None) {
        if (!PyTuple_Check(cols_o) || PyTuple_GET_SIZE(cols_o) != nb) {
            PyErr_SetString(PyExc_ValueError, "columns must be None or one tuple per block");
            return -1;
        }
        for (int b = 0; b < nb; b++) {
            const int m = self->off[b + 1] - self->off[b];
            PyObject *t = PyTuple_GET_ITEM(cols_o, b);
            if (!PyTuple_Check(t) || PyTuple_GET_SIZE(t) != m + 1) {
                PyErr_Format(PyExc_ValueError, "columns[%d] must be a tuple (width, c_0, ..., c_%d)", b, m - 1);
                return -1;
            }
            long wdt = PyLong_AsLong(PyTuple_GET_ITEM(t, 0));
            if (wdt < m || wdt > 4096) {
                if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "columns[%d]: width %ld out of range", b, wdt);
                return -1;
            }
            self->width[b] = (int)wdt;
            for (int j = 0; j < m; j++) {
                long c = PyLong_AsLong(PyTuple_GET_ITEM(t, j + 1));
                if (c < 0 || c >= wdt) {
                    if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "columns[%d]: column %ld out of range", b, c);
                    return -1;
                }
                self->cols[self->off[b] + j] = (int)c;
            }
        }
    }
    if (lapack_dgesvj == NULL) { PyErr_SetString(PyExc_RuntimeError, "LAPACK dgesvj not bound"); return -1; }
    self->mu = mu; self->rho = rho; self->thr = thr; self->verify_tol = vtol;
    if (copy_vector(qmin_o, n, &self->q_min, "q_min") || copy_vector(qmax_o, n, &self->q_max, "q_max") ||
        copy_vector(vmax_o, n, &self->v_max, "v_max"))
        return -1;
    self->has_acc = amax_o != Py_None;
    if (self->has_acc && copy_vector(amax_o, n, &self->a_max, "a_max")) return -1;
    double *w = NULL;
    if (copy_vector(w_o, 6, &w, "weights")) return -1;
    self->uniform_w = 1;
    for (int i = 0; i < 6; i++) { self->w[i] = w[i]; if (w[i] != 1.0) self->uniform_w = 0; }
    free(w);

    size_t n6 = (size_t)6 * n;
    self->jt = malloc(sizeof(double) * n6);
    self->jcol = malloc(sizeof(double) * n6);
    self->y = malloc(sizeof(double) * n6);
    self->vt = malloc(sizeof(double) * n6);
    self->proj = malloc(sizeof(double) * pn);
    self->hchol = malloc(sizeof(double) * pn);
    self->qs = malloc(sizeof(double) * n);
    self->qdp = malloc(sizeof(double) * n);
    self->zs = malloc(sizeof(double) * n);
    self->x = malloc(sizeof(double) * n);
    self->lam = malloc(sizeof(double) * n);
    self->grad = malloc(sizeof(double) * n);
    self->rec = malloc(n);
    self->drop = malloc(n);
    self->sense = calloc(n, sizeof(int));
    if (!self->jt || !self->jcol || !self->y || !self->vt || !self->proj || !self->hchol ||
        !self->qs || !self->qdp || !self->zs || !self->x || !self->lam || !self->grad || !self->rec ||
        !self->drop || !self->sense) {
        PyErr_NoMemory();
        return -1;
    }
    /* SVD workspace for the largest block: dgesvj's work plus a copy of the matrix and V */
    self->lwork = 2 * (maxb + 6) + 6 * maxb + maxb * maxb + 64;
    self->work = malloc(sizeof(double) * self->lwork);
    if (!self->work) { PyErr_NoMemory(); return -1; }
    /* caller-owned buffers */
    Py_buffer *views[7] = {&self->qdot_buf, &self->lb_buf, &self->ub_buf, &self->h_buf, &self->g_buf,
                           &self->flags_buf, &self->info_buf};
    PyObject *objs[7] = {qdot_o, lb_o, ub_o, h_o, g_o, flags_o, info_o};
    Py_ssize_t sizes[7] = {n, n, n, (Py_ssize_t)n * n, n, 4 * (Py_ssize_t)n, (Py_ssize_t)N_INFO * nb};
    const char *names[7] = {"qdot", "lb", "ub", "H", "g", "flags", "info"};
    for (int i = 0; i < 7; i++) {
        int bad = i == 5 ? get_out(objs[i], sizes[i], 1, "?Bb", views[i], names[i])
                         : get_out(objs[i], sizes[i], sizeof(double), "d", views[i], names[i]);
        if (bad) {
            for (int j = 0; j < i; j++) PyBuffer_Release(views[j]);
            return -1;
        }
    }
    self->bufs_held = 1;
    self->qdot = self->qdot_buf.buf;
    self->lb = self->lb_buf.buf;
    self->ub = self->ub_buf.buf;
    self->H = self->h_buf.buf;
    self->g = self->g_buf.buf;
    self->flags = self->flags_buf.buf;
    self->info = self->info_buf.buf;

    /* DAQP, one workspace per block: n_b variables, n_b simple bounds, no general constraints;
     * set up once on a unit QP. */
    memset(self->H, 0, sizeof(double) * (size_t)n * n);
    for (int i = 0; i < n; i++) { self->H[i * n + i] = 1.0; self->g[i] = 0.0; self->lb[i] = -1.0; self->ub[i] = 1.0; }
    self->hblk = calloc(pn, sizeof(double));
    if (!self->hblk) { PyErr_NoMemory(); return -1; }
    for (int b = 0; b < nb; b++) {
        const int o = self->off[b], m = self->off[b + 1] - o;
        double *hb = self->hblk + self->poff[b];
        for (int i = 0; i < m; i++) hb[i * m + i] = 1.0;
        DAQPWorkspace *w = calloc(1, sizeof(DAQPWorkspace));
        if (!w) { PyErr_NoMemory(); return -1; }
        allocate_daqp_settings(w);
        w->settings->iter_limit = max_iter;
        /* bound feasibility well inside the verification tolerance */
        w->settings->primal_tol = 1e-3 * vtol < 1e-9 ? 1e-3 * vtol : 1e-9;
        DAQPProblem qp = {m, m, m, hb, self->g + o, NULL, self->ub + o, self->lb + o, self->sense + o, NULL, 0, 0};
        self->qp[b] = qp;
        int flag = setup_daqp(&self->qp[b], w, NULL);
        if (flag < 0) {
            free(w->settings);
            free(w);
            PyErr_Format(PyExc_RuntimeError, "DAQP setup failed (exit flag %d)", flag);
            return -1;
        }
        self->daqp[b] = w;
    }
    return 0;
}

/* ------------------------------------------------------------------ the step */

/* The item b of a per-block tuple argument (NULL when the tuple is malformed). */
static PyObject *item(PyObject *tup, int b, int nb) {
    if (!PyTuple_Check(tup) || PyTuple_GET_SIZE(tup) != nb) return NULL;
    return PyTuple_GET_ITEM(tup, b);
}

/* Read block b's task: J in the task axes (jt, jcol) and the Eq. 1 wrist twist (target). */
static int read_task(RateKernel *self, PyObject *const *args, int b, int *bad_arg) {
    const int nb = self->nb, m = self->off[b + 1] - self->off[b];
    In2 aj, ar, arw, at, ax;
    PyObject *oj = item(args[A_J], b, nb), *orr = item(args[A_R], b, nb), *orw = item(args[A_RW], b, nb),
             *ot = item(args[A_T], b, nb), *ox = item(args[A_XDOT], b, nb);
    if (oj == NULL || get_in(oj, 6, self->width[b], &aj)) { *bad_arg = A_J; return K_ERR_SHAPE; }
    const int *cols = self->cols + self->off[b];
    if (orr == NULL || (orr != Py_None && get_in(orr, 3, 3, &ar))) { *bad_arg = A_R; return K_ERR_SHAPE; }
    if (ot == NULL || (ot != Py_None && get_in(ot, 3, 0, &at))) { *bad_arg = A_T; return K_ERR_SHAPE; }
    if (orw == NULL || (ot != Py_None && get_in(orw, 3, 3, &arw))) { *bad_arg = A_RW; return K_ERR_SHAPE; }
    if (ox == NULL || get_in(ox, 6, 0, &ax)) { *bad_arg = A_XDOT; return K_ERR_SHAPE; }
    const int have_r = orr != Py_None, have_t = ot != Py_None;
    double *target = self->target + 6 * b;
    for (int i = 0; i < 6; i++) {
        target[i] = at1(&ax, i);
        if (!isfinite(target[i])) { *bad_arg = A_XDOT; return K_ERR_NONFINITE; }
    }
    double R[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    if (have_r)
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) {
                R[3 * i + j] = at2(&ar, i, j);
                if (!isfinite(R[3 * i + j])) { *bad_arg = A_R; return K_ERR_NONFINITE; }
            }
    double *jt = self->jt + 6 * self->off[b], *jcol = self->jcol + 6 * self->off[b];
    for (int j = 0; j < m; j++) {
        double c[6];
        for (int i = 0; i < 6; i++) {
            c[i] = at2(&aj, i, cols[j]);
            if (!isfinite(c[i])) { *bad_arg = A_J; return K_ERR_NONFINITE; }
        }
        if (have_r) {
            for (int i = 0; i < 3; i++) {
                jt[i * m + j] = R[3 * i] * c[0] + R[3 * i + 1] * c[1] + R[3 * i + 2] * c[2];
                jt[(3 + i) * m + j] = R[3 * i] * c[3] + R[3 * i + 1] * c[4] + R[3 * i + 2] * c[5];
            }
        } else {
            for (int i = 0; i < 6; i++) jt[i * m + j] = c[i];
        }
        for (int i = 0; i < 6; i++) jcol[i + 6 * j] = jt[i * m + j];
    }
    if (have_t) {
        /* Eq. 1: r = World_R_Wrist t (wrist -> MRF origin in World), p = R r in the task axes */
        double t[3], r[3], p[3];
        for (int i = 0; i < 3; i++) {
            t[i] = at1(&at, i);
            if (!isfinite(t[i])) { *bad_arg = A_T; return K_ERR_NONFINITE; }
        }
        for (int i = 0; i < 3; i++) {
            r[i] = at2(&arw, i, 0) * t[0] + at2(&arw, i, 1) * t[1] + at2(&arw, i, 2) * t[2];
            if (!isfinite(r[i])) { *bad_arg = A_RW; return K_ERR_NONFINITE; }
        }
        for (int i = 0; i < 3; i++) p[i] = have_r ? R[3 * i] * r[0] + R[3 * i + 1] * r[1] + R[3 * i + 2] * r[2] : r[i];
        const double *wv = target + 3;
        target[0] += p[1] * wv[2] - p[2] * wv[1];
        target[1] += p[2] * wv[0] - p[0] * wv[2];
        target[2] += p[0] * wv[1] - p[1] * wv[0];
    }
    return K_OK;
}

/* Block b's conditioning, projector, Hessian block and linear term; returns K_OK, K_NOT_PD
 * (the block's Hessian is not positive definite) or K_ERR_SVD. */
static int assemble_block(RateKernel *self, int b, int z_nonzero) {
    const int n = self->n, o = self->off[b], m = self->off[b + 1] - o, k = m < 6 ? m : 6;
    const double *jt = self->jt + 6 * o, *jcol = self->jcol + 6 * o, *target = self->target + 6 * b;
    double *y = self->y + 6 * o, *vt = self->vt + 6 * o, *proj = self->proj + self->poff[b];
    double *info = self->info + N_INFO * b;
    double damping = 0.0, sigma_min = NAN;
    int kept = k, chol_path = 0;
    /* Cholesky of J J^T - threshold^2 I proves sigma_min > threshold (no damping, full row
     * rank); V^T V = Y^T Y with Y = L^-1 J, J J^T = L L^T. Otherwise one SVD. */
    if (m >= 6) {
        double jjt[36], shift[36], inv[6];
        for (int a = 0; a < 6; a++)
            for (int c = a; c < 6; c++) {
                double acc = 0.0;
                for (int j = 0; j < m; j++) acc += jt[a * m + j] * jt[c * m + j];
                jjt[a + 6 * c] = jjt[c + 6 * a] = acc;
            }
        memcpy(shift, jjt, sizeof(jjt));
        for (int a = 0; a < 6; a++) shift[a * 7] -= self->thr * self->thr;
        if (chol6(shift, inv) == 0 && chol6(jjt, inv) == 0) {
            memcpy(y, jcol, sizeof(double) * 6 * m);
            chol6_forward(jjt, inv, y, m);
            chol_path = 1;
        }
    }
    if (chol_path) {
        for (int a = 0; a < m; a++)
            for (int c = a; c < m; c++) {
                double pr = 0.0;
                for (int r = 0; r < 6; r++) pr += y[r + 6 * a] * y[r + 6 * c];
                proj[a * m + c] = proj[c * m + a] = pr;
            }
    } else {
        double s[6];
        if (svd_rows(jcol, m, s, vt, self->work, self->lwork) != 0) { info[I_STATUS] = 2; return K_ERR_SVD; }
        const double smax = s[0];
        sigma_min = 6 <= m ? s[k - 1] : 0.0;
        const double keep_tol = (double)(m > 6 ? m : 6) * DBL_EPSILON * (smax > 1e-300 ? smax : 1e-300);
        if (s[k - 1] <= keep_tol) {
            kept = 0;
            for (int i = 0; i < k; i++)
                if (s[i] > keep_tol) kept++;
        }
        damping = sigma_min < self->thr ? self->thr * self->thr - sigma_min * sigma_min : 0.0;
        for (int a = 0; a < m; a++)
            for (int c = a; c < m; c++) {
                double pr = 0.0;
                for (int i = 0; i < kept; i++) pr += vt[i + k * a] * vt[i + k * c];
                proj[a * m + c] = proj[c * m + a] = pr;
            }
    }
    info[I_SIGMA] = sigma_min;
    info[I_DAMPING] = damping;
    info[I_KEPT] = kept;
    info[I_DEFERRED] = chol_path;
    info[I_STATUS] = 0;
    /* H_bb = J^T W J + (lambda^2 - mu) V_k^T V_k + (mu + rho) I,  g_b = -J^T W X - mu (z - V_k^T V_k z) */
    const double mu = self->mu, coef = damping - mu, diag = mu + self->rho;
    double *H = self->H + (size_t)o * n + o, *g = self->g + o;
    for (int a = 0; a < m; a++) {
        double ga = 0.0;
        for (int r = 0; r < 6; r++) ga += jt[r * m + a] * (self->uniform_w ? target[r] : self->w[r] * target[r]);
        g[a] = -ga;
        for (int c = a; c < m; c++) {
            double h = 0.0;
            if (self->uniform_w)
                for (int r = 0; r < 6; r++) h += jt[r * m + a] * jt[r * m + c];
            else
                for (int r = 0; r < 6; r++) h += jt[r * m + a] * (self->w[r] * jt[r * m + c]);
            h += coef * proj[a * m + c];
            if (a == c) h += diag;
            H[(size_t)a * n + c] = H[(size_t)c * n + a] = h;
        }
    }
    if (z_nonzero) {
        const double *z = self->zs + o;
        for (int j = 0; j < m; j++) {
            double pz = 0.0;
            for (int c = 0; c < m; c++) pz += proj[j * m + c] * z[c];
            g[j] -= mu * (z[j] - pz);
        }
    }
    if (!positive_definite(H, n, self->hchol + self->poff[b], m, 1e-12)) {
        info[I_STATUS] = 1;
        return K_NOT_PD;
    }
    return K_OK;
}

static PyObject *kernel_step(RateKernel *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != N_ARGS) {
        PyErr_Format(PyExc_TypeError,
                     "step takes %d arguments (Js, Rs, R_wrists, t_mrfs, xdots, zs, q, dt, qdot_prev, q_out)", N_ARGS);
        return NULL;
    }
    if (self->daqp[0] == NULL) { PyErr_SetString(PyExc_RuntimeError, "kernel not initialised"); return NULL; }
    const int n = self->n, nb = self->nb;
    In2 aq, ap;
    double *qout = NULL;
    const int have_p = args[A_QDOT_PREV] != Py_None, have_z = args[A_Z] != Py_None, have_qo = args[A_Q_OUT] != Py_None;
    int code = K_OK;
    self->bad_arg = -1;
    self->bad_block = -1;
    self->fail_kind = F_NONE;
    self->fail_block = -1;
    self->iterations = 0;
    double dt = PyFloat_AsDouble(args[A_DT]);
    if (dt == -1.0 && PyErr_Occurred()) { PyErr_Clear(); self->bad_arg = A_DT; return PyLong_FromLong(K_ERR_DT); }
    if (!(dt > 0.0) || !isfinite(dt)) { self->bad_arg = A_DT; return PyLong_FromLong(K_ERR_DT); }

#define BAD(which, c) do { self->bad_arg = (which); code = (c); goto done; } while (0)
    /* ---- read and validate everything before anything is written */
    if (get_in(args[A_Q], n, 0, &aq)) BAD(A_Q, K_ERR_SHAPE);
    if (have_p && get_in(args[A_QDOT_PREV], n, 0, &ap)) BAD(A_QDOT_PREV, K_ERR_SHAPE);
    if (have_qo) {
        PyObject *o = args[A_Q_OUT];
        if (!PyArray_Check(o) || PyArray_TYPE((PyArrayObject *)o) != NPY_DOUBLE ||
            PyArray_NDIM((PyArrayObject *)o) != 1 || PyArray_DIMS((PyArrayObject *)o)[0] != n ||
            !PyArray_IS_C_CONTIGUOUS((PyArrayObject *)o) || !PyArray_ISWRITEABLE((PyArrayObject *)o))
            BAD(A_Q_OUT, K_ERR_SHAPE);
        qout = (double *)PyArray_DATA((PyArrayObject *)o);
    }
    double *q = self->qs, *qdp = self->qdp;
    for (int i = 0; i < n; i++) q[i] = at1(&aq, i); /* read once (q_out may alias q) */
    if (!all_finite(q, n)) BAD(A_Q, K_ERR_NONFINITE);
    if (have_p) {
        for (int i = 0; i < n; i++) qdp[i] = at1(&ap, i);
        if (!all_finite(qdp, n)) BAD(A_QDOT_PREV, K_ERR_NONFINITE);
    }
    int z_nonzero[MAX_BLOCKS];
    for (int b = 0; b < nb; b++) {
        int bad = 0, c = read_task(self, args, b, &bad);
        if (c != K_OK) { self->bad_block = b; BAD(bad, c); }
        z_nonzero[b] = 0;
        if (have_z) {
            PyObject *oz = item(args[A_Z], b, nb);
            if (oz == NULL) { self->bad_block = b; BAD(A_Z, K_ERR_SHAPE); }
            if (oz != Py_None) {
                In2 az;
                const int o = self->off[b], m = self->off[b + 1] - o;
                if (get_in(oz, m, 0, &az)) { self->bad_block = b; BAD(A_Z, K_ERR_SHAPE); }
                for (int j = 0; j < m; j++) {
                    double v = at1(&az, j);
                    if (!isfinite(v)) { self->bad_block = b; BAD(A_Z, K_ERR_NONFINITE); }
                    self->zs[o + j] = v;
                    if (v != 0.0) z_nonzero[b] = 1;
                }
            }
        }
    }

    /* ---- joint-rate box (JointBounds.box) */
    double *lb = self->lb, *ub = self->ub;
    for (int i = 0; i < n; i++) {
        double v = self->v_max[i];
        double lo = (self->q_min[i] - q[i]) / dt, hi = (self->q_max[i] - q[i]) / dt;
        lo = lo > -v ? lo : -v; /* np.maximum(-v, lo) */
        hi = hi < v ? hi : v;
        int below = lo > v, above = hi < -v;
        if (below) lo = v;
        if (above) hi = -v;
        self->rec[i] = below || above || q[i] < self->q_min[i] || q[i] > self->q_max[i];
        self->drop[i] = 0;
        if (self->has_acc && have_p) {
            double a = self->a_max[i] * dt;
            double alb = qdp[i] - a, aub = a + qdp[i];
            alb = lo > alb ? lo : alb;
            aub = hi < aub ? hi : aub;
            int drop = alb > aub || self->rec[i];
            self->drop[i] = (unsigned char)drop;
            if (!drop) { lo = alb; hi = aub; }
        }
        lb[i] = lo;
        ub[i] = hi;
        if (lo > hi) BAD(-1, K_ERR_EMPTY_BOX);
    }

    /* ---- per block: conditioning, Hessian block, linear term (off-diagonal blocks zero) */
    for (int b = 0; b < nb; b++) {
        const int o = self->off[b], m = self->off[b + 1] - o;
        for (int a = o; a < o + m; a++) {
            double *row = self->H + (size_t)a * n;
            if (o > 0) memset(row, 0, sizeof(double) * o);
            if (o + m < n) memset(row + o + m, 0, sizeof(double) * (n - o - m));
        }
    }
    int not_pd = 0;
    for (int b = 0; b < nb; b++) {
        int c = assemble_block(self, b, z_nonzero[b]);
        if (c == K_ERR_SVD) { self->bad_block = b; BAD(-1, K_ERR_SVD); }
        if (c == K_NOT_PD) not_pd = 1;
    }
    if (not_pd) { code = K_NOT_PD; goto done; }

    /* ---- solve, block by block (the stacked QP is block-diagonal with a box) */
    for (int b = 0; b < nb; b++) {
        const int o = self->off[b], m = self->off[b + 1] - o;
        double *hb = self->hblk + self->poff[b];
        for (int a = 0; a < m; a++) memcpy(hb + a * m, self->H + (size_t)(o + a) * n + o, sizeof(double) * m);
        DAQPResult res;
        memset(&res, 0, sizeof(res));
        res.x = self->x + o;
        res.lam = self->lam + o;
        int flag = daqp_update_ldp(DAQP_UPDATE_Rinv | DAQP_UPDATE_v | DAQP_UPDATE_d, self->daqp[b], &self->qp[b]);
        if (flag < 0) {
            self->solver_flag = flag;
            self->fail_kind = F_STATUS;
            self->fail_block = b;
            code = K_REJECTED;
            goto done;
        }
        daqp_solve(&res, self->daqp[b]);
        self->solver_flag = res.exitflag;
        self->iterations += res.iter;
        if (!(res.exitflag == DAQP_EXIT_OPTIMAL || res.exitflag == DAQP_EXIT_OPTIMAL_INEXACT)) {
            self->fail_kind = F_STATUS;
            self->fail_block = b;
            code = K_REJECTED;
            goto done;
        }
    }

    /* ---- verification (qprate.solvers.verify for a box QP, per block as the stacked path) */
    const double *x = self->x, *H = self->H, *g = self->g;
    double *grad = self->grad;
    for (int b = 0; b < nb; b++) {
        const int o = self->off[b], m = self->off[b + 1] - o;
        double ineq = -INFINITY;
        for (int i = o; i < o + m; i++) {
            if (!isfinite(x[i])) { self->fail_kind = F_NONFINITE; self->fail_block = b; code = K_REJECTED; goto done; }
            double e = lb[i] - x[i], f = x[i] - ub[i];
            e = e > f ? e : f;
            if (e > ineq) ineq = e;
        }
        if (ineq > self->verify_tol) {
            self->fail_kind = F_BOX;
            self->fail_block = b;
            self->fail_value = ineq > 0.0 ? ineq : 0.0;
            code = K_REJECTED;
            goto done;
        }
        double stat = 0.0, gmax = 1.0;
        for (int i = o; i < o + m; i++) {
            double acc = g[i];
            const double *hrow = H + (size_t)i * n + o;
            for (int j = 0; j < m; j++) acc += hrow[j] * x[o + j];
            grad[i] = acc;
            double scale = 1e-7 * (fabs(x[i]) > 1.0 ? fabs(x[i]) : 1.0);
            int at_lb = x[i] <= lb[i] + scale, at_ub = x[i] >= ub[i] - scale;
            double viol;
            if (at_lb && at_ub) viol = 0.0;
            else if (at_lb) viol = -acc > 0.0 ? -acc : 0.0;
            else if (at_ub) viol = acc > 0.0 ? acc : 0.0;
            else viol = fabs(acc);
            if (viol > stat) stat = viol;
            if (fabs(g[i]) > gmax) gmax = fabs(g[i]);
        }
        const double limit = 1e-6 * gmax;
        if (stat > limit) {
            self->fail_kind = F_KKT;
            self->fail_block = b;
            self->fail_value = stat;
            self->fail_limit = limit;
            code = K_REJECTED;
            goto done;
        }
    }

    /* ---- accepted: write the outputs */
    {
        double *qd = self->qdot;
        unsigned char *act_lo = self->flags, *act_hi = self->flags + n, *recov = self->flags + 2 * n,
                      *dropped = self->flags + 3 * n;
        for (int i = 0; i < n; i++) {
            double v = x[i] > lb[i] ? x[i] : lb[i];
            qd[i] = v < ub[i] ? v : ub[i];
            double tol = 1e-9 * (fabs(lb[i]) > 1.0 ? fabs(lb[i]) : 1.0);
            double tol_u = 1e-9 * fabs(ub[i]);
            tol_u = tol > tol_u ? tol : tol_u;
            act_lo[i] = qd[i] <= lb[i] + tol;
            act_hi[i] = qd[i] >= ub[i] - tol_u;
            recov[i] = self->rec[i];
            dropped[i] = self->drop[i];
        }
        for (int b = 0; b < nb; b++) {
            const int o = self->off[b], m = self->off[b + 1] - o;
            const double *jt = self->jt + 6 * o, *target = self->target + 6 * b;
            double e2 = 0.0;
            for (int r = 0; r < 6; r++) {
                double acc = 0.0;
                for (int j = 0; j < m; j++) acc += jt[r * m + j] * qd[o + j];
                acc -= target[r];
                e2 += acc * acc;
            }
            self->info[N_INFO * b + I_TASK_ERROR] = sqrt(e2);
        }
        if (have_qo)
            for (int i = 0; i < n; i++) qout[i] = q[i] + qd[i] * dt;
    }
    code = K_OK;
#undef BAD
done:
    return PyLong_FromLong(code);
}

/* Exact sigma_min of block b's last task Jacobian (one SVD when the step proved it above threshold). */
static PyObject *kernel_exact_sigma_min(RateKernel *self, PyObject *arg) {
    if (self->daqp[0] == NULL) { PyErr_SetString(PyExc_RuntimeError, "kernel not initialised"); return NULL; }
    long b = PyLong_AsLong(arg);
    if (b == -1 && PyErr_Occurred()) return NULL;
    if (b < 0 || b >= self->nb) { PyErr_SetString(PyExc_IndexError, "block index out of range"); return NULL; }
    const double *info = self->info + N_INFO * b;
    if (info[I_DEFERRED] == 0.0) return PyFloat_FromDouble(info[I_SIGMA]);
    const int o = self->off[b], m = self->off[b + 1] - o, k = m < 6 ? m : 6;
    double s[6];
    double *vt = malloc(sizeof(double) * 6 * m);
    if (vt == NULL) return PyErr_NoMemory();
    int inf = svd_rows(self->jcol + 6 * o, m, s, vt, self->work, self->lwork);
    free(vt);
    if (inf != 0) { PyErr_SetString(PyExc_RuntimeError, "dgesvj did not converge"); return NULL; }
    return PyFloat_FromDouble(s[k - 1]);
}

static PyObject *kernel_target(RateKernel *self, PyObject *arg) {
    long b = PyLong_AsLong(arg);
    if (b == -1 && PyErr_Occurred()) return NULL;
    if (b < 0 || b >= self->nb) { PyErr_SetString(PyExc_IndexError, "block index out of range"); return NULL; }
    const double *t = self->target + 6 * b;
    return Py_BuildValue("(dddddd)", t[0], t[1], t[2], t[3], t[4], t[5]);
}

static PyMethodDef kernel_methods[] = {
    {"step", (PyCFunction)(void (*)(void))kernel_step, METH_FASTCALL,
     "step(Js, Rs, R_wrists, t_mrfs, xdots, zs, q, dt, qdot_prev, q_out) -> int: one verified rate-QP step."},
    {"exact_sigma_min", (PyCFunction)kernel_exact_sigma_min, METH_O,
     "exact_sigma_min(b): smallest singular value of block b's last task Jacobian."},
    {"target", (PyCFunction)kernel_target, METH_O, "target(b): block b's last task twist X [m/s, rad/s]."},
    {NULL, NULL, 0, NULL},
};

static PyMemberDef kernel_members[] = {
    {"n", T_INT, offsetof(RateKernel, n), READONLY, "number of joints"},
    {"n_blocks", T_INT, offsetof(RateKernel, nb), READONLY, "number of blocks (arms)"},
    {"iterations", T_INT, offsetof(RateKernel, iterations), READONLY, "DAQP iterations of the last step (all blocks)"},
    {"solver_flag", T_INT, offsetof(RateKernel, solver_flag), READONLY, "DAQP exit flag of the last step"},
    {"fail_kind", T_INT, offsetof(RateKernel, fail_kind), READONLY, "why an answer was rejected"},
    {"fail_block", T_INT, offsetof(RateKernel, fail_block), READONLY, "block whose answer was rejected"},
    {"fail_value", T_DOUBLE, offsetof(RateKernel, fail_value), READONLY, "violation of a rejected answer"},
    {"fail_limit", T_DOUBLE, offsetof(RateKernel, fail_limit), READONLY, "limit the violation exceeded"},
    {"bad_arg", T_INT, offsetof(RateKernel, bad_arg), READONLY, "index of a malformed argument, or -1"},
    {"bad_block", T_INT, offsetof(RateKernel, bad_block), READONLY, "block of a malformed argument, or -1"},
    {NULL, 0, 0, 0, NULL},
};

static PyTypeObject RateKernelType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "qprate._native._kernel.RateKernel",
    .tp_basicsize = sizeof(RateKernel),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Workspace of the compiled rate-QP step for one arm or a cell of arms (one block each).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)kernel_init,
    .tp_dealloc = (destructor)kernel_dealloc,
    .tp_methods = kernel_methods,
    .tp_members = kernel_members,
};

/* ------------------------------------------------------------------ module */

static int bind_lapack(void) {
    PyObject *mod = PyImport_ImportModule("scipy.linalg.cython_lapack");
    if (mod == NULL) return -1;
    PyObject *capi = PyObject_GetAttrString(mod, "__pyx_capi__");
    Py_DECREF(mod);
    if (capi == NULL) return -1;
    const char *names[1] = {"dgesvj"};
    void *ptrs[1] = {NULL};
    for (int i = 0; i < 1; i++) {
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
    lapack_dgesvj = (dgesvj_t)ptrs[0];
    return 0;
}

/* first_bad_twist(x): -1 when x (an array, or a tuple of arrays) holds only float64 arrays of
 * shape (6,) with finite entries; else the index of the first that does not (0 for an array). */
static int twist_ok(PyObject *o) {
    In2 a;
    if (get_in(o, 6, 0, &a)) return 0;
    for (int i = 0; i < 6; i++)
        if (!isfinite(at1(&a, i))) return 0;
    return 1;
}

static PyObject *first_bad_twist(PyObject *Py_UNUSED(mod), PyObject *o) {
    if (PyTuple_Check(o)) {
        for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(o); i++)
            if (!twist_ok(PyTuple_GET_ITEM(o, i))) return PyLong_FromSsize_t(i);
        return PyLong_FromLong(-1);
    }
    return PyLong_FromLong(twist_ok(o) ? -1 : 0);
}

/* finite_vector(x, n) -> bool: x is a float64 array of shape (n,) with finite entries. */
static PyObject *finite_vector(PyObject *Py_UNUSED(mod), PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) { PyErr_SetString(PyExc_TypeError, "finite_vector(x, n)"); return NULL; }
    long n = PyLong_AsLong(args[1]);
    if (n == -1 && PyErr_Occurred()) return NULL;
    In2 a;
    if (n < 0 || get_in(args[0], n, 0, &a)) Py_RETURN_FALSE;
    for (long i = 0; i < n; i++)
        if (!isfinite(at1(&a, i))) Py_RETURN_FALSE;
    Py_RETURN_TRUE;
}

static PyMethodDef module_methods[] = {
    {"finite_vector", (PyCFunction)(void (*)(void))finite_vector, METH_FASTCALL,
     "finite_vector(x, n) -> bool: x is a float64 array of shape (n,) with finite entries."},
    {"first_bad_twist", (PyCFunction)first_bad_twist, METH_O,
     "first_bad_twist(x) -> int: -1 if x (array or tuple of arrays) holds only finite float64 (6,) arrays."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef kernel_module = {
    PyModuleDef_HEAD_INIT, "_kernel", "Compiled per-step rate QP (see qprate.fast.compiled).", -1, module_methods,
};

PyMODINIT_FUNC PyInit__kernel(void) {
    import_array();
    if (bind_lapack() != 0) return NULL;
    if (PyType_Ready(&RateKernelType) < 0) return NULL;
    PyObject *m = PyModule_Create(&kernel_module);
    if (m == NULL) return NULL;
    Py_INCREF(&RateKernelType);
    if (PyModule_AddObject(m, "RateKernel", (PyObject *)&RateKernelType) < 0) {
        Py_DECREF(&RateKernelType);
        Py_DECREF(m);
        return NULL;
    }
    PyModule_AddIntConstant(m, "OK", K_OK);
    PyModule_AddIntConstant(m, "REJECTED", K_REJECTED);
    PyModule_AddIntConstant(m, "NOT_PD", K_NOT_PD);
    PyModule_AddIntConstant(m, "ERR_SHAPE", K_ERR_SHAPE);
    PyModule_AddIntConstant(m, "ERR_NONFINITE", K_ERR_NONFINITE);
    PyModule_AddIntConstant(m, "ERR_DT", K_ERR_DT);
    PyModule_AddIntConstant(m, "ERR_EMPTY_BOX", K_ERR_EMPTY_BOX);
    PyModule_AddIntConstant(m, "ERR_SVD", K_ERR_SVD);
    PyModule_AddIntConstant(m, "FAIL_NONFINITE", F_NONFINITE);
    PyModule_AddIntConstant(m, "FAIL_BOX", F_BOX);
    PyModule_AddIntConstant(m, "FAIL_KKT", F_KKT);
    PyModule_AddIntConstant(m, "FAIL_STATUS", F_STATUS);
    PyModule_AddIntConstant(m, "N_INFO", N_INFO);
    return m;
}
