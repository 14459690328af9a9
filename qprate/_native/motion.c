/*
 * Compiled per-step code of the control cycle (see kernel.h): functions registered in the
 * _kernel module through the table qprate_motion_methods.
 */
#include "kernel.h"

PyMethodDef qprate_motion_methods[] = {
    {NULL, NULL, 0, NULL},
};
