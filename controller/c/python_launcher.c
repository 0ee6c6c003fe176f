/* The linux64 binary of a Python controller FMU (controller/build.py, `python_launcher`): it starts the Python
 * that built the FMU where no Python runs yet, then hands every FMI call to pythonfmu's own binary, shipped
 * beside it as HFV_REAL_BINARY.
 *
 * pythonfmu's binary calls an interpreter it is not linked against and, where none runs, starts one with
 * Py_Initialize(): one that takes its home from the shell (the first python3 on PATH, PYTHONHOME, PYTHONPATH,
 * a venv's pyvenv.cfg). In a C host (fmusim, a tool's loader) that is whatever Python the user's shell has.
 * fmi2Instantiate here, before that binary is loaded:
 *   - in a process that already runs an initialized interpreter (FMPy, any Python host), loads nothing and
 *     forwards: that interpreter runs the FMU, as it would run pythonfmu's binary alone;
 *   - otherwise loads the recorded library by its absolute path into the global scope (the interpreter's
 *     extension modules need its symbols there), starts it with program_name = the recorded sys.executable
 *     and use_environment = 0 (its prefix, venv and site-packages are then those of that interpreter, whatever
 *     the environment says), and releases the GIL: pythonfmu then finds an initialized interpreter and takes
 *     the GIL around each call (PyGILState_Ensure), as in a Python host. The interpreter lives until exit.
 * Where that Python is missing it logs one line naming it and returns NULL.
 *
 * Built per FMU with the building interpreter's headers (its PyConfig layout); the record comes as macros:
 *   HFV_MODEL, HFV_REAL_BINARY (file name beside this one), HFV_PYTHON_VERSION, HFV_PYTHON_HEXVERSION,
 *   HFV_PYTHON_EXECUTABLE, HFV_PYTHON_LIBRARY ("" for an interpreter linked statically).
 * No Python function is linked: each is looked up in the loaded library. The only static object is the lock
 * that keeps two threads from starting the interpreter twice. */
#define _GNU_SOURCE 1 /* dladdr, RTLD_DEFAULT; Python.h's pyconfig.h defines it the same */
#include <Python.h>   /* PyConfig, PyStatus: types only */
#include <dlfcn.h>
#include <errno.h>
#include <limits.h>
#include <pthread.h>
#include <stdio.h>
#include <string.h>
#include <unistd.h>
#include "fmi2Functions.h"

#if !defined(HFV_MODEL) || !defined(HFV_REAL_BINARY) || !defined(HFV_PYTHON_VERSION) || \
    !defined(HFV_PYTHON_HEXVERSION) || !defined(HFV_PYTHON_EXECUTABLE) || !defined(HFV_PYTHON_LIBRARY)
#error "build with the record of the Python (controller/build.py, python_launcher)"
#endif
#if PY_VERSION_HEX != HFV_PYTHON_HEXVERSION
#error "the Python headers are not those of the recorded interpreter"
#endif

/* Every function of pythonfmu's binary this one forwards to (all of its fmi2 exports). */
#define FORWARDED(X)                                                                                           \
    X(Instantiate) X(FreeInstance) X(SetDebugLogging) X(SetupExperiment) X(EnterInitializationMode)            \
    X(ExitInitializationMode) X(Terminate) X(Reset) X(GetReal) X(GetInteger) X(GetBoolean) X(GetString)        \
    X(SetReal) X(SetInteger) X(SetBoolean) X(SetString) X(GetFMUstate) X(SetFMUstate) X(FreeFMUstate)          \
    X(SerializedFMUstateSize) X(SerializeFMUstate) X(DeSerializeFMUstate) X(GetDirectionalDerivative)         \
    X(SetRealInputDerivatives) X(GetRealOutputDerivatives) X(DoStep) X(CancelStep) X(GetStatus)                \
    X(GetRealStatus) X(GetIntegerStatus) X(GetBooleanStatus) X(GetStringStatus)

typedef struct {
#define FIELD(name) fmi2##name##TYPE *name;
    FORWARDED(FIELD)
#undef FIELD
    void *binary;                       /* pythonfmu's binary */
    void *python;                       /* the recorded interpreter's library, where this instance loaded it */
    fmi2Component real;                 /* pythonfmu's instance */
    fmi2CallbackFreeMemory free_memory; /* the importer's, for this struct */
} Instance;

typedef int is_initialized_fn(void);
typedef void init_config_fn(PyConfig *);
typedef PyStatus set_bytes_string_fn(PyConfig *, wchar_t **, const char *);
typedef PyStatus initialize_fn(const PyConfig *);
typedef int status_exception_fn(PyStatus);
typedef void clear_config_fn(PyConfig *);
typedef PyThreadState *save_thread_fn(void);

static pthread_mutex_t starting = PTHREAD_MUTEX_INITIALIZER; /* the interpreter is started once */
static const char anchor = 0; /* an address in this library, for dladdr */

/* An object's address as a function pointer (POSIX guarantees the two have one representation). */
#define AS_FUNCTION(dest, object) \
    do {                          \
        void *o_ = (object);      \
        memcpy(&(dest), &o_, sizeof o_); \
    } while (0)

/* One line through the importer's logger, Error status. The message is a printf format for the importer:
 * a '%' of a path is doubled. */
static void log_error(const fmi2CallbackFunctions *f, fmi2String instance, const char *message)
{
    char escaped[3 * PATH_MAX];
    size_t i, n = 0;

    if (!f || !f->logger) return;
    for (i = 0; message[i] && n + 2 < sizeof escaped; i++) {
        char ch = message[i] == '\n' ? ' ' : message[i];
        if (ch == '%') escaped[n++] = '%';
        escaped[n++] = ch;
    }
    escaped[n] = '\0';
    f->logger(f->componentEnvironment, instance ? instance : HFV_MODEL, fmi2Error, "logStatusError", escaped);
}

static void needs_python(const fmi2CallbackFunctions *f, fmi2String instance, const char *why)
{
    char line[3 * PATH_MAX];

    snprintf(line, sizeof line,
             HFV_MODEL ".fmu needs the Python it was built with, Python " HFV_PYTHON_VERSION " at %s (library %s), "
             "and cannot start it: %s; rebuild the FMU with a Python installed here, or run it in a Python host",
             HFV_PYTHON_EXECUTABLE, HFV_PYTHON_LIBRARY[0] ? HFV_PYTHON_LIBRARY : "none: linked statically", why);
    log_error(f, instance, line);
}

/* The path of a file beside this library, in out; 0 if it does not fit or this library is not found. */
static int beside(char *out, size_t size, const char *file)
{
    Dl_info info;
    const char *slash;
    int dir, n;

    if (!dladdr(&anchor, &info) || !info.dli_fname) return 0;
    slash = strrchr(info.dli_fname, '/');
    dir = slash ? (int)(slash - info.dli_fname + 1) : 0;
    n = snprintf(out, size, "%.*s%s", dir, info.dli_fname, file);
    return n > 0 && (size_t)n < size;
}

/* Make sure an interpreter runs in this process: 1 when one does, else 0 after logging why not. */
static int ensure_python(const fmi2CallbackFunctions *f, fmi2String instance, void **python)
{
    is_initialized_fn *is_initialized;
    init_config_fn *init_config;
    set_bytes_string_fn *set_bytes_string;
    initialize_fn *initialize;
    status_exception_fn *status_exception;
    clear_config_fn *clear_config;
    save_thread_fn *save_thread;
    PyConfig config;
    PyStatus status;
    char why[2 * PATH_MAX];

    AS_FUNCTION(is_initialized, dlsym(RTLD_DEFAULT, "Py_IsInitialized"));
    if (is_initialized && is_initialized()) return 1; /* a Python host: its interpreter runs the FMU */
    if (!HFV_PYTHON_LIBRARY[0]) {
        needs_python(f, instance, "that Python has no shared library to load (a C host needs one built with "
                                  "--enable-shared)");
        return 0;
    }
    if (access(HFV_PYTHON_EXECUTABLE, X_OK) != 0) {
        snprintf(why, sizeof why, "%s: %s", HFV_PYTHON_EXECUTABLE, strerror(errno));
        needs_python(f, instance, why);
        return 0;
    }
    *python = dlopen(HFV_PYTHON_LIBRARY, RTLD_NOW | RTLD_GLOBAL | RTLD_NODELETE);
    if (!*python) {
        const char *error = dlerror();
        needs_python(f, instance, error ? error : "dlopen failed");
        return 0;
    }
    {
        /* pythonfmu's binary and the extension modules bind to the first Python in the global scope: it must
         * be this one (not, say, another Python's library in LD_PRELOAD, which nobody initialized). */
        void *first = dlsym(RTLD_DEFAULT, "Py_IsInitialized"), *ours = dlsym(*python, "Py_IsInitialized");
        Dl_info info;
        if (first != ours) {
            snprintf(why, sizeof why, "another Python library comes first in this process (%s)",
                     first && dladdr(first, &info) && info.dli_fname ? info.dli_fname : "unknown");
            needs_python(f, instance, why);
            return 0;
        }
    }
    AS_FUNCTION(is_initialized, dlsym(*python, "Py_IsInitialized"));
    AS_FUNCTION(init_config, dlsym(*python, "PyConfig_InitPythonConfig"));
    AS_FUNCTION(set_bytes_string, dlsym(*python, "PyConfig_SetBytesString"));
    AS_FUNCTION(initialize, dlsym(*python, "Py_InitializeFromConfig"));
    AS_FUNCTION(status_exception, dlsym(*python, "PyStatus_Exception"));
    AS_FUNCTION(clear_config, dlsym(*python, "PyConfig_Clear"));
    AS_FUNCTION(save_thread, dlsym(*python, "PyEval_SaveThread"));
    if (!(is_initialized && init_config && set_bytes_string && initialize && status_exception && clear_config &&
          save_thread)) {
        needs_python(f, instance, HFV_PYTHON_LIBRARY " lacks the PyConfig API of Python " HFV_PYTHON_VERSION);
        return 0;
    }
    if (is_initialized()) return 1; /* this very library already runs, loaded by someone in a local scope */
    init_config(&config);
    config.use_environment = 0;         /* PYTHONHOME, PYTHONPATH... are the shell's, not this FMU's */
    config.install_signal_handlers = 0; /* SIGINT and the others stay the importer's */
    config.pathconfig_warnings = 0;     /* a broken home is reported below, in one line */
    config.parse_argv = 0;
    status = set_bytes_string(&config, &config.program_name, HFV_PYTHON_EXECUTABLE);
    if (!status_exception(status)) status = initialize(&config);
    clear_config(&config);
    if (status_exception(status)) {
        snprintf(why, sizeof why, "%s%s%s", status.func ? status.func : "", status.func ? ": " : "",
                 status.err_msg ? status.err_msg : "initialization failed");
        needs_python(f, instance, why);
        return 0;
    }
    (void)save_thread(); /* the GIL is pythonfmu's to take around each call */
    return 1;
}

static void release(const fmi2CallbackFunctions *f, Instance *in)
{
    if (in->binary) dlclose(in->binary);
    if (in->python) dlclose(in->python); /* RTLD_NODELETE: the interpreter's library stays */
    f->freeMemory(in);
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    Instance *in;
    char path[PATH_MAX], why[PATH_MAX + 64];
    int python_runs;

    if (!functions || !functions->allocateMemory || !functions->freeMemory) return NULL;
    in = (Instance *)functions->allocateMemory(1, sizeof *in);
    if (!in) {
        log_error(functions, instanceName, HFV_MODEL ": out of memory");
        return NULL;
    }
    memset(in, 0, sizeof *in);
    in->free_memory = functions->freeMemory;
    pthread_mutex_lock(&starting);
    python_runs = ensure_python(functions, instanceName, &in->python);
    pthread_mutex_unlock(&starting);
    if (!python_runs) {
        release(functions, in);
        return NULL;
    }
    if (!beside(path, sizeof path, HFV_REAL_BINARY)) {
        log_error(functions, instanceName, HFV_MODEL ": cannot find its own binary's folder");
        release(functions, in);
        return NULL;
    }
    in->binary = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!in->binary) {
        const char *error = dlerror();
        log_error(functions, instanceName, error ? error : path);
        release(functions, in);
        return NULL;
    }
#define RESOLVE(name)                                                             \
    AS_FUNCTION(in->name, dlsym(in->binary, "fmi2" #name));                       \
    if (!in->name) {                                                              \
        snprintf(why, sizeof why, "%s has no fmi2" #name, path);                  \
        log_error(functions, instanceName, why);                                  \
        release(functions, in);                                                   \
        return NULL;                                                              \
    }
    FORWARDED(RESOLVE)
#undef RESOLVE
    in->real = in->Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, functions, visible, loggingOn);
    if (!in->real) { /* pythonfmu logged why */
        release(functions, in);
        return NULL;
    }
    return in;
}

void fmi2FreeInstance(fmi2Component c)
{
    Instance *in = (Instance *)c;
    fmi2CallbackFreeMemory free_memory;

    if (!in) return;
    in->FreeInstance(in->real);
    free_memory = in->free_memory;
    if (in->binary) dlclose(in->binary);
    if (in->python) dlclose(in->python);
    free_memory(in);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

#define FORWARD(name, ...)               \
    Instance *in = (Instance *)c;        \
    if (!in) return fmi2Error;           \
    return in->name(in->real, __VA_ARGS__)
#define FORWARD0(name)                   \
    Instance *in = (Instance *)c;        \
    if (!in) return fmi2Error;           \
    return in->name(in->real)

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    FORWARD(SetDebugLogging, loggingOn, nCategories, categories);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    FORWARD(SetupExperiment, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { FORWARD0(EnterInitializationMode); }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { FORWARD0(ExitInitializationMode); }
fmi2Status fmi2Terminate(fmi2Component c) { FORWARD0(Terminate); }
fmi2Status fmi2Reset(fmi2Component c) { FORWARD0(Reset); }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    FORWARD(GetReal, vr, nvr, value);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    FORWARD(GetInteger, vr, nvr, value);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    FORWARD(GetBoolean, vr, nvr, value);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    FORWARD(GetString, vr, nvr, value);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    FORWARD(SetReal, vr, nvr, value);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    FORWARD(SetInteger, vr, nvr, value);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    FORWARD(SetBoolean, vr, nvr, value);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    FORWARD(SetString, vr, nvr, value);
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) { FORWARD(GetFMUstate, FMUstate); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) { FORWARD(SetFMUstate, FMUstate); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) { FORWARD(FreeFMUstate, FMUstate); }

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    FORWARD(SerializedFMUstateSize, FMUstate, size);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    FORWARD(SerializeFMUstate, FMUstate, serializedState, size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    FORWARD(DeSerializeFMUstate, serializedState, size, FMUstate);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    FORWARD(GetDirectionalDerivative, vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown, dvUnknown);
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    FORWARD(SetRealInputDerivatives, vr, nvr, order, value);
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    FORWARD(GetRealOutputDerivatives, vr, nvr, order, value);
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    FORWARD(DoStep, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint);
}

fmi2Status fmi2CancelStep(fmi2Component c) { FORWARD0(CancelStep); }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) { FORWARD(GetStatus, s, value); }

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    FORWARD(GetRealStatus, s, value);
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    FORWARD(GetIntegerStatus, s, value);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    FORWARD(GetBooleanStatus, s, value);
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    FORWARD(GetStringStatus, s, value);
}

/* pythonfmu's export that empties its interpreter helper (cosim/engine/fmu_library.py, and release_at_exit in
 * controller/fmus/fmu_support.py, call it by this library's name): forwarded to pythonfmu's binary where that
 * is loaded, nothing otherwise. */
__attribute__((visibility("default"))) void finalizePythonInterpreter(void);

void finalizePythonInterpreter(void)
{
    char path[PATH_MAX];
    void *binary;
    void (*finalize)(void);

    if (!beside(path, sizeof path, HFV_REAL_BINARY)) return;
    binary = dlopen(path, RTLD_NOW | RTLD_NOLOAD);
    if (!binary) return;
    AS_FUNCTION(finalize, dlsym(binary, "finalizePythonInterpreter"));
    if (finalize) finalize();
    dlclose(binary);
}
