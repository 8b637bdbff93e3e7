/*
 * FMI shim for pythonfmu FMUs (built by `ehss build`, linux64).
 *
 * It takes the place of binaries/linux64/<id>.so and forwards every FMI 2.0
 * co-simulation call to the original pythonfmu binary, kept beside it as
 * <id>_pythonfmu.so. It adds what pythonfmu 0.7.0 lacks:
 *
 * 1. Any host. pythonfmu's binary uses the Python C API without depending on libpython,
 *    so it only loads where the process already has Python. At the first fmi2Instantiate
 *    the shim looks for the C API in the process (a Python host: it loads nothing);
 *    otherwise it loads libpython EHSS_PY_VERSION with RTLD_GLOBAL (numpy's extension
 *    modules need its symbols even when the host dlopen()ed us with RTLD_LOCAL), trying
 *    $EHSS_LIBPYTHON alone if set, else the build-time EHSS_LIBPYTHON_BUILD, then
 *    libpythonX.Y.so.1.0 and libpythonX.Y.so on the loader's path.
 * 2. Packages. When the shim starts the interpreter itself and numpy is not importable,
 *    it adds $EHSS_SITE_PACKAGES, else the build's site-packages recorded in
 *    resources/ehss_python.cfg, with site.addsitedir (so .pth files work).
 * 3. Clean failure. Without a usable Python, fmi2Instantiate logs what was tried and how
 *    to fix it (host logger and stderr) and returns NULL. Every other entry point checks
 *    that its component is a live instance of this shim (by address, never reading it)
 *    and returns fmi2Error otherwise, with its outputs set to 0 or "".
 * 4. Error status. pythonfmu can only answer fmi2Fatal (a Python exception, which also
 *    destroys the instance) or fmi2Discard (do_step returning False). The slaves log a
 *    rejected parameter or input with status fmi2Error and carry on; the shim relays the
 *    log and turns the call's status into fmi2Error when such a message was logged
 *    during it, as the standard expects.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef EHSS_PY_VERSION
#error "compile with -DEHSS_PY_VERSION=\"3.11\" (the Python the FMU is built for)"
#endif
#ifndef EHSS_LIBPYTHON_BUILD
#define EHSS_LIBPYTHON_BUILD ""
#endif

#define CONFIG_NAME "ehss_python.cfg"
#define HINT                                                                          \
    "this FMU needs Python " EHSS_PY_VERSION " (a shared libpython) with numpy; set " \
    "EHSS_LIBPYTHON to its libpython" EHSS_PY_VERSION ".so.1.0 and, if numpy is not in " \
    "that installation, EHSS_SITE_PACKAGES to the site-packages holding numpy"

static pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;
static int state = 0; /* 0: not tried, 1: ready, -1: failed (message in failure) */
static char failure[8192];
static void *real = NULL; /* the pythonfmu binary */

static int verbose(void) {
    const char *v = getenv("EHSS_VERBOSE");
    return v && *v && strcmp(v, "0") != 0;
}

static void note(const char *fmt, ...) {
    if (!verbose()) return;
    va_list args;
    va_start(args, fmt);
    fputs("ehss shim: ", stderr);
    vfprintf(stderr, fmt, args);
    fputc('\n', stderr);
    va_end(args);
}

/* Append to the failure message (what was tried). */
static void tried(const char *fmt, ...) {
    size_t n = strlen(failure);
    if (n + 2 >= sizeof failure) return;
    va_list args;
    va_start(args, fmt);
    vsnprintf(failure + n, sizeof failure - n, fmt, args);
    va_end(args);
}

/* The folder of this shim (binaries/linux64/), with a trailing slash; "" if unknown. */
static void own_dir(char *dir, size_t size) {
    Dl_info info;
    dir[0] = '\0';
    if (!dladdr((void *)own_dir, &info) || !info.dli_fname) return;
    const char *slash = strrchr(info.dli_fname, '/');
    size_t n = slash ? (size_t)(slash - info.dli_fname) + 1 : 0;
    if (n >= size) return;
    memcpy(dir, info.dli_fname, n);
    dir[n] = '\0';
}

/* dlopen a libpython candidate; keep it if it is Python EHSS_PY_VERSION. */
static void *open_libpython(const char *path, const char *origin) {
    void *lib = dlopen(path, RTLD_NOW | RTLD_GLOBAL);
    if (!lib) {
        const char *why = dlerror();
        tried("\n  %s %s: %s", origin, path, why);
        note("%s %s: %s", origin, path, why);
        return NULL;
    }
    const char *(*version)(void) = (const char *(*)(void))dlsym(lib, "Py_GetVersion");
    const char *v = version ? version() : "";
    size_t n = strlen(EHSS_PY_VERSION);
    if (strncmp(v, EHSS_PY_VERSION, n) != 0 || (v[n] != '.' && v[n] != ' ' && v[n] != '\0')) {
        tried("\n  %s %s: is Python %.20s, not " EHSS_PY_VERSION, origin, path, v);
        note("%s %s: is Python %.20s, not " EHSS_PY_VERSION, origin, path, v);
        dlclose(lib);
        return NULL;
    }
    tried("\n  %s %s: loaded (Python %.*s)", origin, path, (int)strcspn(v, " "), v);
    note("loaded %s (%s, Python %.*s)", path, origin, (int)strcspn(v, " "), v);
    return lib;
}

/* The Python C API: in the process already, or a libpython loaded in the documented order. */
static void *find_python(void) {
    if (dlsym(RTLD_DEFAULT, "Py_IsInitialized")) {
        /* A Python host, or another FMU's shim loaded libpython already (RTLD_DEFAULT is
         * NULL in glibc, so return a real handle to the global scope). */
        note("the process has the Python C API: loading no libpython");
        return dlopen(NULL, RTLD_NOW);
    }
    const char *env = getenv("EHSS_LIBPYTHON");
    if (env && *env) return open_libpython(env, "EHSS_LIBPYTHON"); /* explicit: no fallback */
    void *lib = NULL;
    if (EHSS_LIBPYTHON_BUILD[0]) lib = open_libpython(EHSS_LIBPYTHON_BUILD, "build-time path");
    if (!lib) lib = open_libpython("libpython" EHSS_PY_VERSION ".so.1.0", "loader path");
    if (!lib) lib = open_libpython("libpython" EHSS_PY_VERSION ".so", "loader path");
    return lib;
}

/* The recorded site-packages (os.pathsep-separated) from resources/ehss_python.cfg. */
static void recorded_site_packages(const char *dir, char *out, size_t size) {
    char path[4096], line[8192];
    out[0] = '\0';
    if (snprintf(path, sizeof path, "%s../../resources/" CONFIG_NAME, dir) >= (int)sizeof path)
        return;
    FILE *f = fopen(path, "r");
    if (!f) return;
    while (fgets(line, sizeof line, f)) {
        if (strncmp(line, "site_packages=", 14) != 0) continue;
        line[strcspn(line, "\r\n")] = '\0';
        size_t n = strlen(line + 14);
        if (n < size) memcpy(out, line + 14, n + 1);
    }
    fclose(f);
}

/* Python source: a bytes literal of s (every byte hex-escaped, so any path is safe). */
static int bytes_literal(char *out, size_t size, const char *s) {
    size_t n = 0;
    if (size < 4) return -1;
    out[n++] = 'b';
    out[n++] = '"';
    for (; *s; s++) {
        if (n + 5 >= size) return -1;
        n += (size_t)snprintf(out + n, size - n, "\\x%02x", (unsigned char)*s);
    }
    out[n++] = '"';
    out[n] = '\0';
    return 0;
}

/* Start the interpreter the shim loaded; make numpy importable. 0 on success. */
static int start_python(void *py, const char *dir) {
    int (*is_init)(void) = (int (*)(void))dlsym(py, "Py_IsInitialized");
    void (*init)(int) = (void (*)(int))dlsym(py, "Py_InitializeEx");
    int (*run)(const char *) = (int (*)(const char *))dlsym(py, "PyRun_SimpleString");
    void *(*save)(void) = (void *(*)(void))dlsym(py, "PyEval_SaveThread");
    if (!is_init || !init || !run || !save) {
        tried("\n  the loaded libpython lacks the Python C API functions the shim needs");
        return -1;
    }
    if (is_init()) return 0; /* the host runs Python: its sys.path is its own business */
    char sites[4096], literal[16384], code[20480];
    const char *origin = "EHSS_SITE_PACKAGES";
    const char *env = getenv("EHSS_SITE_PACKAGES");
    if (env && *env) {
        snprintf(sites, sizeof sites, "%s", env);
    } else {
        origin = "resources/" CONFIG_NAME;
        recorded_site_packages(dir, sites, sizeof sites);
    }
    if (bytes_literal(literal, sizeof literal, sites) != 0) {
        tried("\n  site-packages path too long");
        return -1;
    }
    init(0); /* no signal handlers: the host owns them */
    /* Only when numpy is missing: the host Python's own packages come first. */
    snprintf(code, sizeof code,
             "def _ehss_paths(extra):\n"
             "    import os, site\n"
             "    try:\n"
             "        import numpy\n"
             "        return\n"
             "    except ImportError:\n"
             "        pass\n"
             "    for p in extra.decode('utf-8', 'surrogateescape').split(os.pathsep):\n"
             "        if p:\n"
             "            site.addsitedir(p)\n"
             "    import numpy\n"
             "try:\n"
             "    _ehss_paths(%s)\n"
             "finally:\n"
             "    del _ehss_paths\n",
             literal);
    int rc = run(code);
    save(); /* release the GIL: pythonfmu takes it per call */
    if (rc != 0) {
        tried("\n  numpy is not importable by that Python, neither from its own installation "
              "nor from %s (%s); the ImportError is on stderr",
              sites[0] ? sites : "(none recorded)", origin);
        return -1;
    }
    note("embedded Python started, numpy importable (fallback site-packages from %s: %s)",
         origin, sites);
    return 0;
}

/* Once per process: Python available, pythonfmu's binary loaded. 0 if ready. */
static int ensure_ready(void) {
    pthread_mutex_lock(&lock);
    if (state == 0) {
        char dir[4096], path[4096];
        state = -1;
        own_dir(dir, sizeof dir);
        snprintf(failure, sizeof failure, "ehss shim: cannot run this FMU; tried:");
        void *py = find_python();
        if (!py) {
            tried("\n  no libpython " EHSS_PY_VERSION " could be loaded");
        } else if (start_python(py, dir) == 0) {
            /* The library beside us: <id>.so -> <id>_pythonfmu.so */
            Dl_info info;
            size_t n = 0;
            if (dladdr((void *)ensure_ready, &info) && info.dli_fname)
                n = strlen(info.dli_fname);
            if (n > 3 && n + 16 < sizeof path) {
                memcpy(path, info.dli_fname, n - 3);
                strcpy(path + n - 3, "_pythonfmu.so");
                real = dlopen(path, RTLD_NOW | RTLD_LOCAL);
                if (real)
                    state = 1;
                else
                    tried("\n  loading %s: %s", path, dlerror());
            } else {
                tried("\n  cannot locate the shim's own file");
            }
        }
        if (state != 1) tried("\n%s", HINT);
    }
    int ok = state == 1;
    pthread_mutex_unlock(&lock);
    return ok ? 0 : -1;
}

static void *lookup(const char *name) {
    void *p = real ? dlsym(real, name) : NULL;
    if (!p) fprintf(stderr, "ehss shim: %s unavailable in the pythonfmu binary\n", name);
    return p;
}

/* One instance: the host's callbacks, ours for the real FMU, the worst logged status. */
typedef struct Wrap {
    fmi2CallbackFunctions host;
    fmi2CallbackFunctions mine;
    fmi2Component real;
    fmi2Status worst;
    struct Wrap *next;
} Wrap;

static Wrap *live = NULL; /* every instance this shim made and has not freed */

/* Report a call with a component this shim did not make (once: a host that ignored a
 * failed fmi2Instantiate may go on calling with NULL). */
static void unknown(const char *caller, fmi2Component c) {
    static int reported = 0;
    if (reported++) return;
    fprintf(stderr,
            "ehss shim: %s called with %p, not an instance of this FMU: fmi2Error (further "
            "such calls are not reported)\n",
            caller, c);
}

/* The instance c, if it is one of ours; else NULL (c is compared, never dereferenced). */
static Wrap *checked(fmi2Component c, const char *caller) {
    Wrap *w;
    pthread_mutex_lock(&lock);
    for (w = live; w && (void *)w != c; w = w->next) {
    }
    pthread_mutex_unlock(&lock);
    if (!w) unknown(caller, c);
    return w;
}

/* text as a printf format that prints text (% doubled): right in hosts that format the
 * message as FMI says and readable in those that print it as is. */
static void as_format(char *out, size_t size, const char *text) {
    size_t n = 0;
    for (; *text && n + 3 < size; text++) {
        if (*text == '%') out[n++] = '%';
        out[n++] = *text;
    }
    out[n] = '\0';
}

static void relay(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                  fmi2String category, fmi2String message, ...) {
    Wrap *w = (Wrap *)env;
    char text[8192], format[16384];
    va_list args;
    va_start(args, message);
    vsnprintf(text, sizeof text, message ? message : "", args);
    va_end(args);
    if (status > w->worst) w->worst = status;
    if (!w->host.logger) return;
    as_format(format, sizeof format, text);
    w->host.logger(w->host.componentEnvironment, name, status, category, format);
}

static fmi2Status judged(Wrap *w, fmi2Status s) {
    /* An error logged during the call makes the call an error (never a lesser status). */
    if (w->worst >= fmi2Error && s < fmi2Error) return fmi2Error;
    return s;
}

/* Forward a call to the instance's real component. Without a live instance (or the real
 * function), `refuse` fills the caller's outputs (its own memory, never the component):
 * some hosts (ecos) ignore the status and read them, e.g. strlen() a string. */
#define FORWARD_OR(name, params, args, refuse)                   \
    fmi2Status name params {                                     \
        static name##TYPE *f = NULL;                             \
        Wrap *w = checked(c, #name);                             \
        if (w && !f) f = (name##TYPE *)lookup(#name);            \
        if (!w || !f) {                                          \
            refuse;                                              \
            return fmi2Error;                                    \
        }                                                        \
        w->worst = fmi2OK;                                       \
        return judged(w, f args);                                \
    }
#define FORWARD(name, params, args) FORWARD_OR(name, params, args, (void)0)
#define FILL(v, n, value)                                                  \
    do {                                                                   \
        if (v)                                                             \
            for (size_t i_ = 0; i_ < (size_t)(n); i_++) (v)[i_] = (value); \
    } while (0)

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    if (ensure_ready() != 0) {
        fprintf(stderr, "%s\n", failure);
        if (cb && cb->logger) {
            char format[sizeof failure * 2];
            as_format(format, sizeof format, failure);
            cb->logger(cb->componentEnvironment, name ? name : "", fmi2Error, "logStatusError",
                       format);
        }
        return NULL;
    }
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
    pthread_mutex_lock(&lock);
    w->next = live;
    live = w;
    pthread_mutex_unlock(&lock);
    return (fmi2Component)w;
}

void fmi2FreeInstance(fmi2Component c) {
    static fmi2FreeInstanceTYPE *f = NULL;
    Wrap **p, *w = NULL;
    pthread_mutex_lock(&lock);
    for (p = &live; *p; p = &(*p)->next) {
        if ((void *)*p == c) {
            w = *p;
            *p = w->next;
            break;
        }
    }
    pthread_mutex_unlock(&lock);
    if (!w) {
        if (c) unknown("fmi2FreeInstance", c); /* NULL is allowed: nothing to free */
        return;
    }
    if (!f) f = (fmi2FreeInstanceTYPE *)lookup("fmi2FreeInstance");
    if (f) f(w->real);
    free(w);
}

FORWARD(fmi2SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]),
        (w->real, on, n, cats))
FORWARD(fmi2SetupExperiment,
        (fmi2Component c, fmi2Boolean tol_on, fmi2Real tol, fmi2Real t0, fmi2Boolean stop_on,
         fmi2Real t1),
        (w->real, tol_on, tol, t0, stop_on, t1))
FORWARD(fmi2EnterInitializationMode, (fmi2Component c), (w->real))
FORWARD(fmi2ExitInitializationMode, (fmi2Component c), (w->real))
FORWARD(fmi2Terminate, (fmi2Component c), (w->real))
FORWARD(fmi2Reset, (fmi2Component c), (w->real))
FORWARD_OR(fmi2GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]),
           (w->real, vr, n, v),
           FILL(v, n, 0.0))
FORWARD_OR(fmi2GetInteger,
           (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]),
           (w->real, vr, n, v),
           FILL(v, n, 0))
FORWARD_OR(fmi2GetBoolean,
           (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]),
           (w->real, vr, n, v),
           FILL(v, n, fmi2False))
FORWARD_OR(fmi2GetString,
           (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]),
           (w->real, vr, n, v),
           FILL(v, n, ""))
FORWARD(fmi2SetReal,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]),
        (w->real, vr, n, v))
FORWARD(fmi2SetInteger,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]),
        (w->real, vr, n, v))
FORWARD(fmi2SetBoolean,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]),
        (w->real, vr, n, v))
FORWARD(fmi2SetString,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]),
        (w->real, vr, n, v))
FORWARD_OR(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *s), (w->real, s),
           FILL(s, 1, NULL))
FORWARD(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (w->real, s))
FORWARD(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), (w->real, s))
FORWARD_OR(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *n),
           (w->real, s, n),
           FILL(n, 1, 0))
FORWARD(fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n),
        (w->real, s, b, n))
FORWARD_OR(fmi2DeSerializeFMUstate,
           (fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s), (w->real, b, n, s),
           FILL(s, 1, NULL))
FORWARD_OR(fmi2GetDirectionalDerivative,
           (fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[],
            size_t nz, const fmi2Real dv[], fmi2Real dz[]),
           (w->real, u, nu, z, nz, dv, dz),
           FILL(dz, nz, 0.0))
FORWARD(fmi2SetRealInputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[],
         const fmi2Real v[]),
        (w->real, vr, n, o, v))
FORWARD_OR(fmi2GetRealOutputDerivatives,
           (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[],
            fmi2Real v[]),
           (w->real, vr, n, o, v),
           FILL(v, n, 0.0))
FORWARD(fmi2DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior),
        (w->real, t, h, no_prior))
FORWARD(fmi2CancelStep, (fmi2Component c), (w->real))
FORWARD_OR(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v),
           (w->real, k, v),
           FILL(v, 1, fmi2Error))
FORWARD_OR(fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v),
           (w->real, k, v),
           FILL(v, 1, 0.0))
FORWARD_OR(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v),
           (w->real, k, v),
           FILL(v, 1, 0))
FORWARD_OR(fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v),
           (w->real, k, v),
           FILL(v, 1, fmi2False))
FORWARD_OR(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String *v),
           (w->real, k, v),
           FILL(v, 1, ""))
