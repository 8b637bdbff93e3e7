/* A null FMI 2.0 co-simulation FMU: the host floor of bench/cosim.py.
 *
 * Its Real variables are an array of doubles (value reference = index); fmi2GetReal and
 * fmi2SetReal copy, fmi2DoStep does nothing. bench/cosim.py writes the modelDescription
 * (the connected variables of our plant or controller FMU) and compiles this file with
 *
 *     gcc -O2 -shared -fPIC -I<fmpy>/c-code -DNULL_NVARS=<n> -DNULL_STARTS=<a,b,...>
 *
 * against the FMI 2.0 headers that fmpy ships (not part of this repository). The common
 * and co-simulation functions are exported; the optional ones it does not support (FMU
 * state, derivatives, asynchronous steps) answer fmi2Error. fmi2Reset restores the starts
 * and the time to 0.
 */
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef NULL_NVARS
#define NULL_NVARS 1
#endif
#ifndef NULL_STARTS
#define NULL_STARTS 0.0
#endif

static const double starts[NULL_NVARS] = {NULL_STARTS};

typedef struct {
    double values[NULL_NVARS];
    fmi2Real time;
} Instance;

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                               const fmi2String categories[]) {
    (void)c, (void)on, (void)n, (void)categories;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean logging) {
    (void)name, (void)guid, (void)resources, (void)functions, (void)visible, (void)logging;
    if (type != fmi2CoSimulation) return NULL;
    Instance *inst = calloc(1, sizeof(Instance));
    if (inst) memcpy(inst->values, starts, sizeof(starts));
    return inst;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolerance_defined,
                               fmi2Real tolerance, fmi2Real start, fmi2Boolean stop_defined,
                               fmi2Real stop) {
    (void)tolerance_defined, (void)tolerance, (void)stop_defined, (void)stop;
    ((Instance *)c)->time = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2Reset(fmi2Component c) {
    memcpy(((Instance *)c)->values, starts, sizeof(starts));
    ((Instance *)c)->time = 0.0;
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       fmi2Real value[]) {
    const Instance *inst = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= NULL_NVARS) return fmi2Error;
        value[i] = inst->values[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real value[]) {
    Instance *inst = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= NULL_NVARS) return fmi2Error;
        inst->values[vr[i]] = value[i];
    }
    return fmi2OK;
}

/* No Integer, Boolean or String variables: only empty requests succeed. */
#define NO_VALUES(function, qualifier, type)                                               \
    fmi2Status function(fmi2Component c, const fmi2ValueReference vr[], size_t n,           \
                        qualifier type value[]) {                                           \
        (void)c, (void)vr, (void)value;                                                     \
        return n ? fmi2Error : fmi2OK;                                                      \
    }
NO_VALUES(fmi2GetInteger, , fmi2Integer)
NO_VALUES(fmi2GetBoolean, , fmi2Boolean)
NO_VALUES(fmi2GetString, , fmi2String)
NO_VALUES(fmi2SetInteger, const, fmi2Integer)
NO_VALUES(fmi2SetBoolean, const, fmi2Boolean)
NO_VALUES(fmi2SetString, const, fmi2String)

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c, (void)state;
    return fmi2Error;
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    (void)c, (void)state;
    return fmi2Error;
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c, (void)state;
    return fmi2Error;
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)c, (void)state, (void)size;
    return fmi2Error;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[],
                                 size_t size) {
    (void)c, (void)state, (void)bytes, (void)size;
    return fmi2Error;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size,
                                   fmi2FMUstate *state) {
    (void)c, (void)bytes, (void)size, (void)state;
    return fmi2Error;
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[],
                                        size_t nu, const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real du[], fmi2Real dz[]) {
    (void)c, (void)u, (void)nu, (void)z, (void)nz, (void)du, (void)dz;
    return fmi2Error;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t n, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)c, (void)vr, (void)n, (void)order, (void)value;
    return fmi2Error;
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t n, const fmi2Integer order[],
                                        fmi2Real value[]) {
    (void)c, (void)vr, (void)n, (void)order, (void)value;
    return fmi2Error;
}

/* The step: nothing to compute. */
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    (void)no_prior;
    ((Instance *)c)->time = t + h;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)c, (void)s, (void)value;
    return fmi2Discard;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *value = ((Instance *)c)->time;
    return fmi2OK;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)c, (void)s, (void)value;
    return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    (void)c, (void)s, (void)value;
    return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)c, (void)s, (void)value;
    return fmi2Discard;
}
