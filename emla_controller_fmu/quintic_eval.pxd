# The C types of emla_controller_fmu/quintic_eval.py for its compiled form (Cython
# pure-Python mode: this file augments the .py, which stays plain Python;
# fmu_build/compiled.py builds it).
cimport cython

@cython.final
cdef class QuinticSegments:
    cdef list times
    cdef tuple segs
    cdef Py_ssize_t n, idx
    cdef double x_first, x_last, v_last, a_last, t_end
    cdef double t0, t1, c0, c1, c2, c3, c4, c5, d2, d3, d4, d5, e3, e4, e5

    @cython.locals(s=tuple)
    cdef void _load(self, Py_ssize_t i) except *

    @cython.locals(times=list, i=Py_ssize_t)
    cpdef Py_ssize_t locate(self, double t) except? -2

    # the reference held by advance (the trajectory FMU's step), read by read
    cdef public double x_held, v_held, a_held

    cpdef tuple evaluate(self, double t)
    @cython.locals(x=double, v=double, a=double)
    cpdef advance(self, double t)
    @cython.locals(j=Py_ssize_t, k=Py_ssize_t)
    cpdef list read(self, object slots)
    @cython.locals(i=Py_ssize_t, tau=double)
    cdef (double, double, double) _at(self, double t) except *
