"""The master's hot loop over the raw FMI function pointers: the source of its compiled form.

``cosim.engine.master.Master._steps`` is the loop's reference, in Python; this file is the same
loop, step for step and call for call, in typed Python that Cython compiles
(pure-Python mode: the C types are in the augmenting ``_hot_loop.pxd`` beside it) into
``cosim.engine._hot_loop_compiled`` (``fmu_build.compiled``, at the first run, into the build
cache).  ``cosim.engine.compiled_loop`` chooses between the two; the recordings are identical
(tests/test_compiled_loop.py).

The file is for the compiled form only: it calls C function pointers (the FMU library's
``fmi2SetReal``, ``fmi2DoStep``, ... that ``cosim.engine.fmi._hot_loop_functions`` resolved)
and reads C arrays, which interpreted Python cannot do.  It is built from the
``_LoopPlan`` that ``Master._loop_plan`` made (value references, buffers, links, handles
as ctypes objects, which it keeps alive) and changes nothing of it but the buffers'
contents, as the Python loop does.  A call that returns Error or Fatal is reported
through ``Master._check`` with the Python loop's message (component, FMI call, time, FMU
log); FMI logging is the FMU's own callback, as in the Python loop.  A pythonfmu FMU's
functions are called holding the GIL (its model runs in this interpreter and takes the
GIL first thing in every call), every other FMU's with the GIL released, as
``ctypes.PyDLL`` and ``ctypes.CDLL`` call them.
"""

# ruff: noqa: F821  (the C names come from _hot_loop.pxd)
from __future__ import annotations

import ctypes

import cython

if not cython.compiled:  # dropped by Cython; for mypy, the C names of _hot_loop.pxd
    from typing import Any

    GetReal: Any
    SetReal: Any
    GetInt: Any
    SetInt: Any
    DoStep: Any
    Read: Any
    Set: Any
    Do: Any
    IntRead: Any
    Exchange: Any
    malloc: Any
    free: Any
    memcpy: Any
    PyErr_CheckSignals: Any

#: rows of the record kept in C before they are appended to the run's row buffer
CHUNK_ROWS = 1024


def _address(value) -> cython.p_void:
    """A C pointer from an address (a Python int; None is NULL)."""
    if value is None:
        return cython.NULL
    return cython.cast(cython.p_void, cython.cast(cython.size_t, value))


def _ptr(obj):
    """The address of a ctypes array, pointer or function, or None."""
    if obj is None:
        return None
    if isinstance(obj, ctypes.Array):
        return ctypes.addressof(obj)
    return ctypes.cast(obj, ctypes.c_void_p).value


def _get_real(r: cython.pointer[Read]) -> cython.int:
    st: cython.int
    if r.nogil:
        with cython.nogil:
            st = r.fn(r.handle, r.vr, r.n, r.out)
    else:
        st = r.fn(r.handle, r.vr, r.n, r.out)
    return st


def _get_int(r: cython.pointer[IntRead]) -> cython.int:
    st: cython.int
    if r.nogil:
        with cython.nogil:
            st = r.fn(r.handle, r.vr, r.n, r.buf)
    else:
        st = r.fn(r.handle, r.vr, r.n, r.buf)
    return st


def _fill_read(r: cython.pointer[Read], read, index: cython.int) -> cython.int:
    p, get_real, hdl, vr, out_ptr, n = read
    r.plan = index
    r.nogil = not p.comp.embeds_python
    r.handle = _address(hdl.value)
    r.fn = cython.cast(GetReal, _address(_ptr(get_real)))
    r.vr = cython.cast(cython.pointer(cython.uint), _address(_ptr(vr)))
    r.n = n.value
    r.out = cython.cast(cython.p_double, _address(_ptr(out_ptr)))
    return 0


def _alloc(n: cython.Py_ssize_t, size: cython.size_t) -> cython.p_void:
    p: cython.p_void = malloc((n if n > 0 else 1) * size)
    if p == cython.NULL:
        raise MemoryError("the compiled loop's tables")
    return p


class CompiledLoop:
    """The hot loop of one run: ``CompiledLoop(master, loop).run(...)`` is
    ``master._steps(loop, ...)``."""

    def __cinit__(self, *args):
        self.inj_col = cython.NULL
        self.inj_values = cython.NULL
        self.reads = cython.NULL
        self.first = cython.NULL
        self.later = cython.NULL
        self.link_j = cython.NULL
        self.link_col = cython.NULL
        self.sc_j = cython.NULL
        self.sc_col = cython.NULL
        self.sc_a = cython.NULL
        self.sc_b = cython.NULL
        self.doers = cython.NULL
        self.post = cython.NULL
        self.ints = cython.NULL
        self.ex = cython.NULL

    def __dealloc__(self):
        free(self.inj_col)
        free(self.inj_values)
        free(self.reads)
        free(self.first)
        free(self.later)
        free(self.link_j)
        free(self.link_col)
        free(self.sc_j)
        free(self.sc_col)
        free(self.sc_a)
        free(self.sc_b)
        free(self.doers)
        free(self.post)
        free(self.ints)
        free(self.ex)

    def __init__(self, master, loop):
        i: cython.int
        plans = list(master.plans)
        index = {id(p): n for n, p in enumerate(plans)}
        self.plans = plans
        self.check = master._check
        self.h = master.h
        self.every = master.record_every
        self.jacobi = loop.jacobi
        self.width = loop.width
        self.vals = cython.cast(cython.p_double, _address(_ptr(loop.vals)))
        self.keep = loop  # every buffer and value reference the pointers point into
        # the injected values of every step
        self.n_inj = len(loop.injected)
        self.inj_col = cython.cast(cython.p_int, _alloc(self.n_inj, cython.sizeof(cython.int)))
        self.inj_values = cython.cast(
            cython.pointer(cython.p_double), _alloc(self.n_inj, cython.sizeof(cython.p_double))
        )
        for i, (col, values) in enumerate(loop.injected):
            self.inj_col[i] = col
            self.inj_values[i] = cython.cast(cython.p_double, _address(values.buffer_info()[0]))
        # the reads after initialization, and after doStep
        self.n_reads = len(loop.reads)
        self.reads = cython.cast(cython.pointer(Read), _alloc(self.n_reads, cython.sizeof(Read)))
        for i, r in enumerate(loop.reads):
            _fill_read(cython.address(self.reads[i]), r, index[id(r.plan)])
        self.n_post = len(loop.post_reads)
        self.post = cython.cast(cython.pointer(Read), _alloc(self.n_post, cython.sizeof(Read)))
        for i, r in enumerate(loop.post_reads):
            _fill_read(cython.address(self.post[i]), r, index[id(r.plan)])
        # the setters of step 0 and of the steps after, their links in shared tables
        n_links = sum(len(s.links) for s in loop.first_setters + loop.setters)
        n_sc = sum(len(s.scaled) for s in loop.first_setters + loop.setters)
        self.link_j = cython.cast(cython.p_int, _alloc(n_links, cython.sizeof(cython.int)))
        self.link_col = cython.cast(cython.p_int, _alloc(n_links, cython.sizeof(cython.int)))
        self.sc_j = cython.cast(cython.p_int, _alloc(n_sc, cython.sizeof(cython.int)))
        self.sc_col = cython.cast(cython.p_int, _alloc(n_sc, cython.sizeof(cython.int)))
        self.sc_a = cython.cast(cython.p_double, _alloc(n_sc, cython.sizeof(cython.double)))
        self.sc_b = cython.cast(cython.p_double, _alloc(n_sc, cython.sizeof(cython.double)))
        self.n_first = len(loop.first_setters)
        self.n_later = len(loop.setters)
        self.first = cython.cast(cython.pointer(Set), _alloc(self.n_first, cython.sizeof(Set)))
        self.later = cython.cast(cython.pointer(Set), _alloc(self.n_later, cython.sizeof(Set)))
        n_link: cython.int = 0
        n_scaled: cython.int = 0
        self._fill_sets(
            self.first, loop.first_setters, cython.address(n_link), cython.address(n_scaled)
        )
        self._fill_sets(self.later, loop.setters, cython.address(n_link), cython.address(n_scaled))
        # doStep
        self.n_do = len(loop.doers)
        self.doers = cython.cast(cython.pointer(Do), _alloc(self.n_do, cython.sizeof(Do)))
        for i, (p, do_step, hdl) in enumerate(loop.doers):
            self.doers[i].plan = index[id(p)]
            self.doers[i].nogil = not p.comp.embeds_python
            self.doers[i].handle = _address(hdl.value)
            self.doers[i].fn = cython.cast(DoStep, _address(_ptr(do_step)))
        # recorded Integer and Boolean outputs
        self.n_ints = len(loop.int_reads)
        self.ints = cython.cast(
            cython.pointer(IntRead), _alloc(self.n_ints, cython.sizeof(IntRead))
        )
        for i, (p, get_int, hdl, vr, c_n, buf, cols) in enumerate(loop.int_reads):
            if [c for _, c in cols] != list(range(cols[0][1], cols[0][1] + len(cols))):
                raise ValueError("the compiled loop takes consecutive integer columns")
            self.ints[i].plan = index[id(p)]
            self.ints[i].nogil = not p.comp.embeds_python
            self.ints[i].handle = _address(hdl.value)
            self.ints[i].fn = cython.cast(GetInt, _address(_ptr(get_int)))
            self.ints[i].vr = cython.cast(cython.pointer(cython.uint), _address(_ptr(vr)))
            self.ints[i].n = c_n.value
            self.ints[i].buf = cython.cast(cython.p_int, _address(_ptr(buf)))
            self.ints[i].col = cols[0][1]
        # Integer/Boolean connections
        self.n_ex = len(loop.discrete)
        self.ex = cython.cast(cython.pointer(Exchange), _alloc(self.n_ex, cython.sizeof(Exchange)))
        self.mappings = [ex.mapping for ex in loop.discrete]
        self.texts = [ex.text for ex in loop.discrete]
        for i, e in enumerate(loop.discrete):
            self.ex[i].src = index[id(e.src)]
            self.ex[i].src_nogil = not e.src.comp.embeds_python
            self.ex[i].src_handle = _address(e.src_handle.value)
            self.ex[i].get = cython.cast(GetInt, _address(_ptr(e.get)))
            self.ex[i].src_vr = cython.cast(cython.pointer(cython.uint), _address(_ptr(e.src_vr)))
            self.ex[i].dst = index[id(e.dst)]
            self.ex[i].dst_nogil = not e.dst.comp.embeds_python
            self.ex[i].dst_handle = _address(e.dst_handle.value)
            self.ex[i].put = cython.cast(SetInt, _address(_ptr(e.put)))
            self.ex[i].dst_vr = cython.cast(cython.pointer(cython.uint), _address(_ptr(e.dst_vr)))
            self.ex[i].buf = cython.cast(cython.p_int, _address(_ptr(e.buf)))
            self.ex[i].boolean = e.boolean
            self.ex[i].mapped = e.mapping is not None

    def _fill_sets(
        self, out: cython.pointer[Set], setters, n_link: cython.p_int, n_scaled: cython.p_int
    ) -> cython.int:
        i: cython.int
        st: cython.pointer[Set]
        index = {id(p): n for n, p in enumerate(self.plans)}
        for i, s in enumerate(setters):
            st = cython.address(out[i])
            st.plan = index[id(s.plan)]
            st.nogil = not s.plan.comp.embeds_python
            st.handle = _address(s.handle.value)
            st.fn = cython.cast(SetReal, _address(_ptr(s.set_real)))
            st.vr = cython.cast(cython.pointer(cython.uint), _address(_ptr(s.vr)))
            st.n = s.n.value
            st.buf = cython.cast(cython.p_double, _address(_ptr(s.buf)))
            st.link0 = n_link[0]
            for j, col in s.links:
                self.link_j[n_link[0]] = j
                self.link_col[n_link[0]] = col
                n_link[0] += 1
            st.link1 = n_link[0]
            st.scaled0 = n_scaled[0]
            for j, col, a, b in s.scaled:
                self.sc_j[n_scaled[0]] = j
                self.sc_col[n_scaled[0]] = col
                self.sc_a[n_scaled[0]] = a
                self.sc_b[n_scaled[0]] = b
                n_scaled[0] += 1
            st.scaled1 = n_scaled[0]
            st.read_back = s.read_back is not None
            if s.read_back is not None:
                _fill_read(cython.address(st.back), s.read_back, st.plan)
        return 0

    def _fail(self, status: int, plan: int, what: str, t: float) -> None:
        self.check(status, self.plans[plan], what, t)

    def _set(self, s: cython.pointer[Set], t: cython.double) -> cython.int:
        m: cython.int
        st: cython.int
        vals: cython.p_double = self.vals
        for m in range(s.link0, s.link1):
            s.buf[self.link_j[m]] = vals[self.link_col[m]]
        for m in range(s.scaled0, s.scaled1):
            s.buf[self.sc_j[m]] = self.sc_a[m] * vals[self.sc_col[m]] + self.sc_b[m]
        if s.nogil:
            with cython.nogil:
                st = s.fn(s.handle, s.vr, s.n, s.buf)
        else:
            st = s.fn(s.handle, s.vr, s.n, s.buf)
        if st > 1:
            self._fail(st, s.plan, "fmi2SetReal", t)
        if s.read_back:  # direct feedthrough: outputs for these inputs
            st = _get_real(cython.address(s.back))
            if st > 1:
                self._fail(st, s.plan, "fmi2GetReal", t)
        return 0

    def _read_integers(self, t: cython.double) -> cython.int:
        """fmi2GetInteger of the recorded Integer outputs into their row columns."""
        i: cython.int
        m: cython.int
        st: cython.int
        r: cython.pointer[IntRead]
        for i in range(self.n_ints):
            r = cython.address(self.ints[i])
            st = _get_int(r)
            if st > 1:
                self._fail(st, r.plan, "fmi2GetInteger", t)
            for m in range(cython.cast(cython.int, r.n)):
                self.vals[r.col + m] = r.buf[m]
        return 0

    def _exchange(self, i: cython.int, t: cython.double) -> cython.int:
        e: cython.pointer[Exchange] = cython.address(self.ex[i])
        st: cython.int
        if e.src_nogil:
            with cython.nogil:
                st = e.get(e.src_handle, e.src_vr, 1, e.buf)
        else:
            st = e.get(e.src_handle, e.src_vr, 1, e.buf)
        if st > 1:
            self._fail(
                st, e.src, f"fmi2Get{'Boolean' if e.boolean else 'Integer'} ({self.texts[i]})", t
            )
        if e.boolean:
            e.buf[0] = 1 if e.buf[0] else 0
        if e.mapped:
            value = e.buf[0]
            e.buf[0] = self.mappings[i].get(value, value)
        if e.dst_nogil:
            with cython.nogil:
                st = e.put(e.dst_handle, e.dst_vr, 1, e.buf)
        else:
            st = e.put(e.dst_handle, e.dst_vr, 1, e.buf)
        if st > 1:
            self._fail(
                st, e.dst, f"fmi2Set{'Boolean' if e.boolean else 'Integer'} ({self.texts[i]})", t
            )
        return 0

    def run(
        self,
        n_steps: cython.longlong,
        rows: bytearray,
        state,
        progress,
        progress_every: cython.longlong,
        sigint: list,
    ) -> None:
        """``Master._steps``: the steps, the rows appended to ``rows``, where the loop was
        in ``state`` (also when it stops by an exception)."""
        i: cython.int
        st: cython.int
        k: cython.longlong = 0
        t: cython.double = 0.0
        h: cython.double = self.h
        width: cython.int = self.width
        every: cython.longlong = self.every
        jacobi: cython.bint = self.jacobi
        vals: cython.p_double = self.vals
        active: cython.pointer[Set] = self.first  # step 0: initial values in component order
        n_active: cython.int = self.n_first
        r: cython.pointer[Read]
        d: cython.pointer[Do]
        row_bytes: cython.size_t = width * cython.sizeof(cython.double)
        chunk_rows: cython.int = CHUNK_ROWS
        chunk: cython.p_double = cython.cast(
            cython.p_double, _alloc(chunk_rows * width, cython.sizeof(cython.double))
        )
        n_chunk: cython.int = 0
        try:
            for i in range(self.n_reads):  # after initialization
                st = _get_real(cython.address(self.reads[i]))
                if st > 1:
                    self._fail(st, self.reads[i].plan, "fmi2GetReal", 0.0)
            for k in range(n_steps):
                t = k * h
                for i in range(self.n_inj):
                    vals[self.inj_col[i]] = self.inj_values[i][k]
                for i in range(self.n_ex):  # Integer/Boolean connections
                    self._exchange(i, t)
                for i in range(n_active):
                    self._set(cython.address(active[i]), t)
                if k % every == 0:
                    vals[0] = t
                    if k == 0 or not jacobi:  # Jacobi: read with the outputs, after doStep
                        self._read_integers(t)
                    memcpy(chunk + n_chunk * width, vals, row_bytes)
                    n_chunk += 1
                    if n_chunk == chunk_rows:
                        rows.extend(cython.cast(cython.p_char, chunk)[: n_chunk * row_bytes])
                        n_chunk = 0
                for i in range(self.n_do):
                    d = cython.address(self.doers[i])
                    if d.nogil:
                        with cython.nogil:
                            st = d.fn(d.handle, t, h, 1)
                    else:
                        st = d.fn(d.handle, t, h, 1)
                    if st > 1:
                        self._fail(st, d.plan, f"fmi2DoStep(t={t:.6f}, h={self.h})", t)
                for i in range(self.n_post):
                    r = cython.address(self.post[i])
                    st = _get_real(r)
                    if st > 1:
                        self._fail(st, r.plan, "fmi2GetReal", t + h)
                if jacobi and self.n_ints and (k + 1) % every == 0:
                    self._read_integers(t + h)
                PyErr_CheckSignals()  # runs Python's SIGINT handler (lifecycle._on_sigint)
                if sigint[0]:  # Ctrl-C arrived during the step
                    raise KeyboardInterrupt
                active = self.later
                n_active = self.n_later
                if progress is not None and (k + 1) % progress_every == 0:
                    progress(k + 1, n_steps)
        finally:  # the rows recorded, and where the loop was
            if n_chunk:
                rows.extend(cython.cast(cython.p_char, chunk)[: n_chunk * row_bytes])
            free(chunk)
            state.k = k
            state.t = t
