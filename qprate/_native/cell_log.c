/*
 * The controller-side fields of the beam cell's log row (qprate.multiarm.beam_log.record_result),
 * registered in the _kernel module through cell_fma.c's table qprate_cell_methods:
 *
 *   cell_log_result(log, k, result, error, errors)
 *       the controller-side fields of the log row from a CellStepResult (its qdot, divergence,
 *       twist_mismatch, reestimated) and the command's pose error(s) (None: not written);
 *       log = (BeamLog.rows, BeamLog.flags).
 *
 * Wrong types or shapes raise TypeError / ValueError; nothing is allocated.
 */
#include "cell_args.h"

PyObject *cell_log_result(PyObject *mod, PyObject *const *args, Py_ssize_t nargs);

/* ------------------------------------------------------------------ cell_log_result */

static PyObject *s_qdot, *s_divergence, *s_position, *s_angle, *s_twist_mismatch, *s_reestimated;

static int intern_names(void) {
    if (s_qdot != NULL) return 0;
    s_qdot = PyUnicode_InternFromString("qdot");
    s_divergence = PyUnicode_InternFromString("divergence");
    s_position = PyUnicode_InternFromString("position");
    s_angle = PyUnicode_InternFromString("angle");
    s_twist_mismatch = PyUnicode_InternFromString("twist_mismatch");
    s_reestimated = PyUnicode_InternFromString("reestimated");
    return (s_qdot && s_divergence && s_position && s_angle && s_twist_mismatch && s_reestimated) ? 0 : -1;
}

/* A float attribute of o (a new reference is read and released). */
static int float_attr(PyObject *o, PyObject *name, double *x) {
    PyObject *v = PyObject_GetAttr(o, name);
    if (v == NULL) return -1;
    int r = float_arg(v, x, PyUnicode_AsUTF8(name));
    Py_DECREF(v);
    return r;
}

PyObject *cell_log_result(PyObject *mod, PyObject *const *args, Py_ssize_t nargs) {
    (void)mod;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "cell_log_result(log, k, result, error, errors) takes 5 arguments");
        return NULL;
    }
    if (intern_names() != 0) return NULL;
    Py_ssize_t k = PyLong_AsSsize_t(args[1]);
    if (k == -1 && PyErr_Occurred()) return NULL;
    double *row;
    npy_bool *frow;
    if (log_row(args[0], k, &row, &frow) != 0) return NULL;
    PyObject *res = args[2];
    /* result.qdot: two (7,) rates; divergence: None or (position, angle); twist_mismatch; reestimated */
    double q[14], pos = NAN, ang = NAN, tm;
    PyObject *qd = PyObject_GetAttr(res, s_qdot);
    if (qd == NULL) return NULL;
    PyObject *seq = PySequence_Fast(qd, "result.qdot must be a sequence of two rate vectors");
    Py_DECREF(qd);
    if (seq == NULL) return NULL;
    int bad = PySequence_Fast_GET_SIZE(seq) != 2;
    if (bad) PyErr_SetString(PyExc_TypeError, "result.qdot must hold two rate vectors");
    for (int i = 0; i < 2 && !bad; i++) {
        In2 v;
        bad = in_arg(PySequence_Fast_GET_ITEM(seq, i), 7, 0, &v, "result.qdot[i]") != 0;
        for (int j = 0; j < 7 && !bad; j++) q[7 * i + j] = at1(&v, j);
    }
    Py_DECREF(seq);
    if (bad) return NULL;
    PyObject *div = PyObject_GetAttr(res, s_divergence);
    if (div == NULL) return NULL;
    bad = div != Py_None && (float_attr(div, s_position, &pos) != 0 || float_attr(div, s_angle, &ang) != 0);
    Py_DECREF(div);
    if (bad || float_attr(res, s_twist_mismatch, &tm) != 0) return NULL;
    PyObject *ro = PyObject_GetAttr(res, s_reestimated);
    if (ro == NULL) return NULL;
    int re = PyObject_IsTrue(ro);
    Py_DECREF(ro);
    if (re < 0) return NULL;
    In2 e, es;
    int has_e = args[3] != Py_None, has_es = args[4] != Py_None;
    if (has_e && in_arg(args[3], 6, 0, &e, "error") != 0) return NULL;
    if (has_es && in_arg(args[4], 2, 6, &es, "errors") != 0) return NULL;
    memcpy(row + C_QDOT, q, sizeof q);
    row[C_DIV] = pos;
    row[C_DIV + 1] = ang;
    row[C_MISMATCH] = tm;
    frow[B_REESTIMATED] = (npy_bool)re;
    if (has_e)
        for (int j = 0; j < 6; j++) row[C_MRF_ERROR + j] = at1(&e, j);
    if (has_es)
        for (int i = 0; i < 2; i++)
            for (int j = 0; j < 6; j++) row[C_ARM_ERROR + 6 * i + j] = at2(&es, i, j);
    Py_RETURN_NONE;
}
