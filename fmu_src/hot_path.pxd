# The C types of fmu_src/hot_path.py for its compiled form (Cython pure-Python mode: this
# file augments the .py, which stays plain Python; fmu_build/compiled.py builds it).
cimport cython
from libc cimport math

# SPEED: the phases compared on every call as C globals (set once, by the import): as
# module globals, each use was a module attribute lookup in the Limited API
cdef object _PHASE_STEPPING, _PHASE_TERMINATED

@cython.locals(v=double)
cpdef bint all_finite(object values) except -1

cdef class HotPath:
    # the step bookkeeping (fmu_src.base.CoreSlave sets and reads these as attributes)
    cdef public object _core
    cdef public object _phase
    cdef public double _start_time
    cdef public object _t_next
    cdef public long long _n
    cdef public long long _k
    cdef public long long _m
    cdef public double _h
    cdef public object _H
    cdef public long long _in_ver
    cdef public bint _check_inputs
    cdef public bint _publishes
    cdef public object _advance
    # the plans of the last lists written and read (fmu_src.access builds them)
    cdef public object _set_vrs
    cdef public Py_ssize_t _set_n
    cdef public object _set_writer
    cdef public object _get_vrs
    cdef public object _get_reader
    cdef public object _int_vrs
    cdef public object _int_reader

    @cython.locals(n="long long", t0=double, h=double, _i="long long")
    cpdef object do_step(self, object current_time, object step_size)

    cpdef object set_real(self, object vrs, object values)

    cpdef object get_real(self, object vrs)

    cpdef object get_integer(self, object vrs)

