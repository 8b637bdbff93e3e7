/*
 * libpython loader shim for pythonfmu FMUs (built by `ehss build --link-libpython`).
 *
 * pythonfmu's binary has undefined Py* symbols and no dependency on libpython, so only
 * Python hosts can load it. This shim takes its place as binaries/linux64/<id>.so: when
 * loaded it opens libpython with RTLD_GLOBAL (so the interpreter and its extension
 * modules, numpy's included, resolve their symbols whatever flags the host used), then
 * opens the real pythonfmu binary (<id>_pythonfmu.so beside it) and forwards every
 * FMI 2.0 co-simulation call to it. LIBPYTHON is fixed at build time: the FMU is tied
 * to that Python installation.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef LIBPYTHON
#error "compile with -DLIBPYTHON=\"/path/to/libpythonX.Y.so.1.0\""
#endif

static void *real = NULL;

static void *lookup(const char *name) {
    void *p = real ? dlsym(real, name) : NULL;
    if (!p) fprintf(stderr, "ehss shim: %s unavailable (%s)\n", name, dlerror());
    return p;
}

__attribute__((constructor)) static void load_real(void) {
    Dl_info info;
    char path[4096];
    if (!dlopen(LIBPYTHON, RTLD_NOW | RTLD_GLOBAL)) {
        fprintf(stderr, "ehss shim: cannot load %s: %s\n", LIBPYTHON, dlerror());
        return;
    }
    if (!dladdr((void *)load_real, &info) || !info.dli_fname) return;
    size_t n = strlen(info.dli_fname);
    if (n < 4 || n + 16 >= sizeof path) return;
    memcpy(path, info.dli_fname, n - 3); /* strip ".so" */
    strcpy(path + n - 3, "_pythonfmu.so");
    real = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!real) fprintf(stderr, "ehss shim: cannot load %s: %s\n", path, dlerror());
}

#define FORWARD(ret, name, params, args)                          \
    ret name params {                                            \
        static name##TYPE *f = NULL;                             \
        if (!f) f = (name##TYPE *)lookup(#name);                 \
        return f ? f args : (ret)fmi2Error;                      \
    }

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    static fmi2InstantiateTYPE *f = NULL;
    if (!f) f = (fmi2InstantiateTYPE *)lookup("fmi2Instantiate");
    return f ? f(name, type, guid, resources, cb, visible, logging) : NULL;
}

void fmi2FreeInstance(fmi2Component c) {
    static fmi2FreeInstanceTYPE *f = NULL;
    if (!f) f = (fmi2FreeInstanceTYPE *)lookup("fmi2FreeInstance");
    if (f) f(c);
}

FORWARD(fmi2Status, fmi2SetDebugLogging,
        (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]), (c, on, n, cats))
FORWARD(fmi2Status, fmi2SetupExperiment,
        (fmi2Component c, fmi2Boolean tol_on, fmi2Real tol, fmi2Real t0, fmi2Boolean stop_on,
         fmi2Real t1),
        (c, tol_on, tol, t0, stop_on, t1))
FORWARD(fmi2Status, fmi2EnterInitializationMode, (fmi2Component c), (c))
FORWARD(fmi2Status, fmi2ExitInitializationMode, (fmi2Component c), (c))
FORWARD(fmi2Status, fmi2Terminate, (fmi2Component c), (c))
FORWARD(fmi2Status, fmi2Reset, (fmi2Component c), (c))
FORWARD(fmi2Status, fmi2GetReal,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]), (c, vr, n, v))
FORWARD(fmi2Status, fmi2GetInteger,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]), (c, vr, n, v))
FORWARD(fmi2Status, fmi2GetBoolean,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]), (c, vr, n, v))
FORWARD(fmi2Status, fmi2GetString,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]), (c, vr, n, v))
FORWARD(fmi2Status, fmi2SetReal,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]),
        (c, vr, n, v))
FORWARD(fmi2Status, fmi2SetInteger,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]),
        (c, vr, n, v))
FORWARD(fmi2Status, fmi2SetBoolean,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]),
        (c, vr, n, v))
FORWARD(fmi2Status, fmi2SetString,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]),
        (c, vr, n, v))
FORWARD(fmi2Status, fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))
FORWARD(fmi2Status, fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s))
FORWARD(fmi2Status, fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))
FORWARD(fmi2Status, fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *n),
        (c, s, n))
FORWARD(fmi2Status, fmi2SerializeFMUstate,
        (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n), (c, s, b, n))
FORWARD(fmi2Status, fmi2DeSerializeFMUstate,
        (fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s), (c, b, n, s))
FORWARD(fmi2Status, fmi2GetDirectionalDerivative,
        (fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[],
         size_t nz, const fmi2Real dv[], fmi2Real dz[]),
        (c, u, nu, z, nz, dv, dz))
FORWARD(fmi2Status, fmi2SetRealInputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[],
         const fmi2Real v[]),
        (c, vr, n, o, v))
FORWARD(fmi2Status, fmi2GetRealOutputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[],
         fmi2Real v[]),
        (c, vr, n, o, v))
FORWARD(fmi2Status, fmi2DoStep,
        (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior), (c, t, h, no_prior))
FORWARD(fmi2Status, fmi2CancelStep, (fmi2Component c), (c))
FORWARD(fmi2Status, fmi2GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v),
        (c, k, v))
FORWARD(fmi2Status, fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v),
        (c, k, v))
FORWARD(fmi2Status, fmi2GetIntegerStatus,
        (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), (c, k, v))
FORWARD(fmi2Status, fmi2GetBooleanStatus,
        (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), (c, k, v))
FORWARD(fmi2Status, fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String *v),
        (c, k, v))
