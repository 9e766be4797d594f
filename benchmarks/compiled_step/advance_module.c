/* advance.c as a CPython extension module on the stable ABI (3.10+), for the study only
 * (benchmarks/study_compiled_step.py): the same step without ctypes' argument conversion.
 *
 *   advance(constants: bytes, switches: bytes, iq, lam, x, v, u_q, u_d, F_L, t0, H, n,
 *           n_max) -> (iq, lam, x, v, n)
 *
 * constants: advance.c's constants as native doubles; switches: its switches as native
 * ints (struct.pack, once per model).
 */
#define Py_LIMITED_API 0x030A0000
#include <Python.h>

#include "advance.c"

static PyObject *py_advance(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double in[7], y[4], t0, H;
    long n, n_max;
    Py_ssize_t i;
    (void)self;
    if (nargs != 13) {
        PyErr_SetString(PyExc_TypeError, "advance() takes 13 arguments");
        return NULL;
    }
    const char *k = PyBytes_AsString(args[0]);
    const char *f = PyBytes_AsString(args[1]);
    if (k == NULL || f == NULL)
        return NULL;
    for (i = 0; i < 7; i++) {
        in[i] = PyFloat_AsDouble(args[2 + i]);
        if (in[i] == -1.0 && PyErr_Occurred())
            return NULL;
    }
    t0 = PyFloat_AsDouble(args[9]);
    H = PyFloat_AsDouble(args[10]);
    n = PyLong_AsLong(args[11]);
    n_max = PyLong_AsLong(args[12]);
    if (PyErr_Occurred())
        return NULL;
    y[0] = in[0];
    y[1] = in[1];
    y[2] = in[2];
    y[3] = in[3];
    n = emla_rigid_advance((const double *)k, (const int *)f, y, in[4], in[5], in[6], t0,
                           H, (int)n, (int)n_max);
    return Py_BuildValue("(ddddl)", y[0], y[1], y[2], y[3], n);
}

static PyMethodDef methods[] = {
    {"advance", (PyCFunction)(void (*)(void))py_advance, METH_FASTCALL,
     "the rigid plant's RK4 step (advance.c)"},
    {NULL, NULL, 0, NULL}
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_advance", NULL, -1, methods,
                                    NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__advance(void) { return PyModule_Create(&module); }
