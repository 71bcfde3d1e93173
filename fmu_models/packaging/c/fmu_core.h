/* anchortools FMU core: one sampled-data plant behind the FMI 2.0 / 3.0 API layers.
 *
 * Written for anchortools (fmu_models/packaging). The plant is given by CasADi-generated
 * C Functions named in the generated "plant_config.h":
 *   PLANT_INIT (x_start[N_X], u[N_U], p[N_P]) -> (S0[N_S], x0[N_X], residual)
 *   PLANT_STEP (S[N_S], u[N_U], p[N_P])       -> (S1[N_S], x1[N_X], residual)   one sample period
 *   PLANT_OUT  (x[N_X], p[N_P])               -> y[N_Y]                        extra outputs
 *   PLANT_RHS  (x[N_X], u[N_U], p[N_P])       -> xdot[N_X]                     (Model Exchange only)
 * All Float64 variables live in one array v[N_VARS] indexed by value reference; the blocks
 * VR_TIME, VR_X, VR_U, VR_P, VR_Y, VR_DER (N_DER) are defined in plant_config.h, generated from
 * the same table as modelDescription.xml.
 */
#ifndef ANCHORTOOLS_FMU_CORE_H
#define ANCHORTOOLS_FMU_CORE_H

#include <stddef.h>
#include "plant_config.h"

/* The core's symbols carry the model identifier, so that the sources of several FMUs
   (compiled with FMI2_FUNCTION_PREFIX / FMI3_FUNCTION_PREFIX) link into one program. */
#define CORE_PASTE_(a, b) a##_##b
#define CORE_PASTE(a, b) CORE_PASTE_(a, b)
#define CORE_SYMBOL(name) CORE_PASTE(MODEL_IDENTIFIER, name)
#define core_new CORE_SYMBOL(core_new)
#define core_free CORE_SYMBOL(core_free)
#define core_reset CORE_SYMBOL(core_reset)
#define core_logf CORE_SYMBOL(core_logf)
#define core_allowed CORE_SYMBOL(core_allowed)
#define core_status CORE_SYMBOL(core_status)
#define core_not_null CORE_SYMBOL(core_not_null)
#define core_get CORE_SYMBOL(core_get)
#define core_set CORE_SYMBOL(core_set)
#define core_enter_init CORE_SYMBOL(core_enter_init)
#define core_exit_init CORE_SYMBOL(core_exit_init)
#define core_do_step CORE_SYMBOL(core_do_step)
#define core_set_time CORE_SYMBOL(core_set_time)
#define core_set_states CORE_SYMBOL(core_set_states)
#define core_get_states CORE_SYMBOL(core_get_states)
#define core_get_derivatives CORE_SYMBOL(core_get_derivatives)
#define core_serialized_size CORE_SYMBOL(core_serialized_size)
#define core_serialize CORE_SYMBOL(core_serialize)
#define core_deserialize CORE_SYMBOL(core_deserialize)

/* Status codes shared by both API layers (same numbering as fmi2Status and fmi3Status). */
enum { ST_OK = 0, ST_WARNING = 1, ST_DISCARD = 2, ST_ERROR = 3, ST_FATAL = 4 };

/* Model states of the FMI state machines; each API function has a mask of the states it is
   allowed in (MASK_<function> in fmi2_api.c / fmi3_api.c). */
enum {
    M_INSTANTIATED = 1 << 0,
    M_INIT = 1 << 1,
    M_STEP = 1 << 2,           /* Co-Simulation: FMI 2 slaveInitialized, FMI 3 Step Mode */
    M_STEP_DISCARDED = 1 << 3, /* after a step returned Discard: FMI 2 stepFailed, FMI 3 Step Discarded */
    M_EVENT = 1 << 4,          /* Model Exchange Event Mode */
    M_CONT = 1 << 5,           /* Model Exchange Continuous-Time Mode */
    M_TERMINATED = 1 << 6,
    M_ERROR = 1 << 7,          /* a call returned Error: only reset, restoring a state, freeing (and FMI 2 getters) */
    M_FATAL = 1 << 8           /* a call returned Fatal: only freeing */
};

typedef void (*core_logger)(void *inst, int status, const char *category, const char *message);

/* Everything that defines the simulation at one instant (an FMU state is a copy of it). */
typedef struct {
    double v[N_VARS];
    double S[N_S];
    double t_start;
    long long n_steps;
    int mode;
    int derived_valid; /* y and der(x) are up to date with v (Model Exchange) */
    int init_valid;    /* Initialization Mode: S, x and y hold the initial solve of the current inputs and parameters */
} CoreState;

typedef struct {
    CoreState st;
    double S_try[N_S];
    double S_next[N_S];
    double x_try[N_X];
    char *instance_name;
    void *api;            /* the API layer's own data (callbacks, environment) */
    core_logger log;
    int logging_on;
    /* CasADi work memory (sized for the largest Function) */
    const double **arg;
    double **res;
    long long *iw;
    double *w;
    int mem_init, mem_step, mem_out, mem_rhs;
} Core;

Core *core_new(const char *instance_name, void *api, core_logger log, int logging_on);
void core_free(Core *c);
void core_reset(Core *c);
void core_logf(Core *c, int status, const char *category, const char *fmt, ...);
/* 1 if the instance is in one of the states of mask; otherwise log, enter the Error state, 0 */
int core_allowed(Core *c, const char *function, int mask);
/* status as returned by an API function: Error and Fatal move the instance to M_ERROR / M_FATAL */
int core_status(Core *c, int status);
/* 1 if p is not NULL; otherwise log "<function>: <what> must not be NULL", enter the Error state, 0 */
int core_not_null(Core *c, const char *function, const char *what, const void *p);

int core_get(Core *c, const unsigned int vr[], size_t nvr, double values[]);
int core_set(Core *c, const unsigned int vr[], size_t nvr, const double values[]);
int core_enter_init(Core *c, double start_time);
int core_exit_init(Core *c);
int core_do_step(Core *c, double t, double h, double *last_successful_time);

/* Model Exchange */
int core_set_time(Core *c, double t);
int core_set_states(Core *c, const double x[], size_t n);
int core_get_states(Core *c, double x[], size_t n);
int core_get_derivatives(Core *c, double dx[], size_t n);

/* FMU state (snapshot) */
size_t core_serialized_size(void);
void core_serialize(const CoreState *s, unsigned char *buf);
int core_deserialize(Core *c, const unsigned char *buf, size_t size, CoreState *out);

#endif
