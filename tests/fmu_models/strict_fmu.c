/* A strict, misbehaving test FMU (FMI 2 or 3, Co-Simulation and Model Exchange in one binary),
 * built by tests/fmu_models/strict_fmu.py.
 *
 * Model: x' = -k x + u (x output and continuous state, u input, k parameter).
 *
 * Misbehaviour is configured by the instantiation token (GUID), e.g.
 *     "strict;fail=DoStep;status=4;nth=1;hang=;uid=..."
 * the nth call of fmiNDoStep returns status 4 (fatal) and puts the instance into the state the
 * standard gives that status (warning: none; discard: step failed after a doStep, else none;
 * error: Error; fatal: Fatal for every instance of the library; pending: step in progress);
 * "fail=Instantiate" makes instantiation return NULL; "hang=DoStep" makes that call sleep forever.
 *
 * Strictness: every call is checked against the importer's obligations of the standard's state
 * machine (FMI 2.0.5 tables 2.2 / 4.2.4, FMI 3.0.2 sec. 2.2.3 / 2.3): a call the importer must not
 * make is a VIOLATION line in the trace and an Error; after Fatal (of any instance) every call is
 * a violation, and with ANCHORTOOLS_STRICT_CRASH=1 it crashes the process (SIGSEGV) like the
 * corrupted FMU it pretends to be. Every call is appended to the file named by
 * ANCHORTOOLS_STRICT_TRACE as "<function> <state> -> <status>". Freed instances are not
 * released, so a call after fmiNFreeInstance is a violation too, not a use after free. */
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#if FMI_VERSION == 2
#include "fmi2Functions.h"
#define P(name) fmi2##name
#define PREFIX "fmi2"
#else
#include "fmi3Functions.h"
#define P(name) fmi3##name
#define PREFIX "fmi3"
#endif

enum {
    S_INSTANTIATED = 1, S_INIT = 2, S_RUN = 4, S_FAILED = 8, S_PENDING = 16, S_CANCELED = 32,
    S_TERMINATED = 64, S_ERROR = 128, S_FATAL = 256, S_FREED = 512
};
#define ALIVE (S_INSTANTIATED | S_INIT | S_RUN | S_FAILED | S_CANCELED | S_TERMINATED | S_ERROR)

typedef struct {
    int state, me, count;
    double x, u, k, time;
    char fail[64], hang[64];
    int status, nth;
} Inst;

static int g_fatal = 0; /* an instance of this library returned Fatal */

static const char *state_name(int s)
{
    switch (s) {
    case S_INSTANTIATED: return "Instantiated";
    case S_INIT: return "InitializationMode";
    case S_RUN: return "Initialized";
    case S_FAILED: return "StepFailed";
    case S_PENDING: return "StepInProgress";
    case S_CANCELED: return "StepCanceled";
    case S_TERMINATED: return "Terminated";
    case S_ERROR: return "Error";
    case S_FATAL: return "Fatal";
    case S_FREED: return "Freed";
    default: return "?";
    }
}

static void trace(const char *what, const char *name, int state, int ret)
{
    const char *path = getenv("ANCHORTOOLS_STRICT_TRACE");
    FILE *f;
    if (!path || !*path) return;
    f = fopen(path, "a");
    if (!f) return;
    if (what) fprintf(f, "%s %s%s in %s\n", what, PREFIX, name, state_name(state));
    else fprintf(f, "%s%s %s -> %d\n", PREFIX, name, state_name(state), ret);
    fclose(f);
}

static void token_field(const char *token, const char *key, char *out, size_t n)
{
    const char *p = token ? strstr(token, key) : NULL;
    size_t i = 0;
    out[0] = '\0';
    if (!p) return;
    p += strlen(key);
    while (p[i] && p[i] != ';' && i + 1 < n) { out[i] = p[i]; i++; }
    out[i] = '\0';
}

static Inst *make(const char *token, int me)
{
    char buf[64];
    Inst *c;
    if (g_fatal) { trace("VIOLATION", "Instantiate", S_FATAL, 3); return NULL; }
    c = (Inst *)calloc(1, sizeof(Inst));
    c->state = S_INSTANTIATED;
    c->me = me;
    c->k = 1.0;
    token_field(token, "fail=", c->fail, sizeof c->fail);
    token_field(token, "hang=", c->hang, sizeof c->hang);
    token_field(token, "status=", buf, sizeof buf);
    c->status = atoi(buf);
    token_field(token, "nth=", buf, sizeof buf);
    c->nth = buf[0] ? atoi(buf) : 1;
    if (strncmp(c->fail, "Instantiate", 11) == 0) { trace(NULL, "Instantiate", 0, -1); free(c); return NULL; }
    trace(NULL, "Instantiate", S_INSTANTIATED, 0);
    return c;
}

/* The entry check of every function with an instance: returns -1 to go on (status OK),
 * 1 to go on and return Warning, or the status to return at once. */
static int enter(Inst *c, const char *name, int allowed, int is_dostep)
{
    int before;
    if (!c) { trace("VIOLATION(NULL)", name, 0, 3); return 3; }
    before = c->state;
    if (g_fatal || (c->state & (S_FATAL | S_FREED)) || !(c->state & allowed)) {
        trace("VIOLATION", name, g_fatal ? S_FATAL : c->state, 3);
        if ((g_fatal || c->state == S_FATAL) && getenv("ANCHORTOOLS_STRICT_CRASH")) raise(SIGSEGV);
        if (!(c->state & (S_FATAL | S_FREED)) && !g_fatal) c->state = S_ERROR;
        return 3;
    }
    if (c->hang[0] && strcmp(c->hang, name) == 0) {
        trace("HANG", name, c->state, 0);
        for (;;) sleep(1);
    }
    if (c->fail[0] && strcmp(c->fail, name) == 0 && ++c->count == c->nth) {
        int s = c->status;
        if (s == 1) { trace(NULL, name, before, 1); return 1; }
        if (s == 2 && is_dostep && FMI_VERSION == 2) c->state = S_FAILED;
        else if (s == 3) c->state = S_ERROR;
        else if (s == 4) { c->state = S_FATAL; g_fatal = 1; }
        else if (s == 5 && is_dostep && FMI_VERSION == 2) c->state = S_PENDING;
        trace(NULL, name, before, s);
        return s;
    }
    trace(NULL, name, before, 0);
    return -1;
}

#define ENTER(c, name, allowed) do { w = enter((Inst *)(c), name, allowed, 0); if (w > 1) return w; } while (0)
#define OKW (w == 1 ? 1 : 0)

static const int GETTERS = S_INIT | S_RUN | S_FAILED | S_CANCELED | S_TERMINATED;
static const int SETTERS = S_INSTANTIATED | S_INIT | S_RUN;
static const int RESETTABLE = ALIVE;

static int get_values(Inst *c, const unsigned int vr[], size_t n, double v[])
{
    size_t i;
    for (i = 0; i < n; i++) {
        switch (vr[i]) {
        case 0: v[i] = c->x; break;
        case 1: v[i] = -c->k * c->x + c->u; break;
        case 2: v[i] = c->u; break;
        case 3: v[i] = c->k; break;
        default: return 3;
        }
    }
    return 0;
}

static int set_values(Inst *c, const unsigned int vr[], size_t n, const double v[])
{
    size_t i;
    for (i = 0; i < n; i++) {
        if (vr[i] == 2) c->u = v[i];
        else if (vr[i] == 3) c->k = v[i];
        else if (vr[i] == 0 && c->state != S_RUN) c->x = v[i];
        else return 3;
    }
    return 0;
}

static void advance(Inst *c, double h)
{
    double xs = c->u / c->k;
    c->x = xs + (c->x - xs) * exp(-c->k * h);
    c->time += h;
}

static void reset_values(Inst *c)
{
    c->x = 0.0; c->u = 0.0; c->k = 1.0; c->time = 0.0;
}

int strict_unsupported(const char *name)
{
    trace("UNSUPPORTED", name, 0, 3);
    return 3;
}

#if FMI_VERSION == 2
/* ------------------------------------------------------------------------------- FMI 2 */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[])
{
    int w; (void)on; (void)n; (void)cat;
    ENTER(c, "SetDebugLogging", ALIVE);
    return OKW;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *f, fmi2Boolean visible, fmi2Boolean logging)
{
    (void)name; (void)res; (void)f; (void)visible; (void)logging;
    return make(guid, type == fmi2ModelExchange);
}

void fmi2FreeInstance(fmi2Component c)
{
    int w = enter((Inst *)c, "FreeInstance", ALIVE, 0);
    if (w <= 1) ((Inst *)c)->state = S_FREED;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real start,
                               fmi2Boolean stopDef, fmi2Real stop)
{
    int w; (void)tolDef; (void)tol; (void)stopDef; (void)stop;
    ENTER(c, "SetupExperiment", S_INSTANTIATED);
    ((Inst *)c)->time = start;
    return OKW;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    int w;
    ENTER(c, "EnterInitializationMode", S_INSTANTIATED);
    ((Inst *)c)->state = S_INIT;
    return OKW;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    int w;
    ENTER(c, "ExitInitializationMode", S_INIT);
    ((Inst *)c)->state = S_RUN;
    return OKW;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    int w;
    ENTER(c, "Terminate", S_RUN | S_FAILED);
    ((Inst *)c)->state = S_TERMINATED;
    return OKW;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    int w;
    ENTER(c, "Reset", RESETTABLE);
    reset_values((Inst *)c);
    ((Inst *)c)->state = S_INSTANTIATED;
    return OKW;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[])
{
    int w;
    ENTER(c, "GetReal", GETTERS | S_ERROR);
    if (get_values((Inst *)c, vr, n, v)) { ((Inst *)c)->state = S_ERROR; return fmi2Error; }
    return OKW;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[])
{
    int w;
    ENTER(c, "SetReal", SETTERS);
    if (set_values((Inst *)c, vr, n, v)) { ((Inst *)c)->state = S_ERROR; return fmi2Error; }
    return OKW;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior)
{
    int w = enter((Inst *)c, "DoStep", S_RUN, 1);
    (void)t; (void)noSetPrior;
    if (w > 1) return w;
    advance((Inst *)c, h);
    return OKW;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    int w;
    ENTER(c, "CancelStep", S_PENDING);
    ((Inst *)c)->state = S_CANCELED;
    return OKW;
}

#define STATUS_MASK (S_RUN | S_PENDING | S_FAILED | S_TERMINATED)
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v)
{
    int w;
    ENTER(c, "GetStatus", STATUS_MASK);
    if (s != fmi2DoStepStatus) return fmi2Discard;
    *v = ((Inst *)c)->state == S_PENDING ? fmi2Pending : fmi2OK;
    return OKW;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v)
{
    int w;
    ENTER(c, "GetRealStatus", STATUS_MASK);
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *v = ((Inst *)c)->time;
    return OKW;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v)
{
    int w; (void)s; (void)v;
    ENTER(c, "GetIntegerStatus", STATUS_MASK);
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v)
{
    int w;
    ENTER(c, "GetBooleanStatus", STATUS_MASK);
    if (s != fmi2Terminated) return fmi2Discard;
    *v = ((Inst *)c)->state == S_FAILED;
    return OKW;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v)
{
    int w; (void)s; (void)v;
    ENTER(c, "GetStringStatus", STATUS_MASK);
    return fmi2Discard;
}

/* Model Exchange */
fmi2Status fmi2EnterEventMode(fmi2Component c)
{
    int w;
    ENTER(c, "EnterEventMode", S_RUN);
    return OKW;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info)
{
    int w;
    ENTER(c, "NewDiscreteStates", S_RUN);
    memset(info, 0, sizeof *info);
    return OKW;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c)
{
    int w;
    ENTER(c, "EnterContinuousTimeMode", S_RUN);
    return OKW;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetPrior, fmi2Boolean *event, fmi2Boolean *term)
{
    int w; (void)noSetPrior;
    ENTER(c, "CompletedIntegratorStep", S_RUN);
    *event = fmi2False;
    *term = fmi2False;
    return OKW;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t)
{
    int w;
    ENTER(c, "SetTime", S_RUN);
    ((Inst *)c)->time = t;
    return OKW;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n)
{
    int w;
    ENTER(c, "SetContinuousStates", S_RUN);
    if (n != 1) return fmi2Error;
    ((Inst *)c)->x = x[0];
    return OKW;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t n)
{
    int w;
    ENTER(c, "GetDerivatives", S_INIT | S_RUN | S_TERMINATED);
    if (n != 1) return fmi2Error;
    dx[0] = -((Inst *)c)->k * ((Inst *)c)->x + ((Inst *)c)->u;
    return OKW;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real ei[], size_t n)
{
    int w; (void)ei;
    ENTER(c, "GetEventIndicators", S_INIT | S_RUN | S_TERMINATED);
    return n == 0 ? OKW : fmi2Error;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t n)
{
    int w;
    ENTER(c, "GetContinuousStates", S_INIT | S_RUN | S_TERMINATED);
    if (n != 1) return fmi2Error;
    x[0] = ((Inst *)c)->x;
    return OKW;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t n)
{
    int w;
    ENTER(c, "GetNominalsOfContinuousStates", ALIVE);
    if (n != 1) return fmi2Error;
    x[0] = 1.0;
    return OKW;
}

#else
/* ------------------------------------------------------------------------------- FMI 3 */
const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String cat[])
{
    int w; (void)on; (void)n; (void)cat;
    ENTER(c, "SetDebugLogging", ALIVE);
    return OKW;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
                                          fmi3Boolean logging, fmi3InstanceEnvironment env, fmi3LogMessageCallback log)
{
    (void)name; (void)res; (void)visible; (void)logging; (void)env; (void)log;
    return make(token, 1);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
                                         fmi3Boolean logging, fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference req[], size_t nreq, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback upd)
{
    (void)name; (void)res; (void)visible; (void)logging; (void)eventModeUsed; (void)earlyReturnAllowed;
    (void)req; (void)nreq; (void)env; (void)log; (void)upd;
    return make(token, 0);
}

void fmi3FreeInstance(fmi3Instance c)
{
    int w = enter((Inst *)c, "FreeInstance", ALIVE, 0);
    if (w <= 1) ((Inst *)c)->state = S_FREED;
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tolDef, fmi3Float64 tol, fmi3Float64 start,
                                       fmi3Boolean stopDef, fmi3Float64 stop)
{
    int w; (void)tolDef; (void)tol; (void)stopDef; (void)stop;
    ENTER(c, "EnterInitializationMode", S_INSTANTIATED);
    ((Inst *)c)->time = start;
    ((Inst *)c)->state = S_INIT;
    return OKW;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c)
{
    int w;
    ENTER(c, "ExitInitializationMode", S_INIT);
    ((Inst *)c)->state = S_RUN;
    return OKW;
}

fmi3Status fmi3Terminate(fmi3Instance c)
{
    int w;
    ENTER(c, "Terminate", S_RUN);
    ((Inst *)c)->state = S_TERMINATED;
    return OKW;
}

fmi3Status fmi3Reset(fmi3Instance c)
{
    int w;
    ENTER(c, "Reset", RESETTABLE);
    reset_values((Inst *)c);
    ((Inst *)c)->state = S_INSTANTIATED;
    return OKW;
}

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[], size_t nv)
{
    int w; (void)nv;
    ENTER(c, "GetFloat64", GETTERS | S_INSTANTIATED);
    if (get_values((Inst *)c, vr, n, v)) { ((Inst *)c)->state = S_ERROR; return fmi3Error; }
    return OKW;
}

fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[], size_t nv)
{
    int w; (void)nv;
    ENTER(c, "SetFloat64", SETTERS);
    if (set_values((Inst *)c, vr, n, v)) { ((Inst *)c)->state = S_ERROR; return fmi3Error; }
    return OKW;
}

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSetPrior, fmi3Boolean *event,
                      fmi3Boolean *term, fmi3Boolean *early, fmi3Float64 *last)
{
    int w = enter((Inst *)c, "DoStep", S_RUN, 1);
    (void)t; (void)noSetPrior;
    if (w > 1) return w;
    advance((Inst *)c, h);
    *event = fmi3False; *term = fmi3False; *early = fmi3False; *last = ((Inst *)c)->time;
    return OKW;
}

fmi3Status fmi3EnterEventMode(fmi3Instance c)
{
    int w;
    ENTER(c, "EnterEventMode", S_RUN);
    return OKW;
}

fmi3Status fmi3EnterStepMode(fmi3Instance c)
{
    int w;
    ENTER(c, "EnterStepMode", S_RUN);
    return OKW;
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *need, fmi3Boolean *term, fmi3Boolean *nom,
                                    fmi3Boolean *val, fmi3Boolean *nextDef, fmi3Float64 *next)
{
    int w;
    ENTER(c, "UpdateDiscreteStates", S_RUN);
    *need = *term = *nom = *val = *nextDef = fmi3False;
    *next = 0.0;
    return OKW;
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c)
{
    int w;
    ENTER(c, "EnterContinuousTimeMode", S_RUN);
    return OKW;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean noSetPrior, fmi3Boolean *event, fmi3Boolean *term)
{
    int w; (void)noSetPrior;
    ENTER(c, "CompletedIntegratorStep", S_RUN);
    *event = fmi3False;
    *term = fmi3False;
    return OKW;
}

fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 t)
{
    int w;
    ENTER(c, "SetTime", S_RUN);
    ((Inst *)c)->time = t;
    return OKW;
}

fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t n)
{
    int w;
    ENTER(c, "SetContinuousStates", S_RUN);
    if (n != 1) return fmi3Error;
    ((Inst *)c)->x = x[0];
    return OKW;
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 dx[], size_t n)
{
    int w;
    ENTER(c, "GetContinuousStateDerivatives", S_INIT | S_RUN | S_TERMINATED);
    if (n != 1) return fmi3Error;
    dx[0] = -((Inst *)c)->k * ((Inst *)c)->x + ((Inst *)c)->u;
    return OKW;
}

fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 ei[], size_t n)
{
    int w; (void)ei;
    ENTER(c, "GetEventIndicators", S_INIT | S_RUN | S_TERMINATED);
    return n == 0 ? OKW : fmi3Error;
}

fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n)
{
    int w;
    ENTER(c, "GetContinuousStates", S_INIT | S_RUN | S_TERMINATED);
    if (n != 1) return fmi3Error;
    x[0] = ((Inst *)c)->x;
    return OKW;
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n)
{
    int w;
    ENTER(c, "GetNominalsOfContinuousStates", ALIVE);
    if (n != 1) return fmi3Error;
    x[0] = 1.0;
    return OKW;
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *n)
{
    int w;
    ENTER(c, "GetNumberOfEventIndicators", ALIVE);
    *n = 0;
    return OKW;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *n)
{
    int w;
    ENTER(c, "GetNumberOfContinuousStates", ALIVE);
    *n = 1;
    return OKW;
}
#endif
