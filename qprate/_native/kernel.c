/*
 * qprate._native._kernel: the compiled implementation of the per-step rate QP of
 * qprate/qp/spec.py (docs/qp.md), for one arm or a cell of arms (one block per arm).
 *
 * One RateKernel per controller. Each call of RateKernel.step
 *
 *   1. validates every input (shapes, native float64, finiteness, dt > 0) and returns a
 *      negative code, writing nothing, when one is malformed;
 *   2. forms each block's task in the requested axes: J = blockdiag(R, R) J_W and the Eq. 1
 *      wrist twist X = X_M + [ (R r) x w_M ; 0 ] (R = k_R_World, r = World_R_Wrist t);
 *   3. forms the joint-rate box (QP mode; the reference mode has velocity limits only);
 *   4. conditioning: a Cholesky factorisation of J J^T - threshold^2 I proves sigma_min above
 *      the threshold, and P = V_k^T V_k = J^T (J J^T)^-1 J; otherwise one Jacobi SVD gives
 *      sigma_min, the damping and P over the kept singular vectors;
 *   5. assembles H = J^T W J + (lambda^2 - mu) P + (mu + rho) I and g = -J^T W X - mu (z - P z);
 *   6. QP mode: solves min 1/2 x^T H x + g^T x s.t. lb <= x <= ub with DAQP, block by block
 *      (the stacked QP is block-diagonal with a box), or, for a coupled cell in joint mode, as
 *      one QP with the closed-chain equalities; reference mode: Eq. 2 / Eq. 7 per block;
 *   7. verifies a QP answer as qprate.solvers.verify does and, if accepted, writes qdot, the
 *      active-bound flags, the task residuals and (optionally) q_out = q + qdot dt, kept
 *      inside [q_min, q_max] exactly for joints that started inside.
 *
 * A rejected answer, a Hessian that is not positive definite or an SVD that did not converge
 * is reported by a positive return code; the caller then solves the specification with a named backend. No memory is
 * allocated per call (the coupled workspace is set up on its first use).
 */
#define QPRATE_KERNEL_MAIN
#include "kernel.h"


#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <structmember.h>

/* ------------------------------------------------------------------ life cycle */

static void free_daqp(DAQPWorkspace **w) {
    if (*w == NULL) return;
    free_daqp_workspace(*w);
    free_daqp_ldp(*w);
    free(*w);
    *w = NULL;
}

static void kernel_free_memory(RateKernel *self) {
    if (self->committed_held) {
        PyBuffer_Release(&self->committed_buf);
        self->committed_held = 0;
        self->committed = NULL;
    }
    if (self->jt_held) {
        PyBuffer_Release(&self->jt_buf);
        self->jt_held = 0;
        self->jt = NULL;
    }
    void *ptrs[] = {self->q_min, self->q_max, self->v_max, self->a_max, self->jt, self->jcol, self->jw, self->y,
                    self->vt, self->proj, self->hchol, self->work, self->qs, self->qdp, self->zs, self->x,
                    self->lam, self->grad, self->rec, self->drop, self->sense, self->cols, self->hblk,
                    self->aeq, self->bu_all, self->bl_all, self->lam_all, self->sense_all};
    for (size_t i = 0; i < sizeof(ptrs) / sizeof(ptrs[0]); i++) free(ptrs[i]);
    self->q_min = self->q_max = self->v_max = self->a_max = NULL;
    self->jt = self->jcol = self->jw = self->y = self->vt = self->proj = self->hchol = self->work = NULL;
    self->qs = self->qdp = self->zs = self->x = self->lam = self->grad = self->hblk = NULL;
    self->aeq = self->bu_all = self->bl_all = self->lam_all = NULL;
    self->sense = self->cols = self->sense_all = NULL;
    self->rec = self->drop = NULL;
    for (int b = 0; b < MAX_BLOCKS; b++) free_daqp(&self->daqp[b]);
    free_daqp(&self->daqp_all);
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



static DAQPWorkspace *new_daqp(int max_iter, double vtol) {
    DAQPWorkspace *w = calloc(1, sizeof(DAQPWorkspace));
    if (!w) return NULL;
    allocate_daqp_settings(w);
    w->settings->iter_limit = max_iter;
    /* bound feasibility well inside the verification tolerance */
    w->settings->primal_tol = 1e-3 * vtol < 1e-9 ? 1e-3 * vtol : 1e-9;
    return w;
}

static int kernel_init(RateKernel *self, PyObject *args, PyObject *kwds) {
    static char *kwlist[] = {"sizes", "q_min", "q_max", "v_max", "a_max", "weights", "mu", "rho", "threshold",
                             "verify_tol", "max_iter", "qdot", "lb", "ub", "H", "g", "flags", "info", "columns",
                             "mode", "coupled", "task_jacobians", "committed", NULL};
    int max_iter, mode = MODE_QP, coupled = 0;
    PyObject *sizes_o, *qmin_o, *qmax_o, *vmax_o, *amax_o, *w_o, *qdot_o, *lb_o, *ub_o, *h_o, *g_o, *flags_o,
        *info_o, *cols_o = Py_None, *jt_o = Py_None, *committed_o = Py_None;
    double mu, rho, thr, vtol;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOOOOddddiOOOOOOO|OipOO", kwlist, &sizes_o, &qmin_o, &qmax_o,
                                     &vmax_o, &amax_o, &w_o, &mu, &rho, &thr, &vtol, &max_iter, &qdot_o, &lb_o,
                                     &ub_o, &h_o, &g_o, &flags_o, &info_o, &cols_o, &mode, &coupled, &jt_o, &committed_o))
        return -1;
    kernel_free_memory(self);
    if (mode != MODE_QP && mode != MODE_REFERENCE) {
        PyErr_Format(PyExc_ValueError, "mode must be %d (QP) or %d (reference); got %d", MODE_QP, MODE_REFERENCE, mode);
        return -1;
    }
    self->mode = mode;
    self->max_iter = max_iter;
    int maxb = 0;
    if (parse_blocks(self, sizes_o, cols_o, &maxb)) return -1;
    const int n = self->n, nb = self->nb, pn = self->poff[nb];
    if (qprate_dgesvj == NULL) { PyErr_SetString(PyExc_RuntimeError, "LAPACK dgesvj not bound"); return -1; }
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
    if (committed_o != Py_None) { /* an integrated step also writes its rates here */
        if (get_out(committed_o, (Py_ssize_t)n, sizeof(double), "d", &self->committed_buf, "committed")) return -1;
        self->committed_held = 1;
        self->committed = self->committed_buf.buf;
    }
    if (jt_o != Py_None) { /* the caller reads each step's task Jacobians from its own array */
        if (get_out(jt_o, (Py_ssize_t)n6, sizeof(double), "d", &self->jt_buf, "task_jacobians")) return -1;
        self->jt_held = 1;
        self->jt = self->jt_buf.buf;
    } else {
        self->jt = malloc(sizeof(double) * n6);
    }
    self->jcol = malloc(sizeof(double) * n6);
    self->jw = malloc(sizeof(double) * n6);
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
    self->hblk = calloc(pn, sizeof(double));
    if (!self->jt || !self->jcol || !self->jw || !self->y || !self->vt || !self->proj || !self->hchol ||
        !self->qs || !self->qdp || !self->zs || !self->x || !self->lam || !self->grad || !self->rec ||
        !self->drop || !self->sense || !self->hblk) {
        PyErr_NoMemory();
        return -1;
    }
    /* SVD workspace for the largest block: dgesvj's work plus a copy of the matrix, U and V */
    self->lwork = 2 * (maxb + 6) + 6 * maxb + maxb * maxb + 128;
    self->work = malloc(sizeof(double) * self->lwork);
    if (!self->work) { PyErr_NoMemory(); return -1; }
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
    self->neq = coupled && nb > 1 ? 6 * (nb - 1) : 0;
    if (self->neq) {
        const int m_all = n + self->neq;
        self->aeq = calloc((size_t)self->neq * n, sizeof(double));
        self->bu_all = calloc(m_all, sizeof(double));
        self->bl_all = calloc(m_all, sizeof(double));
        self->lam_all = calloc(m_all, sizeof(double));
        self->sense_all = calloc(m_all, sizeof(int));
        if (!self->aeq || !self->bu_all || !self->bl_all || !self->lam_all || !self->sense_all) {
            PyErr_NoMemory();
            return -1;
        }
    }
    if (mode == MODE_REFERENCE) return 0;
    /* DAQP, one workspace per block: n_b variables, n_b simple bounds; set up once on a unit QP */
    memset(self->H, 0, sizeof(double) * (size_t)n * n);
    for (int i = 0; i < n; i++) { self->H[i * n + i] = 1.0; self->g[i] = 0.0; self->lb[i] = -1.0; self->ub[i] = 1.0; }
    for (int b = 0; b < nb; b++) {
        const int o = self->off[b], m = self->off[b + 1] - o;
        double *hb = self->hblk + self->poff[b];
        for (int i = 0; i < m; i++) hb[i * m + i] = 1.0;
        DAQPWorkspace *ws = new_daqp(max_iter, vtol);
        if (!ws) { PyErr_NoMemory(); return -1; }
        DAQPProblem qp = {m, m, m, hb, self->g + o, NULL, self->ub + o, self->lb + o, self->sense + o, NULL, 0, 0};
        self->qp[b] = qp;
        int flag = setup_daqp(&self->qp[b], ws, NULL);
        if (flag < 0) {
            free(ws->settings);
            free(ws);
            PyErr_Format(PyExc_RuntimeError, "DAQP setup failed (exit flag %d)", flag);
            return -1;
        }
        self->daqp[b] = ws;
    }
    return 0;
}

/* ------------------------------------------------------------------ the solves */

/* The unconstrained minimiser x = -H_bb^-1 g_b from the Cholesky factor of the positive
 * definiteness check (row-major lower, m x m); returns 1 when it lies strictly inside the box,
 * where it is the QP's solution (every bound inactive), else 0. */
static int interior_minimiser(RateKernel *self, int b) {
    const int o = self->off[b], m = self->off[b + 1] - o;
    const double *l = self->hchol + self->poff[b], *g = self->g + o, *lb = self->lb + o, *ub = self->ub + o;
    double *x = self->x + o;
    for (int i = 0; i < m; i++) { /* L y = -g */
        double v = -g[i];
        for (int p = 0; p < i; p++) v -= l[i * m + p] * x[p];
        x[i] = v / l[i * m + i];
    }
    for (int i = m - 1; i >= 0; i--) { /* L^T x = y */
        double v = x[i];
        for (int p = i + 1; p < m; p++) v -= l[p * m + i] * x[p];
        x[i] = v / l[i * m + i];
    }
    for (int i = 0; i < m; i++)
        if (!(x[i] > lb[i] && x[i] < ub[i])) return 0;
    return 1;
}

static int solve_blocks(RateKernel *self) {
    const int n = self->n;
    for (int b = 0; b < self->nb; b++) {
        const int o = self->off[b], m = self->off[b + 1] - o;
        if (interior_minimiser(self, b)) continue; /* no bound active: solved exactly, DAQP not needed */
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
            return K_REJECTED;
        }
        daqp_solve(&res, self->daqp[b]);
        self->solver_flag = res.exitflag;
        self->iterations += res.iter;
        if (!(res.exitflag == DAQP_EXIT_OPTIMAL || res.exitflag == DAQP_EXIT_OPTIMAL_INEXACT)) {
            self->fail_kind = F_STATUS;
            self->fail_block = b;
            return K_REJECTED;
        }
    }
    return K_OK;
}

/* The coupled cell in joint mode: one QP over every block with the closed-chain equalities. */
static int solve_coupled(RateKernel *self) {
    const int n = self->n, m_all = n + self->neq;
    closed_chain_rows(self);
    for (int i = 0; i < n; i++) { self->bu_all[i] = self->ub[i]; self->bl_all[i] = self->lb[i]; }
    for (int r = n; r < m_all; r++) { self->bu_all[r] = 0.0; self->bl_all[r] = 0.0; }
    int flag;
    if (self->daqp_all == NULL) {
        for (int i = 0; i < n; i++) self->sense_all[i] = 0;
        for (int r = n; r < m_all; r++) self->sense_all[r] = DAQP_ACTIVE | DAQP_IMMUTABLE;
        DAQPProblem qp = {n, m_all, n, self->H, self->g, self->aeq, self->bu_all, self->bl_all, self->sense_all,
                          NULL, 0, 0};
        self->qp_all = qp;
        DAQPWorkspace *ws = new_daqp(self->max_iter, self->verify_tol);
        if (!ws) { PyErr_NoMemory(); return -100; }
        flag = setup_daqp(&self->qp_all, ws, NULL);
        if (flag < 0) {
            free_daqp_workspace(ws);
            free_daqp_ldp(ws);
            free(ws);
            self->solver_flag = flag;
            self->fail_kind = F_STATUS;
            return K_REJECTED;
        }
        self->daqp_all = ws;
    } else {
        flag = daqp_update_ldp(DAQP_UPDATE_Rinv | DAQP_UPDATE_M | DAQP_UPDATE_v | DAQP_UPDATE_d, self->daqp_all,
                               &self->qp_all);
        if (flag < 0) {
            self->solver_flag = flag;
            self->fail_kind = F_STATUS;
            free_daqp(&self->daqp_all); /* set up again next time */
            return K_REJECTED;
        }
    }
    DAQPResult res;
    memset(&res, 0, sizeof(res));
    res.x = self->x;
    res.lam = self->lam_all;
    daqp_solve(&res, self->daqp_all);
    self->solver_flag = res.exitflag;
    self->iterations += res.iter;
    if (!(res.exitflag == DAQP_EXIT_OPTIMAL || res.exitflag == DAQP_EXIT_OPTIMAL_INEXACT)) {
        self->fail_kind = F_STATUS;
        self->fail_block = -1;
        free_daqp(&self->daqp_all);
        return K_REJECTED;
    }
    return K_OK;
}

/* ------------------------------------------------------------------ the step */

/* integrate(q, dt): q (the stacked configuration, a native writable float64 (n,) array) becomes
 * q + qdot dt (integrate_rates); returns 0, or -1 for a malformed argument (nothing written). */
static PyObject *kernel_integrate(RateKernel *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) { PyErr_SetString(PyExc_TypeError, "integrate(q, dt)"); return NULL; }
    if (self->jt == NULL) { PyErr_SetString(PyExc_RuntimeError, "kernel not initialised"); return NULL; }
    double dt = PyFloat_AsDouble(args[1]);
    if (dt == -1.0 && PyErr_Occurred()) return NULL;
    PyObject *o = args[0];
    if (!(dt > 0.0) || !isfinite(dt) || !PyArray_Check(o) || PyArray_TYPE((PyArrayObject *)o) != NPY_DOUBLE ||
        !PyArray_ISNOTSWAPPED((PyArrayObject *)o) || PyArray_NDIM((PyArrayObject *)o) != 1 ||
        PyArray_DIMS((PyArrayObject *)o)[0] != self->n || !PyArray_IS_C_CONTIGUOUS((PyArrayObject *)o) ||
        !PyArray_ISALIGNED((PyArrayObject *)o) || !PyArray_ISWRITEABLE((PyArrayObject *)o))
        return PyLong_FromLong(-1);
    double *q = (double *)PyArray_DATA((PyArrayObject *)o);
    integrate_rates(self, q, dt, q); /* element by element: q_out may alias q */
    return PyLong_FromLong(0);
}

static PyObject *kernel_step(RateKernel *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != N_ARGS) {
        PyErr_Format(PyExc_TypeError,
                     "step takes %d arguments (Js, Rs, R_wrists, t_mrfs, xdots, zs, q, dt, qdot_prev, q_out, "
                     "coupled, p_wrists)", N_ARGS);
        return NULL;
    }
    if (self->jt == NULL) { PyErr_SetString(PyExc_RuntimeError, "kernel not initialised"); return NULL; }
    const int n = self->n, nb = self->nb;
    In2 aq, ap;
    double *qout = NULL;
    const int have_p = args[A_QDOT_PREV] != Py_None, have_z = args[A_Z] != Py_None, have_qo = args[A_Q_OUT] != Py_None;
    const int coupled = PyObject_IsTrue(args[A_COUPLED]) == 1 && self->neq > 0 && self->mode == MODE_QP;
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
            !PyArray_ISNOTSWAPPED((PyArrayObject *)o) || PyArray_NDIM((PyArrayObject *)o) != 1 ||
            PyArray_DIMS((PyArrayObject *)o)[0] != n || !PyArray_IS_C_CONTIGUOUS((PyArrayObject *)o) ||
            !PyArray_ISALIGNED((PyArrayObject *)o) || !PyArray_ISWRITEABLE((PyArrayObject *)o))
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
            PyObject *oz = PyTuple_Check(args[A_Z]) && PyTuple_GET_SIZE(args[A_Z]) == nb ?
                           PyTuple_GET_ITEM(args[A_Z], b) : NULL;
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
    if (joint_box(self, q, qdp, have_p, dt) != K_OK) BAD(-1, K_ERR_EMPTY_BOX);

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
        if (c == K_SVD_FAILED) { self->fail_block = b; code = K_SVD_FAILED; goto done; }
        if (c == K_NOT_PD) not_pd = 1;
    }
    if (not_pd) { code = K_NOT_PD; goto done; }

    if (self->mode == MODE_REFERENCE) {
        for (int b = 0; b < nb; b++) reference_block(self, b, z_nonzero[b]);
    } else {
        code = coupled ? solve_coupled(self) : solve_blocks(self);
        if (code == -100) return NULL; /* out of memory, exception set */
        if (code != K_OK) goto done;
        code = verify_blocks(self, self->x, coupled ? self->lam_all + n : NULL);
        if (code != K_OK) goto done;
    }
    write_outputs(self, self->x);
    if (have_qo) integrate_rates(self, q, dt, qout);
    code = K_OK;
#undef BAD
done:
    return PyLong_FromLong(code);
}

/* Exact sigma_min of block b's last task Jacobian (one SVD when the step proved it above threshold). */
static PyObject *kernel_exact_sigma_min(RateKernel *self, PyObject *arg) {
    if (self->jt == NULL) { PyErr_SetString(PyExc_RuntimeError, "kernel not initialised"); return NULL; }
    long b = PyLong_AsLong(arg);
    if (b == -1 && PyErr_Occurred()) return NULL;
    if (b < 0 || b >= self->nb) { PyErr_SetString(PyExc_IndexError, "block index out of range"); return NULL; }
    const double *info = self->info + N_INFO * b;
    if (info[I_DEFERRED] == 0.0) return PyFloat_FromDouble(info[I_SIGMA]);
    const int o = self->off[b], m = self->off[b + 1] - o, k = m < 6 ? m : 6;
    double s[6];
    double *vt = malloc(sizeof(double) * 6 * m);
    if (vt == NULL) return PyErr_NoMemory();
    int inf = svd_rows(self->jcol + 6 * o, m, s, vt, NULL, self->work, self->lwork);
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

static PyObject *kernel_task_jacobian(RateKernel *self, PyObject *arg) {
    long b = PyLong_AsLong(arg);
    if (b == -1 && PyErr_Occurred()) return NULL;
    if (b < 0 || b >= self->nb) { PyErr_SetString(PyExc_IndexError, "block index out of range"); return NULL; }
    const int o = self->off[b], m = self->off[b + 1] - o;
    npy_intp dims[2] = {6, m};
    PyObject *out = PyArray_SimpleNew(2, dims, NPY_DOUBLE);
    if (out == NULL) return NULL;
    memcpy(PyArray_DATA((PyArrayObject *)out), self->jt + 6 * o, sizeof(double) * 6 * m);
    return out;
}

static PyObject *kernel_equalities(RateKernel *self, PyObject *Py_UNUSED(arg)) {
    const int n = self->n, neq = self->neq;
    npy_intp dims[2] = {neq, n};
    PyObject *out = PyArray_ZEROS(2, dims, NPY_DOUBLE, 0);
    if (out == NULL) return NULL;
    if (neq) memcpy(PyArray_DATA((PyArrayObject *)out), self->aeq, sizeof(double) * (size_t)neq * n);
    return out;
}

static PyMethodDef kernel_methods[] = {
    {"step", (PyCFunction)(void (*)(void))kernel_step, METH_FASTCALL,
     "step(Js, Rs, R_wrists, t_mrfs, xdots, zs, q, dt, qdot_prev, q_out, coupled, p_wrists) -> int: one step (xdots: a tuple of (6,) twists or one (nb, 6) array)."},
    {"integrate", (PyCFunction)(void (*)(void))kernel_integrate, METH_FASTCALL,
     "integrate(q, dt) -> int: q += qdot dt in place from the rates buffer (QP mode: clamped into the limits "
     "where not recovering), rates copied to the committed buffer; 0, or -1 for a malformed q or dt."},
    {"exact_sigma_min", (PyCFunction)kernel_exact_sigma_min, METH_O,
     "exact_sigma_min(b): smallest singular value of block b's last task Jacobian."},
    {"target", (PyCFunction)kernel_target, METH_O, "target(b): block b's last task twist X [m/s, rad/s]."},
    {"task_jacobian", (PyCFunction)kernel_task_jacobian, METH_O,
     "task_jacobian(b) -> (6, n_b) array: block b's last task Jacobian in the task axes (a copy)."},
    {"equalities", (PyCFunction)kernel_equalities, METH_NOARGS,
     "equalities() -> (6 (n_blocks - 1), n) array: the last coupled step's closed-chain rows (a copy)."},
    {NULL, NULL, 0, NULL},
};

static PyMemberDef kernel_members[] = {
    {"n", T_INT, offsetof(RateKernel, n), READONLY, "number of joints"},
    {"n_blocks", T_INT, offsetof(RateKernel, nb), READONLY, "number of blocks (arms)"},
    {"mode", T_INT, offsetof(RateKernel, mode), READONLY, "0: QP, 1: reference"},
    {"n_eq", T_INT, offsetof(RateKernel, neq), READONLY, "closed-chain rows of a coupled kernel (0 otherwise)"},
    {"deferred_bits", T_ULONGLONG, offsetof(RateKernel, deferred_bits), READONLY,
     "bit b set: block b's sigma_min was proven above the threshold without an SVD (last step)"},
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
    .tp_doc = "Workspace of the compiled rate step for one arm or a cell of arms (one block each).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)kernel_init,
    .tp_dealloc = (destructor)kernel_dealloc,
    .tp_methods = kernel_methods,
    .tp_members = kernel_members,
};

/* ------------------------------------------------------------------ module */

static PyMethodDef module_methods[] = {
    {"finite_matrix", (PyCFunction)(void (*)(void))finite_matrix, METH_FASTCALL,
     "finite_matrix(x, rows, cols) -> bool: x is a native float64 array of shape (rows, cols), finite."},
    {"finite_vector", (PyCFunction)(void (*)(void))finite_vector, METH_FASTCALL,
     "finite_vector(x, n) -> bool: x is a native float64 array of shape (n,) with finite entries."},
    {"sigma_above", (PyCFunction)(void (*)(void))sigma_above, METH_FASTCALL,
     "sigma_above(J, t2, relative) -> int: 1 if chol(J J^T - t2 I) exists (t2 scaled by trace(J J^T) when "
     "relative), proving sigma_min(J) above the threshold; 0 if not (or fewer than 6 columns); -1 for no native "
     "float64 (6, m) array."},
    {"first_bad_twist", (PyCFunction)first_bad_twist, METH_O,
     "first_bad_twist(x) -> int: -1 if x (array or tuple of arrays) holds only finite native float64 (6,) arrays."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef kernel_module = {
    PyModuleDef_HEAD_INIT, "_kernel", "Compiled per-step rate QP (see qprate.qp.compiled).", -1, module_methods,
};

PyMODINIT_FUNC PyInit__kernel(void) {
    import_array();
    if (bind_lapack() != 0) return NULL;
    if (PyType_Ready(&RateKernelType) < 0) return NULL;
    PyObject *m = PyModule_Create(&kernel_module);
    if (m == NULL) return NULL;
    if (PyModule_AddFunctions(m, qprate_safety_methods) < 0 || PyModule_AddFunctions(m, qprate_cell_methods) < 0 ||
        PyModule_AddFunctions(m, qprate_motion_methods) < 0 || PyModule_AddFunctions(m, qprate_arm_methods) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    Py_INCREF(&RateKernelType);
    if (PyModule_AddObject(m, "RateKernel", (PyObject *)&RateKernelType) < 0) {
        Py_DECREF(&RateKernelType);
        Py_DECREF(m);
        return NULL;
    }
    const struct { const char *name; long value; } consts[] = {
        {"OK", K_OK}, {"REJECTED", K_REJECTED}, {"NOT_PD", K_NOT_PD}, {"ERR_SHAPE", K_ERR_SHAPE},
        {"ERR_NONFINITE", K_ERR_NONFINITE}, {"ERR_DT", K_ERR_DT}, {"ERR_EMPTY_BOX", K_ERR_EMPTY_BOX},
        {"SVD_FAILED", K_SVD_FAILED}, {"FAIL_NONFINITE", F_NONFINITE}, {"FAIL_BOX", F_BOX}, {"FAIL_KKT", F_KKT},
        {"FAIL_STATUS", F_STATUS}, {"FAIL_EQUALITY", F_EQUALITY}, {"N_INFO", N_INFO},
        {"MODE_QP", MODE_QP}, {"MODE_REFERENCE", MODE_REFERENCE}, {"PATH_QP", P_QP}, {"PATH_LU", P_LU},
        {"PATH_PINV", P_PINV}, {"PATH_SVD", P_SVD}, {"PATH_ZERO", P_ZERO},
    };
    for (size_t i = 0; i < sizeof(consts) / sizeof(consts[0]); i++)
        PyModule_AddIntConstant(m, consts[i].name, consts[i].value);
    return m;
}
