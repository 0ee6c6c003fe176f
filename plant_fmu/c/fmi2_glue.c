/* Generic FMI 2.0 glue: the FMI state machine, variable access, FMU states,
 * co-simulation stepping and model exchange. Model-specific code lives behind
 * model.h; this file knows no equation, parameter or variable name.
 * No global state: everything belongs to an instance. */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "fmi2Functions.h"
#include "model.h"
#include "solver.h"

#define NX MODEL_N_STATES
#define NR MODEL_N_REALS

/* The states of the FMI 2.0 state machine, as bits so that a function's allowed states are a mask. */
typedef enum {
    Instantiated = 1 << 0,
    InitializationMode = 1 << 1,
    EventMode = 1 << 2,
    ContinuousTimeMode = 1 << 3,
    StepComplete = 1 << 4,
    StepFailed = 1 << 5,
    Terminated = 1 << 6,
    ErrorState = 1 << 7
} MachineState;

#define ANY_BUT_ERROR (Instantiated | InitializationMode | EventMode | ContinuousTimeMode | \
                       StepComplete | StepFailed | Terminated)
#define ANY_STATE (ANY_BUT_ERROR | ErrorState)
#define AFTER_INIT (InitializationMode | EventMode | ContinuousTimeMode | StepComplete | StepFailed | \
                    Terminated | ErrorState)

/* Everything an FMU state saves and restores. */
typedef struct {
    MachineState state;
    int terminated;
    int stale; /* calculated variables need recomputing */
    int extrapolating; /* the state is outside the model's fit range (warned once per excursion) */
    double time;
    double lastSuccessfulTime;
    double r[NR];
} Dynamic;

#define STATE_MAGIC 0x48465653u /* "HFVS" */

typedef struct {
    uint32_t magic;
    uint32_t type;
    Dynamic d;
} SavedState;

typedef struct {
    fmi2Type type;
    char *name;
    fmi2CallbackFunctions cb;
    int loggingOn;
    int logCalls;
    Dynamic d;
    double x_new[NX];
    double work[5 * NX];
    char reason[MODEL_REASON_SIZE];
} Instance;

static const char *state_name(MachineState s)
{
    switch (s) {
    case Instantiated: return "Instantiated";
    case InitializationMode: return "InitializationMode";
    case EventMode: return "EventMode";
    case ContinuousTimeMode: return "ContinuousTimeMode";
    case StepComplete: return "StepComplete";
    case StepFailed: return "StepFailed";
    case Terminated: return "Terminated";
    default: return "Error";
    }
}

static const char *category_of(fmi2Status status)
{
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: case fmi2Fatal: return "logStatusError";
    default: return "logCalls";
    }
}

#if defined(__GNUC__)
__attribute__((format(printf, 3, 4)))
#endif
static void log_message(Instance *inst, fmi2Status status, const char *fmt, ...)
{
    char buf[512];
    va_list ap;
    char *p;
    if (!inst->cb.logger) return;
    if (status == fmi2OK && !(inst->loggingOn && inst->logCalls)) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    /* The logger treats the message as a format string: no stray conversions. */
    for (p = buf; *p; p++)
        if (*p == '%') *p = '?';
    inst->cb.logger(inst->cb.componentEnvironment, inst->name, status, category_of(status), buf);
}

/* Report an error, move the instance into the error state and return fmi2Error. */
#if defined(__GNUC__)
__attribute__((format(printf, 2, 3)))
#endif
static fmi2Status fail(Instance *inst, const char *fmt, ...)
{
    char buf[400];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    log_message(inst, fmi2Error, "%s", buf);
    inst->d.state = ErrorState;
    return fmi2Error;
}

/* Check that function f may be called now; NULL instances cannot even be told. */
static Instance *enter(fmi2Component c, const char *f, int allowed)
{
    Instance *inst = (Instance *)c;
    if (!inst) return NULL;
    log_message(inst, fmi2OK, "%s", f);
    if (!(inst->d.state & allowed)) {
        if (inst->d.state == ErrorState)
            log_message(inst, fmi2Error, "%s: the instance is in the error state; only reset, "
                        "set FMU state or free are possible", f);
        else
            fail(inst, "%s: not allowed in state %s", f, state_name(inst->d.state));
        return NULL;
    }
    return inst;
}

static Instance *enter_type(fmi2Component c, const char *f, int allowed, fmi2Type type)
{
    Instance *inst = enter(c, f, allowed);
    if (inst && inst->type != type) {
        fail(inst, "%s: only for %s instances", f, type == fmi2CoSimulation ? "co-simulation" : "model-exchange");
        return NULL;
    }
    return inst;
}

static void set_defaults(Instance *inst)
{
    int i;
    memset(&inst->d, 0, sizeof inst->d);
    for (i = 0; i < NR; i++) inst->d.r[i] = model_variables[i].start;
    model_initial_states(inst->d.r);
    inst->d.state = Instantiated;
    inst->d.stale = 1;
}

static void refresh(Instance *inst)
{
    if (inst->d.stale) {
        model_outputs(inst->d.r, inst->d.time);
        inst->d.stale = 0;
    }
}

/* ---------------------------------------------------------------- common */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    Instance *inst;
    size_t len;
    const char *why = NULL;
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !functions->allocateMemory || !functions->freeMemory) return NULL;
    if (!instanceName || !*instanceName) why = "fmi2Instantiate: missing instance name";
    else if (fmuType != fmi2ModelExchange && fmuType != fmi2CoSimulation) why = "fmi2Instantiate: unknown fmuType";
    else if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID) != 0)
        why = "fmi2Instantiate: the GUID does not match this binary (modelDescription.xml and binary differ)";
    if (why) {
        if (functions->logger)
            functions->logger(functions->componentEnvironment, instanceName ? instanceName : "?", fmi2Error,
                              "logStatusError", why);
        return NULL;
    }
    inst = (Instance *)functions->allocateMemory(1, sizeof(Instance));
    if (!inst) return NULL;
    len = strlen(instanceName);
    inst->name = (char *)functions->allocateMemory(len + 1, 1);
    if (!inst->name) {
        functions->freeMemory(inst);
        return NULL;
    }
    memcpy(inst->name, instanceName, len + 1);
    inst->type = fmuType;
    inst->cb = *functions;
    inst->loggingOn = loggingOn ? 1 : 0;
    inst->logCalls = 1;
    set_defaults(inst);
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    Instance *inst = (Instance *)c;
    if (!inst) return;
    inst->cb.freeMemory(inst->name);
    inst->cb.freeMemory(inst);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    size_t i;
    int calls = nCategories == 0;
    Instance *inst = enter(c, "fmi2SetDebugLogging", ANY_BUT_ERROR);
    if (!inst) return fmi2Error;
    if (nCategories > 0 && !categories) return fail(inst, "fmi2SetDebugLogging: categories is NULL");
    for (i = 0; i < nCategories; i++) {
        const char *cat = categories[i];
        if (!cat) return fail(inst, "fmi2SetDebugLogging: category %u is NULL", (unsigned)i);
        if (!strcmp(cat, "logCalls")) calls = 1;
        else if (strcmp(cat, "logStatusWarning") && strcmp(cat, "logStatusDiscard") && strcmp(cat, "logStatusError"))
            return fail(inst, "fmi2SetDebugLogging: unknown log category '%.64s'", cat);
    }
    inst->loggingOn = loggingOn ? 1 : 0;
    inst->logCalls = calls;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    Instance *inst = enter(c, "fmi2SetupExperiment", Instantiated);
    (void)toleranceDefined;
    (void)tolerance;
    if (!inst) return fmi2Error;
    if (!isfinite(startTime)) return fail(inst, "fmi2SetupExperiment: startTime is not finite");
    if (stopTimeDefined && !(stopTime >= startTime))
        return fail(inst, "fmi2SetupExperiment: stopTime %g is before startTime %g", stopTime, startTime);
    inst->d.time = startTime;
    inst->d.lastSuccessfulTime = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    Instance *inst = enter(c, "fmi2EnterInitializationMode", Instantiated);
    if (!inst) return fmi2Error;
    inst->d.state = InitializationMode;
    return fmi2OK;
}

/* One fmi2Warning when the state leaves the range the model's fits were made for; quiet inside it. */
static fmi2Status fit_warning(Instance *inst, const char *fname)
{
    if (model_check_fit(inst->d.r, inst->reason)) {
        if (inst->d.extrapolating) return fmi2OK;
        inst->d.extrapolating = 1;
        log_message(inst, fmi2Warning, "%s: t = %.9g s: %s", fname, inst->d.time, inst->reason);
        return fmi2Warning;
    }
    inst->d.extrapolating = 0;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    Instance *inst = enter(c, "fmi2ExitInitializationMode", InitializationMode);
    double h;
    if (!inst) return fmi2Error;
    if (model_check_parameters(inst->d.r, inst->reason))
        return fail(inst, "fmi2ExitInitializationMode: %s", inst->reason);
    h = inst->d.r[MODEL_SOLVER_STEP_VR];
    if (!(h > 0)) return fail(inst, "fmi2ExitInitializationMode: %s = %g must be positive",
                              model_variables[MODEL_SOLVER_STEP_VR].name, h);
    if (model_check_state(inst->d.r, inst->d.r, inst->reason))
        return fail(inst, "fmi2ExitInitializationMode: initial state outside the envelope: %s", inst->reason);
    inst->d.state = inst->type == fmi2CoSimulation ? StepComplete : EventMode;
    inst->d.lastSuccessfulTime = inst->d.time;
    inst->d.extrapolating = 0;
    return fit_warning(inst, "fmi2ExitInitializationMode");
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    Instance *inst = enter(c, "fmi2Terminate", EventMode | ContinuousTimeMode | StepComplete | StepFailed);
    if (!inst) return fmi2Error;
    inst->d.state = Terminated;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    Instance *inst = enter(c, "fmi2Reset", ANY_STATE);
    if (!inst) return fmi2Error;
    set_defaults(inst);
    return fmi2OK;
}

/* ---------------------------------------------------------------- variables */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    size_t i;
    Instance *inst = enter(c, "fmi2GetReal", AFTER_INIT);
    if (!inst) return fmi2Error;
    if (nvr > 0 && (!vr || !value)) return fail(inst, "fmi2GetReal: NULL array");
    for (i = 0; i < nvr; i++)
        if (vr[i] >= NR || model_variables[vr[i]].type != TYPE_REAL)
            return fail(inst, "fmi2GetReal: unknown value reference %u", (unsigned)vr[i]);
    refresh(inst);
    for (i = 0; i < nvr; i++) {
        value[i] = inst->d.r[vr[i]];
        if (!isfinite(value[i]))
            return fail(inst, "fmi2GetReal: %s is not finite (%g)", model_variables[vr[i]].name, value[i]);
    }
    return fmi2OK;
}

/* Nonzero (after reporting why) unless vr is a variable of this type that may be set now. */
static int not_settable(Instance *inst, const char *fname, fmi2ValueReference vr, VariableType type, int before_start)
{
    const VariableInfo *v;
    if (vr >= NR || model_variables[vr].type != type)
        return fail(inst, "%s: unknown value reference %u", fname, (unsigned)vr) != fmi2OK;
    v = &model_variables[vr];
    if (v->causality == CAUSALITY_OUTPUT || v->causality == CAUSALITY_LOCAL)
        return fail(inst, "%s: %s is calculated by the FMU and cannot be set", fname, v->name) != fmi2OK;
    if (v->variability == VARIABILITY_FIXED && !before_start)
        return fail(inst, "%s: %s is a fixed parameter and cannot be set in state %s", fname, v->name,
                    state_name(inst->d.state)) != fmi2OK;
    return 0;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    size_t i;
    Instance *inst = enter(c, "fmi2SetReal", Instantiated | InitializationMode | EventMode |
                           ContinuousTimeMode | StepComplete);
    int before_start;
    if (!inst) return fmi2Error;
    before_start = (inst->d.state & (Instantiated | InitializationMode)) != 0;
    if (nvr > 0 && (!vr || !value)) return fail(inst, "fmi2SetReal: NULL array");
    /* Check all, then apply all: a rejected call changes nothing. */
    for (i = 0; i < nvr; i++) {
        if (not_settable(inst, "fmi2SetReal", vr[i], TYPE_REAL, before_start)) return fmi2Error;
        if (!isfinite(value[i]))
            return fail(inst, "fmi2SetReal: value %g for %s is not finite", value[i], model_variables[vr[i]].name);
    }
    for (i = 0; i < nvr; i++) inst->d.r[vr[i]] = value[i];
    if (before_start) model_initial_states(inst->d.r);
    inst->d.stale = 1;
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    size_t i;
    Instance *inst = enter(c, "fmi2GetInteger", AFTER_INIT);
    if (!inst) return fmi2Error;
    if (nvr > 0 && (!vr || !value)) return fail(inst, "fmi2GetInteger: NULL array");
    for (i = 0; i < nvr; i++)
        if (vr[i] >= NR || model_variables[vr[i]].type != TYPE_INTEGER)
            return fail(inst, "fmi2GetInteger: unknown value reference %u", (unsigned)vr[i]);
    for (i = 0; i < nvr; i++) value[i] = (fmi2Integer)inst->d.r[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    size_t i;
    Instance *inst = enter(c, "fmi2SetInteger", Instantiated | InitializationMode | EventMode |
                           ContinuousTimeMode | StepComplete);
    int before_start;
    if (!inst) return fmi2Error;
    before_start = (inst->d.state & (Instantiated | InitializationMode)) != 0;
    if (nvr > 0 && (!vr || !value)) return fail(inst, "fmi2SetInteger: NULL array");
    for (i = 0; i < nvr; i++)
        if (not_settable(inst, "fmi2SetInteger", vr[i], TYPE_INTEGER, before_start)) return fmi2Error;
    for (i = 0; i < nvr; i++) inst->d.r[vr[i]] = (double)value[i];
    inst->d.stale = 1;
    return fmi2OK;
}

/* The model has Real and Integer variables only: any other type's value reference is unknown. */
#define NO_VARIABLES_OF_TYPE(fname, T, allowed)                                              \
    fmi2Status fname(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, T value[])   \
    {                                                                                         \
        Instance *inst = enter(c, #fname, allowed);                                           \
        (void)value;                                                                          \
        if (!inst) return fmi2Error;                                                          \
        if (nvr == 0) return fmi2OK;                                                          \
        return fail(inst, #fname ": unknown value reference %u", vr ? (unsigned)vr[0] : 0u);  \
    }

#define SETTABLE (Instantiated | InitializationMode | EventMode | StepComplete)
NO_VARIABLES_OF_TYPE(fmi2GetBoolean, fmi2Boolean, AFTER_INIT)
NO_VARIABLES_OF_TYPE(fmi2GetString, fmi2String, AFTER_INIT)
NO_VARIABLES_OF_TYPE(fmi2SetBoolean, const fmi2Boolean, SETTABLE)
NO_VARIABLES_OF_TYPE(fmi2SetString, const fmi2String, SETTABLE)

/* ---------------------------------------------------------------- FMU states */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    SavedState *s;
    Instance *inst = enter(c, "fmi2GetFMUstate", ANY_STATE);
    if (!inst) return fmi2Error;
    if (!FMUstate) return fail(inst, "fmi2GetFMUstate: FMUstate is NULL");
    s = (SavedState *)*FMUstate;
    if (!s) {
        s = (SavedState *)inst->cb.allocateMemory(1, sizeof(SavedState));
        if (!s) return fail(inst, "fmi2GetFMUstate: out of memory");
    } else if (s->magic != STATE_MAGIC) {
        return fail(inst, "fmi2GetFMUstate: *FMUstate is not a state of this FMU");
    }
    s->magic = STATE_MAGIC;
    s->type = (uint32_t)inst->type;
    s->d = inst->d;
    *FMUstate = s;
    return fmi2OK;
}

/* Check a saved state before it is restored (it may come from a file). */
static int state_usable(const Instance *inst, const SavedState *s)
{
    int i;
    const int valid = ANY_STATE;
    if (s->magic != STATE_MAGIC || s->type != (uint32_t)inst->type) return 0;
    if (!(s->d.state & valid) || (s->d.state & (s->d.state - 1))) return 0;
    if (!isfinite(s->d.time) || !isfinite(s->d.lastSuccessfulTime)) return 0;
    for (i = 0; i < NR; i++)
        if (!isfinite(s->d.r[i])) return 0;
    return 1;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    const SavedState *s = (const SavedState *)FMUstate;
    Instance *inst = enter(c, "fmi2SetFMUstate", ANY_STATE);
    if (!inst) return fmi2Error;
    if (!s || !state_usable(inst, s)) return fail(inst, "fmi2SetFMUstate: not a state of this FMU and interface");
    inst->d = s->d;
    inst->d.stale = 1;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    Instance *inst = enter(c, "fmi2FreeFMUstate", ANY_STATE);
    if (!inst) return fmi2Error;
    if (!FMUstate) return fail(inst, "fmi2FreeFMUstate: FMUstate is NULL");
    if (*FMUstate) inst->cb.freeMemory(*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    Instance *inst = enter(c, "fmi2SerializedFMUstateSize", ANY_STATE);
    if (!inst) return fmi2Error;
    if (!FMUstate || !size) return fail(inst, "fmi2SerializedFMUstateSize: NULL argument");
    *size = sizeof(SavedState);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    Instance *inst = enter(c, "fmi2SerializeFMUstate", ANY_STATE);
    if (!inst) return fmi2Error;
    if (!FMUstate || !serializedState) return fail(inst, "fmi2SerializeFMUstate: NULL argument");
    if (size < sizeof(SavedState))
        return fail(inst, "fmi2SerializeFMUstate: buffer of %u bytes, %u needed", (unsigned)size,
                    (unsigned)sizeof(SavedState));
    memcpy(serializedState, FMUstate, sizeof(SavedState));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    SavedState tmp;
    Instance *inst = enter(c, "fmi2DeSerializeFMUstate", ANY_STATE);
    if (!inst) return fmi2Error;
    if (!serializedState || !FMUstate) return fail(inst, "fmi2DeSerializeFMUstate: NULL argument");
    if (size != sizeof(SavedState))
        return fail(inst, "fmi2DeSerializeFMUstate: %u bytes, expected %u", (unsigned)size,
                    (unsigned)sizeof(SavedState));
    memcpy(&tmp, serializedState, sizeof tmp);
    if (!state_usable(inst, &tmp))
        return fail(inst, "fmi2DeSerializeFMUstate: the bytes are not a state of this FMU and interface");
    if (!*FMUstate) {
        *FMUstate = inst->cb.allocateMemory(1, sizeof(SavedState));
        if (!*FMUstate) return fail(inst, "fmi2DeSerializeFMUstate: out of memory");
    }
    memcpy(*FMUstate, &tmp, sizeof tmp);
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    Instance *inst = enter(c, "fmi2GetDirectionalDerivative", AFTER_INIT);
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    if (!inst) return fmi2Error;
    return fail(inst, "fmi2GetDirectionalDerivative: not provided by this FMU");
}

/* ---------------------------------------------------------------- co-simulation */

static int derivative_function(void *context, double t, const double *x, double *dx)
{
    Instance *inst = (Instance *)context;
    (void)t;
    return model_derivatives(inst->d.r, x, dx, inst->reason);
}

static fmi2Status discard(Instance *inst, double t)
{
    inst->d.state = StepFailed;
    inst->d.terminated = 1;
    inst->d.time = t;
    inst->d.lastSuccessfulTime = t;
    inst->d.stale = 1;
    log_message(inst, fmi2Discard, "fmi2DoStep: the vehicle left its envelope at t = %.9g s: %s", t, inst->reason);
    return fmi2Discard;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    Instance *inst = enter_type(c, "fmi2DoStep", StepComplete, fmi2CoSimulation);
    double t, t_end, h;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!inst) return fmi2Error;
    if (!isfinite(currentCommunicationPoint) || !isfinite(communicationStepSize))
        return fail(inst, "fmi2DoStep: non-finite time %g or step %g", currentCommunicationPoint,
                    communicationStepSize);
    if (!(communicationStepSize > 0))
        return fail(inst, "fmi2DoStep: communicationStepSize %g must be positive", communicationStepSize);
    if (fabs(currentCommunicationPoint - inst->d.time) > 1e-9 * fmax(1.0, fabs(inst->d.time)))
        return fail(inst, "fmi2DoStep: currentCommunicationPoint %.17g differs from the FMU's time %.17g",
                    currentCommunicationPoint, inst->d.time);

    h = fmin(inst->d.r[MODEL_SOLVER_STEP_VR], model_max_step(inst->d.r));
    t = currentCommunicationPoint;
    t_end = currentCommunicationPoint + communicationStepSize;
    while (t < t_end) {
        double dt = t_end - t;
        int last = dt <= h * (1.0 + 1e-9); /* a last sub-step that is partial, or absorbs round-off */
        if (!last) dt = h;
        if (rk4_step(derivative_function, inst, t, inst->d.r, inst->x_new, NX, dt, inst->work) ||
            model_check_state(inst->d.r, inst->x_new, inst->reason))
            return discard(inst, t);
        memcpy(inst->d.r, inst->x_new, sizeof inst->x_new);
        t = last ? t_end : t + dt;
    }
    inst->d.time = t_end;
    inst->d.lastSuccessfulTime = t_end;
    inst->d.stale = 1;
    return fit_warning(inst, "fmi2DoStep");
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    Instance *inst = enter_type(c, "fmi2CancelStep", ANY_STATE, fmi2CoSimulation);
    if (!inst) return fmi2Error;
    return fail(inst, "fmi2CancelStep: fmi2DoStep is synchronous, there is no step to cancel");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    Instance *inst = enter_type(c, "fmi2SetRealInputDerivatives", Instantiated | InitializationMode | StepComplete,
                                fmi2CoSimulation);
    (void)vr; (void)order; (void)value;
    if (!inst) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    return fail(inst, "fmi2SetRealInputDerivatives: this FMU does not interpolate inputs");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    Instance *inst = enter_type(c, "fmi2GetRealOutputDerivatives", StepComplete | StepFailed | Terminated | ErrorState,
                                fmi2CoSimulation);
    (void)vr; (void)order; (void)value;
    if (!inst) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    return fail(inst, "fmi2GetRealOutputDerivatives: this FMU does not provide output derivatives");
}

#define STATUS_STATES (StepComplete | StepFailed | Terminated)

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    Instance *inst = enter_type(c, "fmi2GetStatus", STATUS_STATES, fmi2CoSimulation);
    (void)s; (void)value;
    if (!inst) return fmi2Error;
    return fail(inst, "fmi2GetStatus: no asynchronous step, no status of this kind");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    Instance *inst = enter_type(c, "fmi2GetRealStatus", STATUS_STATES, fmi2CoSimulation);
    if (!inst) return fmi2Error;
    if (s != fmi2LastSuccessfulTime || !value) return fail(inst, "fmi2GetRealStatus: only fmi2LastSuccessfulTime");
    *value = inst->d.lastSuccessfulTime;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    Instance *inst = enter_type(c, "fmi2GetIntegerStatus", STATUS_STATES, fmi2CoSimulation);
    (void)s; (void)value;
    if (!inst) return fmi2Error;
    return fail(inst, "fmi2GetIntegerStatus: no integer status");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    Instance *inst = enter_type(c, "fmi2GetBooleanStatus", STATUS_STATES, fmi2CoSimulation);
    if (!inst) return fmi2Error;
    if (s != fmi2Terminated || !value) return fail(inst, "fmi2GetBooleanStatus: only fmi2Terminated");
    *value = inst->d.terminated ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    Instance *inst = enter_type(c, "fmi2GetStringStatus", STATUS_STATES, fmi2CoSimulation);
    (void)s; (void)value;
    if (!inst) return fmi2Error;
    return fail(inst, "fmi2GetStringStatus: no string status");
}

/* ---------------------------------------------------------------- model exchange */

#define ME_AFTER_INIT (InitializationMode | EventMode | ContinuousTimeMode | Terminated | ErrorState)

fmi2Status fmi2EnterEventMode(fmi2Component c)
{
    Instance *inst = enter_type(c, "fmi2EnterEventMode", EventMode | ContinuousTimeMode, fmi2ModelExchange);
    if (!inst) return fmi2Error;
    inst->d.state = EventMode;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info)
{
    Instance *inst = enter_type(c, "fmi2NewDiscreteStates", EventMode, fmi2ModelExchange);
    if (!inst) return fmi2Error;
    if (!info) return fail(inst, "fmi2NewDiscreteStates: fmi2EventInfo is NULL");
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = inst->d.terminated ? fmi2True : fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c)
{
    Instance *inst = enter_type(c, "fmi2EnterContinuousTimeMode", EventMode, fmi2ModelExchange);
    if (!inst) return fmi2Error;
    inst->d.state = ContinuousTimeMode;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    Instance *inst = enter_type(c, "fmi2CompletedIntegratorStep", ContinuousTimeMode, fmi2ModelExchange);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!inst) return fmi2Error;
    if (!enterEventMode || !terminateSimulation) return fail(inst, "fmi2CompletedIntegratorStep: NULL argument");
    *enterEventMode = fmi2False;
    if (model_check_state(inst->d.r, inst->d.r, inst->reason)) {
        inst->d.terminated = 1;
        log_message(inst, fmi2Discard, "the vehicle left its envelope at t = %.9g s: %s", inst->d.time, inst->reason);
    }
    *terminateSimulation = inst->d.terminated ? fmi2True : fmi2False;
    return inst->d.terminated ? fmi2OK : fit_warning(inst, "fmi2CompletedIntegratorStep");
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time)
{
    Instance *inst = enter_type(c, "fmi2SetTime", EventMode | ContinuousTimeMode, fmi2ModelExchange);
    if (!inst) return fmi2Error;
    if (!isfinite(time)) return fail(inst, "fmi2SetTime: time is not finite");
    inst->d.time = time;
    inst->d.stale = 1; /* outputs such as sensor noise depend on time */
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx)
{
    size_t i;
    Instance *inst = enter_type(c, "fmi2SetContinuousStates", ContinuousTimeMode, fmi2ModelExchange);
    if (!inst) return fmi2Error;
    if (nx != NX || !x) return fail(inst, "fmi2SetContinuousStates: %u states given, %d expected", (unsigned)nx, NX);
    for (i = 0; i < NX; i++)
        if (!isfinite(x[i])) return fail(inst, "fmi2SetContinuousStates: %s is not finite", model_variables[i].name);
    memcpy(inst->d.r, x, NX * sizeof(double));
    inst->d.stale = 1;
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx)
{
    Instance *inst = enter_type(c, "fmi2GetDerivatives", ME_AFTER_INIT, fmi2ModelExchange);
    if (!inst) return fmi2Error;
    if (nx != NX || !derivatives) return fail(inst, "fmi2GetDerivatives: %u derivatives asked, %d exist", (unsigned)nx, NX);
    if (model_derivatives(inst->d.r, inst->d.r, derivatives, inst->reason)) {
        log_message(inst, fmi2Discard, "fmi2GetDerivatives: at t = %.9g s: %s", inst->d.time, inst->reason);
        return fmi2Discard;
    }
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni)
{
    Instance *inst = enter_type(c, "fmi2GetEventIndicators", ME_AFTER_INIT, fmi2ModelExchange);
    (void)eventIndicators;
    if (!inst) return fmi2Error;
    if (ni != 0) return fail(inst, "fmi2GetEventIndicators: %u asked, the model has none", (unsigned)ni);
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{
    Instance *inst = enter_type(c, "fmi2GetContinuousStates", ME_AFTER_INIT, fmi2ModelExchange);
    if (!inst) return fmi2Error;
    if (nx != NX || !x) return fail(inst, "fmi2GetContinuousStates: %u states asked, %d exist", (unsigned)nx, NX);
    memcpy(x, inst->d.r, NX * sizeof(double));
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx)
{
    size_t i;
    Instance *inst = enter_type(c, "fmi2GetNominalsOfContinuousStates", Instantiated | ME_AFTER_INIT,
                                fmi2ModelExchange);
    if (!inst) return fmi2Error;
    if (nx != NX || !x_nominal) return fail(inst, "fmi2GetNominalsOfContinuousStates: %u asked, %d exist",
                                            (unsigned)nx, NX);
    for (i = 0; i < NX; i++) x_nominal[i] = model_variables[i].nominal;
    return fmi2OK;
}
