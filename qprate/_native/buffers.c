/*
 * The kernel's buffer helpers (see kernel.h): read-only views of native float64 input arrays
 * (anything else is refused, and the caller converts it with numpy), caller-owned output
 * buffers, and copies of constant vectors.
 */
#include "kernel.h"

#include <stdlib.h>
#include <string.h>

/* A view of obj if it is a float64 array in native byte order, aligned, of the given shape.
 * Anything else (another dtype, a swapped byte order, a misaligned buffer) is refused, and the
 * caller converts it with numpy first. */
int get_in(PyObject *obj, Py_ssize_t rows, Py_ssize_t cols, In2 *out) {
    if (!PyArray_Check(obj)) return -1;
    PyArrayObject *a = (PyArrayObject *)obj;
    if (PyArray_TYPE(a) != NPY_DOUBLE || !PyArray_ISNOTSWAPPED(a) || !PyArray_ISALIGNED(a)) return -1;
    const npy_intp *dims = PyArray_DIMS(a), *st = PyArray_STRIDES(a);
    if (cols == 0) {
        if (PyArray_NDIM(a) != 1 || dims[0] != rows) return -1;
        out->s0 = st[0];
        out->s1 = 0;
    } else {
        if (PyArray_NDIM(a) != 2 || dims[0] != rows || dims[1] != cols) return -1;
        out->s0 = st[0];
        out->s1 = st[1];
    }
    out->base = (const char *)PyArray_DATA(a);
    return 0;
}

/* A writable, C-contiguous buffer of `size` elements of `itemsize` bytes and format `fmt`. */
int get_out(PyObject *obj, Py_ssize_t size, Py_ssize_t itemsize, const char *fmt, Py_buffer *view,
                   const char *name) {
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) != 0) {
        PyErr_Format(PyExc_TypeError, "%s must be a writable C-contiguous buffer", name);
        return -1;
    }
    int ok = view->itemsize == itemsize && view->len == size * itemsize && view->format != NULL &&
             strchr(fmt, view->format[0]) != NULL && view->format[1] == '\0';
    if (!ok) {
        PyBuffer_Release(view);
        PyErr_Format(PyExc_TypeError, "%s must hold %zd native items of format %s", name, size, fmt);
        return -1;
    }
    return 0;
}

int copy_vector(PyObject *obj, int n, double **dst, const char *name) {
    In2 a;
    if (get_in(obj, n, 0, &a) != 0) {
        PyErr_Format(PyExc_ValueError, "%s must be a native float64 vector of length %d", name, n);
        return -1;
    }
    *dst = malloc(sizeof(double) * n);
    if (*dst == NULL) { PyErr_NoMemory(); return -1; }
    for (int i = 0; i < n; i++) (*dst)[i] = at1(&a, i);
    return 0;
}
