/* First-order lag y(t+h) = a y(t) + K (1 - a) u(t), a = exp(-h/T), as an FMI 2.0
 * Co-Simulation FMU in C: the FMI ceiling of benchmarks/bench_cosim.py (the cheapest an
 * FMU's side of the exchange is through this master).  Value references: 0 u (input),
 * 1 y (output), 2 T, 3 K (parameters).  No checks beyond the value references and no
 * logging; every function the master does not call returns fmi2Error.
 * Built at benchmark time: cc -shared -fPIC -O2 -I<fmpy/c-code> c_lag.c -lm */
#include <math.h>
#include <stdlib.h>
#include "fmi2Functions.h"

typedef struct { fmi2Real v[4]; } Lag;  /* u, y, T, K */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    Lag *s = calloc(1, sizeof(Lag));
    if (s) { s->v[2] = 0.05; s->v[3] = 1.0; }
    return s;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2Reset(fmi2Component c) {
    Lag *s = c; s->v[0] = s->v[1] = 0.0; s->v[2] = 0.05; s->v[3] = 1.0; return fmi2OK;
}
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_defined, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stop_defined, fmi2Real stop) {
    return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                               const fmi2String cat[]) { return fmi2OK; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       fmi2Real value[]) {
    for (size_t i = 0; i < n; i++) {
        if (vr[i] > 3) return fmi2Error;
        value[i] = ((Lag *)c)->v[vr[i]];
    }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real value[]) {
    for (size_t i = 0; i < n; i++) {
        if (vr[i] > 3 || vr[i] == 1) return fmi2Error;
        ((Lag *)c)->v[vr[i]] = value[i];
    }
    return fmi2OK;
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    Lag *s = c;
    fmi2Real a = exp(-h / s->v[2]);
    s->v[1] = a * s->v[1] + s->v[3] * (1.0 - a) * s->v[0];
    return fmi2OK;
}

/* the rest of the FMI 2.0 Co-Simulation API: not used here */
#define UNUSED(name, ...) fmi2Status name(__VA_ARGS__) { return fmi2Error; }
UNUSED(fmi2GetInteger, fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[])
UNUSED(fmi2GetBoolean, fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[])
UNUSED(fmi2GetString, fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[])
UNUSED(fmi2SetInteger, fmi2Component c, const fmi2ValueReference vr[], size_t n,
       const fmi2Integer v[])
UNUSED(fmi2SetBoolean, fmi2Component c, const fmi2ValueReference vr[], size_t n,
       const fmi2Boolean v[])
UNUSED(fmi2SetString, fmi2Component c, const fmi2ValueReference vr[], size_t n,
       const fmi2String v[])
UNUSED(fmi2GetFMUstate, fmi2Component c, fmi2FMUstate *s)
UNUSED(fmi2SetFMUstate, fmi2Component c, fmi2FMUstate s)
UNUSED(fmi2FreeFMUstate, fmi2Component c, fmi2FMUstate *s)
UNUSED(fmi2SerializedFMUstateSize, fmi2Component c, fmi2FMUstate s, size_t *n)
UNUSED(fmi2SerializeFMUstate, fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n)
UNUSED(fmi2DeSerializeFMUstate, fmi2Component c, const fmi2Byte b[], size_t n,
       fmi2FMUstate *s)
UNUSED(fmi2GetDirectionalDerivative, fmi2Component c, const fmi2ValueReference u[], size_t nu,
       const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[])
UNUSED(fmi2SetRealInputDerivatives, fmi2Component c, const fmi2ValueReference vr[], size_t n,
       const fmi2Integer order[], const fmi2Real v[])
UNUSED(fmi2GetRealOutputDerivatives, fmi2Component c, const fmi2ValueReference vr[], size_t n,
       const fmi2Integer order[], fmi2Real v[])
UNUSED(fmi2CancelStep, fmi2Component c)
UNUSED(fmi2GetStatus, fmi2Component c, const fmi2StatusKind k, fmi2Status *v)
UNUSED(fmi2GetRealStatus, fmi2Component c, const fmi2StatusKind k, fmi2Real *v)
UNUSED(fmi2GetIntegerStatus, fmi2Component c, const fmi2StatusKind k, fmi2Integer *v)
UNUSED(fmi2GetBooleanStatus, fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v)
UNUSED(fmi2GetStringStatus, fmi2Component c, const fmi2StatusKind k, fmi2String *v)
