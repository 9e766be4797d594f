# The C types of plant_model/fast.py for its compiled form (Cython pure-Python mode:
# this file augments the .py, which stays plain Python; fmu_build/compiled.py builds it).
cimport cython
from libc cimport math

# SPEED: the sub-step rule's counts as C ints (they were Python ints): 1.2 k of the 54.9 k
# instructions of a torque-interface plant step (callgrind, docs/benchmarks.md)
@cython.locals(k=int)
cdef int _count(double f, int cap)

@cython.locals(k=int)
cpdef int flux_ripple_substeps(double v, double phase_rate, int n_min, int n_cap)

@cython.final
cdef class Flux:
    cdef readonly bint harmonics
    cdef readonly double psi, pc6, h0, h1, h2, g1, g2

    cpdef (double, double) at(self, double x_m)

@cython.final
cdef class RigidStep:
    cdef readonly Flux flux
    cdef readonly bint supply_on, stiction, env_spring, rule
    cdef readonly double psi, L_d, L_q, R, pc, k15p
    cdef readonly double a_dc, w_dc, u_max, U_dt, i0sq, inv_vs, c, c_a, c_b
    cdef readonly double Fc_c, dF_c, m_inv_vst2, Bv, v_stick, Fs_c, Jk, k_env, I_eq
    cdef readonly double zone, inv_step, inv_min, inv_hl

    cdef double supply(self, double t)
    cdef (double, double, double) rates(self, double s, double psi_t, double psi_hp,
                                        double iq, double lam, double x, double v,
                                        double u_q, double u_d, double F_L)
    @cython.locals(k=int, k_max=int, k2=int)
    cdef int substeps(self, double iq, double lam, double diq, double dlam, double H,
                      int n, int n_max)
    cpdef tuple advance(self, double iq, double lam, double x, double v, double u_q,
                        double u_d, double F_L, double t0, double H, int n, int n_max)
    @cython.locals(j=int)
    cdef (double, double, double, double, int) _advance(
        self, double iq, double lam, double x, double v, double u_q, double u_d,
        double F_L, double t0, double H, int n, int n_max, double psi_t, double psi_hp)

cpdef double air_gap_torque(double k15p, double L_q, double iq, double lam, double i_d,
                            double psi_hp)

@cython.locals(f=double)
cpdef double quantize(double x, double q, double kmax)

cdef int NOISE_CAPACITY

cdef class Normals

@cython.final
cdef class NormalStream:
    cdef public object fill
    cdef public Normals gen
    cdef readonly int block
    cdef double buf[256]  # NOISE_CAPACITY
    cdef readonly int n
    cdef public int pos

    @cython.locals(i=int, m=int, j=int, need=int)
    cpdef int reserve(self, int k) except -1
    @cython.locals(i=int, j=int)
    cpdef tuple take(self, int k)
    @cython.locals(j=int)
    cpdef tuple unread(self)
    @cython.locals(j=int)
    cpdef load(self, object values)

@cython.final
cdef class Sensors:
    cdef readonly double c, k15p, L_q, x_sig, v_sig, i_sig, q, kmax
    cdef readonly bint noisy, quantized
    cdef public NormalStream stream

    cpdef tuple read(self, double x, double vm, double iq, double id_, double lam,
                     double psi_hp)
    @cython.locals(i=int, s=NormalStream, omega=double, tau=double, z_x=double,
                   z_v=double, z_q=double, z_d=double)
    cdef (double, double, double, double, double, double) _read(
        self, double x, double vm, double iq, double id_, double lam, double psi_hp)

@cython.final
cdef class Inverter:
    cdef readonly double u_cmd_max, sigma
    cdef public NormalStream stream

    cpdef tuple noise(self)
    @cython.locals(i=int, s=NormalStream, sig=double, z_q=double, z_d=double)
    cdef (double, double) _noise(self)
    cpdef tuple apply(self, double u_q, double u_d)
    @cython.locals(um=double, aq=double, ad=double, k=double, n_q=double, n_d=double)
    cdef (double, double) _apply(self, double u_q, double u_d)

cdef int N_HELD

# SPEED: the rigid plant's state and outputs as C fields of its step, read and stepped by
# the plant FMU without a Python object between them (docs/benchmarks.md, "The rigid
# plant's state in its typed step")
cdef class HeldState:
    cdef public double s_iq, s_id, s_x, s_v, dt
    cdef public long long n
    cdef public int substeps, limited
    cdef double out[11]  # N_HELD

    cdef void _init_held(self, double dt)
    @cython.locals(j=Py_ssize_t, k=Py_ssize_t)
    cpdef list read(self, object slots)
    cpdef double output(self, int k) except? -1.0
    @cython.locals(j=int)
    cpdef tuple outputs(self)
    @cython.locals(j=int)
    cpdef load(self, object y, long long n, object outputs, int substeps, int limited)
    cpdef tuple state(self)
    cdef bint _finite(self)

@cython.final
cdef class VoltageStep(HeldState):
    cdef readonly RigidStep rigid
    cdef readonly Inverter inverter
    cdef readonly Sensors sensors
    cdef readonly Flux flux
    cdef readonly double L_d, H, phase_rate
    cdef readonly int fixed, n_min, n_cap

    @cython.locals(o="double *")
    cpdef tuple step(self, double iq, double id_, double x, double v, double u_q,
                     double u_d, double F_L, double t0)
    @cython.locals(t=double)
    cpdef bint advance(self, double u_q, double u_d, double F_L, double tau_ref) except -1
    @cython.locals(n=int, n_max=int, psi_t=double, psi_hp=double, lam=double,
                   x_s=double, v_s=double, iq_s=double, id_s=double, tau=double,
                   omega=double, o="double *")
    cdef void _run(self, double iq, double id_, double x, double v, double u_q,
                   double u_d, double F_L, double t0) except *

@cython.final
cdef class CurrentLoop:
    cdef readonly bint ff
    cdef readonly double T, kp_q, kp_d, kiT_q, kiT_d, pc, L_d, L_q, psi, u_max
    cdef readonly double inv_k_tau, i_max

    cpdef double reference(self, double tau_ref)
    cpdef tuple step(self, double iq_ref, double iq, double id_, double v, double I_q,
                     double I_d)
    cdef (double, double, double, double, bint) _step(
        self, double iq_ref, double iq, double id_, double v, double I_q, double I_d)

@cython.final
cdef class DriveStep(HeldState):
    cdef readonly RigidStep rigid
    cdef readonly CurrentLoop loop
    cdef readonly Inverter inverter
    cdef readonly Sensors sensors
    cdef readonly Flux flux
    cdef readonly double L_d, H, phase_rate, i_sig, v_sig
    cdef readonly int n_fast, fixed, n_min, n_cap, n_max
    cdef readonly bint noisy
    cdef public NormalStream stream
    cdef public double uq_c, ud_c, I_q, I_d

    @cython.locals(o="double *")
    cpdef tuple step(self, double iq, double id_, double xm, double vm, double tau_ref,
                     double uq_c, double ud_c, double I_q, double I_d, double F_L,
                     double t0)
    @cython.locals(t=double)
    cpdef bint advance(self, double u_q, double u_d, double F_L, double tau_ref) except -1
    cpdef load_drive(self, double uq_c, double ud_c, double I_q, double I_d)
    @cython.locals(N=int, H=double, fixed=int, j=int, n=int, n1=int, total=int,
                   limited=int, lim=bint, k=int, s=NormalStream, nq=double, nd=double,
                   iq_ref=double, lam=double,
                   iq_m=double, id_m=double, v_m=double, uq_n=double, ud_n=double,
                   uq_a=double, ud_a=double, psi_t=double, psi_hp=double,
                   z_q=double, z_d=double, z_v=double, x_s=double, v_s=double,
                   iq_s=double, id_s=double, tau=double, omega=double, o="double *")
    cdef void _run(self, double iq, double id_, double xm, double vm, double tau_ref,
                   double uq_c, double ud_c, double I_q, double I_d, double F_L,
                   double t0) except *

cdef int MT_N, MT_M
cdef unsigned int MATRIX_A, UPPER_MASK, LOWER_MASK, TEMPER_B, TEMPER_C
cdef double TWOPI

@cython.final
cdef class Normals:
    cdef unsigned int mt[624]
    cdef readonly int index
    cdef readonly bint has_next
    cdef readonly double next_value

    cpdef tuple state(self)
    @cython.locals(kk=int, y=cython.uint)
    cdef void _twist(self)
    @cython.locals(y=cython.uint)
    cdef unsigned int _word(self)
    @cython.locals(a=cython.uint, b=cython.uint)
    cdef double _random(self)
    @cython.locals(x2pi=double, g2rad=double)
    cdef double _next(self)
    @cython.locals(_i=int, out=list)
    cpdef list fill(self, int n)
    @cython.locals(j=int)
    cpdef fill_into(self, NormalStream stream, int start, int n)
