/* The FMI 3.0 API on the version-independent instance (instance.h): model exchange and
 * co-simulation without event mode, intermediate update or clocks. Like fmi2_glue.c, this
 * file knows no equation, parameter or variable name. */
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "instance.h"

typedef struct {
    Instance core; /* first: an fmi3Instance is also an Instance* */
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback logMessage;
} Fmi3Instance;

static void fmi3_log(const Instance *inst, Status status, const char *category, const char *message)
{
    const Fmi3Instance *self = (const Fmi3Instance *)inst;
    if (self->logMessage) self->logMessage(self->environment, (fmi3Status)status, category, message);
}

/* FMI 3 has no memory callbacks: the instance uses the C library's. */
static void *allocate(size_t n, size_t size) { return calloc(n, size); }
static void release(void *p) { free(p); }

#define ENTER(c, allowed) inst_enter(c, __func__, allowed, -1)
#define ENTER_CS(c, allowed) inst_enter(c, __func__, allowed, INTERFACE_CO_SIMULATION)
#define ENTER_ME(c, allowed) inst_enter(c, __func__, allowed, INTERFACE_MODEL_EXCHANGE)

/* ---------------------------------------------------------------- common */

const char *fmi3GetVersion(void) { return fmi3Version; }

static fmi3Instance instantiate(Interface interface, fmi3String instanceName, fmi3String token, fmi3String resources,
                                fmi3Boolean loggingOn, fmi3InstanceEnvironment environment,
                                fmi3LogMessageCallback logMessage, const char *refused)
{
    Fmi3Instance *self;
    const char *why = refused;
    if (!why && (!instanceName || !*instanceName)) why = "missing instance name";
    if (!why && (!token || strcmp(token, MODEL_GUID) != 0))
        why = "the instantiation token does not match this binary (modelDescription.xml and binary differ)";
    if (why) {
        if (logMessage) logMessage(environment, fmi3Error, "logStatusError", why);
        return NULL;
    }
    self = (Fmi3Instance *)calloc(1, sizeof(Fmi3Instance));
    if (!self) return NULL;
    self->environment = environment;
    self->logMessage = logMessage;
    if (inst_init(&self->core, interface, instanceName, fmi3_log, allocate, release)) {
        free(self);
        return NULL;
    }
    self->core.loggingOn = loggingOn ? 1 : 0;
    self->core.time_readable = 1;
    self->core.vr_base = FMI3_VR_BASE;
    if (inst_read_start_values(&self->core, resources)) {
        inst_free_name(&self->core);
        free(self);
        return NULL;
    }
    return self;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)visible;
    return instantiate(INTERFACE_MODEL_EXCHANGE, instanceName, instantiationToken, resourcePath, loggingOn,
                       instanceEnvironment, logMessage, NULL);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    (void)visible;
    (void)earlyReturnAllowed; /* the FMU never returns early: allowing it changes nothing */
    (void)requiredIntermediateVariables;
    (void)intermediateUpdate;
    return instantiate(INTERFACE_CO_SIMULATION, instanceName, instantiationToken, resourcePath, loggingOn,
                       instanceEnvironment, logMessage,
                       eventModeUsed ? "fmi3InstantiateCoSimulation: eventModeUsed, but the FMU has no event mode "
                                       "(hasEventMode=\"false\")"
                       : nRequiredIntermediateVariables > 0
                           ? "fmi3InstantiateCoSimulation: the FMU provides no intermediate update"
                           : NULL);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: the FMU supports model exchange and co-simulation only");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance)
{
    Fmi3Instance *self = (Fmi3Instance *)instance;
    if (!self) return;
    inst_free_name(&self->core);
    free(self);
}

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    Instance *inst = ENTER(instance, ANY_BUT_ERROR);
    if (!inst) return fmi3Error;
    return (fmi3Status)inst_set_debug_logging(inst, loggingOn, nCategories, categories);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    Instance *inst = ENTER(instance, Instantiated);
    (void)toleranceDefined;
    (void)tolerance;
    if (!inst) return fmi3Error;
    if (inst_setup_experiment(inst, startTime, stopTimeDefined, stopTime) != STATUS_OK) return fmi3Error;
    inst->d.state = InitializationMode;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    Instance *inst = ENTER(instance, InitializationMode);
    if (!inst) return fmi3Error;
    return (fmi3Status)inst_exit_initialization(inst);
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    Instance *inst = ENTER_ME(instance, ContinuousTimeMode); /* FMI 3.0: from continuous-time mode only */
    if (!inst) return fmi3Error;
    inst->d.state = EventMode;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    Instance *inst = ENTER(instance, EventMode | ContinuousTimeMode | StepMode | StepFailed);
    if (!inst) return fmi3Error;
    inst->d.state = Terminated;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    Instance *inst = ENTER(instance, ANY_STATE);
    if (!inst) return fmi3Error;
    inst_set_defaults(inst);
    return fmi3OK;
}

/* ---------------------------------------------------------------- variables (all scalar: nValues == nvr) */

#define SCALARS(inst, nvr, nValues) \
    if ((nValues) != (nvr)) return (fmi3Status)inst_fail(inst, "%u values for %u scalar variables", \
                                                        (unsigned)(nValues), (unsigned)(nvr))

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[],
                          size_t nValues)
{
    Instance *inst = ENTER(instance, AFTER_INIT);
    if (!inst) return fmi3Error;
    SCALARS(inst, nvr, nValues);
    return (fmi3Status)inst_get_reals(inst, vr, nvr, values);
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues)
{
    Instance *inst = ENTER(instance, SETTABLE);
    if (!inst) return fmi3Error;
    SCALARS(inst, nvr, nValues);
    return (fmi3Status)inst_set_reals(inst, vr, nvr, values);
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Int32 values[],
                        size_t nValues)
{
    size_t i;
    Instance *inst = ENTER(instance, AFTER_INIT);
    if (!inst) return fmi3Error;
    SCALARS(inst, nvr, nValues);
    if (nvr > 0 && !values) return (fmi3Status)inst_fail(inst, "NULL array");
    if (inst_check_readable(inst, vr, nvr, TYPE_INTEGER) != STATUS_OK) return fmi3Error;
    for (i = 0; i < nvr; i++) values[i] = (fmi3Int32)inst_value(inst, vr[i]);
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 values[],
                        size_t nValues)
{
    size_t i;
    Instance *inst = ENTER(instance, SETTABLE);
    if (!inst) return fmi3Error;
    SCALARS(inst, nvr, nValues);
    if (nvr > 0 && !values) return (fmi3Status)inst_fail(inst, "NULL array");
    if (inst_check_settable(inst, vr, nvr, TYPE_INTEGER) != STATUS_OK) return fmi3Error;
    for (i = 0; i < nvr; i++) inst_set_value(inst, vr[i], (double)values[i]);
    inst_changed(inst);
    return fmi3OK;
}

/* The model has Float64 and Int32 variables only: any other type's value reference is unknown. */
#define NO_VARIABLES_OF_TYPE(fname, T, allowed)                                                                  \
    fmi3Status fname(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, T values[], size_t nValues) \
    {                                                                                                             \
        Instance *inst = ENTER(instance, allowed);                                                                \
        (void)values;                                                                                             \
        (void)nValues;                                                                                            \
        if (!inst) return fmi3Error;                                                                              \
        return (fmi3Status)inst_no_variables_of_type(inst, vr, nvr);                                              \
    }

NO_VARIABLES_OF_TYPE(fmi3GetFloat32, fmi3Float32, AFTER_INIT)
NO_VARIABLES_OF_TYPE(fmi3GetInt8, fmi3Int8, AFTER_INIT)
NO_VARIABLES_OF_TYPE(fmi3GetUInt8, fmi3UInt8, AFTER_INIT)
NO_VARIABLES_OF_TYPE(fmi3GetInt16, fmi3Int16, AFTER_INIT)
NO_VARIABLES_OF_TYPE(fmi3GetUInt16, fmi3UInt16, AFTER_INIT)
NO_VARIABLES_OF_TYPE(fmi3GetUInt32, fmi3UInt32, AFTER_INIT)
NO_VARIABLES_OF_TYPE(fmi3GetInt64, fmi3Int64, AFTER_INIT)
NO_VARIABLES_OF_TYPE(fmi3GetUInt64, fmi3UInt64, AFTER_INIT)
NO_VARIABLES_OF_TYPE(fmi3GetBoolean, fmi3Boolean, AFTER_INIT)
NO_VARIABLES_OF_TYPE(fmi3GetString, fmi3String, AFTER_INIT)
NO_VARIABLES_OF_TYPE(fmi3SetFloat32, const fmi3Float32, SETTABLE)
NO_VARIABLES_OF_TYPE(fmi3SetInt8, const fmi3Int8, SETTABLE)
NO_VARIABLES_OF_TYPE(fmi3SetUInt8, const fmi3UInt8, SETTABLE)
NO_VARIABLES_OF_TYPE(fmi3SetInt16, const fmi3Int16, SETTABLE)
NO_VARIABLES_OF_TYPE(fmi3SetUInt16, const fmi3UInt16, SETTABLE)
NO_VARIABLES_OF_TYPE(fmi3SetUInt32, const fmi3UInt32, SETTABLE)
NO_VARIABLES_OF_TYPE(fmi3SetInt64, const fmi3Int64, SETTABLE)
NO_VARIABLES_OF_TYPE(fmi3SetUInt64, const fmi3UInt64, SETTABLE)
NO_VARIABLES_OF_TYPE(fmi3SetBoolean, const fmi3Boolean, SETTABLE)
NO_VARIABLES_OF_TYPE(fmi3SetString, const fmi3String, SETTABLE)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[],
                         fmi3Binary values[], size_t nValues)
{
    Instance *inst = ENTER(instance, AFTER_INIT);
    (void)valueSizes; (void)values; (void)nValues;
    if (!inst) return fmi3Error;
    return (fmi3Status)inst_no_variables_of_type(inst, vr, nvr);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues)
{
    Instance *inst = ENTER(instance, SETTABLE);
    (void)valueSizes; (void)values; (void)nValues;
    if (!inst) return fmi3Error;
    return (fmi3Status)inst_no_variables_of_type(inst, vr, nvr);
}

/* Clocks, intervals and shifts: the model has no clocks. */
#define NO_CLOCKS(fname, params, unused)                   \
    fmi3Status fname params                                \
    {                                                      \
        Instance *inst = ENTER(instance, ANY_BUT_ERROR);   \
        unused;                                            \
        if (!inst) return fmi3Error;                       \
        return (fmi3Status)inst_no_variables_of_type(inst, vr, nvr); \
    }

NO_CLOCKS(fmi3GetClock, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]),
          (void)values)
NO_CLOCKS(fmi3SetClock, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]),
          (void)values)
NO_CLOCKS(fmi3GetIntervalDecimal, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                   fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]),
          (void)intervals; (void)qualifiers)
NO_CLOCKS(fmi3GetIntervalFraction, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                    fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]),
          (void)counters; (void)resolutions; (void)qualifiers)
NO_CLOCKS(fmi3GetShiftDecimal, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 shifts[]),
          (void)shifts)
NO_CLOCKS(fmi3GetShiftFraction, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                 fmi3UInt64 counters[], fmi3UInt64 resolutions[]),
          (void)counters; (void)resolutions)
NO_CLOCKS(fmi3SetIntervalDecimal, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                   const fmi3Float64 intervals[]),
          (void)intervals)
NO_CLOCKS(fmi3SetIntervalFraction, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                    const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]),
          (void)counters; (void)resolutions)
NO_CLOCKS(fmi3SetShiftDecimal, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                const fmi3Float64 shifts[]),
          (void)shifts)
NO_CLOCKS(fmi3SetShiftFraction, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                 const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]),
          (void)counters; (void)resolutions)

/* Functions the FMU declares it does not provide (modelDescription.xml says so). */
#define NOT_PROVIDED(fname, params, unused, allowed)          \
    fmi3Status fname params                                   \
    {                                                         \
        Instance *inst = ENTER(instance, allowed);            \
        unused;                                               \
        if (!inst) return fmi3Error;                          \
        return (fmi3Status)inst_fail(inst, "not provided by this FMU"); \
    }

NOT_PROVIDED(fmi3GetNumberOfVariableDependencies,
             (fmi3Instance instance, fmi3ValueReference valueReference, size_t *nDependencies),
             (void)valueReference; (void)nDependencies, ANY_BUT_ERROR)
NOT_PROVIDED(fmi3GetVariableDependencies,
             (fmi3Instance instance, fmi3ValueReference dependent, size_t elementIndicesOfDependent[],
              fmi3ValueReference independents[], size_t elementIndicesOfIndependents[],
              fmi3DependencyKind dependencyKinds[], size_t nDependencies),
             (void)dependent; (void)elementIndicesOfDependent; (void)independents;
             (void)elementIndicesOfIndependents; (void)dependencyKinds; (void)nDependencies, ANY_BUT_ERROR)
NOT_PROVIDED(fmi3GetDirectionalDerivative,
             (fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
              const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
              fmi3Float64 sensitivity[], size_t nSensitivity),
             (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
             (void)sensitivity; (void)nSensitivity, AFTER_INIT)
NOT_PROVIDED(fmi3GetAdjointDerivative,
             (fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
              const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
              fmi3Float64 sensitivity[], size_t nSensitivity),
             (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
             (void)sensitivity; (void)nSensitivity, AFTER_INIT)
NOT_PROVIDED(fmi3EnterConfigurationMode, (fmi3Instance instance), (void)0, ANY_BUT_ERROR)
NOT_PROVIDED(fmi3ExitConfigurationMode, (fmi3Instance instance), (void)0, ANY_BUT_ERROR)
NOT_PROVIDED(fmi3EvaluateDiscreteStates, (fmi3Instance instance), (void)0, ANY_BUT_ERROR)
NOT_PROVIDED(fmi3EnterStepMode, (fmi3Instance instance), (void)0, ANY_BUT_ERROR)
NOT_PROVIDED(fmi3ActivateModelPartition,
             (fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64 activationTime),
             (void)clockReference; (void)activationTime, ANY_BUT_ERROR)

/* ---------------------------------------------------------------- FMU states */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    Instance *inst = ENTER(instance, ANY_STATE);
    if (!inst) return fmi3Error;
    return (fmi3Status)inst_get_state(inst, FMUState);
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    Instance *inst = ENTER(instance, ANY_STATE);
    if (!inst) return fmi3Error;
    return (fmi3Status)inst_set_state(inst, FMUState);
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    Instance *inst = ENTER(instance, ANY_STATE);
    if (!inst) return fmi3Error;
    return (fmi3Status)inst_free_state(inst, FMUState);
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size)
{
    Instance *inst = ENTER(instance, ANY_STATE);
    if (!inst) return fmi3Error;
    return (fmi3Status)inst_serialized_size(inst, FMUState, size);
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size)
{
    Instance *inst = ENTER(instance, ANY_STATE);
    if (!inst) return fmi3Error;
    return (fmi3Status)inst_serialize(inst, FMUState, serializedState, size);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState)
{
    Instance *inst = ENTER(instance, ANY_STATE);
    if (!inst) return fmi3Error;
    return (fmi3Status)inst_deserialize(inst, serializedState, size, FMUState);
}

/* ---------------------------------------------------------------- co-simulation */

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime)
{
    Status status;
    Instance *inst = ENTER_CS(instance, StepMode);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!inst) return fmi3Error;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime)
        return (fmi3Status)inst_fail(inst, "NULL argument");
    status = inst_do_step(inst, currentCommunicationPoint, communicationStepSize);
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = inst->d.terminated ? fmi3True : fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = inst->d.lastSuccessfulTime;
    return (fmi3Status)status;
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                    const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues)
{
    Instance *inst = ENTER_CS(instance, StepMode | StepFailed | Terminated | ErrorState);
    (void)vr; (void)orders; (void)values; (void)nValues;
    if (!inst) return fmi3Error;
    if (nvr == 0) return fmi3OK;
    return (fmi3Status)inst_fail(inst, "this FMU does not provide output derivatives");
}

/* ---------------------------------------------------------------- model exchange */

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime)
{
    int defined;
    double next;
    Instance *inst = ENTER_ME(instance, EventMode);
    if (!inst) return fmi3Error;
    if (!discreteStatesNeedUpdate || !terminateSimulation || !nominalsOfContinuousStatesChanged ||
        !valuesOfContinuousStatesChanged || !nextEventTimeDefined || !nextEventTime)
        return (fmi3Status)inst_fail(inst, "NULL argument");
    inst_update_discrete(inst, &defined, &next);
    *discreteStatesNeedUpdate = fmi3False;
    *terminateSimulation = inst->d.terminated ? fmi3True : fmi3False;
    *nominalsOfContinuousStatesChanged = fmi3False;
    *valuesOfContinuousStatesChanged = fmi3False;
    *nextEventTimeDefined = defined ? fmi3True : fmi3False;
    *nextEventTime = next;
    return fmi3OK;
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    Instance *inst = ENTER_ME(instance, EventMode);
    if (!inst) return fmi3Error;
    inst->d.state = ContinuousTimeMode;
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation)
{
    int terminate;
    Status status;
    Instance *inst = ENTER_ME(instance, ContinuousTimeMode);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!inst) return fmi3Error;
    if (!enterEventMode || !terminateSimulation) return (fmi3Status)inst_fail(inst, "NULL argument");
    status = inst_completed_integrator_step(inst, &terminate);
    *enterEventMode = fmi3False;
    *terminateSimulation = terminate ? fmi3True : fmi3False;
    return (fmi3Status)status;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    Instance *inst = ENTER_ME(instance, EventMode | ContinuousTimeMode);
    if (!inst) return fmi3Error;
    return (fmi3Status)inst_set_time(inst, time);
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    Instance *inst = ENTER_ME(instance, ContinuousTimeMode);
    if (!inst) return fmi3Error;
    return (fmi3Status)inst_set_states(inst, continuousStates, nContinuousStates);
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates)
{
    Instance *inst = ENTER_ME(instance, ME_AFTER_INIT);
    if (!inst) return fmi3Error;
    return (fmi3Status)inst_get_derivatives(inst, derivatives, nContinuousStates);
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators)
{
    Instance *inst = ENTER_ME(instance, ME_AFTER_INIT);
    (void)eventIndicators;
    if (!inst) return fmi3Error;
    return (fmi3Status)inst_get_event_indicators(inst, nEventIndicators);
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates)
{
    Instance *inst = ENTER_ME(instance, ME_AFTER_INIT);
    if (!inst) return fmi3Error;
    return (fmi3Status)inst_get_states(inst, continuousStates, nContinuousStates);
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates)
{
    Instance *inst = ENTER_ME(instance, Instantiated | ME_AFTER_INIT);
    if (!inst) return fmi3Error;
    return (fmi3Status)inst_get_nominals(inst, nominals, nContinuousStates);
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators)
{
    Instance *inst = ENTER(instance, ANY_BUT_ERROR);
    if (!inst) return fmi3Error;
    if (!nEventIndicators) return (fmi3Status)inst_fail(inst, "NULL argument");
    *nEventIndicators = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates)
{
    Instance *inst = ENTER(instance, ANY_BUT_ERROR);
    if (!inst) return fmi3Error;
    if (!nContinuousStates) return (fmi3Status)inst_fail(inst, "NULL argument");
    *nContinuousStates = NX;
    return fmi3OK;
}
