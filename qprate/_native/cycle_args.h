/*
 * The argument helpers and small shared pieces of the control cycle's compiled functions (motion.c, arm_step.c):
 * views of numpy arguments with TypeErrors naming them, writable outputs of any strides, new copies and views.
 */
#ifndef QPRATE_CYCLE_ARGS_H
#define QPRATE_CYCLE_ARGS_H

#include "kernel.h"

#include <string.h>

/* ------------------------------------------------------------------ argument helpers */

/* A read-only native float64 view of shape (rows,) or (rows, cols), or a TypeError naming it. */
static int in_arg(PyObject *o, Py_ssize_t rows, Py_ssize_t cols, In2 *v, const char *name) {
    if (get_in(o, rows, cols, v) == 0) return 0;
    if (cols)
        PyErr_Format(PyExc_TypeError, "%s must be a native float64 array of shape (%zd, %zd)", name, rows, cols);
    else
        PyErr_Format(PyExc_TypeError, "%s must be a native float64 array of shape (%zd,)", name, rows);
    return -1;
}

/* A writable C-contiguous native float64 1-D array of n entries, or a TypeError naming it. */
static double *out_arg(PyObject *o, Py_ssize_t n, const char *name) {
    if (PyArray_Check(o)) {
        PyArrayObject *a = (PyArrayObject *)o;
        if (PyArray_TYPE(a) == NPY_DOUBLE && PyArray_ISNOTSWAPPED(a) && PyArray_ISCARRAY(a) &&
            PyArray_SIZE(a) == n && PyArray_NDIM(a) >= 1)
            return (double *)PyArray_DATA(a);
    }
    PyErr_Format(PyExc_TypeError, "%s must be a writable C-contiguous native float64 array of %zd entries", name, n);
    return NULL;
}

static int float_arg(PyObject *o, double *x, const char *name) {
    *x = PyFloat_AsDouble(o);
    if (*x == -1.0 && PyErr_Occurred()) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "%s must be a real number", name);
        return -1;
    }
    return 0;
}

static int nargs_is(Py_ssize_t nargs, Py_ssize_t want, const char *fn) {
    if (nargs == want) return 0;
    PyErr_Format(PyExc_TypeError, "%s takes %zd arguments (%zd given)", fn, want, nargs);
    return -1;
}

/* m[3 i + j] = M(i, j) (row-major 3 x 3) from a view */
static void load33(const In2 *a, double *m) {
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) m[3 * i + j] = at2(a, i, j);
}

static void load3(const In2 *a, double *v) {
    for (int i = 0; i < 3; i++) v[i] = at1(a, i);
}


/* Arm.mrf_twist_values from the wrist twist w and the lever r: v + w x r, w (the same float operations) */
static void mrf_twist(const double *w, const In2 *r, double *out) {
    double rx = at1(r, 0), ry = at1(r, 1), rz = at1(r, 2);
    out[0] = w[0] + (w[4] * rz - w[5] * ry);
    out[1] = w[1] + (w[5] * rx - w[3] * rz);
    out[2] = w[2] + (w[3] * ry - w[4] * rx);
    for (int i = 3; i < 6; i++) out[i] = w[i];
}

/* A writable float64 (3, 3) or (3,) array (any strides: Pinocchio's column-major views), or a TypeError. */
static char *out_strided(PyObject *o, int rows33, npy_intp *s0, npy_intp *s1, const char *name) {
    if (PyArray_Check(o)) {
        PyArrayObject *a = (PyArrayObject *)o;
        int nd = rows33 ? 2 : 1;
        if (PyArray_TYPE(a) == NPY_DOUBLE && PyArray_ISNOTSWAPPED(a) && PyArray_ISALIGNED(a) &&
            PyArray_ISWRITEABLE(a) && PyArray_NDIM(a) == nd && PyArray_DIMS(a)[0] == 3 &&
            (nd == 1 || PyArray_DIMS(a)[1] == 3)) {
            *s0 = PyArray_STRIDES(a)[0];
            *s1 = nd == 2 ? PyArray_STRIDES(a)[1] : 0;
            return (char *)PyArray_DATA(a);
        }
    }
    PyErr_Format(PyExc_TypeError, "%s must be a writable native float64 array of shape %s", name,
                 rows33 ? "(3, 3)" : "(3,)");
    return NULL;
}

/* A writable 1-D float64 view of `len` entries of `base` from `start` (base's reference taken). */
static PyObject *view_of(PyObject *base, npy_intp start, npy_intp len) {
    npy_intp dims[1] = {len};
    double *data = (double *)PyArray_DATA((PyArrayObject *)base) + start;
    PyObject *v = PyArray_New(&PyArray_Type, 1, dims, NPY_DOUBLE, NULL, data, 0, NPY_ARRAY_CARRAY, NULL);
    if (v == NULL) return NULL;
    Py_INCREF(base);
    if (PyArray_SetBaseObject((PyArrayObject *)v, base) < 0) {
        Py_DECREF(v);
        return NULL;
    }
    return v;
}

/* A new float64 copy of a C-contiguous (n,) array. */
static PyObject *copy_of(PyObject *o, npy_intp n) {
    npy_intp dims[1] = {n};
    PyObject *c = PyArray_SimpleNew(1, dims, NPY_DOUBLE);
    if (c != NULL) memcpy(PyArray_DATA((PyArrayObject *)c), PyArray_DATA((PyArrayObject *)o), sizeof(double) * n);
    return c;
}

/* The common size n of a step's committed configurations q and rates qdot (C-contiguous native float64
 * (n,) arrays) and a check of its report buffer `state` (a C-contiguous array), or -1 with a TypeError. */
static npy_intp batch_sizes(PyObject *q, PyObject *qdot, PyObject *state) {
    npy_intp n = -1;
    for (int k = 0; k < 2; k++) {
        PyObject *o = k ? qdot : q;
        if (!PyArray_Check(o) || PyArray_TYPE((PyArrayObject *)o) != NPY_DOUBLE ||
            !PyArray_ISNOTSWAPPED((PyArrayObject *)o) || !PyArray_IS_C_CONTIGUOUS((PyArrayObject *)o) ||
            !PyArray_ISALIGNED((PyArrayObject *)o) || PyArray_NDIM((PyArrayObject *)o) != 1 ||
            (k == 1 && PyArray_DIMS((PyArrayObject *)o)[0] != n)) {
            PyErr_Format(PyExc_TypeError, "%s must be a C-contiguous native float64 (n,) array%s",
                         k ? "qdot" : "q", k ? " of the size of q" : "");
            return -1;
        }
        n = PyArray_DIMS((PyArrayObject *)o)[0];
    }
    if (!PyArray_Check(state) || !PyArray_IS_C_CONTIGUOUS((PyArrayObject *)state)) {
        PyErr_SetString(PyExc_TypeError, "state must be a C-contiguous numpy array");
        return -1;
    }
    return n;
}

#endif
