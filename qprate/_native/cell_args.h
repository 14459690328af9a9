/*
 * Argument helpers shared by the beam cell's compiled per-step files (cell_fma.c, cell_log.c,
 * plant_io.c): views of numpy arrays read in place, the writable outputs, and the row layout of
 * qprate.multiarm.beam_log.BeamLog. Static: each including file gets its own copy.
 */
#ifndef QPRATE_CELL_ARGS_H
#define QPRATE_CELL_ARGS_H

#include "kernel.h"
#include "cycle_args.h" /* in_arg, float_arg, load33: the argument helpers of every cycle file */

#include <math.h>
#include <string.h>

/* ------------------------------------------------------------------ argument helpers */

/* A writable, aligned, C-contiguous native array of type `type` and `ndim` dimensions whose
 * trailing dimensions are dims[1..] (dims[0] < 0: any leading length, returned in *lead). */
static char *out_array(PyObject *obj, int type, int ndim, const npy_intp *dims, npy_intp *lead, const char *name) {
    if (!PyArray_Check(obj)) {
        PyErr_Format(PyExc_TypeError, "%s must be a numpy array", name);
        return NULL;
    }
    PyArrayObject *a = (PyArrayObject *)obj;
    if (PyArray_TYPE(a) != type || !PyArray_ISNOTSWAPPED(a) || !PyArray_ISCARRAY(a) || PyArray_NDIM(a) != ndim) {
        PyErr_Format(PyExc_TypeError, "%s must be a writable C-contiguous native %s array of %d dimensions", name,
                     type == NPY_BOOL ? "bool" : "float64", ndim);
        return NULL;
    }
    const npy_intp *d = PyArray_DIMS(a);
    for (int i = 0; i < ndim; i++) {
        if (dims[i] >= 0 && d[i] != dims[i]) {
            PyErr_Format(PyExc_ValueError, "%s has the wrong shape (dimension %d is %zd, expected %zd)", name, i,
                         (Py_ssize_t)d[i], (Py_ssize_t)dims[i]);
            return NULL;
        }
    }
    if (lead != NULL) *lead = d[0];
    return (char *)PyArray_DATA(a);
}

/* A native float64 1-D array of any length (its length in *n). */
static int in_vector_any(PyObject *obj, In2 *v, Py_ssize_t *n, const char *name) {
    if (!PyArray_Check(obj) || PyArray_NDIM((PyArrayObject *)obj) != 1) {
        PyErr_Format(PyExc_TypeError, "%s must be a 1-D native float64 array", name);
        return -1;
    }
    *n = PyArray_DIMS((PyArrayObject *)obj)[0];
    return in_arg(obj, *n, 0, v, name);
}

static int tuple_of(PyObject *o, Py_ssize_t n, const char *name) {
    if (!PyTuple_Check(o) || PyTuple_GET_SIZE(o) != n) {
        PyErr_Format(PyExc_TypeError, "%s must be a tuple of %zd items", name, n);
        return -1;
    }
    return 0;
}


/* columns of BeamLog.rows (qprate.multiarm.beam_log.COLUMNS) and of BeamLog.flags */
enum {
    C_TIME = 0, C_WRENCH = 1, C_FMRF = 13, C_FDES = 25, C_FWORLD = 37, C_INTERNAL = 43, C_SQUEEZE = 46,
    C_BEAMPOS = 47, C_LOADSCALE = 50, C_QDOT = 51, C_DIV = 65, C_MISMATCH = 67, C_MRF_ERROR = 68, C_ARM_ERROR = 74,
    LOG_WIDTH = 86
};
enum { B_JOINT = 0, B_WELDED, B_REESTIMATED, N_FLAGS };

/* Row k of a log given as (rows (N, LOG_WIDTH) float64, flags (N, N_FLAGS) bool), both C-contiguous. */
static int log_row(PyObject *log, Py_ssize_t k, double **row, npy_bool **frow) {
    if (tuple_of(log, 2, "log") != 0) return -1;
    static const npy_intp rdims[2] = {-1, LOG_WIDTH}, fdims[2] = {-1, N_FLAGS};
    npy_intp n, nf;
    char *r = out_array(PyTuple_GET_ITEM(log, 0), NPY_DOUBLE, 2, rdims, &n, "log rows");
    if (r == NULL) return -1;
    char *f = out_array(PyTuple_GET_ITEM(log, 1), NPY_BOOL, 2, fdims, &nf, "log flags");
    if (f == NULL) return -1;
    if (k < 0 || k >= n || k >= nf) {
        PyErr_Format(PyExc_ValueError, "row %zd is outside the log (%zd rows)", k, (Py_ssize_t)n);
        return -1;
    }
    *row = (double *)r + LOG_WIDTH * k;
    *frow = (npy_bool *)f + N_FLAGS * k;
    return 0;
}

#endif /* QPRATE_CELL_ARGS_H */
