# The C types of emla_controller_fmu/drs_blf_law.py for its compiled form (Cython
# pure-Python mode: this file augments the .py, which stays plain Python;
# fmu_build/compiled.py builds it).
cimport cython
# SPEED: math.isfinite and math.exp as C calls (as a Python module they are a lookup and a
# call with boxed floats: about 0.9 k instructions per check, docs/benchmarks.md)
from libc cimport math

@cython.locals(lim=double, phi_edge=double)
cdef (double, bint) barrier(double e, double rho, double margin)

cdef double clamp(double u, double lo, double hi)

@cython.final
cdef class DrsBlfLaw:
    # the gains, read once
    cdef readonly bint integral, current_loop
    cdef readonly double margin, eps1, eps2, eps3, eps4, zeta1, zeta2, zeta3, zeta4
    cdef readonly double rho1, rho2, rho3, rho4, a1, a2, a3, a4, g1, g2, g3, g4
    cdef readonly double tau_min, tau_max, u_q_min, u_q_max, u_d_min, u_d_max, k_tau
    cdef readonly double h, ki_2
    # the committed state
    cdef public double th1, th2, th3, th4, tau_i
    cdef public bint vi1, vi2, vi3, vi4
    cdef public long long ev1, ev2, ev3, ev4, total
    # the outputs of the last command
    cdef readonly double e1, e2, e3, e4, phi1, phi2, phi3, phi4
    cdef readonly double u1, tau_ref, i_q_ref, u_q, u_d
    cdef readonly bint sat_t, sat_q, sat_d, held
    # the state they lead to
    cdef readonly double th1n, th2n, th3n, th4n, tau_i_next
    cdef readonly bint vn1, vn2, vn3, vn4
    cdef readonly long long evn1, evn2, evn3, evn4, totaln

    cpdef reset(self, double th1, double th2, double th3, double th4)
    cpdef restore(self, object theta, object e, object phi, object violated, object events,
                  long long total, object saturated, object outs, double tau_i, bint held)
    cdef void _pending_is_committed(self)
    cpdef commit(self)
    cpdef tuple held_outputs(self)

    @cython.locals(m=double, e1=double, e2=double, e3=double, e4=double, phi1=double,
                   phi2=double, phi3=double, phi4=double, viol1=bint, viol2=bint,
                   viol3=bint, viol4=bint, u1=double, u2=double, u3=double, u4=double,
                   tau=double, iq_ref=double, uq=double, ud=double, d=double, band=double,
                   held=bint, tau_i_next=double, th1=double, th2=double, th3=double,
                   th4=double, th3n=double, th4n=double, tau_i=double, r1=bint, r2=bint,
                   r3=bint, r4=bint)
    cpdef tuple command(self, double x_ref, double v_ref, double x, double v, double i_q,
                        double i_d)
