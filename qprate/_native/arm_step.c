/*
 * Compiled per-step code of the arms' kinematics and the cell controller's commit (see kernel.h): functions
 * registered in the _kernel module through the table qprate_arm_methods (added by kernel.c).
 *
 *   arm_update        the Wrist's placement (Pinocchio's updateFramePlacement) and every per-update quantity of an arm: the
 *                     World-axes wrist Jacobian, World_R_MRF, the MRF lever and origin, as new read-only arrays
 *   cell_commit2      a two-arm cell's commit and its result (qprate.multiarm.distributed.CellControllerBase.commit)
 *
 * As motion.c, every function repeats the operations of the code it replaces in the same order (Pinocchio's
 * Eigen products: separate multiply and add; NumPy's 3 x 3 products: OpenBLAS's fused multiply-adds), so
 * that the results agree to the last bit where measured; the oracles, compared to 1e-12, are in
 * tests/test_arm_update.py and tests/test_cell_commit.py.
 */
#include "kernel.h"

#include <math.h>
#include <string.h>

#include "cycle_args.h"
#include "se3_ops.h"

/* ------------------------------------------------------------------ arm_update */

/* A new read-only view of `base` (its reference taken) with the given shape and byte strides from `offset`. */
static PyObject *ro_view(PyObject *base, int nd, npy_intp *dims, npy_intp *strides, npy_intp offset) {
    char *data = (char *)PyArray_DATA((PyArrayObject *)base) + offset;
    PyObject *v = PyArray_New(&PyArray_Type, nd, dims, NPY_DOUBLE, strides, data, 0, NPY_ARRAY_ALIGNED, NULL);
    if (v == NULL) return NULL;
    Py_INCREF(base);
    if (PyArray_SetBaseObject((PyArrayObject *)v, base) < 0) {
        Py_DECREF(v);
        return NULL;
    }
    return v;
}

/* Arm.update_trusted, after Pinocchio's computeJointJacobians: the Wrist's placement (updateFramePlacement) and q_out[:] = q,
 * then every per-update quantity of the arm, as new read-only arrays:
 *   world_jacobian (6, nv): pinocchio.getFrameJacobian(..., LOCAL_WORLD_ALIGNED) of the Wrist, data.J shifted to
 *                  the wrist origin p, v -= p x w (Pinocchio's translateJointJacobian; every joint supports it)
 *   world_R_mrf (3, 3) and mrf_lever (3,): the views [:, :3] and [:, 3] of np.dot(World_R_Wrist, [R | t]) (3, 4)
 *   world_p_mrf (3,): World_p_Wrist + mrf_lever */
static PyObject *arm_update(PyObject *mod, PyObject *const *args, Py_ssize_t nargs) {
    (void)mod;
    if (nargs_is(nargs, 10, "arm_update")) return NULL;
    In2 jr, jp, fr, fp, q, jac, m;
    if (in_arg(args[0], 3, 3, &jr, "joint_rotation") || in_arg(args[1], 3, 0, &jp, "joint_translation") ||
        in_arg(args[2], 3, 3, &fr, "placement_rotation") || in_arg(args[3], 3, 0, &fp, "placement_translation") ||
        in_arg(args[9], 3, 4, &m, "wrist_M_mrf"))
        return NULL;
    npy_intp r0, r1, p0, p1;
    char *ro = out_strided(args[4], 1, &r0, &r1, "rotation_out"), *po = out_strided(args[5], 0, &p0, &p1,
                                                                                      "translation_out");
    if (ro == NULL || po == NULL) return NULL;
    if (!PyArray_Check(args[6]) || PyArray_NDIM((PyArrayObject *)args[6]) != 1) {
        PyErr_SetString(PyExc_TypeError, "q must be a native float64 (nq,) array");
        return NULL;
    }
    npy_intp nq = PyArray_DIMS((PyArrayObject *)args[6])[0];
    if (in_arg(args[6], nq, 0, &q, "q")) return NULL;
    double *qo = out_arg(args[7], nq, "q_out");
    if (qo == NULL) return NULL;
    if (PyArray_NDIM((PyArrayObject *)args[7]) != 1) {
        PyErr_SetString(PyExc_TypeError, "q_out must be a 1-D array");
        return NULL;
    }
    if (!PyArray_Check(args[8]) || PyArray_NDIM((PyArrayObject *)args[8]) != 2 ||
        PyArray_DIMS((PyArrayObject *)args[8])[0] != 6 || PyArray_DIMS((PyArrayObject *)args[8])[1] < 1) {
        PyErr_SetString(PyExc_TypeError, "joint_jacobians must be a native float64 (6, nv) array (Pinocchio's data.J)");
        return NULL;
    }
    npy_intp nv = PyArray_DIMS((PyArrayObject *)args[8])[1];
    if (in_arg(args[8], 6, nv, &jac, "joint_jacobians")) return NULL;
    /* the inputs are all read; now the outputs */
    double a[9], b[9], pa[3], pb[3], r[9], p[3];
    load33(&jr, a);
    load3(&jp, pa);
    load33(&fr, b);
    load3(&fp, pb);
    se3_mul(a, pa, b, pb, r, p);
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++) *(double *)(ro + i * r0 + j * r1) = r[3 * i + j];
        *(double *)(po + i * p0) = p[i];
    }
    for (npy_intp i = 0; i < nq; i++) qo[i] = at1(&q, i);
    npy_intp jd[2] = {6, nv}, md[2] = {3, 4}, pd[1] = {3};
    PyObject *jo = PyArray_SimpleNew(2, jd, NPY_DOUBLE), *both = PyArray_SimpleNew(2, md, NPY_DOUBLE);
    PyObject *pm = PyArray_SimpleNew(1, pd, NPY_DOUBLE);
    PyObject *rm = NULL, *lever = NULL, *out = NULL;
    if (jo == NULL || both == NULL || pm == NULL) goto done;
    double *jw = (double *)PyArray_DATA((PyArrayObject *)jo);
    for (npy_intp j = 0; j < nv; j++) {
        double c[6];
        for (int i = 0; i < 6; i++) c[i] = at2(&jac, i, j);
        jw[j] = c[0] - (p[1] * c[5] - p[2] * c[4]);
        jw[nv + j] = c[1] - (p[2] * c[3] - p[0] * c[5]);
        jw[2 * nv + j] = c[2] - (p[0] * c[4] - p[1] * c[3]);
        for (int i = 3; i < 6; i++) jw[i * nv + j] = c[i];
    }
    double *mb = (double *)PyArray_DATA((PyArrayObject *)both), *pmd = (double *)PyArray_DATA((PyArrayObject *)pm);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 4; j++)
            mb[4 * i + j] = np_dot3(r[3 * i], at2(&m, 0, j), r[3 * i + 1], at2(&m, 1, j), r[3 * i + 2], at2(&m, 2, j));
    for (int i = 0; i < 3; i++) pmd[i] = p[i] + mb[4 * i + 3];
    PyArray_CLEARFLAGS((PyArrayObject *)jo, NPY_ARRAY_WRITEABLE);
    PyArray_CLEARFLAGS((PyArrayObject *)both, NPY_ARRAY_WRITEABLE);
    PyArray_CLEARFLAGS((PyArrayObject *)pm, NPY_ARRAY_WRITEABLE);
    npy_intp rd[2] = {3, 3}, rs[2] = {4 * sizeof(double), sizeof(double)}, ld[1] = {3}, ls[1] = {4 * sizeof(double)};
    rm = ro_view(both, 2, rd, rs, 0);
    lever = rm == NULL ? NULL : ro_view(both, 1, ld, ls, 3 * sizeof(double));
    if (lever != NULL) out = PyTuple_Pack(4, jo, rm, lever, pm);
done:
    Py_XDECREF(jo);
    Py_XDECREF(both);
    Py_XDECREF(pm);
    Py_XDECREF(rm);
    Py_XDECREF(lever);
    return out;
}


/* ------------------------------------------------------------------ cell_commit2 */

static PyObject *s_integrate, *s_q_cmd, *s_qdot_n, *s_snaps, *s_results, *s_solutions, *s_method, *s_divergence,
    *s_twist_mismatch, *s_failure, *s_reestimated, *s_position, *s_angle;

static int commit_names(void) {
    if (s_integrate != NULL) return 0;
    s_integrate = PyUnicode_InternFromString("integrate");
    s_q_cmd = PyUnicode_InternFromString("q_cmd");
    s_qdot_n = PyUnicode_InternFromString("qdot");
    s_snaps = PyUnicode_InternFromString("_snaps");
    s_results = PyUnicode_InternFromString("_results");
    s_solutions = PyUnicode_InternFromString("solutions");
    s_method = PyUnicode_InternFromString("method");
    s_divergence = PyUnicode_InternFromString("divergence");
    s_twist_mismatch = PyUnicode_InternFromString("twist_mismatch");
    s_failure = PyUnicode_InternFromString("failure");
    s_reestimated = PyUnicode_InternFromString("reestimated");
    s_position = PyUnicode_InternFromString("position");
    s_angle = PyUnicode_InternFromString("angle");
    if (!(s_integrate && s_q_cmd && s_qdot_n && s_snaps && s_results && s_solutions && s_method && s_divergence &&
          s_twist_mismatch && s_failure && s_reestimated && s_position && s_angle)) {
        Py_CLEAR(s_integrate);
        return -1;
    }
    return 0;
}

/* A new instance of the class `cls` (object.__new__, no __init__) with the attributes names[k] = values[k], set
 * as object.__setattr__ sets them (slots or __dict__; a frozen dataclass's own __init__ does the same). */
static PyObject *instance(PyObject *cls, int n, PyObject *const *names, PyObject *const *values) {
    PyTypeObject *t = (PyTypeObject *)cls;
    PyObject *empty = PyTuple_New(0);
    if (empty == NULL) return NULL;
    PyObject *o = t->tp_new(t, empty, NULL);
    Py_DECREF(empty);
    if (o == NULL) return NULL;
    for (int k = 0; k < n; k++)
        if (PyObject_GenericSetAttr(o, names[k], values[k]) < 0) {
            Py_DECREF(o);
            return NULL;
        }
    return o;
}

/* One arm's (world_jacobian, world_R_mrf, mrf_lever, world_p_mrf) of Arm.update_values, its committed rates. */
typedef struct {
    PyObject *jac;
    In2 r, lever, p;
} ArmValues;

static int arm_values(PyObject *o, ArmValues *v, npy_intp nv, const char *name) {
    if (!PyTuple_Check(o) || PyTuple_GET_SIZE(o) != 4) {
        PyErr_Format(PyExc_TypeError, "%s must be a tuple (world_jacobian, world_R_mrf, mrf_lever, world_p_mrf)", name);
        return -1;
    }
    In2 j;
    v->jac = PyTuple_GET_ITEM(o, 0);
    if (in_arg(v->jac, 6, nv, &j, "world_jacobian") || in_arg(PyTuple_GET_ITEM(o, 1), 3, 3, &v->r, "world_R_mrf") ||
        in_arg(PyTuple_GET_ITEM(o, 2), 3, 0, &v->lever, "mrf_lever") ||
        in_arg(PyTuple_GET_ITEM(o, 3), 3, 0, &v->p, "world_p_mrf"))
        return -1;
    return 0;
}

/* J qdot as numpy's np.dot computes it (the same call: PyArray_MatrixProduct2), into w (6,) */
static int wrist_twist(PyObject *jac, PyObject *qd, double *w) {
    PyObject *t = PyArray_MatrixProduct2(jac, qd, NULL);
    if (t == NULL) return -1;
    for (int i = 0; i < 6; i++) w[i] = ((double *)PyArray_DATA((PyArrayObject *)t))[i];
    Py_DECREF(t);
    return 0;
}

static PyObject *cell_commit2(PyObject *mod, PyObject *const *args, Py_ssize_t nargs) {
    (void)mod;
    if (nargs_is(nargs, 22, "cell_commit2")) return NULL;
    if (commit_names() < 0) return NULL;
    PyObject *kernel = args[0], *q = args[1], *qdot = args[3], *state_o = args[4];
    double dt, thr, st, tol_p, tol_a;
    if (float_arg(args[2], &dt, "dt") || float_arg(args[7], &thr, "threshold") ||
        float_arg(args[8], &st, "solve_time") || float_arg(args[20], &tol_p, "position_tolerance") ||
        float_arg(args[21], &tol_a, "angle_tolerance"))
        return NULL;
    npy_intp n = batch_sizes(args[1], args[3], state_o);
    if (n < 0) return NULL;
    Py_ssize_t n0 = PyLong_AsSsize_t(args[5]);
    if (n0 == -1 && PyErr_Occurred()) return NULL;
    if (n0 < 1 || n0 >= n) {
        PyErr_Format(PyExc_ValueError, "n0 must be in [1, %zd]; got %zd", (Py_ssize_t)n - 1, n0);
        return NULL;
    }
    PyObject *layout = args[6], *base0 = args[9], *base1 = args[10], *vals0 = args[12], *vals1 = args[13];
    unsigned long long bits = PyLong_AsUnsignedLongLong(args[11]);
    if (bits == (unsigned long long)-1 && PyErr_Occurred()) return NULL;
    ArmValues va, vb;
    if (arm_values(vals0, &va, n0, "values[0]") || arm_values(vals1, &vb, n - n0, "values[1]")) return NULL;
    PyObject *const *types = args + 14; /* StepBatch, StepSolutions, CellStepResult, Divergence */
    for (int k = 0; k < 4; k++)
        if (!PyType_Check(types[k])) {
            PyErr_SetString(PyExc_TypeError, "types must be (StepBatch, StepSolutions, CellStepResult, Divergence)");
            return NULL;
        }
    if (!PyTuple_Check(layout)) {
        PyErr_SetString(PyExc_TypeError, "layout must be the engine's layout tuple");
        return NULL;
    }
    if (!PyUnicode_Check(args[18]) || !PyUnicode_Check(args[19])) {
        PyErr_SetString(PyExc_TypeError, "method and failure must be strings");
        return NULL;
    }
    /* the commit: the kernel's integration of the solved rates (as CompiledEngine.commit_batch) */
    PyObject *iargs[3] = {kernel, q, args[2]};
    PyObject *code = PyObject_VectorcallMethod(s_integrate, iargs, 3 | PY_VECTORCALL_ARGUMENTS_OFFSET, NULL);
    if (code == NULL) return NULL;
    long c = PyLong_AsLong(code);
    Py_DECREF(code);
    if (c == -1 && PyErr_Occurred()) return NULL;
    if (c != 0) Py_RETURN_NONE; /* refused: nothing written, the caller takes the general path */
    PyObject *state = NULL, *qc = NULL, *qdc = NULL, *views[4] = {NULL, NULL, NULL, NULL}, *qs = NULL, *qds = NULL;
    PyObject *snap0 = NULL, *snap1 = NULL, *snaps = NULL, *batch = NULL, *sols = NULL, *div = NULL, *res = NULL;
    PyObject *out = NULL, *posf = NULL, *angf = NULL, *misf = NULL;
    state = PyBytes_FromStringAndSize(PyArray_DATA((PyArrayObject *)state_o), PyArray_NBYTES((PyArrayObject *)state_o));
    qc = copy_of(q, n);
    qdc = copy_of(qdot, n);
    if (state == NULL || qc == NULL || qdc == NULL) goto done;
    views[0] = view_of(qc, 0, n0);
    views[1] = view_of(qc, n0, n - n0);
    views[2] = view_of(qdc, 0, n0);
    views[3] = view_of(qdc, n0, n - n0);
    if (!views[0] || !views[1] || !views[2] || !views[3]) goto done;
    qs = PyTuple_Pack(2, views[0], views[1]);
    qds = PyTuple_Pack(2, views[2], views[3]);
    if (qs == NULL || qds == NULL) goto done;
    int d0 = base0 == Py_None && (bits & 1), d1 = base1 == Py_None && (bits & 2);
    snap0 = Py_BuildValue("(OOinnOdOOd)", state, layout, 0, (Py_ssize_t)0, n0, d0 ? Py_True : Py_False, thr, base0,
                          Py_None, st);
    snap1 = Py_BuildValue("(OOinnOdOOd)", state, layout, 1, n0, (Py_ssize_t)n, d1 ? Py_True : Py_False, thr, base1,
                          Py_None, st);
    if (snap0 == NULL || snap1 == NULL) goto done;
    snaps = PyTuple_Pack(2, snap0, snap1);
    if (snaps == NULL) goto done;
    {
        PyObject *names[4] = {s_q_cmd, s_qdot_n, s_snaps, s_results}, *values[4] = {qs, qds, snaps, Py_None};
        if ((batch = instance(types[0], 4, names, values)) == NULL) goto done;
    }
    {
        PyObject *names[1] = {s_results}, *values[1] = {batch};
        if ((sols = instance(types[1], 1, names, values)) == NULL) goto done;
    }
    /* divergence2 of the MRF poses of this update and the twist mismatch of the committed rates (step_metrics2) */
    double fro = 0.0;
    for (int i = 0; i < 3; i++) {
        double dx = at2(&va.r, i, 0) - at2(&vb.r, i, 0), dy = at2(&va.r, i, 1) - at2(&vb.r, i, 1),
               dz = at2(&va.r, i, 2) - at2(&vb.r, i, 2);
        fro += dx * dx + dy * dy + dz * dz;
    }
    double dx = at1(&va.p, 0) - at1(&vb.p, 0), dy = at1(&va.p, 1) - at1(&vb.p, 1), dz = at1(&va.p, 2) - at1(&vb.p, 2);
    double pos = sqrt(dx * dx + dy * dy + dz * dz);
    double qf = sqrt(fro) / (2.0 * sqrt(2.0));
    double ang = 2.0 * asin(isnan(qf) ? qf : fmin(qf, 1.0));
    double wa[6], wb[6], ma[6], mb[6];
    if (wrist_twist(va.jac, views[2], wa) || wrist_twist(vb.jac, views[3], wb)) goto done;
    mrf_twist(wa, &va.lever, ma);
    mrf_twist(wb, &vb.lever, mb);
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
    posf = PyFloat_FromDouble(pos);
    angf = PyFloat_FromDouble(ang);
    misf = PyFloat_FromDouble(worst);
    if (posf == NULL || angf == NULL || misf == NULL) goto done;
    {
        PyObject *names[2] = {s_position, s_angle}, *values[2] = {posf, angf};
        if ((div = instance(types[3], 2, names, values)) == NULL) goto done;
    }
    {
        PyObject *names[8] = {s_q_cmd, s_qdot_n, s_solutions, s_method, s_divergence, s_twist_mismatch, s_failure,
                              s_reestimated};
        PyObject *values[8] = {qs, qds, sols, args[18], div, misf, args[19], Py_False};
        if ((res = instance(types[2], 8, names, values)) == NULL) goto done;
    }
    /* Divergence.exceeds(position_tolerance, angle_tolerance) */
    out = Py_BuildValue("(OO)", res, (pos > tol_p || ang > tol_a) ? Py_True : Py_False);
done:
    Py_XDECREF(state);
    Py_XDECREF(qc);
    Py_XDECREF(qdc);
    for (int k = 0; k < 4; k++) Py_XDECREF(views[k]);
    Py_XDECREF(qs);
    Py_XDECREF(qds);
    Py_XDECREF(snap0);
    Py_XDECREF(snap1);
    Py_XDECREF(snaps);
    Py_XDECREF(batch);
    Py_XDECREF(sols);
    Py_XDECREF(div);
    Py_XDECREF(res);
    Py_XDECREF(posf);
    Py_XDECREF(angf);
    Py_XDECREF(misf);
    return out;
}


PyMethodDef qprate_arm_methods[] = {
    {"arm_update", (PyCFunction)(void (*)(void))arm_update, METH_FASTCALL,
     "arm_update(R_joint, p_joint, R_placement, p_placement, R_out, p_out, q, q_out, J, M) -> (world_jacobian, "
     "world_R_mrf, mrf_lever, world_p_mrf): after Pinocchio's computeJointJacobians, the Wrist's placement, then its "
     "LOCAL_WORLD_ALIGNED Jacobian from the joints' "
     "spatial Jacobian J (6, nv) and np.dot(World_R_Wrist, M) (M = [Wrist_R_MRF | Wrist_p_MRF] (3, 4)), new read-only "
     "arrays."},
    {"cell_commit2", (PyCFunction)(void (*)(void))cell_commit2, METH_FASTCALL,
     "cell_commit2(kernel, q, dt, qdot, state, n0, layout, threshold, solve_time, base0, base1, deferred_bits, "
     "values0, values1, StepBatch, StepSolutions, CellStepResult, Divergence, method, failure, position_tol, "
     "angle_tol) -> (result, exceeds) or None: a two-arm joint-mode commit (the kernel's integration, the batch's "
     "copies, divergence and twist mismatch, the CellStepResult) in one call; None when integrate refused q."},
    {NULL, NULL, 0, NULL},
};
