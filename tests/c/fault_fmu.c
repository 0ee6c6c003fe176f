/* A native FMI 2.0 co-simulation FMU that faults on purpose, for the supervision tests.
 *
 * Its variables come from fault_fmu_vars.h, which tests/fmus/fault_fmu.py writes from a list
 * (the controller contract, or a copy of the plant's model description): every variable holds
 * its initial value, set values are kept, and fmi2DoStep faults from FAULT_TIME on:
 * FAULT_SEGV writes through a null pointer, FAULT_ABORT calls abort(), FAULT_EXIT0 calls
 * exit(0), FAULT_HANG loops forever, FAULT_FPE divides an integer by zero (SIGFPE on x86). */
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

#define FAULT_SEGV 1
#define FAULT_ABORT 2
#define FAULT_EXIT0 3
#define FAULT_HANG 4
#define FAULT_FPE 5
#include "fault_fmu_vars.h"

typedef struct {
    double r[N_REAL + 1];
    int i[N_INT + 1];
    int b[N_BOOL + 1];
    double t;
} Inst;

static volatile int *volatile nowhere = NULL;  /* volatile: the compiler cannot prove the fault away */
static volatile int zero = 0, one = 1, sink;

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging)
{
    Inst *s = calloc(1, sizeof *s);
    (void)name; (void)type; (void)guid; (void)res; (void)cb; (void)visible; (void)logging;
    if (!s) return NULL;
    memcpy(s->r, REAL_START, sizeof REAL_START);
    memcpy(s->i, INT_START, sizeof INT_START);
    memcpy(s->b, BOOL_START, sizeof BOOL_START);
    return s;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean a, fmi2Real b, fmi2Real t0, fmi2Boolean d, fmi2Real e)
{
    (void)a; (void)b; (void)d; (void)e;
    ((Inst *)c)->t = t0;
    return fmi2OK;
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean x)
{
    Inst *s = c;
    (void)x;
    if (t >= FAULT_TIME - 1e-9) {
        switch (FAULT_KIND) {
        case FAULT_SEGV: *nowhere = 1; break;
        case FAULT_ABORT: abort();
        case FAULT_EXIT0: exit(0);
        case FAULT_HANG: for (;;) {}
        case FAULT_FPE: sink = one / zero; break;
        default: break;
        }
    }
    s->t = t + h;
    return fmi2OK;
}

static int known(fmi2ValueReference vr, size_t n) { return vr < n; }

#define ACCESS(kind, type, array, n)                                                                        \
    fmi2Status fmi2Get##kind(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, type v[])          \
    {                                                                                                       \
        size_t k;                                                                                           \
        for (k = 0; k < nvr; k++) {                                                                         \
            if (!known(vr[k], n)) return fmi2Error;                                                               \
            v[k] = ((Inst *)c)->array[vr[k]];                                                               \
        }                                                                                                   \
        return fmi2OK;                                                                                      \
    }                                                                                                       \
    fmi2Status fmi2Set##kind(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const type v[])    \
    {                                                                                                       \
        size_t k;                                                                                           \
        for (k = 0; k < nvr; k++) {                                                                         \
            if (!known(vr[k], n)) return fmi2Error;                                                               \
            ((Inst *)c)->array[vr[k]] = v[k];                                                               \
        }                                                                                                   \
        return fmi2OK;                                                                                      \
    }
ACCESS(Real, fmi2Real, r, N_REAL)
ACCESS(Integer, fmi2Integer, i, N_INT)
ACCESS(Boolean, fmi2Boolean, b, N_BOOL)

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[])
{
    size_t k;
    (void)c; (void)vr;
    for (k = 0; k < n; k++) v[k] = "";
    return fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) { (void)c; (void)vr; (void)n; (void)v; return fmi2OK; }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) { (void)k; *v = ((Inst *)c)->t; return fmi2OK; }

#include "fmi2_stubs.h"
