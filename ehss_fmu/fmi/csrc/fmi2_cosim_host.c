/*
 * A minimal FMI 2.0 co-simulation host in C: loads the plant and controller FMUs
 * (already unzipped), runs them in a Jacobi closed loop and writes t,y,v,p_L,u as CSV.
 * It is the "non-Python host" check of ehss-fmu: compiled by the tests and by
 * `ehss validate` (where gcc exists) against fmpy's copy of the standard FMI headers.
 *
 * usage: fmi2_cosim_host PLANT_DIR PLANT_ID CTRL_DIR CTRL_ID T_END H OUT.csv
 *          VR_PLANT_U VR_PLANT_Y VR_PLANT_V VR_PLANT_P
 *          VR_CTRL_Y VR_CTRL_V VR_CTRL_P VR_CTRL_U [VR_CTRL_REF REF_NAME]
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

typedef struct {
    void *lib;
    fmi2Component c;
    fmi2InstantiateTYPE *instantiate;
    fmi2SetupExperimentTYPE *setupExperiment;
    fmi2EnterInitializationModeTYPE *enterInit;
    fmi2ExitInitializationModeTYPE *exitInit;
    fmi2SetRealTYPE *setReal;
    fmi2GetRealTYPE *getReal;
    fmi2SetStringTYPE *setString;
    fmi2DoStepTYPE *doStep;
    fmi2TerminateTYPE *terminate;
    fmi2FreeInstanceTYPE *freeInstance;
} Fmu;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    char text[8192];
    va_list args;
    (void)env;
    (void)category;
    va_start(args, message); /* the message is a printf format (FMI 2.0, 2.1.5) */
    vsnprintf(text, sizeof text, message, args);
    va_end(args);
    fprintf(stderr, "[%s status %d] %s\n", name, (int)status, text);
}

static void *sym(void *lib, const char *name) {
    void *p = dlsym(lib, name);
    if (!p) {
        fprintf(stderr, "missing symbol %s: %s\n", name, dlerror());
        exit(3);
    }
    return p;
}

static int load(Fmu *f, const char *dir, const char *id, const char *instance,
                const fmi2CallbackFunctions *cb) {
    char path[4096], uri[4096];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, id);
    f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) {
        fprintf(stderr, "dlopen failed: %s\n", dlerror());
        return 2;
    }
    f->instantiate = (fmi2InstantiateTYPE *)sym(f->lib, "fmi2Instantiate");
    f->setupExperiment = (fmi2SetupExperimentTYPE *)sym(f->lib, "fmi2SetupExperiment");
    f->enterInit = (fmi2EnterInitializationModeTYPE *)sym(f->lib, "fmi2EnterInitializationMode");
    f->exitInit = (fmi2ExitInitializationModeTYPE *)sym(f->lib, "fmi2ExitInitializationMode");
    f->setReal = (fmi2SetRealTYPE *)sym(f->lib, "fmi2SetReal");
    f->getReal = (fmi2GetRealTYPE *)sym(f->lib, "fmi2GetReal");
    f->setString = (fmi2SetStringTYPE *)sym(f->lib, "fmi2SetString");
    f->doStep = (fmi2DoStepTYPE *)sym(f->lib, "fmi2DoStep");
    f->terminate = (fmi2TerminateTYPE *)sym(f->lib, "fmi2Terminate");
    f->freeInstance = (fmi2FreeInstanceTYPE *)sym(f->lib, "fmi2FreeInstance");
    /* The GUID is not checked by pythonfmu; the standard asks for the resources URI. */
    snprintf(uri, sizeof uri, "file://%s/resources", dir);
    f->c = f->instantiate(instance, fmi2CoSimulation, "", uri, cb, fmi2False, fmi2False);
    if (!f->c) {
        fprintf(stderr, "fmi2Instantiate of %s failed\n", instance);
        return 4;
    }
    return 0;
}

#define CHECK(call)                                                         \
    do {                                                                    \
        fmi2Status s_ = (call);                                             \
        if (s_ > fmi2Warning) {                                             \
            fprintf(stderr, "%s failed with status %d\n", #call, (int)s_); \
            return 5;                                                       \
        }                                                                   \
    } while (0)

int main(int argc, char **argv) {
    if (argc < 16) {
        fprintf(stderr, "usage: see the header of fmi2_cosim_host.c\n");
        return 1;
    }
    const char *plant_dir = argv[1], *plant_id = argv[2];
    const char *ctrl_dir = argv[3], *ctrl_id = argv[4];
    double t_end = atof(argv[5]), h = atof(argv[6]);
    const char *out = argv[7];
    fmi2ValueReference p_u = atoi(argv[8]), p_y[3] = {atoi(argv[9]), atoi(argv[10]), atoi(argv[11])};
    fmi2ValueReference c_y[3] = {atoi(argv[12]), atoi(argv[13]), atoi(argv[14])};
    fmi2ValueReference c_u = atoi(argv[15]);
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    Fmu plant, ctrl;
    if (load(&plant, plant_dir, plant_id, "plant", &cb)) return 2;
    if (load(&ctrl, ctrl_dir, ctrl_id, "controller", &cb)) return 2;
    CHECK(plant.setupExperiment(plant.c, fmi2False, 0.0, 0.0, fmi2True, t_end));
    CHECK(ctrl.setupExperiment(ctrl.c, fmi2False, 0.0, 0.0, fmi2True, t_end));
    CHECK(plant.enterInit(plant.c));
    CHECK(ctrl.enterInit(ctrl.c));
    if (argc >= 18) {
        fmi2ValueReference ref_vr = atoi(argv[16]);
        fmi2String ref_name = argv[17];
        CHECK(ctrl.setString(ctrl.c, &ref_vr, 1, &ref_name));
    }
    CHECK(plant.exitInit(plant.c));
    CHECK(ctrl.exitInit(ctrl.c));
    FILE *csv = fopen(out, "w");
    if (!csv) return 6;
    fprintf(csv, "time,y,v,p_L,u\n");
    long n = (long)(t_end / h + 0.5);
    for (long k = 0; k <= n; k++) {
        double t = k * h, x[3], u;
        CHECK(plant.getReal(plant.c, p_y, 3, x));
        CHECK(ctrl.getReal(ctrl.c, &c_u, 1, &u));
        fprintf(csv, "%.17g,%.17g,%.17g,%.17g,%.17g\n", t, x[0], x[1], x[2], u);
        if (k == n) break;
        CHECK(ctrl.setReal(ctrl.c, c_y, 3, x)); /* Jacobi: both read the outputs at t */
        CHECK(plant.setReal(plant.c, &p_u, 1, &u));
        CHECK(ctrl.doStep(ctrl.c, t, h, fmi2True));
        CHECK(plant.doStep(plant.c, t, h, fmi2True));
    }
    fclose(csv);
    plant.terminate(plant.c);
    ctrl.terminate(ctrl.c);
    plant.freeInstance(plant.c);
    ctrl.freeInstance(ctrl.c);
    return 0;
}
