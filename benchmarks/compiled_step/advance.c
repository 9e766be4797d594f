/* The rigid plant's adaptive RK4 step (plant_model/fast.py, make_rigid_advance) in C,
 * for a study only (benchmarks/study_compiled_step.py): what a compiled plant step would
 * buy.  The FMUs do not use it (FMU code is plain Python and the standard library).
 *
 * DERIVED FROM plant_model/model.py through plant_model/fast.py: the same floating-point
 * operations in the same order (one stage function instead of four written-out stages;
 * the load-constant sign split of fast.py gives the same floats as the general form used
 * here, as its comments say), built with -ffp-contract=off so that no multiply-add is
 * fused.  The study checks the result against the Python step bit for bit.
 */
#include <math.h>

/* constants, in this order (study_compiled_step.py packs them from EmlaModel) */
enum {
    PC6, H0, H1, H2C, G1, G2, PSI, LD, LQ, R, PC, K15P, A_DC, W_DC, U_MAX, U_DT, I0SQ,
    INV_VS, C, C_A, C_B, FC_C, DF_C, M_INV_VST2, BV, V_STICK, FS_C, JK, K_ENV, I_EQ,
    ZONE, INV_STEP, INV_MIN, INV_HL, N_CONST
};
/* switches */
enum { HARM, SUPPLY_ON, STICK, SMOOTH, RULE, N_FLAG };

/* EmlaModel.rates at (iq, lam, x, v) with the supply factor s: di_q/dt, dlam_d/dt,
 * dv/dt, and the dead time's conductance K */
static void rates(const double *k, const int *f, double iq, double lam, double x,
                  double v, double s, double u_q, double u_d, double F_L,
                  double *a, double *b, double *d, double *Kout)
{
    double psi_t, psi_hp, i_d, id0, K, uq, ud, ulim, mag2, we, tau, tau_t, tau_net;
    if (f[HARM]) {                                    /* flux */
        double a6 = k[PC6] * x, c6 = cos(a6), s6 = sin(a6);
        psi_t = k[H0] + c6 * (k[H1] + k[H2C] * c6);
        psi_hp = s6 * (k[G1] + k[G2] * c6);
    } else {
        psi_t = k[PSI];
        psi_hp = 0.0;
    }
    i_d = (lam - psi_t) / k[LD];                      /* currents */
    id0 = (lam - k[PSI]) / k[LD];
    if (f[SUPPLY_ON]) {                               /* inverter (dead time) */
        K = k[U_DT] / sqrt(iq * iq + id0 * id0 + k[I0SQ]);
        uq = u_q * s - K * iq;
        ud = u_d * s - K * id0;
        ulim = k[U_MAX] * s;
    } else {
        K = 0.0;
        uq = u_q;
        ud = u_d;
        ulim = k[U_MAX];
    }
    mag2 = uq * uq + ud * ud;
    if (mag2 > ulim * ulim) {
        double kq = ulim / sqrt(mag2);
        uq *= kq;
        ud *= kq;
    }
    we = k[PC] * v;                                   /* electrical */
    *a = (uq - k[R] * iq - we * lam) / k[LQ];
    *b = ud - k[R] * i_d + we * k[LQ] * iq;
    tau = k[K15P] * (lam * iq + (psi_hp - k[LQ] * iq) * i_d);   /* torque */
    tau_t = (F_L + k[K_ENV] * x) / k[C];              /* screw force, net torque */
    if (f[STICK] && -k[V_STICK] < v && v < k[V_STICK]) {
        double hi, lo, drv, need;
        if (tau_t >= 0.0) {
            hi = tau_t * (k[C_A] + k[C_B]) + k[FS_C];
            lo = -(tau_t * (k[C_A] - k[C_B]) + k[FS_C]);
        } else {
            hi = -tau_t * (k[C_A] - k[C_B]) + k[FS_C];
            lo = -(-tau_t * (k[C_A] + k[C_B]) + k[FS_C]);
        }
        drv = tau - tau_t;
        need = drv + k[JK] * v;
        if (need > hi)
            tau_net = drv - hi;
        else if (need < lo)
            tau_net = drv - lo;
        else
            tau_net = -k[JK] * v;
    } else {
        double sv = f[SMOOTH] ? tanh(v * k[INV_VS]) : (v > 0.0 ? 1.0 : -1.0), loss;
        if (tau_t >= 0.0)
            loss = tau_t * sv * (k[C_A] + k[C_B] * sv);
        else
            loss = -tau_t * sv * (k[C_A] - k[C_B] * sv);
        tau_net = tau - tau_t - loss
                  - ((k[FC_C] + k[DF_C] * exp(k[M_INV_VST2] * v * v)) * sv + k[BV] * v);
    }
    *d = tau_net / k[I_EQ];                           /* mechanics (rigid) */
    *Kout = K;
}

static double supply(const double *k, const int *f, double t)
{
    return f[SUPPLY_ON] ? 1.0 + k[A_DC] * sin(k[W_DC] * t) : 1.0;
}

/* y = (iq, lam, x, v) in and out; returns the sub-steps taken (fast.py's advance; the
 * name is prefixed: the C library exports a function called advance) */
int emla_rigid_advance(const double *k, const int *f, double *y, double u_q,
                       double u_d, double F_L, double t0, double H, int n, int n_max)
{
    double iq = y[0], lam = y[1], x = y[2], v = y[3], t = t0;
    double a1, b1, d1, a2, b2, d2, a3, b3, d3, a4, b4, d4, K, h, h2, h6, s1, s2, s4;
    int j = 0;
    s1 = supply(k, f, t);
    rates(k, f, iq, lam, x, v, s1, u_q, u_d, F_L, &a1, &b1, &d1, &K);
    if (f[RULE]) {                                    /* the dead-time rule */
        double id0 = (lam - k[PSI]) / k[LD];
        double dI = (fabs(a1) + fabs(b1) / k[LD]) * H, r = k[ZONE] + dI;
        if (iq * iq + id0 * id0 < r * r) {
            /* int(dI / (DEADTIME_STEP i0)) + 1, at most k_max (compared as doubles:
             * a chattering command's dI would overflow an int) */
            double kd = dI * k[INV_STEP];
            int k_max = (int)(H * k[INV_MIN] + 0.5), kk, k2;
            kk = kd >= k_max ? k_max : (int)kd + 1;
            k2 = (int)((k[R] + K) * H * k[INV_HL]) + 1;
            if (k2 > kk)
                kk = k2;
            if (kk > n)
                n = kk < n_max ? kk : n_max;
        }
    }
    h = H / n;
    h2 = 0.5 * h;
    h6 = h / 6.0;
    for (;;) {
        double th = t + h2;
        s2 = supply(k, f, th);
        rates(k, f, iq + h2 * a1, lam + h2 * b1, x + h2 * v, v + h2 * d1, s2,
              u_q, u_d, F_L, &a2, &b2, &d2, &K);
        double v2 = v + h2 * d1;
        rates(k, f, iq + h2 * a2, lam + h2 * b2, x + h2 * v2, v + h2 * d2, s2,
              u_q, u_d, F_L, &a3, &b3, &d3, &K);
        double v3 = v + h2 * d2;
        s4 = supply(k, f, t + h);
        rates(k, f, iq + h * a3, lam + h * b3, x + h * v3, v + h * d3, s4,
              u_q, u_d, F_L, &a4, &b4, &d4, &K);
        double v4 = v + h * d3;
        iq += h6 * (a1 + 2.0 * (a2 + a3) + a4);
        lam += h6 * (b1 + 2.0 * (b2 + b3) + b4);
        x += h6 * (v + 2.0 * (v2 + v3) + v4);
        v += h6 * (d1 + 2.0 * (d2 + d3) + d4);
        if (++j == n)
            break;
        t = t0 + j * h;
        s1 = supply(k, f, t);
        rates(k, f, iq, lam, x, v, s1, u_q, u_d, F_L, &a1, &b1, &d1, &K);
    }
    y[0] = iq;
    y[1] = lam;
    y[2] = x;
    y[3] = v;
    return n;
}
