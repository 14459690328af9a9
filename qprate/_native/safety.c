/*
 * Compiled per-step code of the control cycle (see kernel.h): functions registered in the
 * _kernel module through the table qprate_safety_methods. The safety layer's per-step math of
 * a cell (qprate/safety/cell_fast.py, docs/architecture.md "Safety"):
 *
 *   safety_command  per arm: is the commanded twist zero, and is the arm proven outside the
 *                   singularity decelerate band (the Cholesky proof of sigma_above, linalg.c)
 *   safety_rates    on the solved rates of every arm: the closed-chain residual before the
 *                   filters, the Cartesian speed cap's factors (point speeds from the wrist
 *                   twist and the levers, the chord bound, the joint-mode common factor) and
 *                   the scaling of the rates in place, or "not proven" (nothing changed) when
 *                   a case needs the Python filters (non-finite rates, a chord evaluation, the
 *                   joint-mode second solve)
 *
 * Every floating-point expression follows the order of operations of the Python code it
 * replaces (qprate/safety/speed.py, speed_filter.py, Arm.mrf_twist_values); only the sums of
 * the products J qdot and R r may round differently from numpy's BLAS.
 */
#include "kernel.h"

#include <math.h>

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

/* safety_command(x, jacobians, t2, relative) -> int (see the method table). */
static PyObject *safety_command(PyObject *Py_UNUSED(mod), PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "safety_command(x, jacobians, t2, relative) takes 4 arguments");
        return NULL;
    }
    PyObject *seq = args[1];
    if (!PyTuple_Check(seq) && !PyList_Check(seq)) {
        PyErr_SetString(PyExc_TypeError, "jacobians must be a tuple or list of (6, nv) arrays");
        return NULL;
    }
    const Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    if (n < 1 || n > SAFETY_MAX_ARMS) {
        PyErr_Format(PyExc_ValueError, "jacobians must hold 1 to %d arrays; got %zd", SAFETY_MAX_ARMS, n);
        return NULL;
    }
    PyObject **jac = PySequence_Fast_ITEMS(seq);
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
    In2 ja[SAFETY_MAX_ARMS];
    Py_ssize_t cols[SAFETY_MAX_ARMS];
    for (Py_ssize_t i = 0; i < n; i++) {
        cols[i] = jacobian_columns(jac[i], i);
        if (cols[i] < 0 || view_of(jac[i], 6, cols[i], &ja[i], "jacobians", i) != 0) return NULL;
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
    return PyLong_FromUnsignedLongLong(zero | (unproven << n));
}

/* A writable float64 (rows,) array, or -1 with a TypeError. */
static int rates_of(PyObject *obj, Py_ssize_t rows, char **base, Py_ssize_t *stride, Py_ssize_t i) {
    In2 v;
    if (view_of(obj, rows, 0, &v, "qdots", i) != 0) return -1;
    if (!PyArray_ISWRITEABLE((PyArrayObject *)obj)) {
        PyErr_Format(PyExc_TypeError, "qdots[%zd] must be writable", i);
        return -1;
    }
    *base = (char *)v.base;
    *stride = v.s0;
    return 0;
}

/* The chord bound of speed.py's _chord_bound for the rates `scale` qdot (scale 1: qdot itself). */
static double chord_bound(double reach, const In2 *q, const In2 *qv, const char *qd, Py_ssize_t st, Py_ssize_t nv,
                          double scale, double dt, double top) {
    double rate2 = 0.0, off2 = 0.0;
    for (Py_ssize_t j = 0; j < nv; j++) {
        const double r = *(const double *)(qd + j * st);
        const double x = scale < 1.0 ? scale * r : r;
        const double d = at1(q, j) - at1(qv, j);
        rate2 += x * x;
        off2 += d * d;
    }
    const double rate = sqrt((double)nv * rate2);
    return top + reach * rate * (sqrt((double)nv * off2) + 0.5 * rate * dt);
}

enum { R_QDOT = 0, R_LB, R_UB, R_JAC, R_MRF, R_ROT, R_LEVERS, R_REACH, R_QFROM, R_QVIEW, R_DT, R_VMAX, R_JOINT, R_OUT,
       R_NARGS };

/* safety_rates(qdots, lbs, ubs, jacobians, mrf_levers, rotations, levers, reaches, q_from, q_views, dt, v_max,
 * joint, out) -> int (see the method table). */
static PyObject *safety_rates(PyObject *Py_UNUSED(mod), PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != R_NARGS) {
        PyErr_SetString(PyExc_TypeError, "safety_rates(qdots, lbs, ubs, jacobians, mrf_levers, rotations, levers, "
                                         "reaches, q_from, q_views, dt, v_max, joint, out) takes 14 arguments");
        return NULL;
    }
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
    PyObject **jac = PySequence_Fast_ITEMS(seq), **qdo, **lbo, **ubo, **mro, **roo, **lvo, **qfo, **qvo;
    if ((qdo = items_of(args[R_QDOT], n, "qdots")) == NULL || (lbo = items_of(args[R_LB], n, "lbs")) == NULL ||
        (ubo = items_of(args[R_UB], n, "ubs")) == NULL || (mro = items_of(args[R_MRF], n, "mrf_levers")) == NULL ||
        (roo = items_of(args[R_ROT], n, "rotations")) == NULL || (lvo = items_of(args[R_LEVERS], n, "levers")) == NULL ||
        (qfo = items_of(args[R_QFROM], n, "q_from")) == NULL || (qvo = items_of(args[R_QVIEW], n, "q_views")) == NULL)
        return NULL;
    In2 reach;
    if (get_in(args[R_REACH], n, 0, &reach) != 0) {
        PyErr_Format(PyExc_TypeError, "reaches must be a native float64 array of shape (%zd,)", n);
        return NULL;
    }
    const double dt = float_arg(args[R_DT], "dt", 1);
    if (isnan(dt)) return NULL;
    const double v_max = float_arg(args[R_VMAX], "v_max", 1);
    if (isnan(v_max)) return NULL;
    const int joint = PyObject_IsTrue(args[R_JOINT]);
    if (joint < 0) return NULL;
    Py_buffer ob;
    if (get_out(args[R_OUT], 3 * n + 1, sizeof(double), "d", &ob, "out") != 0) return NULL;
    double *out = (double *)ob.buf;

    In2 ja[SAFETY_MAX_ARMS], lb[SAFETY_MAX_ARMS], ub[SAFETY_MAX_ARMS], mr[SAFETY_MAX_ARMS], ro[SAFETY_MAX_ARMS],
        lv[SAFETY_MAX_ARMS], qf[SAFETY_MAX_ARMS], qv[SAFETY_MAX_ARMS];
    char *qd[SAFETY_MAX_ARMS];
    Py_ssize_t nv[SAFETY_MAX_ARMS], st[SAFETY_MAX_ARMS], nk[SAFETY_MAX_ARMS];
    for (Py_ssize_t i = 0; i < n; i++) {
        nv[i] = jacobian_columns(jac[i], i);
        if (nv[i] < 0 || view_of(jac[i], 6, nv[i], &ja[i], "jacobians", i) != 0 ||
            rates_of(qdo[i], nv[i], &qd[i], &st[i], i) != 0 || view_of(lbo[i], nv[i], 0, &lb[i], "lbs", i) != 0 ||
            view_of(ubo[i], nv[i], 0, &ub[i], "ubs", i) != 0 || view_of(mro[i], 3, 0, &mr[i], "mrf_levers", i) != 0 ||
            view_of(roo[i], 3, 3, &ro[i], "rotations", i) != 0)
            goto fail;
        PyObject *l = lvo[i];
        if (!PyArray_Check(l) || PyArray_NDIM((PyArrayObject *)l) != 2 || PyArray_DIMS((PyArrayObject *)l)[0] < 1) {
            PyErr_Format(PyExc_TypeError, "levers[%zd] must be a native float64 array of shape (k, 3), k >= 1", i);
            goto fail;
        }
        nk[i] = PyArray_DIMS((PyArrayObject *)l)[0];
        if (view_of(l, nk[i], 3, &lv[i], "levers", i) != 0) goto fail;
        if (!isnan(at1(&reach, i)) &&
            (view_of(qfo[i], nv[i], 0, &qf[i], "q_from", i) != 0 || view_of(qvo[i], nv[i], 0, &qv[i], "q_views", i) != 0))
            goto fail;
    }

    /* 1. every arm's wrist twist J qdot, its MRF twist (Eq. 1 inverted), point speeds and needed factor */
    double mrf[SAFETY_MAX_ARMS][6], need[SAFETY_MAX_ARMS], top[SAFETY_MAX_ARMS];
    int zero[SAFETY_MAX_ARMS];
    long code = 0;
    for (Py_ssize_t i = 0; i < n && code == 0; i++) {
        const char *q = qd[i];
        double tw[6];
        int nonzero = 0;
        for (Py_ssize_t j = 0; j < nv[i]; j++) {
            const double r = *(const double *)(q + j * st[i]);
            if (!isfinite(r)) code = -1; /* the finite guard's case */
            if (r != 0.0) nonzero = 1;
        }
        zero[i] = !nonzero;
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
        double best = 0.0;
        for (Py_ssize_t p = 0; p < nk[i]; p++) {
            const double l0 = at2(&lv[i], p, 0), l1 = at2(&lv[i], p, 1), l2 = at2(&lv[i], p, 2);
            double rw[3];
            for (int a = 0; a < 3; a++) rw[a] = l0 * at2(&ro[i], a, 0) + l1 * at2(&ro[i], a, 1) + l2 * at2(&ro[i], a, 2);
            const double ux = vx + (wy * rw[2] - wz * rw[1]), uy = vy + (wz * rw[0] - wx * rw[2]),
                         uz = vz + (wx * rw[1] - wy * rw[0]);
            const double sp = sqrt(ux * ux + uy * uy + uz * uz);
            if (!isfinite(sp)) code = -1; /* overflow: the Python filters decide */
            if (p == 0 || sp > best) best = sp;
        }
        for (int k = 0; k < 6; k++)
            if (!isfinite(mrf[i][k])) code = -1;
        top[i] = best;
        const double s = best <= v_max ? 1.0 : v_max / best;
        need[i] = s;
        if (code == 0 && best != 0.0) {
            const double R = at1(&reach, i);
            if (isnan(R) || !(chord_bound(R, &qf[i], &qv[i], q, st[i], nv[i], s, dt, s * best) <= v_max * (1.0 - 1e-9)))
                code = -1; /* the chord must be evaluated */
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

    /* 3. the factors: separate mode each arm's own, joint mode the common one (proven chords only) */
    double applied[SAFETY_MAX_ARMS];
    Py_ssize_t limiting = -1;
    if (joint) {
        double s = need[0];
        Py_ssize_t arg = 0;
        for (Py_ssize_t i = 1; i < n; i++)
            if (need[i] < s) s = need[i], arg = i;
        if (s < 1.0) {
            limiting = arg;
            const double limit = v_max * (1.0 - 1e-9);
            for (Py_ssize_t i = 0; i < n; i++) {
                if (zero[i]) continue;
                const double R = at1(&reach, i);
                if (isnan(R) || !(chord_bound(R, &qf[i], &qv[i], qd[i], st[i], nv[i], s, dt, s * top[i]) <= limit)) {
                    code = -1;
                    goto done;
                }
            }
            if (s > 0.0 && before > 1e-9) { /* the second solve of the shared command (cell_supervisor.py) */
                code = -1;
                goto done;
            }
        }
        for (Py_ssize_t i = 0; i < n; i++) applied[i] = s;
    } else {
        for (Py_ssize_t i = 0; i < n; i++) applied[i] = need[i];
    }

    /* 4. scale and clip into the box in place (np.clip: min(max(x, lb), ub)) */
    for (Py_ssize_t i = 0; i < n; i++) {
        const double a = applied[i];
        if (a < 1.0) {
            for (Py_ssize_t j = 0; j < nv[i]; j++) {
                double *x = (double *)(qd[i] + j * st[i]);
                double y = *x * a;
                const double lo = at1(&lb[i], j), hi = at1(&ub[i], j);
                y = y > lo ? y : lo;
                y = y < hi ? y : hi;
                *x = y;
            }
            top[i] *= a;
        }
        out[i] = need[i];
        out[n + i] = a;
        out[2 * n + i] = top[i];
    }
    out[3 * n] = before;
    code = limiting + 1;
done:
    PyBuffer_Release(&ob);
    return PyLong_FromLong(code);
fail:
    PyBuffer_Release(&ob);
    return NULL;
}

PyMethodDef qprate_safety_methods[] = {
    {"safety_command", (PyCFunction)(void (*)(void))safety_command, METH_FASTCALL,
     "safety_command(x, jacobians, t2, relative) -> int: bit i when arm i's twist (row i of an (n, 6) x, or the "
     "(6,) x) is zero, bit n + i when arm i's twist is nonzero and chol(J_i J_i^T - t2 I) (t2 times trace(J_i J_i^T) "
     "when relative) does not exist (sigma_above); 0: no zero twist and every arm proven outside the band."},
    {"safety_rates", (PyCFunction)(void (*)(void))safety_rates, METH_FASTCALL,
     "safety_rates(qdots, lbs, ubs, jacobians, mrf_levers, rotations, levers, reaches, q_from, q_views, dt, v_max, "
     "joint, out) -> int: the speed cap on every arm's solved rates (qprate.safety.cell_fast): -1 when a case needs "
     "the Python filters (nothing changed); else the rates are scaled in place, out = (needed[n], applied[n], "
     "top[n], residual before) and the result is the limiting arm + 1 (0: none)."},
    {NULL, NULL, 0, NULL},
};
