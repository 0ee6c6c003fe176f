/* The FMI 2.0 API on the version-independent instance (instance.h). This file knows no
 * equation, parameter or variable name: the model lives behind model.h. */
#include <math.h>
#include <string.h>

#include "fmi2Functions.h"
#include "instance.h"

typedef struct {
    Instance core; /* first: an fmi2Component is also an Instance* */
    fmi2CallbackFunctions cb;
} Fmi2Instance;

static void fmi2_log(const Instance *inst, Status status, const char *category, const char *message)
{
    const Fmi2Instance *self = (const Fmi2Instance *)inst;
    if (self->cb.logger)
        self->cb.logger(self->cb.componentEnvironment, inst->name, (fmi2Status)status, category, message);
}

#define ENTER(c, allowed) inst_enter(c, __func__, allowed, -1)
#define ENTER_CS(c, allowed) inst_enter(c, __func__, allowed, INTERFACE_CO_SIMULATION)
#define ENTER_ME(c, allowed) inst_enter(c, __func__, allowed, INTERFACE_MODEL_EXCHANGE)

/* ---------------------------------------------------------------- common */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    Fmi2Instance *self;
    const char *why = NULL;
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
    self = (Fmi2Instance *)functions->allocateMemory(1, sizeof(Fmi2Instance));
    if (!self) return NULL;
    self->cb = *functions;
    if (inst_init(&self->core, fmuType == fmi2CoSimulation ? INTERFACE_CO_SIMULATION : INTERFACE_MODEL_EXCHANGE,
                  instanceName, fmi2_log, functions->allocateMemory, functions->freeMemory)) {
        functions->freeMemory(self);
        return NULL;
    }
    self->core.loggingOn = loggingOn ? 1 : 0;
    self->core.printf_logger = 1;
    if (inst_read_start_values(&self->core, fmuResourceLocation)) {
        inst_free_name(&self->core);
        functions->freeMemory(self);
        return NULL;
    }
    return self;
}

void fmi2FreeInstance(fmi2Component c)
{
    Fmi2Instance *self = (Fmi2Instance *)c;
    if (!self) return;
    inst_free_name(&self->core);
    self->cb.freeMemory(self);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    Instance *inst = ENTER(c, ANY_BUT_ERROR);
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_set_debug_logging(inst, loggingOn, nCategories, categories);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    Instance *inst = ENTER(c, Instantiated);
    (void)toleranceDefined;
    (void)tolerance;
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_setup_experiment(inst, startTime, stopTimeDefined, stopTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    Instance *inst = ENTER(c, Instantiated);
    if (!inst) return fmi2Error;
    inst->d.state = InitializationMode;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    Instance *inst = ENTER(c, InitializationMode);
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_exit_initialization(inst);
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    Instance *inst = ENTER(c, EventMode | ContinuousTimeMode | StepMode | StepFailed);
    if (!inst) return fmi2Error;
    inst->d.state = Terminated;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    Instance *inst = ENTER(c, ANY_STATE);
    if (!inst) return fmi2Error;
    inst_set_defaults(inst);
    return fmi2OK;
}

/* ---------------------------------------------------------------- variables */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    Instance *inst = ENTER(c, AFTER_INIT);
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_get_reals(inst, vr, nvr, value);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    Instance *inst = ENTER(c, SETTABLE);
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_set_reals(inst, vr, nvr, value);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    size_t i;
    Instance *inst = ENTER(c, AFTER_INIT);
    if (!inst) return fmi2Error;
    if (nvr > 0 && !value) return (fmi2Status)inst_fail(inst, "NULL array");
    if (inst_check_readable(inst, vr, nvr, TYPE_INTEGER) != STATUS_OK) return fmi2Error;
    for (i = 0; i < nvr; i++) value[i] = (fmi2Integer)inst_value(inst, vr[i]);
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    size_t i;
    Instance *inst = ENTER(c, SETTABLE);
    if (!inst) return fmi2Error;
    if (nvr > 0 && !value) return (fmi2Status)inst_fail(inst, "NULL array");
    if (inst_check_settable(inst, vr, nvr, TYPE_INTEGER) != STATUS_OK) return fmi2Error;
    for (i = 0; i < nvr; i++) inst_set_value(inst, vr[i], (double)value[i]);
    inst_changed(inst);
    return fmi2OK;
}

/* The model has Real and Integer variables only: any other type's value reference is unknown. */
#define NO_VARIABLES_OF_TYPE(fname, T, allowed)                                              \
    fmi2Status fname(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, T value[])   \
    {                                                                                         \
        Instance *inst = ENTER(c, allowed);                                                   \
        (void)value;                                                                          \
        if (!inst) return fmi2Error;                                                          \
        return (fmi2Status)inst_no_variables_of_type(inst, vr, nvr);                          \
    }

NO_VARIABLES_OF_TYPE(fmi2GetBoolean, fmi2Boolean, AFTER_INIT)
NO_VARIABLES_OF_TYPE(fmi2GetString, fmi2String, AFTER_INIT)
NO_VARIABLES_OF_TYPE(fmi2SetBoolean, const fmi2Boolean, SETTABLE)
NO_VARIABLES_OF_TYPE(fmi2SetString, const fmi2String, SETTABLE)

/* ---------------------------------------------------------------- FMU states */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    Instance *inst = ENTER(c, ANY_STATE);
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_get_state(inst, FMUstate);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    Instance *inst = ENTER(c, ANY_STATE);
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_set_state(inst, FMUstate);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    Instance *inst = ENTER(c, ANY_STATE);
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_free_state(inst, FMUstate);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    Instance *inst = ENTER(c, ANY_STATE);
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_serialized_size(inst, FMUstate, size);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    Instance *inst = ENTER(c, ANY_STATE);
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_serialize(inst, FMUstate, (unsigned char *)serializedState, size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    Instance *inst = ENTER(c, ANY_STATE);
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_deserialize(inst, (const unsigned char *)serializedState, size, FMUstate);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    Instance *inst = ENTER(c, AFTER_INIT);
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_fail(inst, "not provided by this FMU");
}

/* ---------------------------------------------------------------- co-simulation */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    Instance *inst = ENTER_CS(c, StepMode);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_do_step(inst, currentCommunicationPoint, communicationStepSize);
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    Instance *inst = ENTER_CS(c, ANY_STATE);
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_fail(inst, "fmi2DoStep is synchronous, there is no step to cancel");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    Instance *inst = ENTER_CS(c, Instantiated | InitializationMode | StepMode);
    (void)vr; (void)order; (void)value;
    if (!inst) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    return (fmi2Status)inst_fail(inst, "this FMU does not interpolate inputs");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    Instance *inst = ENTER_CS(c, StepMode | StepFailed | Terminated | ErrorState);
    (void)vr; (void)order; (void)value;
    if (!inst) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    return (fmi2Status)inst_fail(inst, "this FMU does not provide output derivatives");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    Instance *inst = ENTER_CS(c, STATUS_STATES);
    (void)s; (void)value;
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_fail(inst, "no asynchronous step, no status of this kind");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    Instance *inst = ENTER_CS(c, STATUS_STATES);
    if (!inst) return fmi2Error;
    if (s != fmi2LastSuccessfulTime || !value) return (fmi2Status)inst_fail(inst, "only fmi2LastSuccessfulTime");
    *value = inst->d.lastSuccessfulTime;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    Instance *inst = ENTER_CS(c, STATUS_STATES);
    (void)s; (void)value;
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_fail(inst, "no integer status");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    Instance *inst = ENTER_CS(c, STATUS_STATES);
    if (!inst) return fmi2Error;
    if (s != fmi2Terminated || !value) return (fmi2Status)inst_fail(inst, "only fmi2Terminated");
    *value = inst->d.terminated ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    Instance *inst = ENTER_CS(c, STATUS_STATES);
    (void)s; (void)value;
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_fail(inst, "no string status");
}

/* ---------------------------------------------------------------- model exchange */

fmi2Status fmi2EnterEventMode(fmi2Component c)
{
    Instance *inst = ENTER_ME(c, EventMode | ContinuousTimeMode);
    if (!inst) return fmi2Error;
    inst->d.state = EventMode;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info)
{
    int defined;
    double next;
    Instance *inst = ENTER_ME(c, EventMode);
    if (!inst) return fmi2Error;
    if (!info) return (fmi2Status)inst_fail(inst, "fmi2EventInfo is NULL");
    inst_update_discrete(inst, &defined, &next);
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = inst->d.terminated ? fmi2True : fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = defined ? fmi2True : fmi2False;
    info->nextEventTime = next;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c)
{
    Instance *inst = ENTER_ME(c, EventMode);
    if (!inst) return fmi2Error;
    inst->d.state = ContinuousTimeMode;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    int terminate;
    Status status;
    Instance *inst = ENTER_ME(c, ContinuousTimeMode);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!inst) return fmi2Error;
    if (!enterEventMode || !terminateSimulation) return (fmi2Status)inst_fail(inst, "NULL argument");
    status = inst_completed_integrator_step(inst, &terminate);
    *enterEventMode = fmi2False;
    *terminateSimulation = terminate ? fmi2True : fmi2False;
    return (fmi2Status)status;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time)
{
    Instance *inst = ENTER_ME(c, EventMode | ContinuousTimeMode);
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_set_time(inst, time);
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx)
{
    Instance *inst = ENTER_ME(c, ContinuousTimeMode);
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_set_states(inst, x, nx);
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx)
{
    Instance *inst = ENTER_ME(c, ME_AFTER_INIT);
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_get_derivatives(inst, derivatives, nx);
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni)
{
    Instance *inst = ENTER_ME(c, ME_AFTER_INIT);
    (void)eventIndicators;
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_get_event_indicators(inst, ni);
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{
    Instance *inst = ENTER_ME(c, ME_AFTER_INIT);
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_get_states(inst, x, nx);
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx)
{
    Instance *inst = ENTER_ME(c, Instantiated | ME_AFTER_INIT);
    if (!inst) return fmi2Error;
    return (fmi2Status)inst_get_nominals(inst, x_nominal, nx);
}
