/*
 * Compiled per-step code of the control cycle (see kernel.h): functions registered in the
 * _kernel module through the table qprate_motion_methods.
 *
 *   mrf_mean2     the cell's MRF estimate of a two-arm cell (qprate.multiarm.cell.se3_mean of the
 *                 MRF seen through both arms), from the arms' Pinocchio data read in place
 *   path_twist    the shared MRF twist of qprate.multiarm.motion.SharedMotion.twist_at: a
 *                 minimum-jerk path pose plus pose feedback (docs/equations.md, Eq. 3 / Eq. 4)
 *   divergence2   Cell.divergence of a two-arm cell (position [m], angle [rad])
 *   step_metrics2 divergence2 and the twist mismatch of a cell step (qprate.multiarm.distributed.finish_step)
 *   batch_copies  a two-arm engine's committed configurations and rates (views of one copy each) and its
 *                 report buffer as bytes (qprate.qp.compiled.CompiledEngine.batch)
 *   rotate_halves a twist or wrench re-expressed in other axes (qprate.sources.base.RateSource.contribution_into)
 *   rate_shape    the rate-mode joystick's gain, finiteness check and slew limiter
 *
 * Every function repeats the operations of the Python it replaces in the same order, so that
 * the results are the same to the last bit: Pinocchio's SE3 products, log3 / exp3 / log6 /
 * exp6 (Eigen, separate multiply and add), and numpy's 3 x 3 matrix products (OpenBLAS: each
 * entry a chain of fused multiply-adds over k = 0, 1, 2) where the Python used them. The
 * Python oracles are in tests/test_motion_kernel.py.
 */
#include "kernel.h"

#include <math.h>
#include <string.h>

#include "cycle_args.h"
#include "se3_ops.h"

/* ------------------------------------------------------------------ mrf_mean2 */

/* World_T_MRF seen through one arm: oMf[wrist] * Wrist_T_MRF (Pinocchio's product) */
static int mrf_pose(PyObject *const *args, const char *const *names, double *r, double *p) {
    In2 rw, pw, rm, tm;
    if (in_arg(args[0], 3, 3, &rw, names[0]) || in_arg(args[1], 3, 0, &pw, names[1]) ||
        in_arg(args[2], 3, 3, &rm, names[2]) || in_arg(args[3], 3, 0, &tm, names[3]))
        return -1;
    double a[9], b[9], pa[3], pb[3];
    load33(&rw, a);
    load3(&pw, pa);
    load33(&rm, b);
    load3(&tm, pb);
    se3_mul(a, pa, b, pb, r, p);
    return 0;
}

static PyObject *mrf_mean2(PyObject *mod, PyObject *const *args, Py_ssize_t nargs) {
    (void)mod;
    static const char *const n0[] = {"world_R_wrist[0]", "world_p_wrist[0]", "wrist_R_mrf[0]", "mrf_offset[0]"};
    static const char *const n1[] = {"world_R_wrist[1]", "world_p_wrist[1]", "wrist_R_mrf[1]", "mrf_offset[1]"};
    if (nargs_is(nargs, 10, "mrf_mean2")) return NULL;
    double r0[9], p0[3], r1[9], p1[3];
    if (mrf_pose(args, n0, r0, p0) || mrf_pose(args + 4, n1, r1, p1)) return NULL;
    double *ro = out_arg(args[8], 9, "rotation_out"), *po = out_arg(args[9], 3, "position_out");
    if (ro == NULL || po == NULL) return NULL;
    /* se3_mean of two poses: P0 exp6(log6(P0^-1 P1) / 2) */
    double rr[9], d[3], pr[3], nu[6], re[9], pe[3];
    mul33t(r0, r1, rr);
    for (int i = 0; i < 3; i++) d[i] = p1[i] - p0[i];
    mv33t(r0, d, pr);
    log6(rr, pr, nu);
    for (int i = 0; i < 6; i++) nu[i] *= 0.5;
    exp6(nu, re, pe);
    se3_mul(r0, p0, re, pe, ro, po);
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ path_twist */

static PyObject *path_twist(PyObject *mod, PyObject *const *args, Py_ssize_t nargs) {
    (void)mod;
    if (nargs_is(nargs, 12, "path_twist")) return NULL;
    double t, t0, duration;
    In2 rot0, pos0, w, dp, gains, rot, pos;
    if (float_arg(args[0], &t, "t") || float_arg(args[1], &t0, "t0") || float_arg(args[2], &duration, "duration"))
        return NULL;
    if (!(duration > 0.0) || !isfinite(duration)) {
        PyErr_SetString(PyExc_ValueError, "duration must be finite and > 0");
        return NULL;
    }
    if (in_arg(args[3], 3, 3, &rot0, "start_rotation") || in_arg(args[4], 3, 0, &pos0, "start_position") ||
        in_arg(args[5], 3, 0, &w, "rotation_vector") || in_arg(args[6], 3, 0, &dp, "displacement") ||
        in_arg(args[7], 6, 0, &gains, "gains") || in_arg(args[8], 3, 3, &rot, "rotation") ||
        in_arg(args[9], 3, 0, &pos, "position"))
        return NULL;
    double *out = out_arg(args[10], 6, "out"), *err = out_arg(args[11], 6, "error");
    if (out == NULL || err == NULL) return NULL;
    /* minimum_jerk((t - t0) / duration) */
    double x = (t - t0) / duration;
    x = fmin(fmax(x, 0.0), 1.0);
    /* Python's x**k is libm's pow(x, k); the volatile exponents keep the compiler from replacing pow(x, 2) by
     * x * x, which differs from glibc's pow in the last bit for some x */
    static volatile double k2 = 2.0, k3 = 3.0, k4 = 4.0, k5 = 5.0;
    double x2 = pow(x, k2), x3 = pow(x, k3), x4 = pow(x, k4), x5 = pow(x, k5);
    double s = (10 * x3 - 15 * x4) + 6 * x5;
    double ds = (30 * x2 - 60 * x3) + 30 * x4;
    double wv[3], dv[3], sw[3], e3[9], r0[9], des[9], r[9], rel[9], lg[3], theta, p[3];
    load3(&w, wv);
    load3(&dp, dv);
    load33(&rot0, r0);
    load33(&rot, r);
    load3(&pos, p);
    for (int i = 0; i < 3; i++) sw[i] = s * wv[i];
    exp3(sw, e3);
    np_mul33(e3, r0, des); /* pin.exp3(s w) @ rot0 */
    double rate = ds / duration;
    for (int i = 0; i < 3; i++) {
        double des_p = at1(&pos0, i) + s * dv[i];
        err[i] = des_p - p[i];
    }
    np_mul33t(r, des, rel); /* np.dot(R^T, des) */
    log3(rel, lg, &theta);
    np_mv33(r, lg, err + 3); /* np.dot(R, log3(...)) */
    for (int i = 0; i < 3; i++) {
        out[i] = at1(&gains, i) * err[i] + rate * dv[i];
        out[3 + i] = at1(&gains, 3 + i) * err[3 + i] + rate * wv[i];
    }
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ divergence2 */

/* World_R_MRF and the MRF origin of one arm: np.dot(World_R_Wrist, [Wrist_R_MRF | Wrist_p_MRF]) (numpy: fused
 * multiply-adds), the origin the wrist origin plus the lever. */
static int mrf_frame_np(PyObject *rw_o, PyObject *pw_o, PyObject *m_o, int k, double *r, double *p) {
    static const char *const names[2][3] = {{"world_R_wrist[0]", "world_p_wrist[0]", "wrist_M_mrf[0]"},
                                            {"world_R_wrist[1]", "world_p_wrist[1]", "wrist_M_mrf[1]"}};
    In2 rw, pw, m;
    if (in_arg(rw_o, 3, 3, &rw, names[k][0]) || in_arg(pw_o, 3, 0, &pw, names[k][1]) ||
        in_arg(m_o, 3, 4, &m, names[k][2]))
        return -1;
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 4; j++) {
            double v = np_dot3(at2(&rw, i, 0), at2(&m, 0, j), at2(&rw, i, 1), at2(&m, 1, j), at2(&rw, i, 2),
                               at2(&m, 2, j));
            if (j < 3)
                r[3 * i + j] = v;
            else
                p[i] = at1(&pw, i) + v;
        }
    }
    return 0;
}

static PyObject *divergence2(PyObject *mod, PyObject *const *args, Py_ssize_t nargs) {
    (void)mod;
    if (nargs_is(nargs, 6, "divergence2")) return NULL;
    double ra[9], pa[3], rb[9], pb[3];
    if (mrf_frame_np(args[0], args[1], args[2], 0, ra, pa) || mrf_frame_np(args[3], args[4], args[5], 1, rb, pb))
        return NULL;
    double fro = 0.0;
    for (int i = 0; i < 3; i++) {
        double dx = ra[3 * i] - rb[3 * i], dy = ra[3 * i + 1] - rb[3 * i + 1], dz = ra[3 * i + 2] - rb[3 * i + 2];
        fro += dx * dx + dy * dy + dz * dz;
    }
    double dx = pa[0] - pb[0], dy = pa[1] - pb[1], dz = pa[2] - pb[2];
    double pos = sqrt(dx * dx + dy * dy + dz * dz);
    double q = sqrt(fro) / (2.0 * sqrt(2.0));
    double ang = 2.0 * asin(fmin(q, 1.0));
    if (isnan(q)) ang = 2.0 * asin(q);
    return Py_BuildValue("(dd)", pos, ang);
}

/* ------------------------------------------------------------------ step_metrics2 */

/* Six floats of a tuple (a wrist twist of Arm.wrist_twist_values), or a TypeError naming it. */
static int tuple6(PyObject *o, double *v, const char *name) {
    if (!PyTuple_Check(o) || PyTuple_GET_SIZE(o) != 6) {
        PyErr_Format(PyExc_TypeError, "%s must be a tuple of 6 floats", name);
        return -1;
    }
    for (int i = 0; i < 6; i++) {
        PyObject *x = PyTuple_GET_ITEM(o, i);
        if (!PyFloat_CheckExact(x)) {
            PyErr_Format(PyExc_TypeError, "%s must be a tuple of 6 floats", name);
            return -1;
        }
        v[i] = PyFloat_AS_DOUBLE(x);
    }
    return 0;
}


static PyObject *step_metrics2(PyObject *mod, PyObject *const *args, Py_ssize_t nargs) {
    (void)mod;
    if (nargs_is(nargs, 10, "step_metrics2")) return NULL;
    double ra[9], pa[3], rb[9], pb[3], wa[6], wb[6], ma[6], mb[6];
    In2 la, lb;
    if (mrf_frame_np(args[0], args[1], args[2], 0, ra, pa) || tuple6(args[3], wa, "wrist_twist[0]") ||
        in_arg(args[4], 3, 0, &la, "mrf_lever[0]") || mrf_frame_np(args[5], args[6], args[7], 1, rb, pb) ||
        tuple6(args[8], wb, "wrist_twist[1]") || in_arg(args[9], 3, 0, &lb, "mrf_lever[1]"))
        return NULL;
    double fro = 0.0;
    for (int i = 0; i < 3; i++) {
        double dx = ra[3 * i] - rb[3 * i], dy = ra[3 * i + 1] - rb[3 * i + 1], dz = ra[3 * i + 2] - rb[3 * i + 2];
        fro += dx * dx + dy * dy + dz * dz;
    }
    double dx = pa[0] - pb[0], dy = pa[1] - pb[1], dz = pa[2] - pb[2];
    double pos = sqrt(dx * dx + dy * dy + dz * dz);
    double q = sqrt(fro) / (2.0 * sqrt(2.0));
    double ang = 2.0 * asin(isnan(q) ? q : fmin(q, 1.0));
    /* _fastmath.largest_difference of the two MRF twists: the largest |b_k - a_k|, NaN at the first NaN */
    mrf_twist(wa, &la, ma);
    mrf_twist(wb, &lb, mb);
    double worst = 0.0;
    for (int k = 0; k < 6; k++) {
        double d = fabs(mb[k] - ma[k]);
        if (!(d <= worst)) {
            if (isnan(d)) {
                worst = d;
                break;
            }
            worst = d;
        }
    }
    return Py_BuildValue("(ddd)", pos, ang, worst);
}

/* ------------------------------------------------------------------ batch_copies */


static PyObject *batch_copies(PyObject *mod, PyObject *const *args, Py_ssize_t nargs) {
    (void)mod;
    if (nargs_is(nargs, 4, "batch_copies")) return NULL;
    npy_intp n = batch_sizes(args[0], args[1], args[2]);
    if (n < 0) return NULL;
    Py_ssize_t n0 = PyLong_AsSsize_t(args[3]);
    if (n0 == -1 && PyErr_Occurred()) return NULL;
    if (n0 < 0 || n0 > n) {
        PyErr_Format(PyExc_ValueError, "n0 must be in [0, %zd]; got %zd", (Py_ssize_t)n, n0);
        return NULL;
    }
    PyObject *state = PyBytes_FromStringAndSize(PyArray_DATA((PyArrayObject *)args[2]),
                                                PyArray_NBYTES((PyArrayObject *)args[2]));
    PyObject *q = copy_of(args[0], n), *qd = copy_of(args[1], n);
    PyObject *out = NULL;
    if (state != NULL && q != NULL && qd != NULL) {
        PyObject *q0 = view_of(q, 0, n0), *q1 = view_of(q, n0, n - n0);
        PyObject *d0 = view_of(qd, 0, n0), *d1 = view_of(qd, n0, n - n0);
        if (q0 != NULL && q1 != NULL && d0 != NULL && d1 != NULL)
            out = Py_BuildValue("((OO)(OO)O)", q0, q1, d0, d1, state);
        Py_XDECREF(q0);
        Py_XDECREF(q1);
        Py_XDECREF(d0);
        Py_XDECREF(d1);
    }
    Py_XDECREF(state);
    Py_XDECREF(q);
    Py_XDECREF(qd);
    return out;
}

/* ------------------------------------------------------------------ rotate_halves */

/* out = (R v, R w) of the twist (v, w): numpy's np.dot(x.reshape(2, 3), R.T) (OpenBLAS: fused multiply-adds,
 * k ascending); every input is read before out is written (out may alias x). */
static PyObject *rotate_halves(PyObject *mod, PyObject *const *args, Py_ssize_t nargs) {
    (void)mod;
    if (nargs_is(nargs, 3, "rotate_halves")) return NULL;
    In2 x, r;
    if (in_arg(args[0], 6, 0, &x, "x") || in_arg(args[1], 3, 3, &r, "rotation")) return NULL;
    double *out = out_arg(args[2], 6, "out");
    if (out == NULL) return NULL;
    double v[6], m[9], o[6];
    for (int i = 0; i < 6; i++) v[i] = at1(&x, i);
    load33(&r, m);
    for (int h = 0; h < 2; h++)
        for (int i = 0; i < 3; i++)
            o[3 * h + i] = np_dot3(v[3 * h], m[3 * i], v[3 * h + 1], m[3 * i + 1], v[3 * h + 2], m[3 * i + 2]);
    for (int i = 0; i < 6; i++) out[i] = o[i];
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ rate_shape */

static PyObject *rate_shape(PyObject *mod, PyObject *const *args, Py_ssize_t nargs) {
    (void)mod;
    if (nargs_is(nargs, 5, "rate_shape")) return NULL;
    In2 u, g, slew;
    double dt;
    if (in_arg(args[0], 6, 0, &u, "u") || in_arg(args[1], 6, 0, &g, "gains")) return NULL;
    int has_slew = args[2] != Py_None;
    if (has_slew && in_arg(args[2], 6, 0, &slew, "max_rate_change")) return NULL;
    if (float_arg(args[3], &dt, "dt")) return NULL;
    double *prev = out_arg(args[4], 6, "previous_rate");
    if (prev == NULL) return NULL;
    double rate[6];
    for (int i = 0; i < 6; i++) {
        rate[i] = at1(&g, i) * at1(&u, i);
        if (!isfinite(rate[i])) return PyLong_FromLong(1); /* nothing written */
    }
    if (has_slew) { /* numpy's maximum / minimum on finite values: (a >= b) ? a : b, (a <= b) ? a : b */
        for (int i = 0; i < 6; i++) {
            double lim = at1(&slew, i) * dt, neg = -lim;
            double step = rate[i] - prev[i];
            step = step >= neg ? step : neg;
            step = step <= lim ? step : lim;
            rate[i] = prev[i] + step;
        }
    }
    for (int i = 0; i < 6; i++) prev[i] = rate[i];
    return PyLong_FromLong(0);
}

PyMethodDef qprate_motion_methods[] = {
    {"mrf_mean2", (PyCFunction)(void (*)(void))mrf_mean2, METH_FASTCALL,
     "mrf_mean2(R_w0, p_w0, R_m0, t_m0, R_w1, p_w1, R_m1, t_m1, R_out, p_out): the SE3 mean (geodesic midpoint) "
     "of the MRF seen through two arms, World_T_Wrist_i Wrist_i_T_MRF, written into R_out (3, 3), p_out (3,)."},
    {"path_twist", (PyCFunction)(void (*)(void))path_twist, METH_FASTCALL,
     "path_twist(t, t0, duration, R_start, p_start, w, dp, gains, R, p, out, error): SharedMotion.twist_at: "
     "the minimum-jerk path twist plus gains * pose error of the MRF at (R, p), written into out (6,) and error (6,)."},
    {"divergence2", (PyCFunction)(void (*)(void))divergence2, METH_FASTCALL,
     "divergence2(R_w0, p_w0, M0, R_w1, p_w1, M1) -> (position, angle): Cell.divergence of two arms from their "
     "wrist poses and [Wrist_R_MRF | Wrist_p_MRF] (3, 4)."},
    {"step_metrics2", (PyCFunction)(void (*)(void))step_metrics2, METH_FASTCALL,
     "step_metrics2(R_w0, p_w0, M0, twist0, lever0, R_w1, p_w1, M1, twist1, lever1) -> (position, angle, mismatch): "
     "divergence2 and the largest difference of the arms' MRF twists (wrist twist tuples shifted by the levers)."},
    {"batch_copies", (PyCFunction)(void (*)(void))batch_copies, METH_FASTCALL,
     "batch_copies(q, qdot, state, n0) -> ((q[:n0], q[n0:]), (qdot[:n0], qdot[n0:]), bytes(state)): a two-arm "
     "step's results, views of one new copy of q and one of qdot, and the report buffer as bytes."},
    {"rotate_halves", (PyCFunction)(void (*)(void))rotate_halves, METH_FASTCALL,
     "rotate_halves(x, R, out): out (6,) = (R x[:3], R x[3:]), numpy's np.dot(x.reshape(2, 3), R.T); out may be x."},
    {"rate_shape", (PyCFunction)(void (*)(void))rate_shape, METH_FASTCALL,
     "rate_shape(u, gains, max_rate_change or None, dt, previous) -> 0, or 1 (non-finite, nothing written): "
     "previous[:] = the slew-limited gains * u."},
    {NULL, NULL, 0, NULL},
};
