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
 * 2. Packages. When the shim starts the interpreter itself, it names the loaded library
 *    as the program, so the interpreter's prefix is that library's installation (never a
 *    python3 or venv found on PATH). When numpy is not importable there, it adds
 *    $EHSS_SITE_PACKAGES, else the build's site-packages recorded in
 *    resources/ehss_python.cfg, with site.addsitedir (so .pth files work). With
 *    EHSS_VERBOSE=1 it says which of the two numpy came from.
 * 3. Clean failure. Without a usable Python, fmi2Instantiate logs what was tried and how
 *    to fix it (host logger and stderr) and returns NULL. Every other entry point checks
 *    that its component is a live instance of this shim (by address, never reading it)
 *    and returns fmi2Error otherwise, with its outputs set to 0 or "".
 * 4. Error status. pythonfmu can only answer fmi2Fatal (a Python exception, which also
 *    destroys the instance) or fmi2Discard (do_step returning False). The slaves log a
 *    rejected parameter or input with status fmi2Error and carry on; the shim relays the
 *    log and turns the call's status into fmi2Error (fmi2Warning) when such a message was
 *    logged during it, as the standard expects.
 * 5. No call sequence or value crashes the process (docs/robustness.md). The shim keeps
 *    each instance's FMI 2.0 co-simulation state (instantiated, initializationMode,
 *    stepComplete, stepFailed, terminated, error, fatal) and refuses, with fmi2Error and a
 *    message naming the call and the state, any call the standard does not allow there.
 *    It checks arguments pythonfmu would dereference or misread before forwarding: NULL
 *    arrays, value references against resources/ehss_variables.txt (type, causality,
 *    fixed parameters after initialisation), strings that are NULL or not UTF-8, a
 *    non-finite time, a step size that is not > 0 and finite. Such a refused call has no
 *    effect; an error the model reports moves the instance to the error state, from which
 *    getters, fmi2SetFMUstate, fmi2Reset, fmi2Terminate and fmi2FreeInstance work.
 * 6. FMU states. pythonfmu's fmi2FreeFMUstate releases the Python object without
 *    clearing the host's pointer, and every state function uses whatever pointer it is
 *    given: a second free, or a set/serialize after a free, releases or reads a dead
 *    object (the heap corruption of issue #11). The shim hands out its own handles,
 *    forwards only handles it made for that instance, clears the pointer on free, frees
 *    what is left at fmi2FreeInstance, and frames serialized states with a header (magic,
 *    GUID hash, length, checksum, machine state) checked before pythonfmu sees the bytes.
 * 7. Fatal. After fmi2Fatal pythonfmu's instance holds Python objects it has released;
 *    any further call into it (fmi2FreeInstance included) crashes or corrupts the heap.
 *    The shim never forwards a call to an instance after fmi2Fatal: every call returns
 *    fmi2Error naming the call that was fatal, and fmi2FreeInstance frees only the shim's
 *    part (the pythonfmu instance is left allocated, a few hundred bytes).
 * 8. Process exit. pythonfmu 0.7.0 keeps its interpreter guard in a global
 *    std::shared_ptr. At exit() its C++ static destructor runs among the exit handlers,
 *    and afterwards its ELF destructor onLibraryUnload (run by _dl_fini) calls
 *    finalizePythonInterpreter(), which assigns to that destroyed shared_ptr: it
 *    decrements the freed control block (a 128-byte use after free, found with valgrind)
 *    and, with several copies of the binary in one process, corrupts the heap ("corrupted
 *    double-linked list", SIGABRT after main returned). dlclose() runs the two in the
 *    right order; exit() does not. The shim releases the guard itself from an exit
 *    handler registered after pythonfmu's (exit handlers run in reverse order), so both
 *    of pythonfmu's later calls find an empty shared_ptr. The handler belongs to the shim:
 *    if a host dlclose()s the shim it runs then, which is safe because the shim never
 *    dlclose()s pythonfmu's binary (a future dlclose of it must clear release_guard first).
 * 9. Fast values. Every fmi2GetReal/fmi2SetReal through pythonfmu costs a GIL round
 *    trip, Python lists and a Python method call (about 3 us). Each instance therefore
 *    owns a value slab (FastValues: value slots and, per value reference, the slot
 *    the slave serves it from, or -1). During the fmi2Instantiate and fmi2Reset that
 *    create the Python slave, ehss_fast_values() returns that instance's slab; the slave
 *    (ehss_fmu/fmi/slave.py) finds this shim already loaded (dlopen RTLD_NOLOAD), fills
 *    the slab with its Real inputs and outputs and sets `attached`. From then on a get or
 *    set whose value references are all served is answered here, after the same checks
 *    (state, value references, NULL arrays), without entering Python; any other call is
 *    forwarded as before, and the slave reads and writes the slab for the served ones.
 *    The slave reads its inputs from the slab when a step or the initialisation starts
 *    and writes its outputs when it ends (and on fmi2SetFMUstate), so the values a host
 *    sees are those of the forwarded path. EHSS_NO_FAST_VALUES=1 (read by the slave)
 *    turns the path off.
 * 10. Thread states. pythonfmu takes the GIL with PyGILState_Ensure/Release around each
 *    call; on a host thread without a Python thread state that creates and destroys one
 *    every time. The shim keeps one per calling thread instead (keep_thread_state).
 * 11. Compiled steps. A slave may arm a step of this shim for its next fmi2DoStep
 *    (FastValues.step and .ctx; ehss_fmu/fmi/fast_step.py): the plant's kernel step
 *    without sensor noise, the controller's compiled backstepping law on a block of
 *    reference samples. fmi2DoStep calls it after its own checks; it repeats the slave's
 *    Python step operand for operand, on the slab, without entering Python, and where that
 *    step would do anything else (an input or a result it would refuse, a warning, a
 *    changed bound input, a sample outside the block) it changes nothing and the call is
 *    forwarded as before. After a compiled step `stepped` is set; the slave brings its
 *    Python side up to date from the slab before it next runs. fmi2LastSuccessfulTime is
 *    answered here after a compiled step (pythonfmu did not see it).
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <math.h>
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
static void (*release_guard)(void); /* its finalizePythonInterpreter (point 8) */
static void release_pythonfmu_guard(void) {
    if (release_guard) release_guard();
}

/* Point 10: the Python C API functions that keep a calling thread's Python state. */
static int (*gil_check)(void);   /* PyGILState_Check */
static int (*gil_ensure)(void);  /* PyGILState_Ensure (PyGILState_STATE is an enum) */
static void *(*gil_save)(void);  /* PyEval_SaveThread */
static __thread int thread_kept = 0;

/* pythonfmu brackets every call with PyGILState_Ensure/Release. On a thread that has no
 * Python thread state (a C or C++ host's worker thread, as libcosim steps on) that pair
 * creates one and destroys it again, per call. The shim makes each such thread's state
 * once and keeps it: Ensure here creates it and takes the GIL, SaveThread gives the GIL
 * back and leaves the state (and the Ensure count of 1) in place, so pythonfmu's pairs
 * only take and give the GIL. A thread that holds the GIL already is left alone. */
static void keep_thread_state(void) {
    if (thread_kept || !gil_ensure) return;
    if (gil_check()) return;
    gil_ensure();
    gil_save();
    thread_kept = 1;
}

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
    /* Name the loaded library as the program: with no name the embedded interpreter
     * searches PATH for "python3" and adopts whatever installation or venv comes first
     * there, so numpy would come from an unrelated environment and EHSS_SITE_PACKAGES
     * could never take effect. From the library's own path the prefix search finds the
     * installation the library belongs to. */
    void (*set_name)(const wchar_t *) =
        (void (*)(const wchar_t *))dlsym(py, "Py_SetProgramName");
    wchar_t *(*decode)(const char *, size_t *) =
        (wchar_t * (*)(const char *, size_t *)) dlsym(py, "Py_DecodeLocale");
    Dl_info where;
    if (set_name && decode && dladdr((void *)init, &where) && where.dli_fname &&
        strchr(where.dli_fname, '/')) {
        static wchar_t *program; /* must outlive the interpreter */
        program = decode(where.dli_fname, NULL);
        if (program) set_name(program);
    }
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
             "        os.environ['EHSS_SHIM_NUMPY'] = 'own:' + numpy.__file__\n"
             "        return\n"
             "    except ImportError:\n"
             "        pass\n"
             "    for p in extra.decode('utf-8', 'surrogateescape').split(os.pathsep):\n"
             "        if p:\n"
             "            site.addsitedir(p)\n"
             "    import numpy\n"
             "    os.environ['EHSS_SHIM_NUMPY'] = 'fallback:' + numpy.__file__\n"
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
    /* Say where numpy came from: the Python's own installation, or the fallback. */
    const char *found = getenv("EHSS_SHIM_NUMPY");
    if (found && strncmp(found, "own:", 4) == 0) {
        note("embedded Python started, numpy from its own installation: %s "
             "(fallback site-packages not needed: %s from %s)",
             found + 4, sites[0] ? sites : "(none)", origin);
    } else {
        note("embedded Python started, numpy from the fallback site-packages of %s (%s): %s",
             origin, sites, found ? found + 9 : "?");
    }
    unsetenv("EHSS_SHIM_NUMPY");
    return 0;
}

static void load_variables(const char *dir);

/* Once per process: Python available, pythonfmu's binary loaded, the variable table
 * read. 0 if ready. */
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
            *(void **)&gil_check = dlsym(py, "PyGILState_Check");
            *(void **)&gil_ensure = dlsym(py, "PyGILState_Ensure");
            *(void **)&gil_save = dlsym(py, "PyEval_SaveThread");
            if (!gil_check || !gil_ensure || !gil_save) gil_ensure = NULL; /* not kept */
            /* The library beside us: <id>.so -> <id>_pythonfmu.so */
            Dl_info info;
            size_t n = 0;
            if (dladdr((void *)ensure_ready, &info) && info.dli_fname)
                n = strlen(info.dli_fname);
            if (n > 3 && n + 16 < sizeof path) {
                memcpy(path, info.dli_fname, n - 3);
                strcpy(path + n - 3, "_pythonfmu.so");
                real = dlopen(path, RTLD_NOW | RTLD_LOCAL);
                if (real) {
                    state = 1;
                    load_variables(dir);
                    /* After dlopen: pythonfmu's static destructor is registered by now. */
                    *(void **)&release_guard = dlsym(real, "finalizePythonInterpreter");
                    if (release_guard) atexit(release_pythonfmu_guard);
                    else note("pythonfmu binary without finalizePythonInterpreter: exit unguarded");
                }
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

/* ------------------------------------------------------------------ variable table */
/* resources/ehss_variables.txt (written by `ehss build`): "guid=<guid>", then one line
 * per variable: "<vr> <type R|I|B|S> <causality> <variability> <name>". */
#define VARS_NAME "ehss_variables.txt"
#define MAX_VARS 65536
static int nvars = -1; /* -1: no table (checks on types and causality are skipped) */
static char *vkind, *vcaus, *vvar;
static char **vname;
static char guid_text[256];

static void load_variables(const char *dir) {
    char path[4096], line[1024];
    if (snprintf(path, sizeof path, "%s../../resources/" VARS_NAME, dir) >= (int)sizeof path)
        return;
    FILE *f = fopen(path, "r");
    if (!f) {
        note("no %s: value references are not checked", path);
        return;
    }
    /* Two passes: the arrays are as long as the largest value reference needs (a host may
     * unload and reload the shim per instance: no fixed-size tables). */
    int n = 0;
    for (int pass = 0; pass < 2; pass++) {
        rewind(f);
        while (fgets(line, sizeof line, f)) {
            line[strcspn(line, "\r\n")] = '\0';
            if (strncmp(line, "guid=", 5) == 0) {
                snprintf(guid_text, sizeof guid_text, "%.255s", line + 5);
                continue;
            }
            unsigned vr;
            char kind, caus[32], var[32], name[512];
            if (sscanf(line, "%u %c %31s %31s %511s", &vr, &kind, caus, var, name) != 5) continue;
            if (vr >= MAX_VARS) continue;
            if (pass == 0) {
                if ((int)vr + 1 > n) n = (int)vr + 1;
                continue;
            }
            vkind[vr] = kind;
            vcaus[vr] = caus[0]; /* p(arameter) i(nput) o(utput) l(ocal) c(alculated) ... */
            vvar[vr] = var[0];   /* f(ixed) t(unable) c(ontinuous) d(iscrete) ... */
            free(vname[vr]);
            vname[vr] = strdup(name);
        }
        if (pass == 0) {
            vkind = calloc(n + 1, 1);
            vcaus = calloc(n + 1, 1);
            vvar = calloc(n + 1, 1);
            vname = calloc(n + 1, sizeof(char *));
            if (!vkind || !vcaus || !vvar || !vname) break;
        } else {
            nvars = n;
        }
    }
    fclose(f);
}

/* The table, when the host unloads the shim. */
__attribute__((destructor)) static void unload_variables(void) {
    if (vname)
        for (int i = 0; i < nvars; i++) free(vname[i]);
    free(vname);
    free(vkind);
    free(vcaus);
    free(vvar);
    vname = NULL;
    vkind = vcaus = vvar = NULL;
    nvars = -1;
}

static void release_retired(void);
__attribute__((destructor)) static void unload_retired(void) { release_retired(); }

/* FNV-1a, 64 bit: the integrity check of serialized states. */
static unsigned long long fnv1a(const void *data, size_t n) {
    const unsigned char *p = data;
    unsigned long long h = 1469598103934665603ULL;
    for (size_t i = 0; i < n; i++) h = (h ^ p[i]) * 1099511628211ULL;
    return h;
}

/* ------------------------------------------------------------------ state machine */
/* The FMI 2.0 co-simulation states (stepInProgress/stepCanceled cannot occur: every
 * fmi2DoStep completes before it returns). */
enum {
    INSTANTIATED = 1,
    INIT_MODE = 2,
    STEP_COMPLETE = 4,
    STEP_FAILED = 8,
    TERMINATED = 16,
    ERROR_STATE = 32,
    FATAL_STATE = 64
};
#define ANY (INSTANTIATED | INIT_MODE | STEP_COMPLETE | STEP_FAILED | TERMINATED | ERROR_STATE)
#define GETTABLE (INIT_MODE | STEP_COMPLETE | STEP_FAILED | TERMINATED | ERROR_STATE)
#define SETTABLE (INSTANTIATED | INIT_MODE | STEP_COMPLETE)
/* fmi2Terminate also from the error state, so that a host's terminate-then-free cleanup
 * after a failed call works. */
#define TERMINABLE (STEP_COMPLETE | STEP_FAILED | ERROR_STATE)
#define STATUS_QUERY (STEP_COMPLETE | STEP_FAILED | TERMINATED)

static const char *phase_name(int phase) {
    switch (phase) {
    case INSTANTIATED: return "instantiated";
    case INIT_MODE: return "initializationMode";
    case STEP_COMPLETE: return "stepComplete";
    case STEP_FAILED: return "stepFailed";
    case TERMINATED: return "terminated";
    case ERROR_STATE: return "error";
    case FATAL_STATE: return "fatal";
    default: return "unknown";
    }
}

static void phase_list(char *out, size_t size, int mask) {
    out[0] = '\0';
    for (int bit = INSTANTIATED; bit <= FATAL_STATE; bit <<= 1) {
        if (!(mask & bit)) continue;
        size_t n = strlen(out);
        snprintf(out + n, size - n, "%s%s", n ? ", " : "", phase_name(bit));
    }
}

/* An FMU state this shim handed out: the pythonfmu state and the machine state then. */
typedef struct Saved {
    void *real;
    int phase;
    struct Saved *next;
} Saved;

/* Serialized state: this header, then pythonfmu's bytes. */
typedef struct {
    char magic[8];
    unsigned long long guid_hash;
    unsigned long long phase;
    unsigned long long length;
    unsigned long long hash;
} Header;
static const char MAGIC[8] = {'E', 'H', 'S', 'S', 'S', 'T', '0', '1'};

/* Points 9 and 11. The layout is shared with ehss_fmu/fmi/slave.py (_FastValues): keep
 * both. */
#define FAST_MAGIC "EHSSFV01"
/* Point 11: a step done here; 0 done, else nothing changed and the step is forwarded. */
typedef int (*FastStep)(void *ctx, double *values, double t, double h);
typedef struct {
    char magic[8];
    int version;            /* 2 */
    int n;                  /* value references 0 .. n-1 (the variable table's) */
    double *values;         /* n slots of values (the slave chooses the layout) */
    int *slot;              /* n: the slot of each value reference; -1 = not served */
    int attached;           /* set to 1 by the slave once values and slot are filled */
    int stepped;            /* point 11: set here after a compiled step; the slave clears it */
    FastStep step;          /* point 11: set by the slave (NULL: every step forwarded) */
    void *ctx;              /* its argument */
    long long compiled;     /* point 11: the compiled steps of this slave */
} FastValues;

/* One instance: the host's callbacks, ours for the real FMU, the worst logged status,
 * the machine state, the FMU states handed out. */
typedef struct Wrap {
    fmi2CallbackFunctions host;
    fmi2CallbackFunctions mine;
    fmi2Component real;
    fmi2Status worst;
    int phase;
    int debug;               /* the host's debug logging: messages below fmi2Warning */
    char name[256];          /* instance name, for the shim's own messages */
    char lost_in[64];        /* the call that returned fmi2Fatal */
    Saved *states;
    FastValues fast;         /* point 9; its arrays follow the struct in one allocation */
    int last_fast;           /* point 11: the last step was a compiled one, ending at */
    double last_time;        /* this time (fmi2LastSuccessfulTime; pythonfmu keeps its own
                                through fmi2SetFMUstate and fmi2Reset, and so does this) */
    struct Wrap *next;
} Wrap;

static Wrap *live = NULL; /* every instance this shim made and has not freed */

/* Freed instances and states stay allocated for the next QUARANTINE frees, so that a host
 * calling with a pointer it has just freed gets fmi2Error, not a new object that malloc
 * happened to put at the same address. */
#define QUARANTINE 128
static void *retired[QUARANTINE];
static int retired_next = 0;

static void release_retired(void) {
    for (int i = 0; i < QUARANTINE; i++) {
        free(retired[i]);
        retired[i] = NULL;
    }
}

static void retire(void *p) {
    pthread_mutex_lock(&lock);
    free(retired[retired_next]);
    retired[retired_next] = p;
    retired_next = (retired_next + 1) % QUARANTINE;
    pthread_mutex_unlock(&lock);
}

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

static const char *category_of(fmi2Status status) {
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

static void emit(Wrap *w, fmi2String name, fmi2Status status, fmi2String category,
                 const char *text) {
    char format[16384];
    if (!w->host.logger) return;
    if (status < fmi2Warning && !w->debug) return; /* warnings and errors always reach it */
    as_format(format, sizeof format, text);
    w->host.logger(w->host.componentEnvironment, name ? name : w->name, status,
                   category ? category : category_of(status), format);
}

static void relay(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                  fmi2String category, fmi2String message, ...) {
    Wrap *w = (Wrap *)env;
    char text[8192];
    va_list args;
    va_start(args, message);
    vsnprintf(text, sizeof text, message ? message : "", args);
    va_end(args);
    if (status > w->worst && status <= fmi2Fatal) w->worst = status;
    emit(w, name, status, category, text);
}

/* The shim's own message about a call, with status fmi2Error. */
static void refuse(Wrap *w, const char *fmt, ...) {
    char text[8192];
    va_list args;
    va_start(args, fmt);
    vsnprintf(text, sizeof text, fmt, args);
    va_end(args);
    emit(w, NULL, fmi2Error, NULL, text);
}

/* w if the call is allowed in w's state; otherwise log why and return NULL. */
static Wrap *admit(Wrap *w, const char *call, int mask) {
    char allowed[256];
    if (!w) return NULL;
    if (w->phase == FATAL_STATE) {
        refuse(w, "%s: the instance was lost when %s returned fmi2Fatal; only "
                  "fmi2FreeInstance is possible", call, w->lost_in);
        return NULL;
    }
    if (!(w->phase & mask)) {
        phase_list(allowed, sizeof allowed, mask);
        refuse(w, "%s: not allowed in state %s (allowed in: %s)", call, phase_name(w->phase),
               allowed);
        return NULL;
    }
    w->worst = fmi2OK;
    return w;
}

/* The call's status: an error logged during it makes it an error, a warning a warning.
 * The machine moves to `next` on success, to error or fatal on failure. */
static fmi2Status judged(Wrap *w, const char *call, fmi2Status s, int next) {
    if (s < fmi2OK || s > fmi2Pending) s = fmi2Fatal; /* not a status: trust nothing */
    if (w->worst >= fmi2Error && s < fmi2Error) s = fmi2Error;
    if (w->worst == fmi2Warning && s == fmi2OK) s = fmi2Warning;
    if (s == fmi2Fatal) {
        w->phase = FATAL_STATE;
        snprintf(w->lost_in, sizeof w->lost_in, "%s", call);
    } else if (s == fmi2Error) {
        w->phase = ERROR_STATE;
    } else if (next) {
        w->phase = next;
    }
    return s;
}

/* Every call forwarded to pythonfmu's binary (which then enters Python) goes through
 * here: the thread's Python state is kept first (point 10). */
#define REAL(name) \
    keep_thread_state(); \
    static name##TYPE *f_ = NULL; \
    if (!f_) f_ = (name##TYPE *)lookup(#name)

/* A NULL array with n > 0 (pythonfmu would read or write through it). */
static int null_array(Wrap *w, const char *call, const void *p, size_t n, const char *what) {
    if (n > 0 && !p) {
        refuse(w, "%s: %s is NULL with %zu elements", call, what, n);
        return 1;
    }
    return 0;
}

static const char *type_name(char kind) {
    switch (kind) {
    case 'R': return "Real";
    case 'I': return "Integer";
    case 'B': return "Boolean";
    case 'S': return "String";
    default: return "unknown";
    }
}

/* Check value references: each names a variable of type `kind`; for setting, one that
 * may be set in the current state. 0 if all are fine. */
static int bad_refs(Wrap *w, const char *call, const fmi2ValueReference vr[], size_t n,
                    char kind, int setting) {
    if (null_array(w, call, vr, n, "the value reference array")) return 1;
    if (n > MAX_VARS * 16) {
        refuse(w, "%s: nvr = %zu is implausibly large", call, n);
        return 1;
    }
    if (nvars < 0) return 0;
    for (size_t i = 0; i < n; i++) {
        fmi2ValueReference r = vr[i];
        if (r >= (fmi2ValueReference)nvars || !vkind[r]) {
            refuse(w, "%s: value reference %u is not a variable of this FMU", call, r);
            return 1;
        }
        if (vkind[r] != kind) {
            refuse(w, "%s: %s (value reference %u) is a %s variable, not %s", call, vname[r], r,
                   type_name(vkind[r]), type_name(kind));
            return 1;
        }
        if (!setting) continue;
        if (vcaus[r] != 'p' && vcaus[r] != 'i') {
            refuse(w, "%s: %s is not a parameter or an input and cannot be set", call,
                   vname[r]);
            return 1;
        }
        if (vcaus[r] == 'p' && vvar[r] == 'f' && !(w->phase & (INSTANTIATED | INIT_MODE))) {
            refuse(w, "%s: %s is a fixed parameter: it can be set only before "
                      "fmi2ExitInitializationMode (state %s)", call, vname[r],
                   phase_name(w->phase));
            return 1;
        }
    }
    return 0;
}

/* Offset of the first invalid UTF-8 sequence in s, or -1 (pythonfmu cannot convert it). */
static long bad_utf8(const char *s) {
    const unsigned char *p = (const unsigned char *)s;
    for (long i = 0; p[i];) {
        unsigned char b = p[i];
        int len = b < 0x80 ? 1 : (b >> 5) == 6 ? 2 : (b >> 4) == 14 ? 3 : (b >> 3) == 30 ? 4 : 0;
        if (!len) return i;
        unsigned cp = len == 1 ? b : b & (0x7F >> len);
        for (int k = 1; k < len; k++) {
            if ((p[i + k] & 0xC0) != 0x80) return i;
            cp = (cp << 6) | (p[i + k] & 0x3F);
        }
        if ((len == 2 && cp < 0x80) || (len == 3 && cp < 0x800) || (len == 4 && cp < 0x10000) ||
            cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF))
            return i;
        i += len;
    }
    return -1;
}

/* The saved state s of w, or NULL (s is compared, never dereferenced). */
static Saved *saved_of(Wrap *w, fmi2FMUstate s) {
    Saved *p;
    for (p = w->states; p && (void *)p != s; p = p->next) {
    }
    return p;
}

static void forget(Wrap *w, Saved *s) {
    Saved **p;
    for (p = &w->states; *p; p = &(*p)->next) {
        if (*p == s) {
            *p = s->next;
            break;
        }
    }
    retire(s);
}

/* Free a pythonfmu state (never after fmi2Fatal: pythonfmu then holds freed objects). */
static void free_real_state(Wrap *w, void *state) {
    REAL(fmi2FreeFMUstate);
    if (f_ && w->phase != FATAL_STATE) f_(w->real, &state);
}

static Saved *unknown_state(Wrap *w, const char *call, fmi2FMUstate s) {
    Saved *p = saved_of(w, s);
    if (!p)
        refuse(w, "%s: %p is not an FMU state of this instance (never made by it, made by "
                  "another instance, or freed already)", call, (void *)s);
    return p;
}

/* ------------------------------------------------------------------ entry points */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

/* ------------------------------------------------------------------ fast values */
/* Point 9: the slab of the instance whose Python slave this thread is creating, else
 * NULL. pythonfmu runs the slave's constructor on the calling thread; were it to run it
 * on another, the slave would find NULL and every call would simply be forwarded. Per
 * thread, so that instances made at the same time on several threads need no lock. */
static __thread FastValues *pending = NULL;

/* Called by the Python slave from its constructor (ctypes). */
__attribute__((visibility("default"))) FastValues *ehss_fast_values(void) { return pending; }

static void init_fast(Wrap *w, size_t n) {
    memcpy(w->fast.magic, FAST_MAGIC, sizeof w->fast.magic);
    w->fast.version = 2;
    w->fast.n = (int)n;
    w->fast.values = n ? (double *)(w + 1) : NULL;
    w->fast.slot = n ? (int *)(w->fast.values + n) : NULL;
}

/* Around a forwarded call that creates the Python slave (instantiate, reset): the slab is
 * offered afresh and served only if the new slave attaches it. */
static void offer_fast(Wrap *w) {
    w->fast.attached = 0;
    w->fast.step = NULL; /* the old slave's context dies with it */
    w->fast.ctx = NULL;
    w->fast.stepped = 0;
    w->fast.compiled = 0;
    for (int i = 0; i < w->fast.n; i++) w->fast.slot[i] = -1;
    pending = w->fast.n ? &w->fast : NULL;
}

static void end_offer(void) { pending = NULL; }

/* 1 if every value reference is served from the slab (already checked to be Reals). */
static int served(const Wrap *w, const fmi2ValueReference vr[], size_t n) {
    if (!w->fast.attached) return 0;
    const int *slot = w->fast.slot;
    fmi2ValueReference m = (fmi2ValueReference)w->fast.n;
    for (size_t i = 0; i < n; i++)
        if (vr[i] >= m || slot[vr[i]] < 0 || slot[vr[i]] >= w->fast.n) return 0;
    return 1;
}

static int fast_get(Wrap *w, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    if (!served(w, vr, n)) return 0;
    const double *values = w->fast.values;
    const int *slot = w->fast.slot;
    for (size_t i = 0; i < n; i++) v[i] = values[slot[vr[i]]];
    return 1;
}

static int fast_set(Wrap *w, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    if (!served(w, vr, n)) return 0;
    double *values = w->fast.values;
    const int *slot = w->fast.slot;
    for (size_t i = 0; i < n; i++) values[slot[vr[i]]] = v[i];
    return 1;
}

/* ------------------------------------------------------------------ compiled steps */
/* Point 11. The contexts are shared with ehss_fmu/fmi/fast_step.py: keep both layouts.
 * Each step repeats its slave's Python step for the case the slave armed it for, operand
 * for operand, and gives up (returns 1, nothing changed) wherever that step would do
 * anything else: a bad input, an error, a warning, a sample outside the reference block. */

/* The plant (PlantSlave.on_do_step, Plant.step, PlantSlave._publish) without noise. */
typedef struct {
    int (*advance)(const double *c, double *io); /* ehss_plant_step(_valve) */
    const double *c;                             /* its constants */
    int n;                                       /* 3 states, or 5 with the spool */
    int slot_u, slot_F;                          /* inputs */
    int slot_y, slot_v, slot_p, slot_xv, slot_Q, slot_ym, slot_pm; /* outputs */
    double res_y, res_p;                         /* sensor resolutions (0: none) */
    double state[5];                             /* the plant's state, kept here */
} PlantCtx;

/* Python's round() of a float: to the nearest integer, ties to even, in any FPU mode. */
static double round_half_even(double x) {
    double r = floor(x), d = x - r;
    if (d > 0.5 || (d == 0.5 && fmod(r, 2.0) != 0.0)) r += 1.0;
    return r;
}

static double quantise(double x, double resolution) {
    return resolution <= 0.0 ? x : resolution * floor(x / resolution + 0.5);
}

__attribute__((visibility("default"))) int ehss_fast_plant_step(void *ctx, double *values,
                                                                double t, double h) {
    PlantCtx *x = ctx;
    double u = values[x->slot_u], F = values[x->slot_F];
    if (!isfinite(u) || !isfinite(F)) return 1;
    double io[12] = {t, h, u, F, 0.0};
    memcpy(io + 5, x->state, sizeof(double) * x->n);
    x->advance(x->c, io);
    for (int i = 0; i < x->n; i++)
        if (!isfinite(io[5 + i])) return 1;
    /* Python's math.floor raises on an infinite quotient (a tiny resolution): its error */
    if ((x->res_y > 0.0 && !isfinite(io[5] / x->res_y + 0.5)) ||
        (x->res_p > 0.0 && !isfinite(io[7] / x->res_p + 0.5)))
        return 1;
    memcpy(x->state, io + 5, sizeof(double) * x->n);
    values[x->slot_y] = io[5];
    values[x->slot_v] = io[6];
    values[x->slot_p] = io[7];
    values[x->slot_xv] = io[5 + x->n];
    values[x->slot_Q] = io[6 + x->n];
    values[x->slot_ym] = quantise(io[5], x->res_y);
    values[x->slot_pm] = quantise(io[7], x->res_p);
    return 0;
}

/* The controller (ControllerSlave._do_step with a compiled backstepping law, no valve
 * model, a built-in reference, after the first step). */
#define MAX_BOUND_INPUTS 16
#define MAX_INTERNALS 32
typedef struct {
    double (*law)(const double *c, double *s); /* ehss_ctrl_step */
    const double *c;
    double *s;                     /* the law's state */
    double *saved;                 /* room for a copy of it */
    int n_state;
    int in_y, in_r0, out0;         /* indices in s */
    int flags;                     /* index in s of the three governor flags; -1: none */
    int needs_u;                   /* index in s of the c_u flag */
    int warned;                    /* bits 0-3: c_y, c_v, c_p, c_u already reported */
    int uses_v;
    const double *rows;            /* jets of samples block_k .. block_k + block_n, 4 each */
    long long block_k, block_n;
    double h, t_start, tolerance;  /* the fixed step, t_start, GRID_TOLERANCE */
    int slot_y, slot_v, slot_p;
    int slot_u, slot_e, slot_yd, slot_dyd;
    int n_bounds;
    int slot_bound[MAX_BOUND_INPUTS];
    double bound_key[MAX_BOUND_INPUTS];
    int n_internals;
    int slot_internal[MAX_INTERNALS];
    int mode;                      /* index in s of the law's latched mode; -1: none */
} ControllerCtx;

__attribute__((visibility("default"))) int ehss_fast_controller_step(void *ctx, double *values,
                                                                     double t, double h) {
    ControllerCtx *x = ctx;
    if (h != x->h && !(fabs(h - x->h) <= 1e-9 * fmax(fabs(h), fabs(x->h)))) return 1;
    double y = values[x->slot_y], v = values[x->slot_v], p = values[x->slot_p];
    if (!(isfinite(y) && isfinite(p) && (isfinite(v) || !x->uses_v))) return 1;
    for (int i = 0; i < x->n_bounds; i++)
        if (!(values[x->slot_bound[i]] == x->bound_key[i])) return 1;
    if (t <= x->t_start + 0.5 * h) return 1; /* the first step checks the initial state */
    double k = round_half_even((t - x->t_start) / x->h);
    if (fabs(x->t_start + k * x->h - t) > x->tolerance * x->h) return 1;
    if (!(k >= (double)x->block_k && k < (double)(x->block_k + x->block_n))) return 1;
    const double *jet = x->rows + 4 * (long long)(k - (double)x->block_k), *next = jet + 4;
    double *s = x->s;
    memcpy(x->saved, s, sizeof(double) * x->n_state);
    s[x->in_y] = y, s[x->in_y + 1] = v, s[x->in_y + 2] = p;
    for (int j = 0; j < 4; j++) s[x->in_r0 + j] = jet[j];
    double u = x->law(x->c, s);
    int shaped = 0;
    if (x->flags >= 0)
        shaped = (s[x->flags] != 0.0) | (s[x->flags + 1] != 0.0) << 1 |
                 (s[x->flags + 2] != 0.0) << 2 | (s[x->needs_u] != 0.0) << 3;
    int mode_changed = x->mode >= 0 && s[x->mode] != x->saved[x->mode]; /* it warns */
    if ((shaped & ~x->warned) || mode_changed || !isfinite(u)) { /* warning, error: Python's */
        memcpy(s, x->saved, sizeof(double) * x->n_state);
        return 1;
    }
    values[x->slot_u] = u;
    values[x->slot_e] = y - jet[0];
    for (int i = 0; i < x->n_internals; i++) values[x->slot_internal[i]] = s[x->out0 + i];
    values[x->slot_yd] = next[0];
    values[x->slot_dyd] = next[1];
    return 0;
}

static void instantiate_failed(const fmi2CallbackFunctions *cb, fmi2String name,
                               const char *text) {
    fprintf(stderr, "%s\n", text);
    if (cb && cb->logger) {
        char format[sizeof failure * 2];
        as_format(format, sizeof format, text);
        cb->logger(cb->componentEnvironment, name ? name : "", fmi2Error, "logStatusError",
                   format);
    }
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    char why[512] = "";
    if (!cb) snprintf(why, sizeof why, "no callback functions (NULL)");
    else if (!name) snprintf(why, sizeof why, "instanceName is NULL");
    else if (!resources) snprintf(why, sizeof why, "fmuResourceLocation is NULL");
    else if (type != fmi2CoSimulation)
        snprintf(why, sizeof why, "fmuType %d: this FMU supports co-simulation only", (int)type);
    else if (bad_utf8(name) >= 0 || bad_utf8(resources) >= 0)
        snprintf(why, sizeof why, "instanceName or fmuResourceLocation is not valid UTF-8");
    if (why[0]) {
        char text[600];
        snprintf(text, sizeof text, "ehss shim: fmi2Instantiate refused: %s", why);
        instantiate_failed(cb, name, text);
        return NULL;
    }
    if (ensure_ready() != 0) {
        instantiate_failed(cb, name, failure);
        return NULL;
    }
    REAL(fmi2Instantiate);
    if (!f_) return NULL;
    size_t nfast = nvars > 0 ? (size_t)nvars : 0;
    Wrap *w = (Wrap *)calloc(1, sizeof(Wrap) + nfast * (sizeof(double) + sizeof(int)));
    if (!w) return NULL;
    init_fast(w, nfast);
    w->host = *cb;
    w->mine = *cb;
    w->mine.logger = relay;
    w->mine.componentEnvironment = w;
    w->debug = logging == fmi2True;
    w->phase = INSTANTIATED;
    snprintf(w->name, sizeof w->name, "%s", name);
    /* pythonfmu always logs; the shim filters (it must see every error to judge a call) */
    offer_fast(w);
    w->real = f_(name, type, guid ? guid : "", resources, &w->mine, visible ? fmi2True : fmi2False,
                 fmi2True);
    end_offer();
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
    while (w->states) {
        free_real_state(w, w->states->real);
        forget(w, w->states);
    }
    /* After fmi2Fatal pythonfmu's instance holds Python objects it released already:
     * deleting it would release them again (heap corruption). It is left allocated. */
    if (w->phase != FATAL_STATE) {
        REAL(fmi2FreeInstance);
        if (f_) f_(w->real);
    }
    retire(w);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                               const fmi2String cats[]) {
    Wrap *w = admit(checked(c, "fmi2SetDebugLogging"), "fmi2SetDebugLogging", ANY);
    if (!w) return fmi2Error;
    if (null_array(w, "fmi2SetDebugLogging", cats, n, "the category array")) return fmi2Error;
    for (size_t i = 0; i < n; i++) {
        if (!cats[i]) {
            refuse(w, "fmi2SetDebugLogging: category %zu is NULL", i);
            return fmi2Error;
        }
    }
    /* Handled here, not by pythonfmu: it would filter the errors the shim must see. */
    w->debug = on == fmi2True;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_on, fmi2Real tol, fmi2Real t0,
                               fmi2Boolean stop_on, fmi2Real t1) {
    const char *call = "fmi2SetupExperiment";
    Wrap *w = admit(checked(c, call), call, INSTANTIATED);
    if (!w) return fmi2Error;
    if (!isfinite(t0)) {
        refuse(w, "%s: startTime = %g s is not finite", call, t0);
        return fmi2Error;
    }
    if (stop_on && !(isfinite(t1) && t1 >= t0)) {
        refuse(w, "%s: stopTime = %g s must be finite and >= startTime = %g s", call, t1, t0);
        return fmi2Error;
    }
    if (tol_on && !(isfinite(tol) && tol > 0)) {
        refuse(w, "%s: tolerance = %g must be finite and > 0", call, tol);
        return fmi2Error;
    }
    REAL(fmi2SetupExperiment);
    if (!f_) return fmi2Error;
    return judged(w, call, f_(w->real, tol_on, tol, t0, stop_on, t1), 0);
}

#define SIMPLE(name, mask, next)                                      \
    fmi2Status name(fmi2Component c) {                                \
        Wrap *w = admit(checked(c, #name), #name, mask);              \
        if (!w) return fmi2Error;                                     \
        REAL(name);                                                   \
        if (!f_) return fmi2Error;                                    \
        return judged(w, #name, f_(w->real), next);                   \
    }
SIMPLE(fmi2EnterInitializationMode, INSTANTIATED, INIT_MODE)
SIMPLE(fmi2ExitInitializationMode, INIT_MODE, STEP_COMPLETE)
SIMPLE(fmi2Terminate, TERMINABLE, TERMINATED)

/* fmi2Reset makes pythonfmu create a new Python slave, which attaches the slab again. */
fmi2Status fmi2Reset(fmi2Component c) {
    Wrap *w = admit(checked(c, "fmi2Reset"), "fmi2Reset", ANY);
    if (!w) return fmi2Error;
    REAL(fmi2Reset);
    if (!f_) return fmi2Error;
    offer_fast(w);
    fmi2Status st = f_(w->real);
    end_offer();
    return judged(w, "fmi2Reset", st, INSTANTIATED);
}

#define FILL(v, n, value)                                                  \
    do {                                                                   \
        if (v)                                                             \
            for (size_t i_ = 0; i_ < (size_t)(n); i_++) (v)[i_] = (value); \
    } while (0)

/* Getters: outputs are defined (0 or "") even when the call is refused: some hosts
 * (ecos) ignore the status and read them, e.g. strlen() a string. */
#define GETTER(name, ctype, kind, zero, fast)                                               \
    fmi2Status name(fmi2Component c, const fmi2ValueReference vr[], size_t n, ctype v[]) { \
        Wrap *w = admit(checked(c, #name), #name, GETTABLE);                               \
        if (!w || bad_refs(w, #name, vr, n, kind, 0) ||                                    \
            null_array(w, #name, v, n, "the value array")) {                               \
            FILL(v, n, zero);                                                              \
            return fmi2Error;                                                              \
        }                                                                                  \
        if (n == 0 || fast) return fmi2OK;                                                 \
        REAL(name);                                                                        \
        if (!f_) {                                                                         \
            FILL(v, n, zero);                                                              \
            return fmi2Error;                                                              \
        }                                                                                  \
        return judged(w, #name, f_(w->real, vr, n, v), 0);                                 \
    }
GETTER(fmi2GetReal, fmi2Real, 'R', 0.0, fast_get(w, vr, n, v))
GETTER(fmi2GetInteger, fmi2Integer, 'I', 0, 0)
GETTER(fmi2GetBoolean, fmi2Boolean, 'B', fmi2False, 0)
GETTER(fmi2GetString, fmi2String, 'S', "", 0)

#define SETTER(name, ctype, kind, extra, fast)                                                    \
    fmi2Status name(fmi2Component c, const fmi2ValueReference vr[], size_t n, const ctype v[]) { \
        Wrap *w = admit(checked(c, #name), #name, SETTABLE);                                     \
        if (!w || bad_refs(w, #name, vr, n, kind, 1) ||                                          \
            null_array(w, #name, v, n, "the value array"))                                       \
            return fmi2Error;                                                                    \
        extra;                                                                                   \
        if (n == 0 || fast) return fmi2OK;                                                       \
        REAL(name);                                                                              \
        if (!f_) return fmi2Error;                                                               \
        return judged(w, #name, f_(w->real, vr, n, v), 0);                                       \
    }
SETTER(fmi2SetReal, fmi2Real, 'R', (void)0, fast_set(w, vr, n, v))
SETTER(fmi2SetInteger, fmi2Integer, 'I', (void)0, 0)
SETTER(fmi2SetBoolean, fmi2Boolean, 'B', (void)0, 0)
SETTER(fmi2SetString, fmi2String, 'S', {
    for (size_t i = 0; i < n; i++) {
        int known = nvars >= 0 && vr[i] < (fmi2ValueReference)nvars && vname[vr[i]];
        const char *who = known ? vname[vr[i]] : "?";
        if (!v[i]) {
            refuse(w, "fmi2SetString: the value for %s is NULL", who);
            return fmi2Error;
        }
        long at = bad_utf8(v[i]);
        if (at >= 0) {
            refuse(w, "fmi2SetString: the value for %s is not valid UTF-8 (byte 0x%02x at "
                      "offset %ld)", who, (unsigned char)v[i][at], at);
            return fmi2Error;
        }
    }
}, 0)

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) {
    const char *call = "fmi2GetFMUstate";
    Wrap *w = admit(checked(c, call), call, ANY);
    if (!w) return fmi2Error;
    if (!s) {
        refuse(w, "%s: the FMUstate pointer is NULL", call);
        return fmi2Error;
    }
    Saved *old = NULL;
    if (*s && !(old = unknown_state(w, call, *s))) return fmi2Error;
    REAL(fmi2GetFMUstate);
    if (!f_) return fmi2Error;
    void *state = NULL;
    fmi2Status st = judged(w, call, f_(w->real, &state), 0);
    if (st > fmi2Warning || !state) {
        if (state && st != fmi2Fatal) free_real_state(w, state);
        return st > fmi2Warning ? st : fmi2Error;
    }
    if (old) { /* update the state the host passed in, as the standard allows */
        free_real_state(w, old->real);
        old->real = state;
        old->phase = w->phase;
        return st;
    }
    Saved *n = calloc(1, sizeof(Saved));
    if (!n) {
        free_real_state(w, state);
        refuse(w, "%s: out of memory", call);
        return fmi2Error;
    }
    n->real = state;
    n->phase = w->phase;
    n->next = w->states;
    w->states = n;
    *s = (fmi2FMUstate)n;
    return st;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) {
    const char *call = "fmi2SetFMUstate";
    Wrap *w = admit(checked(c, call), call, ANY);
    Saved *p;
    if (!w || !(p = unknown_state(w, call, s))) return fmi2Error;
    REAL(fmi2SetFMUstate);
    if (!f_) return fmi2Error;
    return judged(w, call, f_(w->real, p->real), p->phase); /* the machine state too */
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) {
    const char *call = "fmi2FreeFMUstate";
    Wrap *w = admit(checked(c, call), call, ANY);
    Saved *p;
    if (!w) return fmi2Error;
    if (!s || !*s) return fmi2OK; /* nothing to free */
    if (!(p = unknown_state(w, call, *s))) return fmi2Error;
    free_real_state(w, p->real);
    forget(w, p);
    *s = NULL; /* pythonfmu leaves it: a second free would release the object twice */
    return fmi2OK;
}

/* Size of the pythonfmu bytes of p (fmi2Error logged on failure). */
static fmi2Status real_size(Wrap *w, const char *call, Saved *p, size_t *n) {
    REAL(fmi2SerializedFMUstateSize);
    if (!f_) return fmi2Error;
    *n = 0;
    return judged(w, call, f_(w->real, p->real, n), 0);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *size) {
    const char *call = "fmi2SerializedFMUstateSize";
    Wrap *w = admit(checked(c, call), call, ANY);
    Saved *p;
    size_t n;
    if (size) *size = 0;
    if (!w || !(p = unknown_state(w, call, s))) return fmi2Error;
    if (!size) {
        refuse(w, "%s: the size pointer is NULL", call);
        return fmi2Error;
    }
    fmi2Status st = real_size(w, call, p, &n);
    if (st <= fmi2Warning) *size = n + sizeof(Header);
    return st;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte bytes[],
                                 size_t size) {
    const char *call = "fmi2SerializeFMUstate";
    Wrap *w = admit(checked(c, call), call, ANY);
    Saved *p;
    size_t n;
    if (!w || !(p = unknown_state(w, call, s))) return fmi2Error;
    if (!bytes) {
        refuse(w, "%s: the byte array is NULL", call);
        return fmi2Error;
    }
    fmi2Status st = real_size(w, call, p, &n);
    if (st > fmi2Warning) return st;
    if (size != n + sizeof(Header)) {
        refuse(w, "%s: the byte array has %zu bytes; the state needs %zu "
                  "(fmi2SerializedFMUstateSize)", call, size, n + sizeof(Header));
        return fmi2Error;
    }
    REAL(fmi2SerializeFMUstate);
    if (!f_) return fmi2Error;
    st = judged(w, call, f_(w->real, p->real, bytes + sizeof(Header), n), 0);
    if (st > fmi2Warning) return st;
    Header h;
    memcpy(h.magic, MAGIC, sizeof MAGIC);
    h.guid_hash = fnv1a(guid_text, strlen(guid_text));
    h.phase = (unsigned long long)p->phase;
    h.length = n;
    h.hash = fnv1a(bytes + sizeof(Header), n);
    memcpy(bytes, &h, sizeof h);
    return st;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size,
                                   fmi2FMUstate *s) {
    const char *call = "fmi2DeSerializeFMUstate";
    Wrap *w = admit(checked(c, call), call, ANY);
    if (!w) return fmi2Error;
    if (!s || (!bytes && size)) {
        refuse(w, "%s: %s is NULL", call, s ? "the byte array" : "the FMUstate pointer");
        return fmi2Error;
    }
    Saved *old = NULL;
    if (*s && !(old = unknown_state(w, call, *s))) return fmi2Error;
    Header h;
    const char *why = NULL;
    if (size < sizeof h) {
        why = "too short for a state of this FMU";
    } else {
        memcpy(&h, bytes, sizeof h);
        if (memcmp(h.magic, MAGIC, sizeof MAGIC) != 0) why = "not a state serialized by an ehss FMU";
        else if (h.guid_hash != fnv1a(guid_text, strlen(guid_text)))
            why = "serialized by another FMU (GUID differs)";
        else if (h.length != size - sizeof h) why = "truncated or padded (length differs)";
        else if (h.hash != fnv1a(bytes + sizeof h, size - sizeof h)) why = "corrupted (checksum)";
        else if (!(h.phase & ANY) || (h.phase & (h.phase - 1))) why = "corrupted (machine state)";
    }
    if (why) {
        refuse(w, "%s: %zu bytes rejected: %s", call, size, why);
        return fmi2Error;
    }
    REAL(fmi2DeSerializeFMUstate);
    if (!f_) return fmi2Error;
    void *state = NULL;
    fmi2Status st = judged(w, call, f_(w->real, bytes + sizeof h, size - sizeof h, &state), 0);
    if (st > fmi2Warning || !state) return st > fmi2Warning ? st : fmi2Error;
    if (old) { /* overwrite the state the host passed in, as the standard allows */
        free_real_state(w, old->real);
        old->real = state;
        old->phase = (int)h.phase;
        return st;
    }
    Saved *n = calloc(1, sizeof(Saved));
    if (!n) {
        free_real_state(w, state);
        return fmi2Error;
    }
    n->real = state;
    n->phase = (int)h.phase;
    n->next = w->states;
    w->states = n;
    *s = (fmi2FMUstate)n;
    return st;
}

/* Not provided (modelDescription.xml says so): refused without reaching pythonfmu. */
static fmi2Status unsupported(fmi2Component c, const char *call) {
    Wrap *w = checked(c, call);
    if (w) refuse(w, "%s: not supported by this FMU", call);
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real dz[]) {
    (void)u, (void)nu, (void)z, (void)dv;
    FILL(dz, nz, 0.0);
    return unsupported(c, "fmi2GetDirectionalDerivative");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer o[], const fmi2Real v[]) {
    (void)vr, (void)n, (void)o, (void)v;
    return unsupported(c, "fmi2SetRealInputDerivatives");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer o[], fmi2Real v[]) {
    (void)vr, (void)o;
    FILL(v, n, 0.0);
    return unsupported(c, "fmi2GetRealOutputDerivatives");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    const char *call = "fmi2DoStep";
    Wrap *w = admit(checked(c, call), call, STEP_COMPLETE);
    if (!w) return fmi2Error;
    /* A caller error, refused before it reaches Python: the instance stays usable. */
    if (!isfinite(t)) {
        refuse(w, "%s: currentCommunicationPoint = %g s is not finite", call, t);
        return fmi2Error;
    }
    if (!(isfinite(h) && h > 0.0)) {
        refuse(w, "%s: communicationStepSize = %g s must be > 0 and finite", call, h);
        return fmi2Error;
    }
    /* Point 11: the slave's compiled step, where it has armed one and takes this step. */
    if (w->fast.attached && w->fast.step && w->fast.step(w->fast.ctx, w->fast.values, t, h) == 0) {
        w->fast.stepped = 1;
        w->fast.compiled++;
        w->last_fast = 1;
        w->last_time = t + h;
        return fmi2OK;
    }
    REAL(fmi2DoStep);
    if (!f_) return fmi2Error;
    w->last_fast = 0;
    fmi2Status st = judged(w, call, f_(w->real, t, h, no_prior), STEP_COMPLETE);
    if (st == fmi2Discard) w->phase = STEP_FAILED;
    return st;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    Wrap *w = admit(checked(c, "fmi2CancelStep"), "fmi2CancelStep", ANY);
    if (w) /* no step is ever in progress when the host regains control */
        refuse(w, "fmi2CancelStep: not allowed in state %s (allowed in: stepInProgress, "
                  "which this FMU never enters: fmi2DoStep returns when the step is done)",
               phase_name(w->phase));
    return fmi2Error;
}

/* fmi2LastSuccessfulTime after a compiled step (point 11): pythonfmu never saw that step. */
#define FAST_TIME                                                             \
    if (k == fmi2LastSuccessfulTime && w->last_fast) {                       \
        *v = w->last_time;                                                   \
        return fmi2OK;                                                       \
    }
#define NO_HOOK

/* Status queries: pythonfmu answers fmi2LastSuccessfulTime; the rest it refuses. */
#define STATUS(name, ctype, zero, hook)                                       \
    fmi2Status name(fmi2Component c, const fmi2StatusKind k, ctype *v) {     \
        if (v) *v = zero;                                                    \
        Wrap *w = admit(checked(c, #name), #name, STATUS_QUERY);             \
        if (!w) return fmi2Error;                                            \
        if (!v) {                                                            \
            refuse(w, "%s: the value pointer is NULL", #name);               \
            return fmi2Error;                                                \
        }                                                                    \
        hook                                                                 \
        REAL(name);                                                          \
        if (!f_) return fmi2Error;                                           \
        int before = w->phase; /* a refused query changes no state */       \
        fmi2Status st = judged(w, #name, f_(w->real, k, v), 0);              \
        if (st == fmi2Error) w->phase = before;                              \
        return st;                                                           \
    }
STATUS(fmi2GetStatus, fmi2Status, fmi2Error, NO_HOOK)
STATUS(fmi2GetRealStatus, fmi2Real, 0.0, FAST_TIME)
STATUS(fmi2GetIntegerStatus, fmi2Integer, 0, NO_HOOK)
STATUS(fmi2GetBooleanStatus, fmi2Boolean, fmi2False, NO_HOOK)
STATUS(fmi2GetStringStatus, fmi2String, "", NO_HOOK)
