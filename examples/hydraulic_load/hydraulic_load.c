/*
 * HydraulicLoad: a hydraulic cylinder pushing the actuator rod inward through a spring
 * and a damper, with its own chamber-pressure dynamics, as an FMI 2.0 Co-Simulation FMU.
 *
 * Written in plain C against the FMI 2.0 headers (fmi2Functions.h, as fmpy ships them in
 * fmpy/c-code); no pythonfmu, no Python.  Equations, parameters and how to build it:
 * docs/hydraulic-load.md.  Build: python examples/hydraulic_load/build.py.
 *
 * Axis: the rod moves outward for v > 0 (v = plant.v_true, the input).  The piston sits on the
 * rod's outer side; the pressure p in the chamber behind it pushes it inward.
 *
 *   states:  s  spring compression [m]   (ds/dt = v - w)
 *            w  piston velocity [m/s]
 *            y  piston displacement from its start [m]   (dy/dt = w)
 *            p  chamber pressure [Pa] (gauge)
 *   contact force on the rod, inward:  F_L = max(0, k_s s + c_s (v - w))
 *   piston:   m_p dw/dt = F_L - A_p p - b_p w
 *   chamber:  V = V_0 - A_p y,   dp/dt = beta / V (Q + A_p w)
 *   valve:    Q = C_d A_o sqrt(2 / rho) (p_s - p) / ((p_s - p)^2 + dp_lam^2)^(1/4)
 *   supply:   p_s(t) = p_tank + (p_set - p_tank) clamp((t - t_on) / t_ramp, 0, 1)
 *
 * Integrated with classic RK4 in n = ceil(h / h_max) equal sub-steps per communication
 * step, the input v held over the step.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef MODEL_GUID
#define MODEL_GUID "{6f1d3c52-8a7e-4d0b-9c61-2f5a4b7e9d10}"
#endif
/* output scale: 1 gives F_L in N; the test's kN variant is compiled with 1e-3 */
#ifndef FORCE_SCALE
#define FORCE_SCALE 1.0
#endif

enum {
    /* parameters */
    VR_A_P, VR_M_P, VR_B_P, VR_K_S, VR_C_S, VR_BETA, VR_V_0, VR_C_D, VR_A_O, VR_RHO,
    VR_P_TANK, VR_P_SET, VR_T_ON, VR_T_RAMP, VR_DP_LAM, VR_H_MAX,
    /* input */
    VR_V,
    /* outputs */
    VR_F_L, VR_P, VR_Y, VR_Q, VR_P_S, VR_H_LAST,
    N_VARS
};

#define N_PARAMS (VR_H_MAX + 1)

static const double DEFAULTS[N_PARAMS] = {
    3.117e-3,   /* A_p   [m2]  63 mm bore */
    8.0,        /* m_p   [kg]  piston + its rod */
    500.0,      /* b_p   [N s/m] seal friction, viscous */
    5.0e6,      /* k_s   [N/m] spring between piston rod and actuator rod */
    5.0e3,      /* c_s   [N s/m] damper beside it */
    1.0e9,      /* beta  [Pa]  effective bulk modulus (oil, hose, some air) */
    2.0e-3,     /* V_0   [m3]  chamber + hose volume at the start */
    0.7,        /* C_d   [1]   orifice discharge coefficient */
    2.0e-5,     /* A_o   [m2]  orifice area */
    870.0,      /* rho   [kg/m3] oil density */
    0.0,        /* p_tank [Pa] supply before t_on (gauge) */
    8.02e6,     /* p_set [Pa]  pressure-reducing valve setpoint: 8.02 MPa * A_p = 25.0 kN */
    10.0,       /* t_on  [s]   setpoint ramp start */
    1.0,        /* t_ramp [s]  setpoint ramp duration */
    1.0e5,      /* dp_lam [Pa] laminar transition of the orifice */
    1.0e-4,     /* h_max [s]   largest internal RK4 step */
};

static const char *NAMES[N_VARS] = {
    "A_p", "m_p", "b_p", "k_s", "c_s", "beta", "V_0", "C_d", "A_o", "rho", "p_tank",
    "p_set", "t_on", "t_ramp", "dp_lam", "h_max", "v", "F_L", "p", "y", "Q", "p_s",
    "h_last"};

typedef struct {
    double par[N_PARAMS];
    double v;                  /* input */
    double s, w, y, p;         /* states */
    double time, h_last;       /* communication point, last step size */
    int initialized, failed;
    fmi2CallbackFunctions cb;
    char name[128];
} Model;

static void logmsg(Model *m, fmi2Status st, const char *fmt, ...) {
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    if (m->cb.logger)
        m->cb.logger(m->cb.componentEnvironment, m->name, st,
                     st == fmi2OK ? "logAll" : "logStatusError", "%s", buf);
}

static double supply(const Model *m, double t) {
    const double *P = m->par;
    double r = (t - P[VR_T_ON]) / P[VR_T_RAMP];
    r = r < 0.0 ? 0.0 : (r > 1.0 ? 1.0 : r);
    return P[VR_P_TANK] + (P[VR_P_SET] - P[VR_P_TANK]) * r;
}

static double flow(const Model *m, double ps, double p) {
    const double *P = m->par;
    double dp = ps - p;
    return P[VR_C_D] * P[VR_A_O] * sqrt(2.0 / P[VR_RHO]) * dp
           / sqrt(sqrt(dp * dp + P[VR_DP_LAM] * P[VR_DP_LAM]));
}

static double contact(const Model *m, double s, double w, double v) {
    double f = m->par[VR_K_S] * s + m->par[VR_C_S] * (v - w);
    return f > 0.0 ? f : 0.0;
}

/* d/dt of (s, w, y, p) */
static void deriv(const Model *m, double t, const double z[4], double dz[4]) {
    const double *P = m->par;
    double f = contact(m, z[0], z[1], m->v);
    double vol = P[VR_V_0] - P[VR_A_P] * z[2];
    dz[0] = m->v - z[1];
    dz[1] = (f - P[VR_A_P] * z[3] - P[VR_B_P] * z[1]) / P[VR_M_P];
    dz[2] = z[1];
    dz[3] = P[VR_BETA] / vol * (flow(m, supply(m, t), z[3]) + P[VR_A_P] * z[1]);
}

static double output(const Model *m, int vr) {
    switch (vr) {
    case VR_F_L: return FORCE_SCALE * contact(m, m->s, m->w, m->v);
    case VR_P: return m->p;
    case VR_Y: return m->y;
    case VR_Q: return flow(m, supply(m, m->time), m->p);
    case VR_P_S: return supply(m, m->time);
    case VR_H_LAST: return m->h_last;
    case VR_V: return m->v;
    default: return m->par[vr];
    }
}

static const char *check_parameters(Model *m, char *why, size_t n) {
    const double *P = m->par;
    for (int i = 0; i < N_PARAMS; i++) {
        if (!isfinite(P[i])) {
            snprintf(why, n, "parameter %s = %g is not finite", NAMES[i], P[i]);
            return why;
        }
    }
    static const int positive[] = {VR_A_P, VR_M_P, VR_K_S, VR_BETA, VR_V_0, VR_C_D, VR_A_O,
                                   VR_RHO, VR_T_RAMP, VR_DP_LAM, VR_H_MAX};
    for (size_t i = 0; i < sizeof positive / sizeof positive[0]; i++) {
        if (!(P[positive[i]] > 0.0)) {
            snprintf(why, n, "parameter %s = %g must be > 0", NAMES[positive[i]],
                     P[positive[i]]);
            return why;
        }
    }
    if (P[VR_B_P] < 0.0 || P[VR_C_S] < 0.0) {
        snprintf(why, n, "parameter %s = %g must be >= 0", P[VR_B_P] < 0.0 ? "b_p" : "c_s",
                 P[VR_B_P] < 0.0 ? P[VR_B_P] : P[VR_C_S]);
        return why;
    }
    return NULL;
}

/* --- FMI 2.0 ---------------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                               const fmi2String cats[]) {
    (void)c; (void)on; (void)n; (void)cats;
    return fmi2OK;
}

static void reset_state(Model *m) {
    memcpy(m->par, DEFAULTS, sizeof DEFAULTS);
    m->v = 0.0;
    m->s = m->w = m->y = 0.0;
    m->p = DEFAULTS[VR_P_TANK];
    m->time = m->h_last = 0.0;
    m->initialized = m->failed = 0;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    (void)resources; (void)visible; (void)logging;
    if (!cb || type != fmi2CoSimulation) return NULL;
    if (!guid || strcmp(guid, MODEL_GUID) != 0) {
        if (cb->logger)
            cb->logger(cb->componentEnvironment, name, fmi2Error, "logStatusError",
                       "fmi2Instantiate: GUID %s does not match %s", guid ? guid : "(null)",
                       MODEL_GUID);
        return NULL;
    }
    Model *m = calloc(1, sizeof *m);
    if (!m) return NULL;
    m->cb = *cb;
    snprintf(m->name, sizeof m->name, "%s", name ? name : "HydraulicLoad");
    reset_state(m);
    return m;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stopDef, fmi2Real stop) {
    (void)tolDef; (void)tol; (void)stopDef; (void)stop;
    ((Model *)c)->time = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Model *m = c;
    char why[200];
    if (check_parameters(m, why, sizeof why)) {
        logmsg(m, fmi2Error, "fmi2ExitInitializationMode: %s", why);
        m->failed = 1;
        return fmi2Error;
    }
    m->p = m->par[VR_P_TANK];
    m->initialized = 1;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2Reset(fmi2Component c) {
    Model *m = c;
    fmi2CallbackFunctions cb = m->cb;
    char name[128];
    memcpy(name, m->name, sizeof name);
    reset_state(m);
    m->cb = cb;
    memcpy(m->name, name, sizeof name);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       fmi2Real value[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= N_VARS) {
            logmsg(m, fmi2Error, "fmi2GetReal: unknown value reference %u", vr[i]);
            return fmi2Error;
        }
        value[i] = output(m, (int)vr[i]);
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real value[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        unsigned r = vr[i];
        if (r == VR_V) m->v = value[i];
        else if (r < N_PARAMS && !m->initialized) m->par[r] = value[i];
        else {
            logmsg(m, fmi2Error, "fmi2SetReal: value reference %u (%s) cannot be set %s", r,
                   r < N_VARS ? NAMES[r] : "unknown",
                   r < N_PARAMS ? "after initialization" : "(not an input or parameter)");
            return fmi2Error;
        }
        if (r == VR_V && !isfinite(value[i])) {
            logmsg(m, fmi2Error, "fmi2SetReal: input %s = %g is not finite", NAMES[r],
                   value[i]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

static fmi2Status unsupported(fmi2Component c, const char *what) {
    logmsg((Model *)c, fmi2Error, "%s: not supported by HydraulicLoad", what);
    return fmi2Error;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Integer v[]) {
    (void)vr; (void)v;
    return n ? unsupported(c, "fmi2GetInteger") : fmi2OK;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Boolean v[]) {
    (void)vr; (void)v;
    return n ? unsupported(c, "fmi2GetBoolean") : fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         fmi2String v[]) {
    (void)vr; (void)v;
    return n ? unsupported(c, "fmi2GetString") : fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Integer v[]) {
    (void)vr; (void)v;
    return n ? unsupported(c, "fmi2SetInteger") : fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Boolean v[]) {
    (void)vr; (void)v;
    return n ? unsupported(c, "fmi2SetBoolean") : fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2String v[]) {
    (void)vr; (void)v;
    return n ? unsupported(c, "fmi2SetString") : fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) {
    (void)s;
    return unsupported(c, "fmi2GetFMUstate");
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) {
    (void)s;
    return unsupported(c, "fmi2SetFMUstate");
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) {
    (void)s;
    return unsupported(c, "fmi2FreeFMUstate");
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) {
    (void)s; (void)n;
    return unsupported(c, "fmi2SerializedFMUstateSize");
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    (void)s; (void)b; (void)n;
    return unsupported(c, "fmi2SerializeFMUstate");
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                   fmi2FMUstate *s) {
    (void)b; (void)n; (void)s;
    return unsupported(c, "fmi2DeSerializeFMUstate");
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[],
                                        size_t nu, const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real dz[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz;
    return unsupported(c, "fmi2GetDirectionalDerivative");
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t n, const fmi2Integer o[], const fmi2Real v[]) {
    (void)vr; (void)n; (void)o; (void)v;
    return unsupported(c, "fmi2SetRealInputDerivatives");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t n, const fmi2Integer o[], fmi2Real v[]) {
    (void)vr; (void)n; (void)o; (void)v;
    return unsupported(c, "fmi2GetRealOutputDerivatives");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noPrior) {
    Model *m = c;
    (void)noPrior;
    if (m->failed || !m->initialized) {
        logmsg(m, fmi2Error, "fmi2DoStep(t=%g): %s", t,
               m->failed ? "the instance failed before" : "not initialized");
        return fmi2Error;
    }
    if (!(h > 0.0) || !isfinite(h)) {
        logmsg(m, fmi2Error, "fmi2DoStep(t=%g): step size h = %g must be > 0", t, h);
        return fmi2Error;
    }
    int n = (int)ceil(h / m->par[VR_H_MAX] - 1e-9);
    if (n < 1) n = 1;
    double dt = h / n;
    double z[4] = {m->s, m->w, m->y, m->p};
    for (int k = 0; k < n; k++) {
        double tk = t + k * dt, k1[4], k2[4], k3[4], k4[4], zt[4];
        deriv(m, tk, z, k1);
        for (int i = 0; i < 4; i++) zt[i] = z[i] + 0.5 * dt * k1[i];
        deriv(m, tk + 0.5 * dt, zt, k2);
        for (int i = 0; i < 4; i++) zt[i] = z[i] + 0.5 * dt * k2[i];
        deriv(m, tk + 0.5 * dt, zt, k3);
        for (int i = 0; i < 4; i++) zt[i] = z[i] + dt * k3[i];
        deriv(m, tk + dt, zt, k4);
        for (int i = 0; i < 4; i++)
            z[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        double vol = m->par[VR_V_0] - m->par[VR_A_P] * z[2];
        if (!(vol > 0.05 * m->par[VR_V_0]) || !isfinite(z[3])) {
            logmsg(m, fmi2Error, "fmi2DoStep(t=%g): piston at the end of its stroke "
                   "(y = %g m, chamber volume %g m3 of V_0 = %g m3) or pressure %g Pa "
                   "not finite", tk + dt, z[2], vol, m->par[VR_V_0], z[3]);
            m->failed = 1;
            return fmi2Error;
        }
    }
    m->s = z[0]; m->w = z[1]; m->y = z[2]; m->p = z[3];
    m->time = t + h;
    m->h_last = h;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) {
    (void)k; (void)v;
    return unsupported(c, "fmi2GetStatus");
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) {
    (void)k; (void)v;
    return unsupported(c, "fmi2GetRealStatus");
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v) {
    (void)k; (void)v;
    return unsupported(c, "fmi2GetIntegerStatus");
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) {
    (void)k; (void)v;
    return unsupported(c, "fmi2GetBooleanStatus");
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) {
    (void)k; (void)v;
    return unsupported(c, "fmi2GetStringStatus");
}
