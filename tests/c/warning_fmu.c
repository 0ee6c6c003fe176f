/* A minimal FMI 2.0 co-simulation FMU for the master's tests: one input u, one output y = u + t,
 * and fmi2DoStep returns fmi2Warning (with a logged message) from t >= 0.5 s on. */
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

typedef struct {
    fmi2CallbackFunctions cb;
    fmi2String name;
    double t, u;
} Inst;

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging)
{
    Inst *s = calloc(1, sizeof *s);
    (void)type; (void)guid; (void)res; (void)visible; (void)logging;
    if (!s) return NULL;
    s->cb = *cb;
    s->name = name;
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
    s->t = t + h;
    if (t >= 0.5) {
        s->cb.logger(s->cb.componentEnvironment, s->name, fmi2Warning, "logStatusWarning",
                     "warning_fmu: past t = 0.5 s, every step is a warning");
        return fmi2Warning;
    }
    return fmi2OK;
}
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[])
{
    Inst *s = c;
    size_t i;
    for (i = 0; i < n; i++) v[i] = vr[i] == 0 ? s->u : s->u + s->t;
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[])
{
    size_t i;
    for (i = 0; i < n; i++) if (vr[i] == 0) ((Inst *)c)->u = v[i];
    return fmi2OK;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) { (void)k; *v = ((Inst *)c)->t; return fmi2OK; }

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) { (void)c; (void)vr; (void)n; (void)v; return fmi2Error; }
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) { (void)c; (void)vr; (void)n; (void)v; return fmi2Error; }
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) { (void)c; (void)vr; (void)n; (void)v; return fmi2Error; }
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) { (void)c; (void)vr; (void)n; (void)v; return fmi2Error; }
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) { (void)c; (void)vr; (void)n; (void)v; return fmi2Error; }
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) { (void)c; (void)vr; (void)n; (void)v; return fmi2Error; }

#include "fmi2_stubs.h"
