/* anchortools FMU core (see fmu_core.h): variable storage, checks, initialization,
 * the sampled-data step loop with rollback, Model-Exchange evaluation and FMU-state copies.
 * Written for anchortools; depends only on the C99 standard library and the generated plant code. */
#define PLANT_CONFIG_DATA
#include "fmu_core.h"
#include "plant_casadi.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)

static const char SNAPSHOT_MAGIC[8] = {'A', 'T', 'F', 'M', 'U', 'S', 'T', '2'};

/* ------------------------------------------------------------------ helpers */
static char *copy_string(const char *s)
{
    size_t n = strlen(s ? s : "") + 1;
    char *out = (char *)malloc(n);
    if (out) memcpy(out, s ? s : "", n);
    return out;
}

static double sample_period(const Core *c)
{
#if DT_PARAM >= 0
    return c->st.v[VR_P + DT_PARAM];
#else
    (void)c;
    return SAMPLE_PERIOD;
#endif
}

static int all_finite(const double *a, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++)
        if (!isfinite(a[i])) return 0;
    return 1;
}

void core_logf(Core *c, int status, const char *category, const char *fmt, ...)
{
    char buf[1024];
    va_list ap;
    if (!c || !c->log) return;
    if (status < ST_WARNING && !c->logging_on) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    c->log(c, status, category, buf);
}

static const char *mode_name(int mode)
{
    switch (mode) {
    case M_INSTANTIATED: return "Instantiated";
    case M_INIT: return "Initialization Mode";
    case M_STEP: return "Step Mode";
    case M_STEP_DISCARDED: return "Step Discarded";
    case M_EVENT: return "Event Mode";
    case M_CONT: return "Continuous-Time Mode";
    case M_TERMINATED: return "Terminated";
    case M_ERROR: return "Error";
    case M_FATAL: return "Fatal";
    default: return "unknown";
    }
}

int core_status(Core *c, int status)
{
    if (status == ST_FATAL) c->st.mode = M_FATAL;
    else if (status == ST_ERROR && c->st.mode != M_FATAL) c->st.mode = M_ERROR;
    return status;
}

int core_allowed(Core *c, const char *function, int mask)
{
    if (!c) return 0;
    if (c->st.mode & mask) return 1;
    core_logf(c, ST_ERROR, "logStatusError", "%s must not be called in state %s", function, mode_name(c->st.mode));
    core_status(c, ST_ERROR);
    return 0;
}

int core_not_null(Core *c, const char *function, const char *what, const void *p)
{
    if (p) return 1;
    core_logf(c, ST_ERROR, "logStatusError", "%s: %s must not be NULL", function, what);
    core_status(c, ST_ERROR);
    return 0;
}

/* ------------------------------------------------------------------ CasADi calls */
#define SIZE_WORK(f)                                                                  \
    do {                                                                              \
        casadi_int a_, r_, i_, w_;                                                    \
        CAT(f, _work)(&a_, &r_, &i_, &w_);                                            \
        if (a_ > sz_arg) sz_arg = a_;                                                 \
        if (r_ > sz_res) sz_res = r_;                                                 \
        if (i_ > sz_iw) sz_iw = i_;                                                   \
        if (w_ > sz_w) sz_w = w_;                                                     \
    } while (0)

static int call_init(Core *c, double *S0, double *x0, double *res)
{
    c->arg[0] = c->st.v + VR_X;
    c->arg[1] = c->st.v + VR_U;
    c->arg[2] = c->st.v + VR_P;
    c->res[0] = S0;
    c->res[1] = x0;
    c->res[2] = res;
    return PLANT_INIT(c->arg, c->res, (casadi_int *)c->iw, c->w, c->mem_init);
}

static int call_step(Core *c, const double *S, double *S1, double *x1, double *res)
{
    c->arg[0] = S;
    c->arg[1] = c->st.v + VR_U;
    c->arg[2] = c->st.v + VR_P;
    c->res[0] = S1;
    c->res[1] = x1;
    c->res[2] = res;
    return PLANT_STEP(c->arg, c->res, (casadi_int *)c->iw, c->w, c->mem_step);
}

static int update_outputs(Core *c)
{
#if N_Y > 0
    c->arg[0] = c->st.v + VR_X;
    c->arg[1] = c->st.v + VR_P;
    c->res[0] = c->st.v + VR_Y;
    if (PLANT_OUT(c->arg, c->res, (casadi_int *)c->iw, c->w, c->mem_out)) return 1;
#endif
#if FMU_IS_ME
    c->arg[0] = c->st.v + VR_X;
    c->arg[1] = c->st.v + VR_U;
    c->arg[2] = c->st.v + VR_P;
    c->res[0] = c->st.v + VR_DER;
    if (PLANT_RHS(c->arg, c->res, (casadi_int *)c->iw, c->w, c->mem_rhs)) return 1;
#endif
    c->st.derived_valid = 1;
    return 0;
}

/* ------------------------------------------------------------------ life cycle */
Core *core_new(const char *instance_name, void *api, core_logger log, int logging_on)
{
    casadi_int sz_arg = 0, sz_res = 0, sz_iw = 0, sz_w = 0;
    Core *c = (Core *)calloc(1, sizeof(Core));
    if (!c) return NULL;
    c->instance_name = copy_string(instance_name);
    c->api = api;
    c->log = log;
    c->logging_on = logging_on;
    SIZE_WORK(PLANT_INIT);
    SIZE_WORK(PLANT_STEP);
    SIZE_WORK(PLANT_OUT);
#if FMU_IS_ME
    SIZE_WORK(PLANT_RHS);
#endif
    c->arg = (const double **)calloc((size_t)sz_arg + 1, sizeof(double *));
    c->res = (double **)calloc((size_t)sz_res + 1, sizeof(double *));
    c->iw = (long long *)calloc((size_t)sz_iw + 1, sizeof(casadi_int));
    c->w = (double *)calloc((size_t)sz_w + 1, sizeof(double));
    if (!c->instance_name || !c->arg || !c->res || !c->iw || !c->w) {
        core_free(c);
        return NULL;
    }
    CAT(PLANT_INIT, _incref)();
    CAT(PLANT_STEP, _incref)();
    CAT(PLANT_OUT, _incref)();
    c->mem_init = CAT(PLANT_INIT, _checkout)();
    c->mem_step = CAT(PLANT_STEP, _checkout)();
    c->mem_out = CAT(PLANT_OUT, _checkout)();
#if FMU_IS_ME
    CAT(PLANT_RHS, _incref)();
    c->mem_rhs = CAT(PLANT_RHS, _checkout)();
#endif
    core_reset(c);
    return c;
}

void core_free(Core *c)
{
    if (!c) return;
    if (c->w) { /* fully constructed: give the CasADi memory back */
        CAT(PLANT_INIT, _release)(c->mem_init);
        CAT(PLANT_STEP, _release)(c->mem_step);
        CAT(PLANT_OUT, _release)(c->mem_out);
        CAT(PLANT_INIT, _decref)();
        CAT(PLANT_STEP, _decref)();
        CAT(PLANT_OUT, _decref)();
#if FMU_IS_ME
        CAT(PLANT_RHS, _release)(c->mem_rhs);
        CAT(PLANT_RHS, _decref)();
#endif
    }
    free(c->instance_name);
    free((void *)c->arg);
    free(c->res);
    free(c->iw);
    free(c->w);
    free(c);
}

void core_reset(Core *c)
{
    memset(&c->st, 0, sizeof c->st);
    memcpy(c->st.v + VR_X, CFG_X_START, sizeof CFG_X_START);
    memcpy(c->st.v + VR_U, CFG_U_START, sizeof CFG_U_START);
    memcpy(c->st.v + VR_P, CFG_P_START, sizeof CFG_P_START);
    c->st.mode = M_INSTANTIATED;
}

/* ------------------------------------------------------------------ get / set */
static const char *vr_kind(unsigned int vr)
{
    if (vr == VR_TIME) return "time";
    if (vr < VR_U) return "state output";
    if (vr < VR_P) return "input";
    if (vr < VR_Y) return "parameter";
    if (vr < VR_DER) return "output";
    return "derivative";
}

static int initial_solve(Core *c);

int core_get(Core *c, const unsigned int vr[], size_t nvr, double values[])
{
    size_t i;
    int needs_init = 0;
    for (i = 0; i < nvr; i++) {
        if (vr[i] >= N_VARS) {
            core_logf(c, ST_ERROR, "logStatusError", "get: unknown value reference %u (valid: 0..%d)", vr[i], N_VARS - 1);
            return ST_ERROR;
        }
        if ((vr[i] >= VR_X && vr[i] < VR_U) || vr[i] >= VR_Y) needs_init = 1;
    }
    /* calculated values are available in Initialization Mode: solve for them on demand */
    if (needs_init && (c->st.mode & M_INIT) && !c->st.init_valid && initial_solve(c) != ST_OK) return ST_ERROR;
    if (FMU_IS_ME && !c->st.derived_valid && (c->st.mode & (M_INIT | M_EVENT | M_CONT | M_TERMINATED))) {
        if (update_outputs(c)) {
            core_logf(c, ST_ERROR, "logStatusError", "evaluation of the outputs failed");
            return ST_ERROR;
        }
    }
    for (i = 0; i < nvr; i++) values[i] = c->st.v[vr[i]];
    return ST_OK;
}

static int check_set(Core *c, unsigned int vr, double value)
{
    int mode = c->st.mode;
    if (vr >= N_VARS) {
        core_logf(c, ST_ERROR, "logStatusError", "set: unknown value reference %u (valid: 0..%d)", vr, N_VARS - 1);
        return 0;
    }
    if (vr == VR_TIME || vr >= VR_Y) {
        core_logf(c, ST_ERROR, "logStatusError", "set: value reference %u is the %s, which is not settable", vr, vr_kind(vr));
        return 0;
    }
    if (!isfinite(value)) {
        core_logf(c, ST_ERROR, "logStatusError", "set: value reference %u (%s) must be finite", vr, vr_kind(vr));
        return 0;
    }
    if (vr < VR_U) {
        if (!X_START_SETTABLE || !(mode & (M_INSTANTIATED | M_INIT))) {
            core_logf(c, ST_ERROR, "logStatusError",
                      "set: the state %u has %s start value; it can be set only before initialization ends",
                      vr, X_START_SETTABLE ? "an exact" : "a calculated (not settable)");
            return 0;
        }
        return 1;
    }
    if (vr < VR_P) {
        int k = (int)(vr - VR_U);
        if (value < CFG_U_MIN[k] || value > CFG_U_MAX[k]) {
            core_logf(c, ST_ERROR, "logStatusError", "set: input %u = %.15g is outside its range [%g, %g]", vr, value,
                      CFG_U_MIN[k], CFG_U_MAX[k]);
            return 0;
        }
        return 1;
    }
    {
        int k = (int)(vr - VR_P);
        if (!(mode & (M_INSTANTIATED | M_INIT)) && !(CFG_P_TUNABLE[k] && (mode & (M_STEP | M_EVENT)))) {
            core_logf(c, ST_ERROR, "logStatusError", "set: parameter %u is %s and cannot be changed in state %s", vr,
                      CFG_P_TUNABLE[k] ? "tunable" : "fixed", mode_name(mode));
            return 0;
        }
        if (value < CFG_P_MIN[k] || value > CFG_P_MAX[k] || (CFG_P_MIN_OPEN[k] && value <= CFG_P_MIN[k])) {
            core_logf(c, ST_ERROR, "logStatusError", "set: parameter %u = %.15g is outside its range %s%g, %g]", vr, value,
                      CFG_P_MIN_OPEN[k] ? "(" : "[", CFG_P_MIN[k], CFG_P_MAX[k]);
            return 0;
        }
    }
    return 1;
}

int core_set(Core *c, const unsigned int vr[], size_t nvr, const double values[])
{
    size_t i;
    for (i = 0; i < nvr; i++)
        if (!check_set(c, vr[i], values[i])) return ST_ERROR; /* nothing is changed on a refusal */
    if ((c->st.mode & M_INIT) && c->st.init_valid && !X_START_SETTABLE) {
        /* a new input or parameter invalidates the initial solve; the state goes back to its
           (unused) start values so a get cannot return the stale solution */
        memcpy(c->st.v + VR_X, CFG_X_START, sizeof CFG_X_START);
    }
    for (i = 0; i < nvr; i++) c->st.v[vr[i]] = values[i];
    c->st.derived_valid = 0;
    c->st.init_valid = 0;
    if (c->st.mode & M_STEP) {
        if (update_outputs(c)) {
            core_logf(c, ST_ERROR, "logStatusError", "evaluation of the outputs failed");
            return ST_ERROR;
        }
    }
    return ST_OK;
}

/* ------------------------------------------------------------------ initialization */
int core_enter_init(Core *c, double start_time)
{
    if (!isfinite(start_time)) {
        core_logf(c, ST_ERROR, "logStatusError", "start time must be finite, got %g", start_time);
        return ST_ERROR;
    }
    c->st.t_start = start_time;
    c->st.v[VR_TIME] = start_time;
    c->st.n_steps = 0;
    c->st.mode = M_INIT;
    return ST_OK;
}

static int initial_solve(Core *c)
{
    double res = 0.0;
    if (call_init(c, c->S_try, c->x_try, &res) != 0 || !(res <= STEP_TOL) || !all_finite(c->S_try, N_S) ||
        !all_finite(c->x_try, N_X)) {
        core_logf(c, ST_ERROR, "logStatusError",
                  "initialization failed: the initial-state solve ended with residual %g (tolerance %g) "
                  "or a non-finite state; check the parameters and start inputs", res, (double)STEP_TOL);
        return ST_ERROR;
    }
    memcpy(c->st.S, c->S_try, sizeof c->st.S);
    memcpy(c->st.v + VR_X, c->x_try, sizeof c->x_try);
    if (update_outputs(c)) {
        core_logf(c, ST_ERROR, "logStatusError", "evaluation of the outputs failed");
        return ST_ERROR;
    }
    c->st.init_valid = 1;
    return ST_OK;
}

int core_exit_init(Core *c)
{
    if (!c->st.init_valid && initial_solve(c) != ST_OK) return ST_ERROR;
    c->st.mode = FMU_IS_ME ? M_EVENT : M_STEP;
    return ST_OK;
}

/* ------------------------------------------------------------------ Co-Simulation step */
int core_do_step(Core *c, double t, double h, double *last_successful_time)
{
    double dt = sample_period(c), res = 0.0, now = c->st.v[VR_TIME];
    double tol_t = 1e-6 * dt;
    long long n, k;
    *last_successful_time = now;
    if (!isfinite(t) || fabs(t - now) > tol_t) {
        core_logf(c, ST_ERROR, "logStatusError", "doStep: currentCommunicationPoint %.17g differs from the FMU time %.17g", t, now);
        return ST_ERROR;
    }
    if (!isfinite(h) || h < 0) {
        core_logf(c, ST_ERROR, "logStatusError", "doStep: communicationStepSize must be finite and >= 0, got %g", h);
        return ST_ERROR;
    }
    n = llround(h / dt);
    if (fabs((double)n * dt - h) > tol_t) {
        core_logf(c, ST_ERROR, "logStatusError",
                  "doStep: communicationStepSize %.17g s is not a multiple of the sample period %.17g s", h, dt);
        return ST_ERROR;
    }
    memcpy(c->S_try, c->st.S, sizeof c->st.S);
    for (k = 0; k < n; k++) {
        /* CasADi arguments and results must not alias: step S_try -> S_next, then copy back */
        int rc = call_step(c, c->S_try, c->S_next, c->x_try, &res);
        if (rc != 0 || !(res <= STEP_TOL) || !all_finite(c->S_next, N_S) || !all_finite(c->x_try, N_X)) {
            c->st.mode = M_STEP_DISCARDED;
            core_logf(c, ST_DISCARD, "logStatusDiscard",
                      "doStep: sample %lld at t = %.17g s failed (solver residual %g, tolerance %g%s); "
                      "the state is left at t = %.17g s",
                      c->st.n_steps + k + 1, c->st.t_start + (double)(c->st.n_steps + k) * dt, res,
                      (double)STEP_TOL, rc ? ", evaluation error" : "", now);
            return ST_DISCARD;
        }
        memcpy(c->S_try, c->S_next, sizeof c->S_next);
    }
    if (n > 0) {
        memcpy(c->st.S, c->S_try, sizeof c->st.S);
        memcpy(c->st.v + VR_X, c->x_try, sizeof c->x_try);
        c->st.n_steps += n;
        c->st.v[VR_TIME] = c->st.t_start + (double)c->st.n_steps * dt;
        if (update_outputs(c)) {
            core_logf(c, ST_ERROR, "logStatusError", "evaluation of the outputs failed");
            return ST_ERROR;
        }
    }
    *last_successful_time = c->st.v[VR_TIME];
    return ST_OK;
}

/* ------------------------------------------------------------------ Model Exchange */
int core_set_time(Core *c, double t)
{
    if (!isfinite(t)) {
        core_logf(c, ST_ERROR, "logStatusError", "setTime: time must be finite, got %g", t);
        return ST_ERROR;
    }
    c->st.v[VR_TIME] = t;
    c->st.derived_valid = 0;
    return ST_OK;
}

int core_set_states(Core *c, const double x[], size_t n)
{
    if (n != N_X) {
        core_logf(c, ST_ERROR, "logStatusError", "setContinuousStates: expected %d states, got %lu", N_X, (unsigned long)n);
        return ST_ERROR;
    }
    memcpy(c->st.v + VR_X, x, sizeof(double) * N_X);
    c->st.derived_valid = 0;
    return ST_OK;
}

int core_get_states(Core *c, double x[], size_t n)
{
    if (n != N_X) {
        core_logf(c, ST_ERROR, "logStatusError", "getContinuousStates: expected %d states, got %lu", N_X, (unsigned long)n);
        return ST_ERROR;
    }
    memcpy(x, c->st.v + VR_X, sizeof(double) * N_X);
    return ST_OK;
}

int core_get_derivatives(Core *c, double dx[], size_t n)
{
    if (n != N_X) {
        core_logf(c, ST_ERROR, "logStatusError", "getContinuousStateDerivatives: expected %d states, got %lu", N_X,
                  (unsigned long)n);
        return ST_ERROR;
    }
    if (!c->st.derived_valid && update_outputs(c)) {
        core_logf(c, ST_ERROR, "logStatusError", "evaluation of the right-hand side failed");
        return ST_ERROR;
    }
    memcpy(dx, c->st.v + VR_DER, sizeof(double) * N_DER);
    if (!all_finite(dx, N_DER)) {
        core_logf(c, ST_ERROR, "logStatusError", "the right-hand side is not finite at t = %g", c->st.v[VR_TIME]);
        return ST_ERROR;
    }
    return ST_OK;
}

/* ------------------------------------------------------------------ FMU state */
size_t core_serialized_size(void) { return sizeof SNAPSHOT_MAGIC + sizeof(unsigned long long) + sizeof(CoreState); }

void core_serialize(const CoreState *s, unsigned char *buf)
{
    unsigned long long n = (unsigned long long)sizeof(CoreState);
    memcpy(buf, SNAPSHOT_MAGIC, sizeof SNAPSHOT_MAGIC);
    memcpy(buf + sizeof SNAPSHOT_MAGIC, &n, sizeof n);
    memcpy(buf + sizeof SNAPSHOT_MAGIC + sizeof n, s, sizeof *s);
}

int core_deserialize(Core *c, const unsigned char *buf, size_t size, CoreState *out)
{
    unsigned long long n = 0;
    if (size != core_serialized_size() || memcmp(buf, SNAPSHOT_MAGIC, sizeof SNAPSHOT_MAGIC) != 0) {
        core_logf(c, ST_ERROR, "logStatusError", "deserialize: not a state of this FMU (size %lu, expected %lu)",
                  (unsigned long)size, (unsigned long)core_serialized_size());
        return ST_ERROR;
    }
    memcpy(&n, buf + sizeof SNAPSHOT_MAGIC, sizeof n);
    if (n != (unsigned long long)sizeof(CoreState)) {
        core_logf(c, ST_ERROR, "logStatusError", "deserialize: state layout mismatch");
        return ST_ERROR;
    }
    memcpy(out, buf + sizeof SNAPSHOT_MAGIC + sizeof n, sizeof *out);
    return ST_OK;
}
