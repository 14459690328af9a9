/*
 * The plant's side of the beam cell's compiled per-step code, registered in the _kernel module
 * through cell_fma.c's table qprate_cell_methods (qprate/sim/plant.py):
 *
 *   cell_encoders(qpos, qadr, resolution, offset, out)
 *       out[i] = quantised qpos[qadr[i]] + offset[i]: the plant's encoder readings (rounded to
 *       multiples of `resolution` [rad] when it is > 0, ties to even as numpy.round) plus the
 *       controller's joint-zero offsets (Plant.read_joints_into).
 *   cell_command(offset, out, parts) -> bool
 *       out = concatenate(parts) - offset, when every value is finite (False: nothing written)
 *       (Plant.command_joined; the buffers first, so that Plant.joint_io can bind them).
 *   plant_servo(state, t_j)
 *       one physics sub-step of the joint servos (Plant.step; the servo law of the module doc
 *       of qprate/sim/plant.py), per servo joint i in plant order:
 *           q     = quantised qpos[qadr[i]]                       encoder reading [rad]
 *           e     = (t_j slope + start) - q                       q_ref at the sub-step's end
 *           v     = (q - q_prev) / h;  q_prev = q
 *           raw   = (kp e + ki integral) + kd (slope - v)
 *           tau   = max(min(raw, effort), -effort)                (numpy's NaN-propagating min / max)
 *           integral += e h, unless raw != tau and e raw > 0      (anti-windup)
 *           ctrl[act[i]] = tau inv_gear
 *       state = (qpos, qadr int64 (n,), resolution, start (n,), slope (n,), q_prev (n,) out,
 *       integral (n,) out, gains (3, n) rows kp ki kd, effort (n,), h [s], tau (n,) out,
 *       inv_gear (n,), act int64 (n,), ctrl (nu,) out); the same operations in the same order as
 *       the numpy law it replaces, so the physics is bit-identical (tests/test_plant_servo.py).
 *
 * Wrong types or shapes raise TypeError / ValueError; nothing is allocated.
 */
#include "cell_args.h"

PyObject *cell_encoders(PyObject *mod, PyObject *const *args, Py_ssize_t nargs);
PyObject *cell_command(PyObject *mod, PyObject *const *args, Py_ssize_t nargs);
PyObject *plant_servo(PyObject *mod, PyObject *const *args, Py_ssize_t nargs);

/* ------------------------------------------------------------------ cell_encoders */

PyObject *cell_encoders(PyObject *mod, PyObject *const *args, Py_ssize_t nargs) {
    (void)mod;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "cell_encoders(qpos, qadr, resolution, offset, out) takes 5 arguments");
        return NULL;
    }
    In2 qpos, off;
    Py_ssize_t nq;
    if (in_vector_any(args[0], &qpos, &nq, "qpos") != 0) return NULL;
    PyObject *qadr_o = args[1];
    if (!PyArray_Check(qadr_o) || PyArray_TYPE((PyArrayObject *)qadr_o) != NPY_INT64 ||
        PyArray_NDIM((PyArrayObject *)qadr_o) != 1 || !PyArray_ISCARRAY_RO((PyArrayObject *)qadr_o)) {
        PyErr_SetString(PyExc_TypeError, "qadr must be a C-contiguous 1-D int64 array");
        return NULL;
    }
    npy_intp n = PyArray_DIMS((PyArrayObject *)qadr_o)[0];
    const int64_t *qadr = (const int64_t *)PyArray_DATA((PyArrayObject *)qadr_o);
    double res;
    if (float_arg(args[2], &res, "resolution") != 0) return NULL;
    int has_off = args[3] != Py_None;
    if (has_off && in_arg(args[3], n, 0, &off, "offset") != 0) return NULL;
    npy_intp dims[1] = {n};
    double *out = (double *)out_array(args[4], NPY_DOUBLE, 1, dims, NULL, "out");
    if (out == NULL) return NULL;
    for (npy_intp i = 0; i < n; i++) {
        if (qadr[i] < 0 || qadr[i] >= nq) {
            PyErr_Format(PyExc_ValueError, "qadr[%zd] = %lld is outside qpos (length %zd)", (Py_ssize_t)i,
                         (long long)qadr[i], nq);
            return NULL;
        }
    }
    for (npy_intp i = 0; i < n; i++) {
        double q = at1(&qpos, qadr[i]);
        if (res > 0.0) {
            q /= res;
            q = nearbyint(q);
            q *= res;
        }
        out[i] = has_off ? q + at1(&off, i) : q;
    }
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ cell_command */

PyObject *cell_command(PyObject *mod, PyObject *const *args, Py_ssize_t nargs) {
    (void)mod;
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "cell_command(offset, out, parts) takes 3 arguments");
        return NULL;
    }
    PyObject *parts = args[2];
    if (!PyTuple_Check(parts) || PyTuple_GET_SIZE(parts) > MAX_BLOCKS) {
        PyErr_Format(PyExc_TypeError, "parts must be a tuple of at most %d vectors", MAX_BLOCKS);
        return NULL;
    }
    Py_ssize_t np_ = PyTuple_GET_SIZE(parts), total = 0;
    In2 views[MAX_BLOCKS];
    Py_ssize_t lens[MAX_BLOCKS];
    for (Py_ssize_t p = 0; p < np_; p++) {
        if (in_vector_any(PyTuple_GET_ITEM(parts, p), &views[p], &lens[p], "parts[i]") != 0) return NULL;
        total += lens[p];
    }
    In2 off;
    int has_off = args[0] != Py_None;
    if (has_off && in_arg(args[0], total, 0, &off, "offset") != 0) return NULL;
    npy_intp dims[1] = {total};
    double *out = (double *)out_array(args[1], NPY_DOUBLE, 1, dims, NULL, "out");
    if (out == NULL) return NULL;
    for (Py_ssize_t p = 0; p < np_; p++)
        for (Py_ssize_t i = 0; i < lens[p]; i++) {
            double v = at1(&views[p], i);
            if (!isfinite(v)) Py_RETURN_FALSE;
        }
    Py_ssize_t j = 0;
    for (Py_ssize_t p = 0; p < np_; p++)
        for (Py_ssize_t i = 0; i < lens[p]; i++, j++) {
            double v = at1(&views[p], i);
            out[j] = has_off ? v - at1(&off, j) : v;
        }
    Py_RETURN_TRUE;
}

/* ------------------------------------------------------------------ plant_servo */

/* A C-contiguous 1-D int64 index array of length n (n < 0: any, returned) whose entries are in [0, limit). */
static const int64_t *index_array(PyObject *o, npy_intp *n, npy_intp limit, const char *name) {
    if (!PyArray_Check(o) || PyArray_TYPE((PyArrayObject *)o) != NPY_INT64 || PyArray_NDIM((PyArrayObject *)o) != 1 ||
        !PyArray_ISCARRAY_RO((PyArrayObject *)o) || !PyArray_ISNOTSWAPPED((PyArrayObject *)o)) {
        PyErr_Format(PyExc_TypeError, "%s must be a C-contiguous 1-D int64 array", name);
        return NULL;
    }
    npy_intp len = PyArray_DIMS((PyArrayObject *)o)[0];
    if (*n >= 0 && len != *n) {
        PyErr_Format(PyExc_ValueError, "%s must have %zd entries; got %zd", name, (Py_ssize_t)*n, (Py_ssize_t)len);
        return NULL;
    }
    *n = len;
    const int64_t *idx = (const int64_t *)PyArray_DATA((PyArrayObject *)o);
    for (npy_intp i = 0; i < len; i++)
        if (idx[i] < 0 || idx[i] >= limit) {
            PyErr_Format(PyExc_ValueError, "%s[%zd] = %lld is outside [0, %zd)", name, (Py_ssize_t)i,
                         (long long)idx[i], (Py_ssize_t)limit);
            return NULL;
        }
    return idx;
}

/* numpy's minimum / maximum of two doubles (a NaN in either propagates) */
static inline double np_min(double a, double b) { return (a != a || a < b) ? a : b; }
static inline double np_max(double a, double b) { return (a != a || a > b) ? a : b; }

PyObject *plant_servo(PyObject *mod, PyObject *const *args, Py_ssize_t nargs) {
    (void)mod;
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "plant_servo(state, t_j) takes 2 arguments");
        return NULL;
    }
    PyObject *st = args[0];
    if (tuple_of(st, 14, "state") != 0) return NULL;
    double tj, res, h;
    if (float_arg(args[1], &tj, "t_j") != 0) return NULL;
    In2 qpos, start, slope, gains, eff, inv_gear;
    Py_ssize_t nq;
    if (in_vector_any(PyTuple_GET_ITEM(st, 0), &qpos, &nq, "qpos") != 0) return NULL;
    npy_intp n = -1;
    const int64_t *qadr = index_array(PyTuple_GET_ITEM(st, 1), &n, nq, "qadr");
    if (qadr == NULL) return NULL;
    if (float_arg(PyTuple_GET_ITEM(st, 2), &res, "resolution") != 0) return NULL;
    if (in_arg(PyTuple_GET_ITEM(st, 3), n, 0, &start, "start") != 0) return NULL;
    if (in_arg(PyTuple_GET_ITEM(st, 4), n, 0, &slope, "slope") != 0) return NULL;
    npy_intp dims[1] = {n};
    double *q_prev = (double *)out_array(PyTuple_GET_ITEM(st, 5), NPY_DOUBLE, 1, dims, NULL, "q_prev");
    if (q_prev == NULL) return NULL;
    double *integral = (double *)out_array(PyTuple_GET_ITEM(st, 6), NPY_DOUBLE, 1, dims, NULL, "integral");
    if (integral == NULL) return NULL;
    if (in_arg(PyTuple_GET_ITEM(st, 7), 3, n, &gains, "gains") != 0) return NULL;
    if (in_arg(PyTuple_GET_ITEM(st, 8), n, 0, &eff, "effort") != 0) return NULL;
    if (float_arg(PyTuple_GET_ITEM(st, 9), &h, "h") != 0) return NULL;
    double *tau = (double *)out_array(PyTuple_GET_ITEM(st, 10), NPY_DOUBLE, 1, dims, NULL, "tau");
    if (tau == NULL) return NULL;
    if (in_arg(PyTuple_GET_ITEM(st, 11), n, 0, &inv_gear, "inv_gear") != 0) return NULL;
    npy_intp nu = -1;
    static const npy_intp any[1] = {-1};
    double *ctrl = (double *)out_array(PyTuple_GET_ITEM(st, 13), NPY_DOUBLE, 1, any, &nu, "ctrl");
    if (ctrl == NULL) return NULL;
    npy_intp na = n;
    const int64_t *act = index_array(PyTuple_GET_ITEM(st, 12), &na, nu, "act");
    if (act == NULL) return NULL;
    if (q_prev == integral || q_prev == tau || integral == tau) {
        PyErr_SetString(PyExc_ValueError, "q_prev, integral and tau must be distinct arrays");
        return NULL;
    }
    const double inv_h = 1.0 / h;
    for (npy_intp i = 0; i < n; i++) {
        double q = at1(&qpos, qadr[i]);
        if (res > 0.0) {
            q /= res;
            q = nearbyint(q);
            q *= res;
        }
        double sl = at1(&slope, i);
        double e = (tj * sl + at1(&start, i)) - q;    /* q_ref - q_enc */
        double v = (q - q_prev[i]) * inv_h;           /* backward-difference encoder velocity */
        q_prev[i] = q;
        double rate_err = sl - v;
        double raw = (at2(&gains, 0, i) * e + at2(&gains, 1, i) * integral[i]) + at2(&gains, 2, i) * rate_err;
        double emax = at1(&eff, i);
        double t = np_max(np_min(raw, emax), -emax);
        double de = e * h;
        if (raw != t && e * raw > 0.0) de = 0.0; /* anti-windup: saturated in the direction of the error */
        integral[i] += de;
        tau[i] = t;
        ctrl[act[i]] = t * at1(&inv_gear, i);
    }
    Py_RETURN_NONE;
}
