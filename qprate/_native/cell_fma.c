/*
 * Compiled per-step code of the control cycle (see kernel.h): functions registered in the
 * _kernel module through the table qprate_cell_methods. The beam cell's loop
 * (qprate/multiarm/plant_loop.py, BeamCellLoop.step) calls it once per step:
 *
 *   cell_fma_step(scene, log, bufs, k, t, xdot, src0, src1, bias0, bias1, noise0, noise1,
 *                 R_wrist0, R_wrist1, R_mrf0, R_mrf1, crf_R_world0, crf_R_world1, share_map,
 *                 mrf_com, mass, load_scale, task_wrench, split, joint, per_arm, fma, given,
 *                 updates0, updates1, command) -> int
 *       scene: (sensordata, site_xmat, xmat, xpos, iparams, tool_mass, eq_active, identity), see
 *       below; log: (BeamLog.rows, BeamLog.flags); bufs: both ForceSource.batch_buffers; k: the
 *       row; t [s]; xdot: (6,) joint mode, (2, 6) separate; src: ForceSource.batch_inputs; bias,
 *       noise: the sensors' (6,); R_*: (3, 3) of the arms' update (crf_R_world None or identity:
 *       World axes); share_map (2, 6, 6); mrf_com (3,) [m]; mass [kg]; load_scale; task_wrench
 *       (6,); split: an FmaSplit or None; joint, per_arm, fma: the loop's switches; given: bit
 *       4 + i, sensor i's reading is already in the row; updates: the arms' update counts;
 *       command: (2, 6) out. Answer: -1 a
 *       non-finite xdot, -2 a noisy sensor not given (nothing written in either case), else bit
 *       i arm i's reading accepted, bit 2 a non-finite F_DES (qprate.multiarm.cell_step).
 *       It does both F/T readings, both force sources' contact wrench and FMA correction, the load
 *       balancing, the FMA split, the rotation into CRF axes, the summing with the shared
 *       twist, and the measurement fields of the log row (docs/architecture.md, "Several arms";
 *       the oracle is tests/test_cell_native.py).
 *
 * The plant's encoder read, command and servo law are in plant_io.c, the log row's
 * controller-side fields in cell_log.c (registered in this file's table).
 *
 * Every input array is read in place (float64, native byte order, aligned, any strides);
 * outputs must be writable, aligned, C-contiguous float64 (bool for the log's flags). Wrong
 * types or shapes raise TypeError / ValueError; nothing is allocated on the loop's usual path.
 */
#include "cell_args.h"

/* defined in plant_io.c and cell_log.c, registered in the table below */
PyObject *cell_encoders(PyObject *mod, PyObject *const *args, Py_ssize_t nargs);
PyObject *cell_command(PyObject *mod, PyObject *const *args, Py_ssize_t nargs);
PyObject *plant_servo(PyObject *mod, PyObject *const *args, Py_ssize_t nargs);
PyObject *cell_log_result(PyObject *mod, PyObject *const *args, Py_ssize_t nargs);


/* ------------------------------------------------------------------ cell_fma_step */

/* The small products of the step, each summed in the order in which numpy (through OpenBLAS's
 * AVX2 x86-64 kernels) sums it for the arrays the loop hands over, so that the compiled step and
 * the Python one agree to the last bit there; OpenBLAS picks its kernel by CPU (AVX-512 sums in
 * another order), so tests/test_cell_native.py compares them to rounding, not bit for bit. */
static inline double dot6(const double *a, const double *x) { /* a (6,) row of a C-ordered matrix */
    return (a[0] * x[0] + a[2] * x[2]) + (a[1] * x[1] + a[3] * x[3]) + fma(a[4], x[4], a[5] * x[5]);
}
static inline double dot3_xg(const double *a, const double *x) { /* a row of the C-ordered (6, 3) X G */
    return fma(a[2], x[2], fma(a[0], x[0], a[1] * x[1]));
}
static inline double dot3_rot(const double *r, const double *u) { /* a row of a rotation, times u */
    return fma(r[2], u[2], fma(r[1], u[1], r[0] * u[0]));
}

/* One force source's constants of the step: X (6, 6), X G (6, 3), gravity (3,), gains (6,), enabled. */
typedef struct {
    double x[36], xg[18], g[3], gains[6];
    int enabled;
    double key[3]; /* the arm's update count and MRF definition, the tool's version */
} Source;

/* ForceSource.batch_buffers: reading [0:6], contact [6:12], F_DES [12:18], then these (qprate/sources/force.py) */
enum { S_READINGS = 18, S_T_READING, S_HAS_READING, S_BAD, S_BAD_SAMPLES, S_KEY, S_SIZE = 27 };
#define CONSTS_SIZE 66

/* A force source's packed constants (ForceSource.batch_inputs): X (6, 6) row-major, X G (6, 3) row-major,
 * gravity (3,), gains (6,), enabled (1 or 0), the arm's MRF definition and the tool's version (2). */
static int read_source(PyObject *o, Source *s, const char *name) {
    In2 v;
    if (in_arg(o, CONSTS_SIZE, 0, &v, name) != 0) return -1;
    for (int i = 0; i < 2; i++) s->key[1 + i] = at1(&v, 64 + i);
    for (int i = 0; i < 36; i++) s->x[i] = at1(&v, i);
    for (int i = 0; i < 18; i++) s->xg[i] = at1(&v, 36 + i);
    for (int i = 0; i < 3; i++) s->g[i] = at1(&v, 54 + i);
    for (int i = 0; i < 6; i++) s->gains[i] = at1(&v, 57 + i);
    s->enabled = at1(&v, 63) != 0.0;
    return 0;
}

static int all_finite6(const double *v) {
    for (int i = 0; i < 6; i++)
        if (!isfinite(v[i])) return 0;
    return 1;
}

/* flags of cell_fma_step */
#define CF_JOINT 1
#define CF_PER_ARM 2
#define CF_FMA 4
#define CF_GIVEN0 16 /* arm 0's reading is already in wrench_S[k, 0] (a noisy sensor, read in Python) */
#define CF_GIVEN1 32
/* return bits */
#define CR_ACCEPTED0 1
#define CR_ACCEPTED1 2
#define CR_BAD_DESIRED 4 /* F_DES not finite: readings and contact wrenches written, nothing else */
#define CR_BAD_TWIST (-1)
#define CR_NOISY (-2) /* a sensor has noise and its reading was not given: nothing written */


static PyObject *cell_fma_step(PyObject *mod, PyObject *const *args, Py_ssize_t nargs) {
    (void)mod;
    if (nargs != 31) {
        PyErr_SetString(PyExc_TypeError, "cell_fma_step takes 31 arguments (see qprate/_native/cell_fma.c)");
        return NULL;
    }
    /* scene: (sensordata, site_xmat, xmat, xpos, iparams (9,) int64, tool_mass (2,), eq_active (neq,) bool,
     * identity): iparams: force and torque addresses of sensor 0 and 1, their sites, the beam body, the two
     * welds; identity: the object that stands for a CRF with World's axes (qprate._arm_kinematics.IDENTITY3) */
    PyObject *scene = args[0];
    if (tuple_of(scene, 8, "scene") != 0) return NULL;
    PyObject *identity = PyTuple_GET_ITEM(scene, 7);
    In2 sd, sxm, bxm, bxp, tmass;
    Py_ssize_t nsd;
    if (in_vector_any(PyTuple_GET_ITEM(scene, 0), &sd, &nsd, "sensordata") != 0) return NULL;
    PyObject *o;
    npy_intp nsite, nbody;
    o = PyTuple_GET_ITEM(scene, 1);
    if (!PyArray_Check(o) || PyArray_NDIM((PyArrayObject *)o) != 2) {
        PyErr_SetString(PyExc_TypeError, "site_xmat must be a (nsite, 9) float64 array");
        return NULL;
    }
    nsite = PyArray_DIMS((PyArrayObject *)o)[0];
    if (in_arg(o, nsite, 9, &sxm, "site_xmat") != 0) return NULL;
    o = PyTuple_GET_ITEM(scene, 2);
    if (!PyArray_Check(o) || PyArray_NDIM((PyArrayObject *)o) != 2) {
        PyErr_SetString(PyExc_TypeError, "xmat must be a (nbody, 9) float64 array");
        return NULL;
    }
    nbody = PyArray_DIMS((PyArrayObject *)o)[0];
    if (in_arg(o, nbody, 9, &bxm, "xmat") != 0) return NULL;
    if (in_arg(PyTuple_GET_ITEM(scene, 3), nbody, 3, &bxp, "xpos") != 0) return NULL;
    o = PyTuple_GET_ITEM(scene, 4);
    if (!PyArray_Check(o) || PyArray_TYPE((PyArrayObject *)o) != NPY_INT64 || PyArray_NDIM((PyArrayObject *)o) != 1 ||
        PyArray_DIMS((PyArrayObject *)o)[0] != 9 || !PyArray_ISCARRAY_RO((PyArrayObject *)o)) {
        PyErr_SetString(PyExc_TypeError, "iparams must be a C-contiguous (9,) int64 array");
        return NULL;
    }
    const int64_t *ip = (const int64_t *)PyArray_DATA((PyArrayObject *)o);
    for (int i = 0; i < 4; i++)
        if (ip[i] < 0 || ip[i] + 3 > nsd) {
            PyErr_SetString(PyExc_ValueError, "a sensor address is outside sensordata");
            return NULL;
        }
    if (ip[4] < 0 || ip[4] >= nsite || ip[5] < 0 || ip[5] >= nsite || ip[6] < 0 || ip[6] >= nbody) {
        PyErr_SetString(PyExc_ValueError, "a site or body index is out of range");
        return NULL;
    }
    if (in_arg(PyTuple_GET_ITEM(scene, 5), 2, 0, &tmass, "tool_mass") != 0) return NULL;
    o = PyTuple_GET_ITEM(scene, 6);
    if (!PyArray_Check(o) || PyArray_TYPE((PyArrayObject *)o) != NPY_BOOL || PyArray_NDIM((PyArrayObject *)o) != 1 ||
        !PyArray_ISCARRAY_RO((PyArrayObject *)o)) {
        PyErr_SetString(PyExc_TypeError, "eq_active must be a C-contiguous 1-D bool array");
        return NULL;
    }
    npy_intp neq = PyArray_DIMS((PyArrayObject *)o)[0];
    if (ip[7] < 0 || ip[7] >= neq || ip[8] < 0 || ip[8] >= neq) {
        PyErr_SetString(PyExc_ValueError, "a weld index is outside eq_active");
        return NULL;
    }
    const npy_bool *eq_active = (const npy_bool *)PyArray_DATA((PyArrayObject *)o);

    /* log: (rows (N, LOG_WIDTH) float64, flags (N, 3) bool) of qprate.multiarm.beam_log.BeamLog */
    Py_ssize_t k = PyLong_AsSsize_t(args[3]);
    if (k == -1 && PyErr_Occurred()) return NULL;
    double *row;
    npy_bool *frow;
    if (log_row(args[1], k, &row, &frow) != 0) return NULL;
    double *w_s = row + C_WRENCH, *f_mrf = row + C_FMRF, *f_des = row + C_FDES;

    /* the force sources' own state arrays (ForceSource.batch_buffers) */
    PyObject *bufs = args[2];
    if (tuple_of(bufs, 2, "bufs") != 0) return NULL;
    double *reading[2], *contact[2], *desired[2], *state[2];
    static const npy_intp nstate[1] = {S_SIZE};
    for (int i = 0; i < 2; i++) {
        reading[i] = state[i] =
            (double *)out_array(PyTuple_GET_ITEM(bufs, i), NPY_DOUBLE, 1, nstate, NULL, "force source buffer");
        if (reading[i] == NULL) return NULL;
        contact[i] = reading[i] + 6;
        desired[i] = reading[i] + 12;
    }
    double t;
    if (float_arg(args[4], &t, "t") != 0) return NULL;
    long flags = PyLong_AsLong(args[27]);
    if (flags == -1 && PyErr_Occurred()) return NULL;
    for (int f = 0; f < 3; f++) {
        int b = PyObject_IsTrue(args[24 + f]);
        if (b < 0) return NULL;
        if (b) flags |= (f == 0 ? CF_JOINT : f == 1 ? CF_PER_ARM : CF_FMA);
    }
    int joint = (flags & CF_JOINT) != 0;

    /* the shared command: (6,) in joint mode, (2, 6) in separate mode */
    double xs[12];
    In2 v;
    if (joint) {
        if (in_arg(args[5], 6, 0, &v, "xdot (joint mode)") != 0) return NULL;
        for (int j = 0; j < 6; j++) xs[j] = xs[6 + j] = at1(&v, j);
    } else {
        if (in_arg(args[5], 2, 6, &v, "xdot (separate mode)") != 0) return NULL;
        for (int i = 0; i < 2; i++)
            for (int j = 0; j < 6; j++) xs[6 * i + j] = at2(&v, i, j);
    }
    Source src[2];
    if (read_source(args[6], &src[0], "src0") != 0 || read_source(args[7], &src[1], "src1") != 0) return NULL;
    double bias[2][6];
    int noisy = 0;
    for (int i = 0; i < 2; i++) {
        if (in_arg(args[8 + i], 6, 0, &v, "sensor bias") != 0) return NULL;
        for (int j = 0; j < 6; j++) bias[i][j] = at1(&v, j);
        if (in_arg(args[10 + i], 6, 0, &v, "sensor noise_std") != 0) return NULL;
        if (!(flags & (i == 0 ? CF_GIVEN0 : CF_GIVEN1)))
            for (int j = 0; j < 6; j++) noisy |= at1(&v, j) != 0.0;
    }
    double rw[2][9], rm[2][9], rc[2][9];
    int has_crf[2];
    for (int i = 0; i < 2; i++) {
        if (in_arg(args[12 + i], 3, 3, &v, "World_R_Wrist") != 0) return NULL;
        load33(&v, rw[i]);
        if (in_arg(args[14 + i], 3, 3, &v, "World_R_MRF") != 0) return NULL;
        load33(&v, rm[i]);
        has_crf[i] = args[16 + i] != Py_None && args[16 + i] != identity;
        if (has_crf[i]) {
            if (in_arg(args[16 + i], 3, 3, &v, "CRF_R_World") != 0) return NULL;
            load33(&v, rc[i]);
        }
    }
    In2 com, tw;
    o = args[18];
    if (!PyArray_Check(o) || PyArray_TYPE((PyArrayObject *)o) != NPY_DOUBLE || PyArray_NDIM((PyArrayObject *)o) != 3 ||
        PyArray_DIMS((PyArrayObject *)o)[0] != 2 || PyArray_DIMS((PyArrayObject *)o)[1] != 6 ||
        PyArray_DIMS((PyArrayObject *)o)[2] != 6 || !PyArray_ISCARRAY_RO((PyArrayObject *)o) ||
        !PyArray_ISNOTSWAPPED((PyArrayObject *)o)) {
        PyErr_SetString(PyExc_TypeError, "share_map must be a C-contiguous (2, 6, 6) float64 array");
        return NULL;
    }
    const double *share = (const double *)PyArray_DATA((PyArrayObject *)o);
    if (in_arg(args[19], 3, 0, &com, "mrf_com") != 0) return NULL;
    double mass, load_scale;
    if (float_arg(args[20], &mass, "mass") != 0 || float_arg(args[21], &load_scale, "load_scale") != 0) return NULL;
    double twv[6];
    if (get_in(args[22], 6, 0, &tw) == 0) {
        for (int j = 0; j < 6; j++) twv[j] = at1(&tw, j);
    } else { /* anything numpy can add to a (6,) wrench: converted (a new array, outside the usual path) */
        PyArrayObject *c = (PyArrayObject *)PyArray_FROMANY(args[22], NPY_DOUBLE, 0, 1, NPY_ARRAY_CARRAY_RO);
        if (c == NULL) return NULL;
        npy_intp sz = PyArray_SIZE(c);
        if (sz != 1 && sz != 6) {
            Py_DECREF(c);
            PyErr_SetString(PyExc_ValueError, "task_wrench must be 6 numbers (or one)");
            return NULL;
        }
        const double *cd = (const double *)PyArray_DATA(c);
        for (int j = 0; j < 6; j++) twv[j] = cd[sz == 6 ? j : 0];
        Py_DECREF(c);
    }
    /* split: None, or an FmaSplit (its constants: (beta (6,), max_linear, max_angular, capped)), used in
     * joint mode with per-arm FMA on */
    int has_split = args[23] != Py_None && joint && (flags & CF_PER_ARM) && (flags & CF_FMA);
    double beta[6] = {0}, max_lin = 0.0, max_ang = 0.0;
    int capped = 0;
    if (has_split) {
        PyObject *cons = PyObject_GetAttrString(args[23], "constants");
        if (cons == NULL) return NULL;
        int bad = tuple_of(cons, 4, "split.constants") != 0 ||
                  in_arg(PyTuple_GET_ITEM(cons, 0), 6, 0, &v, "split differential") != 0;
        if (!bad) {
            for (int j = 0; j < 6; j++) beta[j] = at1(&v, j);
            bad = float_arg(PyTuple_GET_ITEM(cons, 1), &max_lin, "max_linear") != 0 ||
                  float_arg(PyTuple_GET_ITEM(cons, 2), &max_ang, "max_angular") != 0;
        }
        if (!bad) {
            capped = PyObject_IsTrue(PyTuple_GET_ITEM(cons, 3));
            bad = capped < 0;
        }
        Py_DECREF(cons);
        if (bad) return NULL;
    }
    static const npy_intp two6[2] = {2, 6};
    for (int i = 0; i < 2; i++) { /* the arms' update counts: the key of the contact wrenches */
        long long u = PyLong_AsLongLong(args[28 + i]);
        if (u == -1 && PyErr_Occurred()) return NULL;
        src[i].key[0] = (double)u;
    }
    double *cmd = (double *)out_array(args[30], NPY_DOUBLE, 2, two6, NULL, "command");
    if (cmd == NULL) return NULL;

    /* --- 0. the command is checked before anything is written (check_twists) */
    for (int j = 0; j < 12; j++)
        if (!isfinite(xs[j])) return PyLong_FromLong(CR_BAD_TWIST);
    if (noisy) return PyLong_FromLong(CR_NOISY);

    /* --- 1. the F/T readings (qprate.sim.sensors.ForceTorqueSensor.read: bias - MuJoCo's wrench) and
     * each source's reading (ForceSource.set_wrench: a reading with NaN or inf is dropped) */
    long ret = 0;
    for (int i = 0; i < 2; i++) {
        double *w = w_s + 6 * i;
        if (!(flags & (i == 0 ? CF_GIVEN0 : CF_GIVEN1))) {
            int64_t fa = ip[2 * i], ta = ip[2 * i + 1];
            for (int j = 0; j < 3; j++) w[j] = bias[i][j] - at1(&sd, fa + j);
            for (int j = 0; j < 3; j++) w[3 + j] = bias[i][3 + j] - at1(&sd, ta + j);
        }
        if (all_finite6(w)) {
            memcpy(reading[i], w, 6 * sizeof(double));
            ret |= (i == 0 ? CR_ACCEPTED0 : CR_ACCEPTED1);
        }
        /* --- 2. Eq. 5: contact = X F_S - (X G) (g World_R_Wrist) (ForceSource._last_contact) */
        const Source *s = &src[i];
        double gw[3];
        for (int j = 0; j < 3; j++) /* g World_R_Wrist (a Fortran-ordered view of the kinematics) */
            gw[j] = fma(rw[i][6 + j], s->g[2], fma(rw[i][j], s->g[0], rw[i][3 + j] * s->g[1]));
        const double *r = reading[i];
        double *c = contact[i];
        for (int a = 0; a < 6; a++) {
            const double *xa = s->x + 6 * a, *ga = s->xg + 3 * a;
            c[a] = dot6(xa, r) - dot3_xg(ga, gw);
            f_mrf[6 * i + a] = -c[a]; /* F_MRF,i: the tool's wrench on the environment */
        }
        /* the rest of set_wrench's state, and the key of the kept contact wrench (ForceSource._last_contact) */
        double *st = state[i];
        if (ret & (i == 0 ? CR_ACCEPTED0 : CR_ACCEPTED1)) {
            st[S_READINGS] += 1.0;
            st[S_T_READING] = t;
            st[S_HAS_READING] = 1.0;
            st[S_BAD] = 0.0;
        } else {
            st[S_BAD_SAMPLES] += 1.0;
            st[S_BAD] = 1.0;
        }
        st[S_KEY] = st[S_READINGS];
        for (int j = 0; j < 3; j++) st[S_KEY + 1 + j] = s->key[j];
    }

    /* --- 3. load balancing: F_p = load_scale (weight_wrench) + task, F_DES,i = map_i F_p (joint mode) */
    double fdes[12];
    if (joint) {
        const double *r0 = rm[0];
        /* P_R_World g = g World_R_P, g = (0, 0, -9.81) (qprate.multiarm.load_balance.GRAVITY) */
        double gx = 0.0 * r0[0] + 0.0 * r0[3] + -9.81 * r0[6];
        double gy = 0.0 * r0[1] + 0.0 * r0[4] + -9.81 * r0[7];
        double gz = 0.0 * r0[2] + 0.0 * r0[5] + -9.81 * r0[8];
        double fx = gx * mass, fy = gy * mass, fz = gz * mass;
        double cx = at1(&com, 0), cy = at1(&com, 1), cz = at1(&com, 2);
        double fp[6] = {-fx, -fy, -fz, -(cy * fz - cz * fy), -(cz * fx - cx * fz), -(cx * fy - cy * fx)};
        for (int j = 0; j < 6; j++) {
            fp[j] *= load_scale;
            fp[j] += twv[j];
        }
        for (int i = 0; i < 2; i++)
            for (int a = 0; a < 6; a++) {
                const double *m = share + 36 * i + 6 * a;
                fdes[6 * i + a] = dot6(m, fp);
            }
        for (int j = 0; j < 12; j++)
            if (!isfinite(fdes[j])) return PyLong_FromLong(ret | CR_BAD_DESIRED);
    } else {
        memset(fdes, 0, sizeof fdes);
    }
    for (int i = 0; i < 2; i++) memcpy(desired[i], fdes + 6 * i, 6 * sizeof(double));
    memcpy(f_des, fdes, sizeof fdes);

    /* --- 4. the FMA corrections K_F (F_DES - F_MRF) in MRF axes (RateSource._evaluate: zero when the
     * source is disabled, its reading was bad, or the rate is not finite) */
    int fma = (flags & CF_FMA) != 0;
    double corr[12];
    int valid[2] = {0, 0};
    for (int i = 0; i < 2; i++) {
        double *ci = corr + 6 * i;
        memset(ci, 0, 6 * sizeof(double));
        if (!fma) continue;
        int accepted = (ret & (i == 0 ? CR_ACCEPTED0 : CR_ACCEPTED1)) != 0;
        if (!src[i].enabled || !accepted) continue;
        double rate[6];
        for (int a = 0; a < 6; a++) rate[a] = src[i].gains[a] * (desired[i][a] + contact[i][a]);
        if (!all_finite6(rate)) continue;
        memcpy(ci, rate, sizeof rate);
        valid[i] = 1;
    }
    /* the MRF -> CRF rotation of each arm: CRF_R_World World_R_MRF (rotation_between) */
    double rot[2][9];
    for (int i = 0; i < 2; i++) {
        if (!has_crf[i]) {
            memcpy(rot[i], rm[i], 9 * sizeof(double));
        } else {
            for (int a = 0; a < 3; a++)
                for (int b = 0; b < 3; b++) {
                    const double col[3] = {rm[i][b], rm[i][3 + b], rm[i][6 + b]};
                    rot[i][3 * a + b] = dot3_rot(rc[i] + 3 * a, col);
                }
        }
    }
    int split = has_split;
    if (split) { /* qprate.multiarm.fma_split.FmaSplit.combine, then every arm's part into CRF axes */
        double common[6], out[12];
        for (int j = 0; j < 6; j++) {
            common[j] = corr[j] + corr[6 + j];
            common[j] *= 0.5;
        }
        for (int i = 0; i < 2; i++)
            for (int j = 0; j < 6; j++) out[6 * i + j] = (corr[6 * i + j] - common[j]) * beta[j];
        if (capped) {
            double vx = common[0], vy = common[1], vz = common[2], wx = common[3], wy = common[4], wz = common[5];
            double vn = sqrt(vx * vx + vy * vy + vz * vz), wn = sqrt(wx * wx + wy * wy + wz * wz);
            double s = vn > max_lin ? max_lin / vn : 1.0;
            if (wn > max_ang) {
                double sa = max_ang / wn;
                s = sa < s ? sa : s; /* min(s, sa): s when equal */
            }
            for (int j = 0; j < 6; j++) common[j] *= s;
        }
        for (int i = 0; i < 12; i++) out[i] += common[i % 6];
        for (int i = 0; i < 2; i++)
            for (int h = 0; h < 2; h++) {
                const double *u = out + 6 * i + 3 * h;
                const double *R = rot[i];
                for (int a = 0; a < 3; a++) corr[6 * i + 3 * h + a] = dot3_rot(R + 3 * a, u);
            }
    } else {
        for (int i = 0; i < 2; i++) {
            if (!valid[i]) continue;
            double u[6];
            memcpy(u, corr + 6 * i, sizeof u);
            const double *R = rot[i];
            for (int h = 0; h < 2; h++)
                for (int a = 0; a < 3; a++) corr[6 * i + 3 * h + a] = dot3_rot(R + 3 * a, u + 3 * h);
        }
    }
    /* --- 5. the summing junction: the shared twist plus each arm's correction (or their mean) */
    if (joint && !(flags & CF_PER_ARM)) {
        for (int j = 0; j < 6; j++) cmd[j] = xs[j] + (corr[j] + corr[6 + j]) / 2.0;
    } else {
        for (int j = 0; j < 12; j++) cmd[j] = xs[j] + corr[j];
    }

    /* --- 6. the measurement fields of the log row (qprate.multiarm.beam_log; record_step_oracle of the tests) */
    row[C_TIME] = t;
    double fw[2][3];
    for (int i = 0; i < 2; i++) {
        double r[9];
        load33(&(In2){sxm.base + ip[4 + i] * sxm.s0, 3 * sxm.s1, sxm.s1}, r);
        const double *f = w_s + 6 * i;
        double m = at1(&tmass, i);
        /* m g - World_R_S f, g = (0, 0, -9.81) */
        fw[i][0] = m * 0.0 - (r[0] * f[0] + r[1] * f[1] + r[2] * f[2]);
        fw[i][1] = m * 0.0 - (r[3] * f[0] + r[4] * f[1] + r[5] * f[2]);
        fw[i][2] = m * -9.81 - (r[6] * f[0] + r[7] * f[1] + r[8] * f[2]);
        memcpy(row + C_FWORLD + 3 * i, fw[i], 3 * sizeof(double));
    }
    double b[9];
    load33(&(In2){bxm.base + ip[6] * bxm.s0, 3 * bxm.s1, bxm.s1}, b);
    double f1x = fw[0][0] * b[0] + fw[0][1] * b[3] + fw[0][2] * b[6];
    double f1y = fw[0][0] * b[1] + fw[0][1] * b[4] + fw[0][2] * b[7];
    double f1z = fw[0][0] * b[2] + fw[0][1] * b[5] + fw[0][2] * b[8];
    double f2x = fw[1][0] * b[0] + fw[1][1] * b[3] + fw[1][2] * b[6];
    double f2y = fw[1][0] * b[1] + fw[1][1] * b[4] + fw[1][2] * b[7];
    double f2z = fw[1][0] * b[2] + fw[1][1] * b[5] + fw[1][2] * b[8];
    row[C_INTERNAL] = 0.5 * (f1x - f2x);
    row[C_INTERNAL + 1] = 0.5 * (f1y - f2y);
    row[C_INTERNAL + 2] = 0.5 * (f1z - f2z);
    row[C_SQUEEZE] = 0.5 * (f2x - f1x);
    for (int j = 0; j < 3; j++) row[C_BEAMPOS + j] = at2(&bxp, ip[6], j);
    row[C_LOADSCALE] = load_scale;
    frow[B_JOINT] = (npy_bool)joint;
    frow[B_WELDED] = (npy_bool)(eq_active[ip[7]] && eq_active[ip[8]]);
    return PyLong_FromLong(ret);
}


PyMethodDef qprate_cell_methods[] = {
    {"cell_encoders", (PyCFunction)(void (*)(void))cell_encoders, METH_FASTCALL,
     "cell_encoders(qpos, qadr, resolution, offset, out): quantised encoder readings plus offsets, in place."},
    {"cell_command", (PyCFunction)(void (*)(void))cell_command, METH_FASTCALL,
     "cell_command(offset, out, parts) -> bool: out = concatenate(parts) - offset if all finite."},
    {"cell_fma_step", (PyCFunction)(void (*)(void))cell_fma_step, METH_FASTCALL,
     "cell_fma_step(...) -> int: the beam cell's F/T, FMA, load balancing and summing of one step."},
    {"plant_servo", (PyCFunction)(void (*)(void))plant_servo, METH_FASTCALL,
     "plant_servo(state, t_j): one physics sub-step's PID servo law, torques into MuJoCo's ctrl."},
    {"cell_log_result", (PyCFunction)(void (*)(void))cell_log_result, METH_FASTCALL,
     "cell_log_result(log, k, result, error, errors): the controller-side fields of a log row."},
    {NULL, NULL, 0, NULL},
};
