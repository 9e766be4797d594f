# The C types of emla_controller_fmu/drs_blf_law.py for its compiled form (Cython
# pure-Python mode: this file augments the .py, which stays plain Python;
# fmu_build/compiled.py builds it).
cimport cython

@cython.locals(lim=double, phi_edge=double)
cdef (double, bint) barrier(double e, double rho, double margin)

cdef double clamp(double u, double lo, double hi)

@cython.final
cdef class DrsBlfLaw:
    cdef readonly bint integral, current_loop
    cdef readonly double margin, eps1, eps2, eps3, eps4, zeta1, zeta2, zeta3, zeta4
    cdef readonly double rho1, rho2, rho3, rho4, a1, a2, a3, a4, g1, g2, g3, g4
    cdef readonly double tau_min, tau_max, u_q_min, u_q_max, u_d_min, u_d_max, k_tau
    cdef readonly double h, ki_2

    @cython.locals(m=double, e1=double, e2=double, e3=double, e4=double, phi1=double,
                   phi2=double, phi3=double, phi4=double, viol1=bint, viol2=bint,
                   viol3=bint, viol4=bint, u1=double, u2=double, u3=double, u4=double,
                   tau=double, iq_ref=double, uq=double, ud=double, d=double, band=double,
                   held=bint, tau_i_next=double, th3n=double, th4n=double)
    cpdef tuple command(self, double x_ref, double v_ref, double x, double v, double i_q,
                        double i_d, double th1, double th2, double th3, double th4,
                        double tau_i)
