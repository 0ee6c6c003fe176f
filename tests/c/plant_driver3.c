/* The FMI 3.0 twin of plant_driver.c: the same co-simulation and model-exchange sequences,
 * with the same inputs, through the FMI 3.0 API of the plant, misuse included (and the misuse
 * FMI 3.0 adds: nValues, eventModeUsed, the independent variable time). It prints the
 * states it reaches in the same `cs: ...` and `me: ...` lines as plant_driver.c, so that
 * tests/test_plant_platforms.py can hold the two FMUs' numbers against each other (the same
 * model and solver behind both glues: the same bits). Built with the FMI 3.0 FMU's shipped
 * sources by tests/test_plant_sanitizers.py and tests/test_plant_platforms.py.
 * Exit code 0 when every call returned what it should. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "model.h"
#include "driver_checks.h"

static int logged = 0;

/* FMI 3.0 value references are positions in ModelVariables: the table's index + FMI3_VR_BASE, and the
 * independent variable after the model's variables. */
#define VR3(vr) ((fmi3ValueReference)((vr) + FMI3_VR_BASE))
static const fmi3ValueReference time_vr = VR3(MODEL_N_REALS);

/* The instance environment is the instance name, for the log lines (FMI 3.0 passes no name). */
static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    (void)category;
    logged++;
    printf("[%s %d] %s\n", env ? (const char *)env : "?", status, message);
}

static char name[] = "driver";

static fmi3Instance instantiate(int cosimulation, fmi3Boolean eventModeUsed)
{
    return cosimulation
        ? fmi3InstantiateCoSimulation(name, MODEL_GUID, NULL, fmi3False, fmi3False, eventModeUsed, fmi3False, NULL, 0,
                                      name, logger, NULL)
        : fmi3InstantiateModelExchange(name, MODEL_GUID, NULL, fmi3False, fmi3False, name, logger);
}

static void initialize(fmi3Instance c)
{
    EXPECT(fmi3EnterInitializationMode(c, fmi3False, 0, 0.0, fmi3False, 0), fmi3OK);
    EXPECT(fmi3ExitInitializationMode(c), fmi3OK);
}

static fmi3Instance start(int cosimulation)
{
    fmi3Instance c = instantiate(cosimulation, fmi3False);
    if (!c) { fprintf(stderr, "instantiate failed\n"); exit(2); }
    initialize(c);
    return c;
}

static void cosimulation(void)
{
    fmi3ValueReference all[MODEL_N_REALS], in[2] = {VR3(vr_Phi), VR3(vr_delta_e)}, bad = 99999, with_time[2];
    fmi3Float64 values[MODEL_N_REALS], u[2], nan_value = NAN, last = 0, now[2], zero = 0;
    fmi3FMUState state = NULL, copy = NULL;
    fmi3Boolean event = fmi3False, terminate = fmi3False, early = fmi3False;
    fmi3Byte *bytes;
    size_t size, i, n_real = 0;
    int k, before;
    fmi3Instance c = start(1);

    for (i = 0; i < MODEL_N_REALS; i++)
        if (model_variables[i].type == TYPE_REAL) all[n_real++] = VR3(i);
    EXPECT(fmi3GetFloat64(c, in, 2, u, 2), fmi3OK);
    for (k = 0; k < 2000; k++) {
        u[1] += 1e-6 * sin(k * 0.01);
        EXPECT(fmi3SetFloat64(c, in, 2, u, 2), fmi3OK);
        EXPECT(fmi3DoStep(c, k * 1e-3, 1e-3, fmi3True, &event, &terminate, &early, &last), fmi3OK);
        CHECK(!event && !terminate && !early && last == k * 1e-3 + 1e-3);
        EXPECT(fmi3GetFloat64(c, all, n_real, values, n_real), fmi3OK);
        if (k == 1000) {
            EXPECT(fmi3GetFMUState(c, &state), fmi3OK);
            /* the independent variable is readable, alone and among the others */
            with_time[0] = time_vr;
            with_time[1] = VR3(vr_V);
            EXPECT(fmi3GetFloat64(c, with_time, 2, now, 2), fmi3OK);
            CHECK(now[0] == last && now[1] == values[vr_V]);
        }
    }
    print_line("cs", values, n_real);
    EXPECT(fmi3DoStep(c, 2.0, 0.0025, fmi3True, &event, &terminate, &early, &last), fmi3OK); /* partial sub-step */
    CHECK(last == 2.0 + 0.0025);
    EXPECT(fmi3SetFMUState(c, state), fmi3OK);
    EXPECT(fmi3GetFloat64(c, &time_vr, 1, now, 1), fmi3OK);
    CHECK(now[0] == 1000 * 1e-3 + 1e-3); /* the time of the state */
    EXPECT(fmi3SerializedFMUStateSize(c, state, &size), fmi3OK);
    bytes = (fmi3Byte *)malloc(size);
    EXPECT(fmi3SerializeFMUState(c, state, bytes, size), fmi3OK);
    EXPECT(fmi3DeserializeFMUState(c, bytes, size, &copy), fmi3OK);
    EXPECT(fmi3DeserializeFMUState(c, bytes, size - 1, &copy), fmi3Error);
    EXPECT(fmi3SetFMUState(c, state), fmi3OK); /* leaves the error state */
    free(bytes);
    EXPECT(fmi3FreeFMUState(c, &copy), fmi3OK);

    /* leave the envelope */
    u[1] = -0.5;
    EXPECT(fmi3SetFloat64(c, in, 2, u, 2), fmi3OK);
    for (k = 1001; k < 100000; k++) {
        fmi3Status s = fmi3DoStep(c, k * 1e-3, 1e-3, fmi3True, &event, &terminate, &early, &last);
        if (s == fmi3Discard) break;
        EXPECT(s, fmi3OK);
    }
    if (!terminate || last <= 1.0 || last >= k * 1e-3 + 1e-3) { fprintf(stderr, "no discard\n"); failures++; }
    EXPECT(fmi3GetFloat64(c, all, n_real, values, n_real), fmi3OK);
    EXPECT(fmi3GetFloat64(c, &time_vr, 1, now, 1), fmi3OK);
    CHECK(now[0] == last);
    EXPECT(fmi3SetFMUState(c, state), fmi3OK);
    EXPECT(fmi3FreeFMUState(c, &state), fmi3OK);

    /* misuse */
    EXPECT(fmi3GetFloat64(c, &bad, 1, values, 1), fmi3Error);
    bad = 0; /* below the first position: no variable */
    EXPECT(fmi3GetFloat64(c, &bad, 1, values, 1), fmi3Error);
    EXPECT(fmi3Reset(c), fmi3OK);
    EXPECT(fmi3SetFloat64(c, in, 1, &nan_value, 1), fmi3Error);
    EXPECT(fmi3Reset(c), fmi3OK);
    EXPECT(fmi3SetFloat64(c, in, 2, u, 1), fmi3Error); /* nValues differs from nValueReferences */
    EXPECT(fmi3Reset(c), fmi3OK);
    EXPECT(fmi3SetFloat64(c, &time_vr, 1, &zero, 1), fmi3Error); /* time is read only */
    EXPECT(fmi3Reset(c), fmi3OK);
    initialize(c);
    EXPECT(fmi3GetFloat64(c, in, 2, now, 1), fmi3Error);
    EXPECT(fmi3Reset(c), fmi3OK);
    initialize(c);
    before = logged;
    EXPECT(fmi3EnterInitializationMode(c, fmi3False, 0, 0.0, fmi3False, 0), fmi3Error); /* twice */
    CHECK(logged > before);
    EXPECT(fmi3Reset(c), fmi3OK);
    EXPECT(fmi3DoStep(c, 0.0, 1e-3, fmi3True, &event, &terminate, &early, &last), fmi3Error);
    EXPECT(fmi3DoStep(NULL, 0.0, 1e-3, fmi3True, &event, &terminate, &early, &last), fmi3Error);
    EXPECT(fmi3Terminate(c), fmi3Error);
    fmi3FreeInstance(c);

    /* no event mode: asking for it is refused, with a message */
    before = logged;
    c = instantiate(1, fmi3True);
    if (c) { fprintf(stderr, "eventModeUsed accepted\n"); failures++; fmi3FreeInstance(c); }
    CHECK(logged > before);
}

static void model_exchange(void)
{
    fmi3Float64 x[MODEL_N_STATES], dx[MODEL_N_STATES], nominal[MODEL_N_STATES], now = -1, zero = 0;
    fmi3Boolean need = fmi3True, terminate = fmi3True, nominals = fmi3True, changed = fmi3True;
    fmi3Boolean defined = fmi3True, enter = fmi3True;
    fmi3Float64 next = -1;
    size_t n = 99, i;
    double t = 0, h = 1e-4, t_set = -1;
    int k;
    fmi3Instance c = instantiate(0, fmi3False);

    if (!c) { fprintf(stderr, "instantiate failed\n"); exit(2); }
    EXPECT(fmi3EnterContinuousTimeMode(c), fmi3Error); /* before initialization */
    EXPECT(fmi3Reset(c), fmi3OK);
    initialize(c);
    EXPECT(fmi3UpdateDiscreteStates(c, &need, &terminate, &nominals, &changed, &defined, &next), fmi3OK);
    CHECK(!need && !terminate && !nominals && !changed && !defined); /* the model has no time events */
    EXPECT(fmi3EnterContinuousTimeMode(c), fmi3OK);
    EXPECT(fmi3GetNumberOfContinuousStates(c, &n), fmi3OK);
    CHECK(n == MODEL_N_STATES);
    EXPECT(fmi3GetNumberOfEventIndicators(c, &n), fmi3OK);
    CHECK(n == 0);
    EXPECT(fmi3GetContinuousStates(c, x, MODEL_N_STATES), fmi3OK);
    EXPECT(fmi3GetNominalsOfContinuousStates(c, nominal, MODEL_N_STATES), fmi3OK);
    EXPECT(fmi3GetEventIndicators(c, NULL, 0), fmi3OK);
    x[vr_Q] = 0.01;
    for (k = 0; k < 10000; k++) {
        EXPECT(fmi3SetTime(c, t), fmi3OK);
        t_set = t;
        EXPECT(fmi3SetContinuousStates(c, x, MODEL_N_STATES), fmi3OK);
        EXPECT(fmi3GetContinuousStateDerivatives(c, dx, MODEL_N_STATES), fmi3OK);
        for (i = 0; i < MODEL_N_STATES; i++) x[i] += h * dx[i];
        t += h;
        EXPECT(fmi3CompletedIntegratorStep(c, fmi3True, &enter, &terminate), fmi3OK);
        CHECK(!enter && !terminate);
    }
    print_line("me", x, MODEL_N_STATES);
    EXPECT(fmi3GetFloat64(c, &time_vr, 1, &now, 1), fmi3OK);
    CHECK(now == t_set); /* the time last set */
    x[vr_V] = -1;
    EXPECT(fmi3SetContinuousStates(c, x, MODEL_N_STATES), fmi3OK);
    EXPECT(fmi3GetContinuousStateDerivatives(c, dx, MODEL_N_STATES), fmi3Discard);
    EXPECT(fmi3DoStep(c, t, 1e-3, fmi3True, &enter, &terminate, &enter, &now), fmi3Error); /* CS on an ME instance */
    EXPECT(fmi3Reset(c), fmi3OK);
    initialize(c);
    EXPECT(fmi3SetContinuousStates(c, x, MODEL_N_STATES), fmi3Error); /* event mode, not continuous-time mode */
    EXPECT(fmi3Reset(c), fmi3OK);
    initialize(c);
    EXPECT(fmi3EnterContinuousTimeMode(c), fmi3OK);
    EXPECT(fmi3SetContinuousStates(c, x, MODEL_N_STATES - 1), fmi3Error); /* wrong number of states */
    EXPECT(fmi3Reset(c), fmi3OK);
    initialize(c);
    EXPECT(fmi3SetFloat64(c, &time_vr, 1, &zero, 1), fmi3Error); /* time is set with fmi3SetTime only */
    EXPECT(fmi3Reset(c), fmi3OK);
    fmi3FreeInstance(c);
}

int main(void)
{
    cosimulation();
    model_exchange();
    if (!logged) { fprintf(stderr, "the FMU never logged\n"); failures++; }
    printf("%d failures\n", failures);
    return failures ? 1 : 0;
}
