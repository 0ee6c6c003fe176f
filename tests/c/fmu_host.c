/* A plain C importer of an FMI 2.0 co-simulation FMU, as fmusim or a tool's loader would be: no Python in
 * this process until the FMU's binary brings it. For the test that a controller FMU loads in a C host.
 *
 *   fmu_host LIBRARY GUID RESOURCE_URI STEPS STEP [VR=VALUE ...] [@VR ...]
 *
 * loads LIBRARY with dlopen, instantiates it, sets each VR=VALUE (Real) before initialization and again
 * before every step (the inputs), steps STEPS times by STEP from 0, and prints each @VR (Real) at the end,
 * one "vr value" line each, with %.17g. Exit 0 when every call returned fmi2OK or fmi2Warning. */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

#define MAX_VARS 64

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    (void)env;
    fprintf(stderr, "[%s %d %s] %s\n", name, (int)status, category, message);
}

static void *symbol(void *lib, const char *name)
{
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "missing %s\n", name);
        exit(3);
    }
    return f;
}

#define CHECK(call)                                                             \
    do {                                                                        \
        fmi2Status s_ = (call);                                                 \
        if (s_ > fmi2Warning) {                                                 \
            fprintf(stderr, "%s returned %d\n", #call, (int)s_);                \
            return 4;                                                           \
        }                                                                       \
    } while (0)

int main(int argc, char **argv)
{
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2ValueReference in_vr[MAX_VARS], out_vr[MAX_VARS];
    fmi2Real in_value[MAX_VARS], out_value[MAX_VARS];
    size_t n_in = 0, n_out = 0;
    int i, steps;
    double step;
    void *lib;
    fmi2Component c;
    fmi2InstantiateTYPE *instantiate;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2SetRealTYPE *set_real;
    fmi2GetRealTYPE *get_real;
    fmi2DoStepTYPE *do_step;
    fmi2TerminateTYPE *terminate;
    fmi2FreeInstanceTYPE *free_instance;

    if (argc < 6) {
        fprintf(stderr, "usage: fmu_host LIBRARY GUID RESOURCE_URI STEPS STEP [VR=VALUE ...] [@VR ...]\n");
        return 2;
    }
    steps = atoi(argv[4]);
    step = atof(argv[5]);
    for (i = 6; i < argc && n_in < MAX_VARS && n_out < MAX_VARS; i++) {
        if (argv[i][0] == '@') {
            out_vr[n_out++] = (fmi2ValueReference)strtoul(argv[i] + 1, NULL, 10);
        } else {
            char *eq = strchr(argv[i], '=');
            if (!eq) return 2;
            in_vr[n_in] = (fmi2ValueReference)strtoul(argv[i], NULL, 10);
            in_value[n_in++] = atof(eq + 1);
        }
    }
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 3;
    }
    *(void **)&instantiate = symbol(lib, "fmi2Instantiate");
    *(void **)&setup = symbol(lib, "fmi2SetupExperiment");
    *(void **)&enter = symbol(lib, "fmi2EnterInitializationMode");
    *(void **)&exit_init = symbol(lib, "fmi2ExitInitializationMode");
    *(void **)&set_real = symbol(lib, "fmi2SetReal");
    *(void **)&get_real = symbol(lib, "fmi2GetReal");
    *(void **)&do_step = symbol(lib, "fmi2DoStep");
    *(void **)&terminate = symbol(lib, "fmi2Terminate");
    *(void **)&free_instance = symbol(lib, "fmi2FreeInstance");

    c = instantiate("host", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False, fmi2False);
    if (!c) {
        fprintf(stderr, "fmi2Instantiate returned NULL\n");
        return 4;
    }
    CHECK(setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    if (n_in) CHECK(set_real(c, in_vr, n_in, in_value));
    CHECK(enter(c));
    CHECK(exit_init(c));
    for (i = 0; i < steps; i++) {
        if (n_in) CHECK(set_real(c, in_vr, n_in, in_value));
        CHECK(do_step(c, i * step, step, fmi2True));
    }
    if (n_out) CHECK(get_real(c, out_vr, n_out, out_value));
    for (i = 0; i < (int)n_out; i++) printf("%u %.17g\n", (unsigned)out_vr[i], out_value[i]);
    CHECK(terminate(c));
    free_instance(c);
    return 0;
}
