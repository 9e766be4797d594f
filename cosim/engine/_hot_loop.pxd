# The C types of cosim/engine/_hot_loop.py for its compiled form (Cython pure-Python mode: this
# file augments the .py; fmu_build/compiled.py builds the two into cosim.engine._hot_loop_compiled).
from cpython.exc cimport PyErr_CheckSignals
from libc.stdlib cimport free, malloc
from libc.string cimport memcpy

# the FMI 2.0 functions of the hot loop (fmi2Functions.h: fmi2Component is void*,
# fmi2ValueReference unsigned int, fmi2Integer and fmi2Boolean int, fmi2Status int)
ctypedef int (*GetReal)(void*, const unsigned int*, size_t, double*) noexcept nogil
ctypedef int (*SetReal)(void*, const unsigned int*, size_t, const double*) noexcept nogil
ctypedef int (*GetInt)(void*, const unsigned int*, size_t, int*) noexcept nogil
ctypedef int (*SetInt)(void*, const unsigned int*, size_t, const int*) noexcept nogil
ctypedef int (*DoStep)(void*, double, double, int) noexcept nogil

# fmi2GetReal of a component's outputs into its slice of the value row
cdef struct Read:
    int plan
    bint nogil
    void* handle
    GetReal fn
    const unsigned int* vr
    size_t n
    double* out

# gather a component's inputs from the row, fmi2SetReal, read back if feedthrough
cdef struct Set:
    int plan
    bint nogil
    void* handle
    SetReal fn
    const unsigned int* vr
    size_t n
    double* buf
    int link0, link1        # its links: link_j[link0:link1], link_col[...]
    int scaled0, scaled1    # its scaled links: sc_j, sc_col, sc_a, sc_b [scaled0:scaled1]
    bint read_back
    Read back

cdef struct Do:
    int plan
    bint nogil
    void* handle
    DoStep fn

# fmi2GetInteger / fmi2GetBoolean of recorded outputs into their row columns
cdef struct IntRead:
    int plan
    bint nogil
    void* handle
    GetInt fn
    const unsigned int* vr
    size_t n
    int* buf
    int col

# an Integer/Boolean connection: fmi2Get* of the source, fmi2Set* of the destination
cdef struct Exchange:
    int src
    bint src_nogil
    void* src_handle
    GetInt get
    const unsigned int* src_vr
    int dst
    bint dst_nogil
    void* dst_handle
    SetInt put
    const unsigned int* dst_vr
    int* buf
    bint boolean
    bint mapped

cdef void* _address(object value) except? NULL
cdef void* _alloc(Py_ssize_t n, size_t size) except NULL
cdef int _fill_read(Read* r, object read, int index) except -1
cdef int _get_real(Read* r) noexcept
cdef int _get_int(IntRead* r) noexcept

cdef class CompiledLoop:
    cdef object plans, check, keep, mappings, texts
    cdef double h
    cdef double* vals
    cdef int width, every
    cdef bint jacobi
    cdef int n_inj, n_reads, n_first, n_later, n_do, n_post, n_ints, n_ex
    cdef int* inj_col
    cdef double** inj_values
    cdef Read* reads
    cdef Set* first
    cdef Set* later
    cdef int* link_j
    cdef int* link_col
    cdef int* sc_j
    cdef int* sc_col
    cdef double* sc_a
    cdef double* sc_b
    cdef Do* doers
    cdef Read* post
    cdef IntRead* ints
    cdef Exchange* ex

    cdef int _fill_sets(self, Set* out, object setters, int* n_link, int* n_scaled) except -1
    cdef int _read_integers(self, double t) except -1
    cdef int _exchange(self, int i, double t) except -1
    cdef int _set(self, Set* s, double t) except -1
