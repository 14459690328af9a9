/*
 * Compiled per-step code of the control cycle (see kernel.h): functions registered in the
 * _kernel module through the table qprate_safety_methods. The safety layer's per-step math of
 * a cell (qprate/safety/steady_step.py, docs/architecture.md "Safety"):
 *
 *   safety_command  per arm: is the commanded twist zero, and is the arm proven outside the
 *                   singularity decelerate band (the Cholesky proof of sigma_above, linalg.c)
 *   safety_copy, safety_copies  validated copies of a command and of the readings
 *   safety_record   the record of a steady step (SafeSolutions.deferred and SafeCellStep.deferred
 *                   of qprate/safety/state.py, in one call; result.solutions set)
 *   safety_rates    on the solved rates of every arm: the closed-chain residual before the
 *                   filters and the Cartesian speed cap's proof that no point exceeds the cap
 *                   (point speeds from the wrist twist and the levers, the chord bound), or
 *                   "not proven" when a case needs the Python filters (non-finite rates, a
 *                   point above the cap, whose factor the chord evaluation decides)
 *
 * Every floating-point expression follows the order of operations of the Python code it
 * replaces (qprate/safety/speed.py, speed_filter.py, Arm.mrf_twist_values); only the sums of
 * the products J qdot and R r may round differently from numpy's BLAS.
 */
#include "kernel.h"

#include <math.h>
#include <string.h>

#define SAFETY_MAX_ARMS 32

/* The items of a tuple or list of exactly n objects, or NULL with a TypeError naming `name`. */
static PyObject **items_of(PyObject *seq, Py_ssize_t n, const char *name) {
    if (!PyTuple_Check(seq) && !PyList_Check(seq)) {
        PyErr_Format(PyExc_TypeError, "%s must be a tuple or list of %zd arrays", name, n);
        return NULL;
    }
    if (PySequence_Fast_GET_SIZE(seq) != n) {
        PyErr_Format(PyExc_ValueError, "%s must hold %zd arrays; got %zd", name, n, PySequence_Fast_GET_SIZE(seq));
        return NULL;
    }
    return PySequence_Fast_ITEMS(seq);
}

/* A view of `obj` as a native float64 array of (rows, cols) (cols 0: 1-D), or -1 with a TypeError. */
static int view_of(PyObject *obj, Py_ssize_t rows, Py_ssize_t cols, In2 *out, const char *name, Py_ssize_t i) {
    if (get_in(obj, rows, cols, out) == 0) return 0;
    if (cols == 0)
        PyErr_Format(PyExc_TypeError, "%s[%zd] must be a native float64 array of shape (%zd,)", name, i, rows);
    else
        PyErr_Format(PyExc_TypeError, "%s[%zd] must be a native float64 array of shape (%zd, %zd)", name, i, rows,
                     cols);
    return -1;
}

/* The number of columns of a native float64 (6, m) array, or -1 with a TypeError. */
static Py_ssize_t jacobian_columns(PyObject *obj, Py_ssize_t i) {
    if (!PyArray_Check(obj) || PyArray_NDIM((PyArrayObject *)obj) != 2 ||
        PyArray_DIMS((PyArrayObject *)obj)[0] != 6) {
        PyErr_Format(PyExc_TypeError, "jacobians[%zd] must be a native float64 array of shape (6, nv)", i);
        return -1;
    }
    return PyArray_DIMS((PyArrayObject *)obj)[1];
}

static double float_arg(PyObject *obj, const char *name, int positive) {
    double v = PyFloat_AsDouble(obj);
    if (v == -1.0 && PyErr_Occurred()) return NAN;
    if (!isfinite(v) || (positive && !(v > 0.0))) {
        PyErr_Format(PyExc_ValueError, "%s must be a finite%s float; got %g", name, positive ? " positive" : "", v);
        return NAN;
    }
    return v;
}

/* Whether chol(J J^T - t2 I) exists (t2 times trace(J J^T) when relative): sigma_above of linalg.c,
 * the same sums in the same order. */
static int proven_above(const In2 *a, Py_ssize_t m, double t2, int relative) {
    if (m < 6) return 0;
    double g[36], inv[6];
    for (int r = 0; r < 6; r++)
        for (int c = r; c < 6; c++) {
            double acc = 0.0;
            for (Py_ssize_t j = 0; j < m; j++) acc += at2(a, r, j) * at2(a, c, j);
            g[r + 6 * c] = g[c + 6 * r] = acc;
        }
    if (relative) t2 *= g[0] + g[7] + g[14] + g[21] + g[28] + g[35];
    for (int r = 0; r < 6; r++) g[7 * r] -= t2;
    return chol6(g, inv) == 0;
}

static PyObject *s_world_jacobian;

/* safety_command(x, arms, t2, relative) -> tuple or int (see the method table). */
static PyObject *safety_command(PyObject *Py_UNUSED(mod), PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "safety_command(x, arms, t2, relative) takes 4 arguments");
        return NULL;
    }
    if (s_world_jacobian == NULL && (s_world_jacobian = PyUnicode_InternFromString("world_jacobian")) == NULL)
        return NULL;
    PyObject *seq = args[1];
    if (!PyTuple_Check(seq) && !PyList_Check(seq)) {
        PyErr_SetString(PyExc_TypeError, "arms must be a tuple or list");
        return NULL;
    }
    const Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    if (n < 1 || n > SAFETY_MAX_ARMS) {
        PyErr_Format(PyExc_ValueError, "arms must hold 1 to %d arms; got %zd", SAFETY_MAX_ARMS, n);
        return NULL;
    }
    PyObject **arm = PySequence_Fast_ITEMS(seq);
    In2 x;
    int shared = 0;
    if (get_in(args[0], n, 6, &x) != 0) {
        if (get_in(args[0], 6, 0, &x) != 0) {
            PyErr_Format(PyExc_TypeError, "x must be a native float64 array of shape (6,) or (%zd, 6)", n);
            return NULL;
        }
        shared = 1;
    }
    const double t2 = float_arg(args[2], "t2", 1);
    if (isnan(t2)) return NULL;
    const int relative = PyObject_IsTrue(args[3]);
    if (relative < 0) return NULL;
    PyObject *jacs = PyTuple_New(n);
    if (jacs == NULL) return NULL;
    In2 ja[SAFETY_MAX_ARMS];
    Py_ssize_t cols[SAFETY_MAX_ARMS];
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *j = PyObject_GetAttr(arm[i], s_world_jacobian);
        if (j == NULL) goto fail;
        PyTuple_SET_ITEM(jacs, i, j);
        cols[i] = jacobian_columns(j, i);
        if (cols[i] < 0 || view_of(j, 6, cols[i], &ja[i], "world_jacobian", i) != 0) goto fail;
    }
    unsigned long long zero = 0, unproven = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        int is_zero = 1;
        for (int k = 0; k < 6; k++)
            if ((shared ? at1(&x, k) : at2(&x, i, k)) != 0.0) is_zero = 0; /* NaN counts as nonzero */
        if (is_zero)
            zero |= 1ULL << i;
        else if (!proven_above(&ja[i], cols[i], t2, relative))
            unproven |= 1ULL << i;
    }
    if (zero == 0 && unproven == 0) return jacs;
    Py_DECREF(jacs);
    return PyLong_FromUnsignedLongLong(zero | (unproven << n));
fail:
    Py_DECREF(jacs);
    return NULL;
}

/* A writable float64 (rows,) array, or -1 with a TypeError. */
static int rates_of(PyObject *obj, Py_ssize_t rows, char **base, Py_ssize_t *stride, Py_ssize_t i) {
    In2 v;
    if (view_of(obj, rows, 0, &v, "plans.qdot", i) != 0) return -1;
    if (!PyArray_ISWRITEABLE((PyArrayObject *)obj)) {
        PyErr_Format(PyExc_TypeError, "plans.qdot[%zd] must be writable", i);
        return -1;
    }
    *base = (char *)v.base;
    *stride = v.s0;
    return 0;
}

/* The chord bound of speed.py's _chord_bound for the rates qdot (strided) and their top speed. */
static double chord_bound(double reach, const In2 *q, const In2 *qv, const char *qd, Py_ssize_t st, Py_ssize_t nv,
                          double dt, double top) {
    double rate2 = 0.0, off2 = 0.0;
    for (Py_ssize_t j = 0; j < nv; j++) {
        const double x = *(const double *)(qd + j * st);
        const double d = at1(q, j) - at1(qv, j);
        rate2 += x * x;
        off2 += d * d;
    }
    const double rate = sqrt((double)nv * rate2);
    return top + reach * rate * (sqrt((double)nv * off2) + 0.5 * rate * dt);
}

/* Per arm, what safety_rates reads of the plans and the arms (new references, released by drop_refs). */
typedef struct {
    PyObject *qdot, *lb, *ub, *mrf, *rot, *qview, *coords_rot;
} ArmRefs;

static void drop_refs(ArmRefs *r, Py_ssize_t n) {
    for (Py_ssize_t i = 0; i < n; i++) {
        Py_XDECREF(r[i].qdot);
        Py_XDECREF(r[i].lb);
        Py_XDECREF(r[i].ub);
        Py_XDECREF(r[i].mrf);
        Py_XDECREF(r[i].rot);
        Py_XDECREF(r[i].qview);
        Py_XDECREF(r[i].coords_rot);
    }
}

static PyObject *s_qdot, *s_lb, *s_ub, *s_mrf, *s_rot, *s_qview, *s_rotation_to;

static int intern_names(void) {
    if (s_qdot != NULL) return 0;
    s_qdot = PyUnicode_InternFromString("qdot");
    s_lb = PyUnicode_InternFromString("lb");
    s_ub = PyUnicode_InternFromString("ub");
    s_mrf = PyUnicode_InternFromString("mrf_lever");
    s_rot = PyUnicode_InternFromString("world_R_wrist");
    s_qview = PyUnicode_InternFromString("q_view");
    s_rotation_to = PyUnicode_InternFromString("rotation_to");
    return (s_qdot && s_lb && s_ub && s_mrf && s_rot && s_qview && s_rotation_to) ? 0 : -1;
}

enum { R_PLANS = 0, R_ARMS, R_JAC, R_LEVERS, R_REACH, R_QFROM, R_COORDS, R_DT, R_VMAX, R_JOINT, R_OUT, R_NARGS };

/* safety_rates(plans, arms, jacobians, levers, reaches, q_from, coords, dt, v_max, joint, out) -> tuple or None
 * (see the method table). */
static PyObject *safety_rates(PyObject *Py_UNUSED(mod), PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != R_NARGS) {
        PyErr_SetString(PyExc_TypeError, "safety_rates(plans, arms, jacobians, levers, reaches, q_from, coords, dt, "
                                         "v_max, joint, out) takes 11 arguments");
        return NULL;
    }
    if (intern_names() != 0) return NULL;
    PyObject *seq = args[R_JAC];
    if (!PyTuple_Check(seq) && !PyList_Check(seq)) {
        PyErr_SetString(PyExc_TypeError, "jacobians must be a tuple or list of (6, nv) arrays");
        return NULL;
    }
    const Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    if (n < 1 || n > SAFETY_MAX_ARMS) {
        PyErr_Format(PyExc_ValueError, "jacobians must hold 1 to %d arrays; got %zd", SAFETY_MAX_ARMS, n);
        return NULL;
    }
    PyObject **jac = PySequence_Fast_ITEMS(seq), **plo, **aro, **lvo, **qfo;
    if ((plo = items_of(args[R_PLANS], n, "plans")) == NULL || (aro = items_of(args[R_ARMS], n, "arms")) == NULL ||
        (lvo = items_of(args[R_LEVERS], n, "levers")) == NULL || (qfo = items_of(args[R_QFROM], n, "q_from")) == NULL)
        return NULL;
    In2 reach;
    if (get_in(args[R_REACH], n, 0, &reach) != 0) {
        PyErr_Format(PyExc_TypeError, "reaches must be a native float64 array of shape (%zd,)", n);
        return NULL;
    }
    PyObject *coords = args[R_COORDS];
    if (!PyUnicode_Check(coords)) {
        PyErr_SetString(PyExc_TypeError, "coords must be a str");
        return NULL;
    }
    const double dt = float_arg(args[R_DT], "dt", 1);
    if (isnan(dt)) return NULL;
    const double v_max = float_arg(args[R_VMAX], "v_max", 1);
    if (isnan(v_max)) return NULL;
    const int joint = PyObject_IsTrue(args[R_JOINT]);
    if (joint < 0) return NULL;
    Py_buffer ob;
    if (get_out(args[R_OUT], n + 1, sizeof(double), "d", &ob, "out") != 0) return NULL;
    double *out = (double *)ob.buf;

    ArmRefs refs[SAFETY_MAX_ARMS];
    memset(refs, 0, sizeof(refs));
    In2 ja[SAFETY_MAX_ARMS], lb[SAFETY_MAX_ARMS], ub[SAFETY_MAX_ARMS], mr[SAFETY_MAX_ARMS], ro[SAFETY_MAX_ARMS],
        cr[SAFETY_MAX_ARMS], lv[SAFETY_MAX_ARMS], qf[SAFETY_MAX_ARMS], qv[SAFETY_MAX_ARMS];
    char *qd[SAFETY_MAX_ARMS];
    Py_ssize_t nv[SAFETY_MAX_ARMS], st[SAFETY_MAX_ARMS], nk[SAFETY_MAX_ARMS];
    int code = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        ArmRefs *r = &refs[i];
        if ((r->qdot = PyObject_GetAttr(plo[i], s_qdot)) == NULL || (r->lb = PyObject_GetAttr(plo[i], s_lb)) == NULL ||
            (r->ub = PyObject_GetAttr(plo[i], s_ub)) == NULL || (r->mrf = PyObject_GetAttr(aro[i], s_mrf)) == NULL ||
            (r->rot = PyObject_GetAttr(aro[i], s_rot)) == NULL ||
            (r->qview = PyObject_GetAttr(aro[i], s_qview)) == NULL ||
            (r->coords_rot = PyObject_CallMethodOneArg(aro[i], s_rotation_to, coords)) == NULL)
            goto fail;
        nv[i] = jacobian_columns(jac[i], i);
        if (nv[i] < 0 || view_of(jac[i], 6, nv[i], &ja[i], "jacobians", i) != 0 ||
            rates_of(r->qdot, nv[i], &qd[i], &st[i], i) != 0 || view_of(r->lb, nv[i], 0, &lb[i], "lb", i) != 0 ||
            view_of(r->ub, nv[i], 0, &ub[i], "ub", i) != 0 || view_of(r->mrf, 3, 0, &mr[i], "mrf_lever", i) != 0 ||
            view_of(r->rot, 3, 3, &ro[i], "world_R_wrist", i) != 0 ||
            view_of(r->coords_rot, 3, 3, &cr[i], "rotation_to(coords)", i) != 0)
            goto fail;
        PyObject *l = lvo[i];
        if (!PyArray_Check(l) || PyArray_NDIM((PyArrayObject *)l) != 2 || PyArray_DIMS((PyArrayObject *)l)[0] < 1) {
            PyErr_Format(PyExc_TypeError, "levers[%zd] must be a native float64 array of shape (k, 3), k >= 1", i);
            goto fail;
        }
        nk[i] = PyArray_DIMS((PyArrayObject *)l)[0];
        if (view_of(l, nk[i], 3, &lv[i], "levers", i) != 0) goto fail;
        if (!isnan(at1(&reach, i)) &&
            (view_of(qfo[i], nv[i], 0, &qf[i], "q_from", i) != 0 || view_of(r->qview, nv[i], 0, &qv[i], "q_view", i) != 0))
            goto fail;
    }

    /* 1. every arm's wrist twist J qdot, its MRF twist (Eq. 1 inverted) and top point speed. A speed above
     * the cap leaves s v_max / top * top = v_max (to rounding) for the chord bound, above its limit
     * v_max (1 - 1e-9), so SpeedCap.scale_list evaluates the chord: the Python filters' case. */
    double mrf[SAFETY_MAX_ARMS][6], top[SAFETY_MAX_ARMS];
    for (Py_ssize_t i = 0; i < n && code == 0; i++) {
        const char *q = qd[i];
        double tw[6];
        for (Py_ssize_t j = 0; j < nv[i]; j++)
            if (!isfinite(*(const double *)(q + j * st[i]))) code = -1; /* the finite guard's case */
        for (int r = 0; r < 6; r++) {
            double acc = 0.0;
            for (Py_ssize_t j = 0; j < nv[i]; j++) acc += at2(&ja[i], r, j) * *(const double *)(q + j * st[i]);
            tw[r] = acc;
        }
        const double vx = tw[0], vy = tw[1], vz = tw[2], wx = tw[3], wy = tw[4], wz = tw[5];
        const double mx = at1(&mr[i], 0), my = at1(&mr[i], 1), mz = at1(&mr[i], 2);
        mrf[i][0] = vx + (wy * mz - wz * my);
        mrf[i][1] = vy + (wz * mx - wx * mz);
        mrf[i][2] = vz + (wx * my - wy * mx);
        mrf[i][3] = wx;
        mrf[i][4] = wy;
        mrf[i][5] = wz;
        for (int k = 0; k < 6; k++)
            if (!isfinite(mrf[i][k])) code = -1; /* overflow: the Python filters decide */
        double best = 0.0;
        for (Py_ssize_t p = 0; p < nk[i]; p++) {
            const double l0 = at2(&lv[i], p, 0), l1 = at2(&lv[i], p, 1), l2 = at2(&lv[i], p, 2);
            double rw[3];
            for (int a = 0; a < 3; a++) rw[a] = l0 * at2(&ro[i], a, 0) + l1 * at2(&ro[i], a, 1) + l2 * at2(&ro[i], a, 2);
            const double ux = vx + (wy * rw[2] - wz * rw[1]), uy = vy + (wz * rw[0] - wx * rw[2]),
                         uz = vz + (wx * rw[1] - wy * rw[0]);
            const double sp = sqrt(ux * ux + uy * uy + uz * uz);
            if (!isfinite(sp)) code = -1;
            if (p == 0 || sp > best) best = sp;
        }
        top[i] = best;
        if (code == 0 && best != 0.0) {
            const double R = at1(&reach, i);
            if (!(best <= v_max) || isnan(R) ||
                !(chord_bound(R, &qf[i], &qv[i], q, st[i], nv[i], dt, best) <= v_max * (1.0 - 1e-9)))
                code = -1; /* capped, or the chord must be evaluated */
        }
    }
    if (code != 0) goto done;

    /* 2. the closed-chain residual before the filters (largest_difference of _fastmath.py) */
    double before = NAN;
    if (joint) {
        double worst = 0.0;
        for (Py_ssize_t i = 1; i < n && !isnan(worst); i++)
            for (int k = 0; k < 6; k++) {
                const double d = fabs(mrf[i][k] - mrf[0][k]);
                if (!(d <= worst)) {
                    worst = d;
                    if (isnan(d)) break;
                }
            }
        before = worst;
    }
    for (Py_ssize_t i = 0; i < n; i++) out[i] = top[i];
    out[n] = before;
    /* the arrays the record keeps: each arm's mrf_lever, then each arm's rotation_to(coords) */
    PyObject *kept = PyTuple_New(2 * n);
    if (kept == NULL) goto fail;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyTuple_SET_ITEM(kept, i, refs[i].mrf);
        PyTuple_SET_ITEM(kept, n + i, refs[i].coords_rot);
        refs[i].mrf = refs[i].coords_rot = NULL;
    }
    drop_refs(refs, n);
    PyBuffer_Release(&ob);
    return kept;
done:
    drop_refs(refs, n);
    PyBuffer_Release(&ob);
    Py_RETURN_NONE;
fail:
    drop_refs(refs, n);
    PyBuffer_Release(&ob);
    return NULL;
}

/* A new C-ordered copy of `obj` if it is a numpy.ndarray (not a subclass) of native float64 of shape
 * (rows, cols) (cols 0: 1-D) with finite entries; NULL (no error set) otherwise. */
static PyObject *finite_copy(PyObject *obj, Py_ssize_t rows, Py_ssize_t cols) {
    In2 a;
    if (!PyArray_CheckExact(obj) || get_in(obj, rows, cols, &a) != 0) return NULL; /* no subclass (np.matrix) */
    const Py_ssize_t nc = cols == 0 ? 1 : cols;
    for (Py_ssize_t i = 0; i < rows; i++)
        for (Py_ssize_t j = 0; j < nc; j++)
            if (!isfinite(cols == 0 ? at1(&a, i) : at2(&a, i, j))) return NULL;
    return PyArray_NewCopy((PyArrayObject *)obj, NPY_CORDER);
}

static Py_ssize_t size_arg(PyObject *obj, const char *name) {
    const Py_ssize_t v = PyLong_AsSsize_t(obj);
    if (v == -1 && PyErr_Occurred()) return -1;
    if (v < 0) {
        PyErr_Format(PyExc_ValueError, "%s must be >= 0; got %zd", name, v);
        return -1;
    }
    return v;
}

/* safety_copy(x, rows, cols) -> array or None (see the method table). */
static PyObject *safety_copy(PyObject *Py_UNUSED(mod), PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "safety_copy(x, rows, cols) takes 3 arguments");
        return NULL;
    }
    const Py_ssize_t rows = size_arg(args[1], "rows"), cols = rows < 0 ? -1 : size_arg(args[2], "cols");
    if (rows < 0 || cols < 0) return NULL;
    PyObject *got = finite_copy(args[0], rows, cols);
    if (got == NULL && !PyErr_Occurred()) Py_RETURN_NONE;
    return got;
}

/* safety_copies(xs, sizes) -> list or None (see the method table). */
static PyObject *safety_copies(PyObject *Py_UNUSED(mod), PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "safety_copies(xs, sizes) takes 2 arguments");
        return NULL;
    }
    if (!PyTuple_Check(args[1])) {
        PyErr_SetString(PyExc_TypeError, "sizes must be a tuple of ints");
        return NULL;
    }
    const Py_ssize_t n = PyTuple_GET_SIZE(args[1]);
    if (!(PyTuple_Check(args[0]) || PyList_Check(args[0])) || PySequence_Fast_GET_SIZE(args[0]) != n) Py_RETURN_NONE;
    PyObject **xs = PySequence_Fast_ITEMS(args[0]);
    PyObject *out = PyList_New(n);
    if (out == NULL) return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        const Py_ssize_t size = size_arg(PyTuple_GET_ITEM(args[1], i), "sizes[i]");
        if (size < 0) {
            Py_DECREF(out);
            return NULL;
        }
        PyObject *c = finite_copy(xs[i], size, 0);
        if (c == NULL) {
            Py_DECREF(out);
            if (PyErr_Occurred()) return NULL;
            Py_RETURN_NONE;
        }
        PyList_SET_ITEM(out, i, c);
    }
    return out;
}

/* ------------------------------------------------------------------ safety_record */

static PyObject *s_rows, *s_src, *s_built, *s_solutions, *s_qdot, *s_result, *s_time, *s_deferred, *s_dict, *s_empty;

static int record_names(void) {
    if (s_empty != NULL) return 0;
    s_rows = PyUnicode_InternFromString("_rows");
    s_src = PyUnicode_InternFromString("_src");
    s_built = PyUnicode_InternFromString("_built");
    s_solutions = PyUnicode_InternFromString("solutions");
    s_qdot = PyUnicode_InternFromString("qdot");
    s_result = PyUnicode_InternFromString("result");
    s_time = PyUnicode_InternFromString("time");
    s_deferred = PyUnicode_InternFromString("_deferred");
    s_dict = PyUnicode_InternFromString("__dict__");
    if (!(s_rows && s_src && s_built && s_solutions && s_qdot && s_result && s_time && s_deferred && s_dict))
        return -1;
    s_empty = PyTuple_New(0);
    return s_empty == NULL ? -1 : 0;
}

/* object.__new__(cls) for a class without its own __new__ */
static PyObject *bare_instance(PyObject *cls, const char *name) {
    if (!PyType_Check(cls)) {
        PyErr_Format(PyExc_TypeError, "%s must be a class", name);
        return NULL;
    }
    return PyBaseObject_Type.tp_new((PyTypeObject *)cls, s_empty, NULL);
}

/* safety_record(step_cls, solutions_cls, result, t, out, kept, x, coords, jacobians, measure, joint) */
static PyObject *safety_record(PyObject *Py_UNUSED(mod), PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 11) {
        PyErr_SetString(PyExc_TypeError, "safety_record(step_cls, solutions_cls, result, t, out, kept, x, coords, "
                                         "jacobians, measure, joint) takes 11 arguments");
        return NULL;
    }
    if (record_names() != 0) return NULL;
    PyObject *res = args[2], *t = args[3], *kept = args[5], *jacs = args[8];
    if (!PyFloat_CheckExact(t)) {
        PyErr_SetString(PyExc_TypeError, "t must be a float");
        return NULL;
    }
    if (!PyTuple_CheckExact(jacs) || PyTuple_GET_SIZE(jacs) < 1 || !PyTuple_CheckExact(kept)) {
        PyErr_SetString(PyExc_TypeError, "jacobians and kept must be tuples (at least one arm)");
        return NULL;
    }
    const Py_ssize_t n = PyTuple_GET_SIZE(jacs);
    if (PyTuple_GET_SIZE(kept) != 2 * n) {
        PyErr_Format(PyExc_ValueError, "kept must hold %zd arrays (levers, then rotations)", 2 * n);
        return NULL;
    }
    if (!PyBool_Check(args[10])) {
        PyErr_SetString(PyExc_TypeError, "joint must be a bool");
        return NULL;
    }
    In2 ov;
    if (get_in(args[4], n + 1, 0, &ov) != 0) {
        PyErr_Format(PyExc_TypeError, "out must be a native float64 array of shape (%zd,)", n + 1);
        return NULL;
    }
    PyObject *sols = PyObject_GetAttr(res, s_solutions);
    if (sols == NULL) return NULL;
    PyObject *qdot = PyObject_GetAttr(res, s_qdot);
    PyObject *vals = NULL, *built = NULL, *src = NULL, *sol = NULL, *step = NULL, *d = NULL, *def = NULL;
    if (qdot == NULL) goto fail;
    if ((vals = PyList_New(n + 1)) == NULL || (built = PyList_New(n)) == NULL) goto fail;
    for (Py_ssize_t i = 0; i <= n; i++) {
        PyObject *f = PyFloat_FromDouble(at1(&ov, i));
        if (f == NULL) goto fail;
        PyList_SET_ITEM(vals, i, f);
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        Py_INCREF(sols);
        PyList_SET_ITEM(built, i, sols);
    }
    if ((src = PyTuple_Pack(6, qdot, vals, kept, args[6], args[7], jacs)) == NULL) goto fail;
    if ((sol = bare_instance(args[1], "solutions_cls")) == NULL) goto fail;
    if (PyObject_SetAttr(sol, s_rows, Py_None) != 0 || PyObject_SetAttr(sol, s_src, src) != 0 ||
        PyObject_SetAttr(sol, s_built, built) != 0)
        goto fail;
    if ((def = PyTuple_Pack(4, vals, jacs, args[9], args[10])) == NULL) goto fail;
    if ((step = bare_instance(args[0], "step_cls")) == NULL) goto fail;
    if ((d = PyDict_New()) == NULL || PyDict_SetItem(d, s_result, res) != 0 || PyDict_SetItem(d, s_time, t) != 0 ||
        PyDict_SetItem(d, s_deferred, def) != 0)
        goto fail;
    if (PyObject_GenericSetAttr(step, s_dict, d) != 0) goto fail;
    if (PyObject_SetAttr(res, s_solutions, sol) != 0) goto fail; /* last: nothing changed on an error */
    Py_DECREF(sols);
    Py_DECREF(qdot);
    Py_DECREF(vals);
    Py_DECREF(built);
    Py_DECREF(src);
    Py_DECREF(sol);
    Py_DECREF(def);
    Py_DECREF(d);
    return step;
fail:
    Py_XDECREF(sols);
    Py_XDECREF(qdot);
    Py_XDECREF(vals);
    Py_XDECREF(built);
    Py_XDECREF(src);
    Py_XDECREF(sol);
    Py_XDECREF(def);
    Py_XDECREF(d);
    Py_XDECREF(step);
    return NULL;
}

PyMethodDef qprate_safety_methods[] = {
    {"safety_command", (PyCFunction)(void (*)(void))safety_command, METH_FASTCALL,
     "safety_command(x, arms, t2, relative) -> tuple or int: the arms' world_jacobian J_i when every arm's twist "
     "(row i of an (n, 6) x, or the (6,) x) is nonzero and chol(J_i J_i^T - t2 I) (t2 times trace(J_i J_i^T) when "
     "relative) exists (sigma_above); else an int with bit i when arm i's twist is zero and bit n + i when it is "
     "nonzero and not proven."},
    {"safety_rates", (PyCFunction)(void (*)(void))safety_rates, METH_FASTCALL,
     "safety_rates(plans, arms, jacobians, levers, reaches, q_from, coords, dt, v_max, joint, out) -> tuple or None: "
     "the speed cap's proof on every arm's solved rates plans[i].qdot (qprate.safety.steady_step): None when a case "
     "needs the Python filters (non-finite rates, a point above v_max, a chord the bound does not prove); else "
     "out = (top speed per arm, closed-chain residual (NaN unless joint)), the rates unchanged, and the result holds "
     "each arm's mrf_lever, then each arm's rotation_to(coords)."},
    {"safety_copy", (PyCFunction)(void (*)(void))safety_copy, METH_FASTCALL,
     "safety_copy(x, rows, cols) -> array or None: a C-ordered copy of x if it is a numpy.ndarray (no subclass) of "
     "native float64 of shape (rows, cols) (cols 0: (rows,)) with finite entries, else None."},
    {"safety_copies", (PyCFunction)(void (*)(void))safety_copies, METH_FASTCALL,
     "safety_copies(xs, sizes) -> list or None: copies (as safety_copy) of the vectors xs[i] of shape (sizes[i],) "
     "(xs a tuple or list of len(sizes)), else None."},
    {"safety_record", (PyCFunction)(void (*)(void))safety_record, METH_FASTCALL,
     "safety_record(step_cls, solutions_cls, result, t, out, kept, x, coords, jacobians, measure, joint) -> step: "
     "the record of a steady step (qprate.safety.steady_step), the objects SafeSolutions.deferred and "
     "SafeCellStep.deferred build, with result.solutions set to the solutions."},
    {NULL, NULL, 0, NULL},
};
