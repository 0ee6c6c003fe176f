#define _POSIX_C_SOURCE 199309L
/* In-process timing of the plant: one derivative evaluation, one fmi2DoStep at
 * 1 ms, and an empty FMI call. Built from the FMU's shipped sources by
 * bench_plant.py; prints "name nanoseconds" lines. */
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "fmi2Functions.h"
#include "model.h"

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c, fmi2String m, ...)
{
    (void)e; (void)n; (void)s; (void)c;
    fprintf(stderr, "%s\n", m);
}

int main(int argc, char **argv)
{
    const fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    long n = argc > 1 ? atol(argv[1]) : 200000, i;
    double r[MODEL_N_REALS], dx[MODEL_N_STATES], x[MODEL_N_STATES], t0, sink = 0;
    char reason[MODEL_REASON_SIZE];
    fmi2ValueReference vr = 0;
    fmi2Component c;
    fmi2FMUstate start = NULL;
    double t = 0;

    for (i = 0; i < MODEL_N_REALS; i++) r[i] = model_variables[i].start;
    model_initial_states(r);
    for (i = 0; i < MODEL_N_STATES; i++) x[i] = r[i];

    t0 = now();
    for (i = 0; i < n; i++) {
        x[0] = r[0] + 1e-9 * (double)(i & 7);
        model_derivatives(r, x, dx, reason);
        sink += dx[0];
    }
    printf("derivatives %.3f\n", (now() - t0) / n * 1e9);

    c = fmi2Instantiate("bench", fmi2CoSimulation, MODEL_GUID, "", &cb, fmi2False, fmi2False);
    fmi2SetupExperiment(c, fmi2False, 0, 0, fmi2False, 0);
    fmi2EnterInitializationMode(c);
    fmi2ExitInitializationMode(c);
    t0 = now();
    for (i = 0; i < n; i++) fmi2GetReal(c, &vr, 0, dx);
    printf("empty_call %.3f\n", (now() - t0) / n * 1e9);
    /* The open-loop plant diverges in about 10 s: go back to the start every second. */
    fmi2GetFMUstate(c, &start);
    t0 = now();
    for (i = 0; i < n / 10; i++) {
        if (i % 1000 == 0) {
            fmi2SetFMUstate(c, start);
            t = 0;
        }
        if (fmi2DoStep(c, t, 1e-3, fmi2True) != fmi2OK) return 1;
        t += 1e-3;
    }
    printf("do_step %.3f\n", (now() - t0) / (n / 10) * 1e9);
    fmi2FreeFMUstate(c, &start);
    fmi2FreeInstance(c);
    return sink == 12345.678 ? 2 : 0;
}
