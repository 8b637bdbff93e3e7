/*
 * FMI shim for pythonfmu FMUs (built by `ehss build`, linux64).
 *
 * It takes the place of binaries/linux64/<id>.so and forwards every FMI 2.0
 * co-simulation call to the original pythonfmu binary, kept beside it as
 * <id>_pythonfmu.so. It adds two things pythonfmu 0.7.0 lacks:
 *
 * 1. Error status. pythonfmu can only answer fmi2Fatal (a Python exception, which also
 *    destroys the instance) or fmi2Discard (do_step returning False). The slaves log a
 *    rejected parameter or input with status fmi2Error and carry on; the shim relays the
 *    log and turns the call's status into fmi2Error when such a message was logged
 *    during it, as the standard expects.
 * 2. Optionally (-DLIBPYTHON="..."; `ehss build --link-libpython`) it loads libpython
 *    with RTLD_GLOBAL first, so non-Python hosts (a C program, Simulink, OMSimulator,
 *    any dlopen with RTLD_LOCAL) run the FMU without LD_PRELOAD. That ties the FMU to
 *    that Python installation.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

static void *real = NULL;

static void *lookup(const char *name) {
    void *p = real ? dlsym(real, name) : NULL;
    if (!p) fprintf(stderr, "ehss shim: %s unavailable (%s)\n", name, real ? dlerror() : "");
    return p;
}

__attribute__((constructor)) static void load_real(void) {
    Dl_info info;
    char path[4096];
#ifdef LIBPYTHON
    if (!dlopen(LIBPYTHON, RTLD_NOW | RTLD_GLOBAL)) {
        fprintf(stderr, "ehss shim: cannot load %s: %s\n", LIBPYTHON, dlerror());
        return;
    }
#endif
    if (!dladdr((void *)load_real, &info) || !info.dli_fname) return;
    size_t n = strlen(info.dli_fname);
    if (n < 4 || n + 16 >= sizeof path) return;
    memcpy(path, info.dli_fname, n - 3); /* strip ".so" */
    strcpy(path + n - 3, "_pythonfmu.so");
    real = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!real) fprintf(stderr, "ehss shim: cannot load %s: %s\n", path, dlerror());
}

/* One instance: the host's callbacks, ours for the real FMU, the worst logged status. */
typedef struct {
    fmi2CallbackFunctions host;
    fmi2CallbackFunctions mine;
    fmi2Component real;
    fmi2Status worst;
} Wrap;

static void relay(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                  fmi2String category, fmi2String message, ...) {
    Wrap *w = (Wrap *)env;
    char text[8192];
    va_list args;
    va_start(args, message);
    vsnprintf(text, sizeof text, message ? message : "", args);
    va_end(args);
    if (status > w->worst) w->worst = status;
    if (w->host.logger) w->host.logger(w->host.componentEnvironment, name, status, category, "%s", text);
}

static fmi2Status judged(Wrap *w, fmi2Status s) {
    /* An error logged during the call makes the call an error (never a lesser status). */
    if (w->worst >= fmi2Error && s < fmi2Error) return fmi2Error;
    return s;
}

#define W(c) ((Wrap *)(c))

#define FORWARD(name, params, args)                              \
    fmi2Status name params {                                     \
        static name##TYPE *f = NULL;                             \
        if (!f) f = (name##TYPE *)lookup(#name);                 \
        if (!f || !c) return fmi2Error;                          \
        W(c)->worst = fmi2OK;                                    \
        return judged(W(c), f args);                             \
    }

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    static fmi2InstantiateTYPE *f = NULL;
    if (!f) f = (fmi2InstantiateTYPE *)lookup("fmi2Instantiate");
    if (!f || !cb) return NULL;
    Wrap *w = (Wrap *)calloc(1, sizeof(Wrap));
    if (!w) return NULL;
    w->host = *cb;
    w->mine = *cb;
    w->mine.logger = relay;
    w->mine.componentEnvironment = w;
    w->real = f(name, type, guid, resources, &w->mine, visible, logging);
    if (!w->real) {
        free(w);
        return NULL;
    }
    return (fmi2Component)w;
}

void fmi2FreeInstance(fmi2Component c) {
    static fmi2FreeInstanceTYPE *f = NULL;
    if (!f) f = (fmi2FreeInstanceTYPE *)lookup("fmi2FreeInstance");
    if (f && c) f(W(c)->real);
    free(c);
}

FORWARD(fmi2SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]),
        (W(c)->real, on, n, cats))
FORWARD(fmi2SetupExperiment,
        (fmi2Component c, fmi2Boolean tol_on, fmi2Real tol, fmi2Real t0, fmi2Boolean stop_on,
         fmi2Real t1),
        (W(c)->real, tol_on, tol, t0, stop_on, t1))
FORWARD(fmi2EnterInitializationMode, (fmi2Component c), (W(c)->real))
FORWARD(fmi2ExitInitializationMode, (fmi2Component c), (W(c)->real))
FORWARD(fmi2Terminate, (fmi2Component c), (W(c)->real))
FORWARD(fmi2Reset, (fmi2Component c), (W(c)->real))
FORWARD(fmi2GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]),
        (W(c)->real, vr, n, v))
FORWARD(fmi2GetInteger,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]),
        (W(c)->real, vr, n, v))
FORWARD(fmi2GetBoolean,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]),
        (W(c)->real, vr, n, v))
FORWARD(fmi2GetString,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]),
        (W(c)->real, vr, n, v))
FORWARD(fmi2SetReal,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]),
        (W(c)->real, vr, n, v))
FORWARD(fmi2SetInteger,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]),
        (W(c)->real, vr, n, v))
FORWARD(fmi2SetBoolean,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]),
        (W(c)->real, vr, n, v))
FORWARD(fmi2SetString,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]),
        (W(c)->real, vr, n, v))
FORWARD(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *s), (W(c)->real, s))
FORWARD(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (W(c)->real, s))
FORWARD(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), (W(c)->real, s))
FORWARD(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *n),
        (W(c)->real, s, n))
FORWARD(fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n),
        (W(c)->real, s, b, n))
FORWARD(fmi2DeSerializeFMUstate,
        (fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s), (W(c)->real, b, n, s))
FORWARD(fmi2GetDirectionalDerivative,
        (fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[],
         size_t nz, const fmi2Real dv[], fmi2Real dz[]),
        (W(c)->real, u, nu, z, nz, dv, dz))
FORWARD(fmi2SetRealInputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[],
         const fmi2Real v[]),
        (W(c)->real, vr, n, o, v))
FORWARD(fmi2GetRealOutputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[],
         fmi2Real v[]),
        (W(c)->real, vr, n, o, v))
FORWARD(fmi2DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior),
        (W(c)->real, t, h, no_prior))
FORWARD(fmi2CancelStep, (fmi2Component c), (W(c)->real))
FORWARD(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v),
        (W(c)->real, k, v))
FORWARD(fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v),
        (W(c)->real, k, v))
FORWARD(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v),
        (W(c)->real, k, v))
FORWARD(fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v),
        (W(c)->real, k, v))
FORWARD(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String *v),
        (W(c)->real, k, v))
