/* An FMU instance as both FMI glues see it: the state machine, the variables, the
 * FMU states, co-simulation stepping and model exchange, independent of the FMI
 * version. fmi2_glue.c and fmi3_glue.c translate their API onto these functions;
 * the model behind model.h and the solver behind solver.h are shared by both.
 * No global state: everything belongs to an instance. */
#ifndef INSTANCE_H
#define INSTANCE_H

#include <stddef.h>
#include <stdint.h>

#include "model.h"

#define NX MODEL_N_STATES
#define NR MODEL_N_REALS

/* The numeric values of fmi2Status and fmi3Status, which agree. */
typedef enum {
    STATUS_OK = 0,
    STATUS_WARNING = 1,
    STATUS_DISCARD = 2,
    STATUS_ERROR = 3,
    STATUS_FATAL = 4
} Status;

typedef enum {
    INTERFACE_MODEL_EXCHANGE,
    INTERFACE_CO_SIMULATION
} Interface;

/* The states of the FMI state machine, as bits so that a function's allowed states are a mask.
 * StepMode is FMI 2's StepComplete; StepFailed follows a discarded step. */
typedef enum {
    Instantiated = 1 << 0,
    InitializationMode = 1 << 1,
    EventMode = 1 << 2,
    ContinuousTimeMode = 1 << 3,
    StepMode = 1 << 4,
    StepFailed = 1 << 5,
    Terminated = 1 << 6,
    ErrorState = 1 << 7
} MachineState;

#define ANY_BUT_ERROR (Instantiated | InitializationMode | EventMode | ContinuousTimeMode | \
                       StepMode | StepFailed | Terminated)
#define ANY_STATE (ANY_BUT_ERROR | ErrorState)
#define AFTER_INIT (InitializationMode | EventMode | ContinuousTimeMode | StepMode | StepFailed | \
                    Terminated | ErrorState)
#define SETTABLE (Instantiated | InitializationMode | EventMode | ContinuousTimeMode | StepMode)
#define ME_AFTER_INIT (InitializationMode | EventMode | ContinuousTimeMode | Terminated | ErrorState)
#define STATUS_STATES (StepMode | StepFailed | Terminated)

/* Everything an FMU state saves and restores. */
typedef struct {
    MachineState state;
    int terminated;
    int stale;         /* calculated variables need recomputing */
    int extrapolating; /* the state is outside the model's fit range (warned once per excursion) */
    double time;
    double lastSuccessfulTime;
    double r[NR + MODEL_N_MEMORY]; /* the variables, then the model's private memory */
} Dynamic;

typedef struct {
    uint32_t magic;
    uint32_t interface;
    Dynamic d;
} SavedState;

struct Instance;
/* The glue's way to the importer's logger. */
typedef void (*LogFunction)(const struct Instance *inst, Status status, const char *category, const char *message);
typedef void *(*AllocateFunction)(size_t n, size_t size);
typedef void (*FreeFunction)(void *p);

typedef struct Instance {
    Interface interface;
    char *name;
    const char *call; /* the FMI function being served, for messages */
    LogFunction log;
    AllocateFunction allocate;
    FreeFunction release;
    int loggingOn;
    int logCalls;
    int time_readable;  /* FMI 3: value reference NR + vr_base is the independent variable, time (read only) */
    uint32_t vr_base;   /* the value reference of table index 0: 0 in FMI 2, FMI3_VR_BASE in FMI 3 */
    int printf_logger;  /* FMI 2: the logger treats a message as a format string */
    Dynamic d;
    double start[NR];   /* the values every (re)start begins from: the table's, or those of resources/START_VALUES_FILE */
    double x_new[NX];
    double work[5 * NX];
    char reason[MODEL_REASON_SIZE];
} Instance;

/* Fill a freshly allocated instance (name copied with allocate); nonzero if out of memory. */
int inst_init(Instance *inst, Interface interface, const char *name, LogFunction log,
              AllocateFunction allocate, FreeFunction release);
void inst_free_name(Instance *inst);
void inst_set_defaults(Instance *inst);

/* Start values bound by whoever packed this copy of the FMU (hfv-cosim export-ssp), read once at
 * instantiation from START_VALUES_FILE in the FMU's resources, so that every importer runs it with them:
 * one variable a line, "NAME f64 BITS [decimal]" (BITS: the IEEE 754 double's 16 hexadecimal digits, so
 * no locale and no rounding is involved) or "NAME i32 INTEGER"; '#' begins a comment. Only parameters.
 * `resources` is the resource folder as a path or a file: URI (FMI 2), or NULL. Nonzero (logged) if the
 * file is there and wrong. */
#define START_VALUES_FILE "start_values.txt"
int inst_read_start_values(Instance *inst, const char *resources);

#if defined(__GNUC__)
#define PRINTF_LIKE(f, a) __attribute__((format(printf, f, a)))
#else
#define PRINTF_LIKE(f, a)
#endif

void inst_log(Instance *inst, Status status, const char *fmt, ...) PRINTF_LIKE(3, 4);
/* Report an error of the current call, move into the error state and return STATUS_ERROR. */
Status inst_fail(Instance *inst, const char *fmt, ...) PRINTF_LIKE(2, 3);

/* The instance if function `call` may be called now (and, with interface_only >= 0, on that
 * interface); otherwise NULL after reporting why. */
Instance *inst_enter(void *instance, const char *call, int allowed, int interface_only);

Status inst_set_debug_logging(Instance *inst, int loggingOn, size_t n, const char *const categories[]);
Status inst_setup_experiment(Instance *inst, double startTime, int stopTimeDefined, double stopTime);
Status inst_exit_initialization(Instance *inst);

/* Variable access: `type` is the variable type the call is for. */
Status inst_check_readable(Instance *inst, const uint32_t vr[], size_t nvr, VariableType type);
Status inst_get_reals(Instance *inst, const uint32_t vr[], size_t nvr, double value[]);
Status inst_check_settable(Instance *inst, const uint32_t vr[], size_t nvr, VariableType type);
Status inst_set_reals(Instance *inst, const uint32_t vr[], size_t nvr, const double value[]);
/* After values were written into d.r directly (integers). */
void inst_changed(Instance *inst);
double inst_value(Instance *inst, uint32_t vr);
void inst_set_value(Instance *inst, uint32_t vr, double value); /* of a value reference inst_check_settable passed */
Status inst_no_variables_of_type(Instance *inst, const uint32_t vr[], size_t nvr);

/* FMU states and their serialization. */
Status inst_get_state(Instance *inst, void **state);
Status inst_set_state(Instance *inst, const void *state);
Status inst_free_state(Instance *inst, void **state);
Status inst_serialized_size(Instance *inst, const void *state, size_t *size);
Status inst_serialize(Instance *inst, const void *state, unsigned char bytes[], size_t size);
Status inst_deserialize(Instance *inst, const unsigned char bytes[], size_t size, void **state);

/* Co-simulation: advance from the communication point t by h. */
Status inst_do_step(Instance *inst, double t, double h);

/* Model exchange. */
Status inst_update_discrete(Instance *inst, int *nextEventTimeDefined, double *nextEventTime);
Status inst_completed_integrator_step(Instance *inst, int *terminate);
Status inst_set_time(Instance *inst, double time);
Status inst_set_states(Instance *inst, const double x[], size_t nx);
Status inst_get_states(Instance *inst, double x[], size_t nx);
Status inst_get_derivatives(Instance *inst, double dx[], size_t nx);
Status inst_get_nominals(Instance *inst, double nominal[], size_t nx);
Status inst_get_event_indicators(Instance *inst, size_t ni);

#endif
