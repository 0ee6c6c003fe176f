#include <ctype.h>
#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "instance.h"
#include "solver.h"

#ifdef _WIN32 /* for _wfopen of a UTF-8 path */
#define WIN32_LEAN_AND_MEAN
#include <windows.h>
#undef interface /* objbase.h's macro: a word this file uses */
#endif

/* A saved state's first word: a hash of the model's GUID, so that one model's state is never another's. */
static uint32_t state_magic(void)
{
    uint32_t h = 2166136261u; /* FNV-1a */
    const char *p;
    for (p = MODEL_GUID; *p; p++) h = (h ^ (unsigned char)*p) * 16777619u;
    return h;
}

static const char *state_name(MachineState s)
{
    switch (s) {
    case Instantiated: return "Instantiated";
    case InitializationMode: return "InitializationMode";
    case EventMode: return "EventMode";
    case ContinuousTimeMode: return "ContinuousTimeMode";
    case StepMode: return "StepMode";
    case StepFailed: return "StepFailed";
    case Terminated: return "Terminated";
    default: return "Error";
    }
}

static const char *category_of(Status status)
{
    switch (status) {
    case STATUS_WARNING: return "logStatusWarning";
    case STATUS_DISCARD: return "logStatusDiscard";
    case STATUS_ERROR: case STATUS_FATAL: return "logStatusError";
    default: return "logCalls";
    }
}

void inst_log(Instance *inst, Status status, const char *fmt, ...)
{
    char buf[512];
    va_list ap;
    char *p;
    if (!inst->log) return;
    if (status == STATUS_OK && !(inst->loggingOn && inst->logCalls)) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    if (inst->printf_logger) /* no stray conversions */
        for (p = buf; *p; p++)
            if (*p == '%') *p = '?';
    inst->log(inst, status, category_of(status), buf);
}

Status inst_fail(Instance *inst, const char *fmt, ...)
{
    char buf[400];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    inst_log(inst, STATUS_ERROR, "%s: %s", inst->call, buf);
    inst->d.state = ErrorState;
    return STATUS_ERROR;
}

int inst_init(Instance *inst, Interface interface, const char *name, LogFunction log,
              AllocateFunction allocate, FreeFunction release)
{
    size_t len = strlen(name);
    inst->name = (char *)allocate(len + 1, 1);
    if (!inst->name) return 1;
    memcpy(inst->name, name, len + 1);
    inst->interface = interface;
    inst->call = "instantiate";
    inst->log = log;
    inst->allocate = allocate;
    inst->release = release;
    inst->logCalls = 1;
    for (len = 0; len < NR; len++) inst->start[len] = model_variables[len].start;
    inst_set_defaults(inst);
    return 0;
}

/* The folder a resource location names: a path as it is; a file: URI without its scheme, with its %XX
 * escapes decoded, its host (other than localhost) kept as a UNC prefix, and no slash before a Windows
 * drive letter. 0 if it does not fit in `size`. */
static int resource_folder(const char *location, char *out, size_t size)
{
    const char *p = location;
    size_t n = 0;
    int uri = strncmp(p, "file:", 5) == 0;
    if (uri) {
        p += 5;
        if (strncmp(p, "//", 2) == 0) { /* file://host/path */
            const char *host = p + 2, *end = strchr(host, '/');
            size_t len = end ? (size_t)(end - host) : strlen(host);
            if (len > 0 && !(len == 9 && strncmp(host, "localhost", 9) == 0)) {
                if (len + 3 > size) return 0;
                out[n++] = '/';
                out[n++] = '/';
                memcpy(out + n, host, len);
                n += len;
            }
            p = host + len;
        }
        if (n == 0 && p[0] == '/' && isalpha((unsigned char)p[1]) && p[2] == ':') p++; /* file:///C:/dir */
    }
    for (; *p; p++) {
        int c = (unsigned char)*p;
        if (uri && c == '%' && isxdigit((unsigned char)p[1]) && isxdigit((unsigned char)p[2])) {
            char hex[3];
            hex[0] = p[1];
            hex[1] = p[2];
            hex[2] = 0;
            c = (int)strtol(hex, NULL, 16);
            p += 2;
        }
        if (n + 1 >= size) return 0;
        out[n++] = (char)c;
    }
    while (n > 0 && (out[n - 1] == '/' || out[n - 1] == '\\')) n--;
    out[n] = 0;
    return 1;
}

/* The next word of a line: skips blanks, ends the word with a 0; NULL at the end of the line. */
static char *next_word(char **cursor)
{
    char *p = *cursor, *word;
    while (*p == ' ' || *p == '\t' || *p == '\r' || *p == '\n') p++;
    if (!*p) return NULL;
    word = p;
    while (*p && *p != ' ' && *p != '\t' && *p != '\r' && *p != '\n') p++;
    if (*p) *p++ = 0;
    *cursor = p;
    return word;
}

/* A double from exactly 16 hexadecimal digits of its bits. */
static int parse_bits(const char *text, double *x)
{
    uint64_t bits = 0;
    int i;
    for (i = 0; i < 16; i++) {
        int c = (unsigned char)text[i];
        if (!isxdigit(c)) return 0;
        bits = (bits << 4) | (uint64_t)(isdigit(c) ? c - '0' : tolower(c) - 'a' + 10);
    }
    if (text[16]) return 0;
    memcpy(x, &bits, sizeof *x);
    return isfinite(*x);
}

/* A 32-bit integer in decimal, nothing else. */
static int parse_i32(const char *text, double *x)
{
    const char *p = text;
    double v = 0;
    int negative = *p == '-';
    if (*p == '-' || *p == '+') p++;
    if (!*p) return 0;
    for (; *p; p++) {
        if (!isdigit((unsigned char)*p)) return 0;
        v = v * 10 + (*p - '0');
        if (v > 2147483648.0) return 0;
    }
    v = negative ? -v : v;
    if (v > 2147483647.0) return 0;
    *x = v;
    return 1;
}

static int start_value_line(Instance *inst, char *line, int number)
{
    char *cursor = line, *name, *kind, *value, *hash = strchr(line, '#');
    size_t i;
    double x = 0;
    int ok = 0;
    if (hash) *hash = 0;
    name = next_word(&cursor);
    if (!name) return 0; /* blank or a comment */
    kind = next_word(&cursor);
    value = kind ? next_word(&cursor) : NULL;
    if (!value) {
        inst_log(inst, STATUS_ERROR, "%s line %d: expected NAME KIND VALUE", START_VALUES_FILE, number);
        return 1;
    }
    for (i = 0; i < NR; i++)
        if (strcmp(model_variables[i].name, name) == 0) break;
    if (i == NR || model_variables[i].causality != CAUSALITY_PARAMETER) {
        inst_log(inst, STATUS_ERROR, "%s line %d: %s is not a parameter of this FMU", START_VALUES_FILE, number,
                 name);
        return 1;
    }
    if (strcmp(kind, "f64") == 0 && model_variables[i].type == TYPE_REAL) ok = parse_bits(value, &x);
    else if (strcmp(kind, "i32") == 0 && model_variables[i].type == TYPE_INTEGER) ok = parse_i32(value, &x);
    if (!ok) {
        inst_log(inst, STATUS_ERROR, "%s line %d: %s %s is not a value of %s", START_VALUES_FILE, number, kind,
                 value, name);
        return 1;
    }
    inst->start[i] = x;
    return 0;
}

static FILE *open_utf8(const char *path)
{
#ifdef _WIN32
    wchar_t wide[1024];
    if (!MultiByteToWideChar(CP_UTF8, MB_ERR_INVALID_CHARS, path, -1, wide, 1024)) return NULL;
    return _wfopen(wide, L"r");
#else
    return fopen(path, "r");
#endif
}

int inst_read_start_values(Instance *inst, const char *resources)
{
    char path[1024], line[1024];
    FILE *f;
    int number = 0, bad = 0;
    size_t n;
    if (!resources || !*resources) return 0;
    if (!resource_folder(resources, path, sizeof path - sizeof START_VALUES_FILE - 1)) {
        inst_log(inst, STATUS_ERROR, "the resource folder's name is too long to read %s", START_VALUES_FILE);
        return 1;
    }
    n = strlen(path);
    path[n] = '/';
    memcpy(path + n + 1, START_VALUES_FILE, sizeof START_VALUES_FILE);
    errno = 0;
    f = open_utf8(path);
    if (!f) {
        if (errno == ENOENT || errno == ENOTDIR) return 0; /* none bound: the table's start values */
        inst_log(inst, STATUS_ERROR, "%s: cannot be read (%s)", path, strerror(errno));
        return 1;
    }
    while (!bad && fgets(line, sizeof line, f)) {
        size_t len = strlen(line);
        ++number;
        if (len == sizeof line - 1 && line[len - 1] != '\n' && !feof(f)) {
            inst_log(inst, STATUS_ERROR, "%s line %d: longer than %d characters", START_VALUES_FILE, number,
                     (int)sizeof line - 2);
            bad = 1;
        } else {
            bad = start_value_line(inst, line, number);
        }
    }
    fclose(f);
    if (!bad) inst_set_defaults(inst);
    return bad;
}

void inst_free_name(Instance *inst)
{
    inst->release(inst->name);
    inst->name = NULL;
}

/* Everything that follows from parameters and time: initial states (before the start) and discrete variables. */
static void derive_discrete(Instance *inst, int before_start)
{
    if (before_start) model_initial_states(inst->d.r);
    model_update_discrete(inst->d.r, inst->d.time);
    inst->d.stale = 1;
}

void inst_set_defaults(Instance *inst)
{
    int i;
    memset(&inst->d, 0, sizeof inst->d);
    for (i = 0; i < NR; i++) inst->d.r[i] = inst->start[i];
    inst->d.state = Instantiated;
    derive_discrete(inst, 1);
}

static void refresh(Instance *inst)
{
    if (inst->d.stale) {
        model_outputs(inst->d.r, inst->d.time);
        inst->d.stale = 0;
    }
}

Instance *inst_enter(void *instance, const char *call, int allowed, int interface_only)
{
    Instance *inst = (Instance *)instance;
    if (!inst) return NULL;
    inst->call = call;
    inst_log(inst, STATUS_OK, "%s", call);
    if (!(inst->d.state & allowed)) {
        if (inst->d.state == ErrorState)
            inst_log(inst, STATUS_ERROR, "%s: the instance is in the error state; only reset, "
                     "set FMU state or free are possible", call);
        else
            inst_fail(inst, "not allowed in state %s", state_name(inst->d.state));
        return NULL;
    }
    if (interface_only >= 0 && inst->interface != (Interface)interface_only) {
        inst_fail(inst, "only for %s instances",
                  interface_only == INTERFACE_CO_SIMULATION ? "co-simulation" : "model-exchange");
        return NULL;
    }
    return inst;
}

Status inst_set_debug_logging(Instance *inst, int loggingOn, size_t n, const char *const categories[])
{
    size_t i;
    int calls = n == 0;
    if (n > 0 && !categories) return inst_fail(inst, "categories is NULL");
    for (i = 0; i < n; i++) {
        const char *cat = categories[i];
        if (!cat) return inst_fail(inst, "category %u is NULL", (unsigned)i);
        if (!strcmp(cat, "logCalls")) calls = 1;
        else if (strcmp(cat, "logStatusWarning") && strcmp(cat, "logStatusDiscard") && strcmp(cat, "logStatusError"))
            return inst_fail(inst, "unknown log category '%.64s'", cat);
    }
    inst->loggingOn = loggingOn ? 1 : 0;
    inst->logCalls = calls;
    return STATUS_OK;
}

Status inst_setup_experiment(Instance *inst, double startTime, int stopTimeDefined, double stopTime)
{
    if (!isfinite(startTime)) return inst_fail(inst, "startTime is not finite");
    if (stopTimeDefined && !(stopTime >= startTime))
        return inst_fail(inst, "stopTime %g is before startTime %g", stopTime, startTime);
    inst->d.time = startTime;
    inst->d.lastSuccessfulTime = startTime;
    memset(inst->d.r + NR, 0, MODEL_N_MEMORY * sizeof(double)); /* the model's memory starts at the start time */
    derive_discrete(inst, 0);
    return STATUS_OK;
}

/* One warning when the state leaves the range the model's fits were made for; quiet inside it. */
static Status fit_warning(Instance *inst)
{
    if (model_check_fit(inst->d.r, inst->reason)) {
        if (inst->d.extrapolating) return STATUS_OK;
        inst->d.extrapolating = 1;
        inst_log(inst, STATUS_WARNING, "%s: t = %.9g s: %s", inst->call, inst->d.time, inst->reason);
        return STATUS_WARNING;
    }
    inst->d.extrapolating = 0;
    return STATUS_OK;
}

Status inst_exit_initialization(Instance *inst)
{
    double h;
    if (model_check_parameters(inst->d.r, inst->reason)) return inst_fail(inst, "%s", inst->reason);
    h = inst->d.r[MODEL_SOLVER_STEP_VR];
    if (!(h > 0)) return inst_fail(inst, "%s = %g must be positive", model_variables[MODEL_SOLVER_STEP_VR].name, h);
    if (model_check_state(inst->d.r, inst->d.r, inst->reason))
        return inst_fail(inst, "initial state outside the envelope: %s", inst->reason);
    inst->d.state = inst->interface == INTERFACE_CO_SIMULATION ? StepMode : EventMode;
    inst->d.lastSuccessfulTime = inst->d.time;
    inst->d.extrapolating = 0;
    derive_discrete(inst, 0);
    return fit_warning(inst);
}

/* ---------------------------------------------------------------- variables */

/* The table index of a value reference (NR: time, in FMI 3), or NR + 1 for none. */
static uint32_t index_of(const Instance *inst, uint32_t vr)
{
    return vr < inst->vr_base || vr - inst->vr_base > NR ? NR + 1 : vr - inst->vr_base;
}

static int is_time(const Instance *inst, uint32_t vr)
{
    return inst->time_readable && index_of(inst, vr) == NR;
}

Status inst_check_readable(Instance *inst, const uint32_t vr[], size_t nvr, VariableType type)
{
    size_t i;
    if (nvr > 0 && !vr) return inst_fail(inst, "NULL array");
    for (i = 0; i < nvr; i++) {
        uint32_t k = index_of(inst, vr[i]);
        if (k >= NR || model_variables[k].type != type)
            return inst_fail(inst, "unknown value reference %u", (unsigned)vr[i]);
    }
    return STATUS_OK;
}

Status inst_get_reals(Instance *inst, const uint32_t vr[], size_t nvr, double value[])
{
    size_t i;
    if (nvr > 0 && (!vr || !value)) return inst_fail(inst, "NULL array");
    for (i = 0; i < nvr; i++)
        if (!is_time(inst, vr[i]) && inst_check_readable(inst, vr + i, 1, TYPE_REAL) != STATUS_OK)
            return STATUS_ERROR;
    refresh(inst);
    for (i = 0; i < nvr; i++) {
        uint32_t k = index_of(inst, vr[i]);
        if (k == NR) {
            value[i] = inst->d.time;
            continue;
        }
        value[i] = inst->d.r[k];
        if (!isfinite(value[i]))
            return inst_fail(inst, "%s is not finite (%g)", model_variables[k].name, value[i]);
    }
    return STATUS_OK;
}

double inst_value(Instance *inst, uint32_t vr)
{
    refresh(inst);
    return inst->d.r[index_of(inst, vr)];
}

void inst_set_value(Instance *inst, uint32_t vr, double value)
{
    inst->d.r[index_of(inst, vr)] = value;
}

static int before_start(const Instance *inst)
{
    return (inst->d.state & (Instantiated | InitializationMode)) != 0;
}

Status inst_check_settable(Instance *inst, const uint32_t vr[], size_t nvr, VariableType type)
{
    size_t i;
    if (nvr > 0 && !vr) return inst_fail(inst, "NULL array");
    for (i = 0; i < nvr; i++) {
        const VariableInfo *v;
        uint32_t k = index_of(inst, vr[i]);
        if (is_time(inst, vr[i])) return inst_fail(inst, "time is the independent variable and cannot be set");
        if (k >= NR || model_variables[k].type != type)
            return inst_fail(inst, "unknown value reference %u", (unsigned)vr[i]);
        v = &model_variables[k];
        if (v->causality == CAUSALITY_OUTPUT || v->causality == CAUSALITY_LOCAL)
            return inst_fail(inst, "%s is calculated by the FMU and cannot be set", v->name);
        if (v->variability == VARIABILITY_FIXED && !before_start(inst))
            return inst_fail(inst, "%s is a fixed parameter and cannot be set in state %s", v->name,
                             state_name(inst->d.state));
    }
    return STATUS_OK;
}

Status inst_set_reals(Instance *inst, const uint32_t vr[], size_t nvr, const double value[])
{
    size_t i;
    if (nvr > 0 && !value) return inst_fail(inst, "NULL array");
    /* Check all, then apply all: a rejected call changes nothing. */
    if (inst_check_settable(inst, vr, nvr, TYPE_REAL) != STATUS_OK) return STATUS_ERROR;
    for (i = 0; i < nvr; i++)
        if (!isfinite(value[i]))
            return inst_fail(inst, "value %g for %s is not finite", value[i], model_variables[index_of(inst, vr[i])].name);
    for (i = 0; i < nvr; i++) inst->d.r[index_of(inst, vr[i])] = value[i];
    inst_changed(inst);
    return STATUS_OK;
}

void inst_changed(Instance *inst)
{
    derive_discrete(inst, before_start(inst));
}

Status inst_no_variables_of_type(Instance *inst, const uint32_t vr[], size_t nvr)
{
    if (nvr == 0) return STATUS_OK;
    return inst_fail(inst, "unknown value reference %u", vr ? (unsigned)vr[0] : 0u);
}

/* ---------------------------------------------------------------- FMU states */

Status inst_get_state(Instance *inst, void **state)
{
    SavedState *s;
    if (!state) return inst_fail(inst, "FMUstate is NULL");
    s = (SavedState *)*state;
    if (!s) {
        s = (SavedState *)inst->allocate(1, sizeof(SavedState));
        if (!s) return inst_fail(inst, "out of memory");
    } else if (s->magic != state_magic()) {
        return inst_fail(inst, "*FMUstate is not a state of this FMU");
    }
    s->magic = state_magic();
    s->interface = (uint32_t)inst->interface;
    s->d = inst->d;
    *state = s;
    return STATUS_OK;
}

/* Check a saved state before it is restored (it may come from a file). */
static int state_usable(const Instance *inst, const SavedState *s)
{
    int i;
    const int valid = ANY_STATE;
    if (s->magic != state_magic() || s->interface != (uint32_t)inst->interface) return 0;
    if (!(s->d.state & valid) || (s->d.state & (s->d.state - 1))) return 0;
    if (!isfinite(s->d.time) || !isfinite(s->d.lastSuccessfulTime)) return 0;
    for (i = 0; i < NR + MODEL_N_MEMORY; i++)
        if (!isfinite(s->d.r[i])) return 0;
    for (i = 0; i < NR; i++) /* an Integer variable holds a whole number in int32's range */
        if (model_variables[i].type == TYPE_INTEGER &&
            (s->d.r[i] != floor(s->d.r[i]) || s->d.r[i] < -2147483648.0 || s->d.r[i] > 2147483647.0))
            return 0;
    return model_check_memory(s->d.r) == 0;
}

Status inst_set_state(Instance *inst, const void *state)
{
    const SavedState *s = (const SavedState *)state;
    if (!s || !state_usable(inst, s)) return inst_fail(inst, "not a state of this FMU and interface");
    inst->d = s->d;
    inst->d.stale = 1;
    return STATUS_OK;
}

Status inst_free_state(Instance *inst, void **state)
{
    if (!state) return inst_fail(inst, "FMUstate is NULL");
    if (*state) inst->release(*state);
    *state = NULL;
    return STATUS_OK;
}

Status inst_serialized_size(Instance *inst, const void *state, size_t *size)
{
    if (!state || !size) return inst_fail(inst, "NULL argument");
    *size = sizeof(SavedState);
    return STATUS_OK;
}

Status inst_serialize(Instance *inst, const void *state, unsigned char bytes[], size_t size)
{
    if (!state || !bytes) return inst_fail(inst, "NULL argument");
    if (size < sizeof(SavedState))
        return inst_fail(inst, "buffer of %u bytes, %u needed", (unsigned)size, (unsigned)sizeof(SavedState));
    memcpy(bytes, state, sizeof(SavedState));
    return STATUS_OK;
}

Status inst_deserialize(Instance *inst, const unsigned char bytes[], size_t size, void **state)
{
    SavedState tmp;
    if (!bytes || !state) return inst_fail(inst, "NULL argument");
    if (size != sizeof(SavedState))
        return inst_fail(inst, "%u bytes, expected %u", (unsigned)size, (unsigned)sizeof(SavedState));
    memcpy(&tmp, bytes, sizeof tmp);
    if (!state_usable(inst, &tmp)) return inst_fail(inst, "the bytes are not a state of this FMU and interface");
    if (*state && ((SavedState *)*state)->magic != state_magic())
        return inst_fail(inst, "*FMUstate is not a state of this FMU");
    if (!*state) {
        *state = inst->allocate(1, sizeof(SavedState));
        if (!*state) return inst_fail(inst, "out of memory");
    }
    memcpy(*state, &tmp, sizeof tmp);
    return STATUS_OK;
}

/* ---------------------------------------------------------------- co-simulation */

static int derivative_function(void *context, double t, const double *x, double *dx)
{
    Instance *inst = (Instance *)context;
    (void)t;
    return model_derivatives(inst->d.r, x, dx, inst->reason);
}

static Status discard(Instance *inst, double t)
{
    inst->d.state = StepFailed;
    inst->d.terminated = 1;
    inst->d.time = t;
    inst->d.lastSuccessfulTime = t;
    inst->d.stale = 1;
    inst_log(inst, STATUS_DISCARD, "%s: " MODEL_DISCARD " at t = %.9g s: %s", inst->call, t, inst->reason);
    return STATUS_DISCARD;
}

/* Integrate `duration` from *t in sub-steps of at most h; *t ends at t_end. The sub-steps are cut from the
 * duration, not from the end time, so that a step integrates what it was asked for whatever the rounding of
 * its start time (masters count time differently: k h, or a sum of steps). */
static int integrate(Instance *inst, double *t, double t_end, double duration, double h)
{
    double left = duration;
    while (left > 0) {
        int last = left <= h * (1.0 + 1e-9); /* a last sub-step that is partial, or absorbs round-off */
        double dt = last ? left : h;
        if (rk4_step(derivative_function, inst, *t, inst->d.r, inst->x_new, NX, dt, inst->work) ||
            model_check_state(inst->d.r, inst->x_new, inst->reason))
            return 1;
        memcpy(inst->d.r, inst->x_new, sizeof inst->x_new);
        left = last ? 0.0 : left - dt;
        *t = last ? t_end : *t + dt;
    }
    return 0;
}

Status inst_do_step(Instance *inst, double t0, double step)
{
    double t, t_end, h, done = 0.0;
    if (!isfinite(t0) || !isfinite(step)) return inst_fail(inst, "non-finite time %g or step %g", t0, step);
    if (!(step > 0)) return inst_fail(inst, "communicationStepSize %g must be positive", step);
    if (fabs(t0 - inst->d.time) > 1e-9 * fmax(1.0, fabs(inst->d.time)))
        return inst_fail(inst, "currentCommunicationPoint %.17g differs from the FMU's time %.17g", t0, inst->d.time);

    h = fmin(inst->d.r[MODEL_SOLVER_STEP_VR], model_max_step(inst->d.r));
    t = t0;
    t_end = t0 + step;
    /* The step is cut at the model's time events; its discrete variables hold between them. The segment
     * that ends the step takes what is left of `step`: without an event, the whole step, exactly. */
    while (t < t_end) {
        const double event = model_next_event_time(inst->d.r, t);
        const double segment_end = event < t_end ? event : t_end;
        const double duration = segment_end < t_end ? segment_end - t : step - done;
        if (!(duration > 0)) { /* an event a rounding away from it: nothing to integrate before it */
            t = segment_end;
            continue;
        }
        model_update_discrete(inst->d.r, t);
        if (model_advance(inst->d.r, inst->x_new, t, duration)) {
            if (model_check_state(inst->d.r, inst->x_new, inst->reason)) return discard(inst, t);
            memcpy(inst->d.r, inst->x_new, sizeof inst->x_new);
            t = segment_end;
        } else if (integrate(inst, &t, segment_end, duration, h)) {
            return discard(inst, t);
        }
        done += duration;
    }
    inst->d.time = t_end;
    inst->d.lastSuccessfulTime = t_end;
    model_update_discrete(inst->d.r, t_end);
    inst->d.stale = 1;
    return fit_warning(inst);
}

/* ---------------------------------------------------------------- model exchange */

Status inst_update_discrete(Instance *inst, int *nextEventTimeDefined, double *nextEventTime)
{
    double event;
    model_update_discrete(inst->d.r, inst->d.time);
    inst->d.stale = 1;
    event = model_next_event_time(inst->d.r, inst->d.time);
    *nextEventTimeDefined = isfinite(event) ? 1 : 0;
    *nextEventTime = isfinite(event) ? event : 0.0;
    return STATUS_OK;
}

Status inst_completed_integrator_step(Instance *inst, int *terminate)
{
    if (model_check_state(inst->d.r, inst->d.r, inst->reason)) {
        inst->d.terminated = 1;
        inst_log(inst, STATUS_DISCARD, MODEL_DISCARD " at t = %.9g s: %s", inst->d.time, inst->reason);
    }
    *terminate = inst->d.terminated;
    return inst->d.terminated ? STATUS_OK : fit_warning(inst);
}

Status inst_set_time(Instance *inst, double time)
{
    if (!isfinite(time)) return inst_fail(inst, "time is not finite");
    inst->d.time = time;
    inst->d.stale = 1; /* outputs such as sensor noise depend on time */
    return STATUS_OK;
}

Status inst_set_states(Instance *inst, const double x[], size_t nx)
{
    size_t i;
    if (nx != NX || !x) return inst_fail(inst, "%u states given, %d expected", (unsigned)nx, NX);
    for (i = 0; i < NX; i++)
        if (!isfinite(x[i])) return inst_fail(inst, "%s is not finite", model_variables[i].name);
    memcpy(inst->d.r, x, NX * sizeof(double));
    inst->d.stale = 1;
    return STATUS_OK;
}

Status inst_get_states(Instance *inst, double x[], size_t nx)
{
    if (nx != NX || !x) return inst_fail(inst, "%u states asked, %d exist", (unsigned)nx, NX);
    memcpy(x, inst->d.r, NX * sizeof(double));
    return STATUS_OK;
}

Status inst_get_derivatives(Instance *inst, double dx[], size_t nx)
{
    if (nx != NX || !dx) return inst_fail(inst, "%u derivatives asked, %d exist", (unsigned)nx, NX);
    if (model_derivatives(inst->d.r, inst->d.r, dx, inst->reason)) {
        inst_log(inst, STATUS_DISCARD, "%s: at t = %.9g s: %s", inst->call, inst->d.time, inst->reason);
        return STATUS_DISCARD;
    }
    return STATUS_OK;
}

Status inst_get_nominals(Instance *inst, double nominal[], size_t nx)
{
    size_t i;
    if (nx != NX || !nominal) return inst_fail(inst, "%u asked, %d exist", (unsigned)nx, NX);
    for (i = 0; i < NX; i++) nominal[i] = model_variables[i].nominal;
    return STATUS_OK;
}

Status inst_get_event_indicators(Instance *inst, size_t ni)
{
    if (ni != 0) return inst_fail(inst, "%u asked, the model has none", (unsigned)ni);
    return STATUS_OK;
}
