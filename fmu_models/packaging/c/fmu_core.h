/* anchortools FMU core: one sampled-data plant behind the FMI 2.0 / 3.0 API layers.
 *
 * Written for anchortools (fmu_models/packaging). The plant is given by CasADi-generated
 * C Functions named in the generated "plant_config.h":
 *   PLANT_INIT (x_start[N_X], u[N_U], p[N_P]) -> (S0[N_S], x0[N_X], residual)
 *   PLANT_STEP (S[N_S], u[N_U], p[N_P])       -> (S1[N_S], x1[N_X], residual)   one sample period
 *   PLANT_OUT  (x[N_X], p[N_P])               -> y[N_Y]                        extra outputs
 *   PLANT_RHS  (x[N_X], u[N_U], p[N_P])       -> xdot[N_X]                     (Model Exchange only)
 * All Float64 variables live in one array indexed by value reference:
 *   0 time | x (N_X) | u (N_U) | p (N_P) | y (N_Y) | der(x) (N_DER, Model Exchange only)
 */
#ifndef ANCHORTOOLS_FMU_CORE_H
#define ANCHORTOOLS_FMU_CORE_H

#include <stddef.h>
#include "plant_config.h"

#define VR_TIME 0
#define VR_X 1
#define VR_U (VR_X + N_X)
#define VR_P (VR_U + N_U)
#define VR_Y (VR_P + N_P)
#define VR_DER (VR_Y + N_Y)
#if FMU_IS_ME
#define N_DER N_X
#else
#define N_DER 0
#endif
#define N_VARS (VR_DER + N_DER)

/* Status codes shared by both API layers (same numbering as fmi2Status and fmi3Status). */
enum { ST_OK = 0, ST_WARNING = 1, ST_DISCARD = 2, ST_ERROR = 3, ST_FATAL = 4 };

/* Life-cycle states; the API layers check calls against bit masks of these. */
enum {
    M_INSTANTIATED = 1 << 0,
    M_INIT = 1 << 1,
    M_STEP = 1 << 2,       /* Co-Simulation step mode */
    M_EVENT = 1 << 3,      /* Model Exchange event mode */
    M_CONT = 1 << 4,       /* Model Exchange continuous-time mode */
    M_TERMINATED = 1 << 5,
    M_ERROR = 1 << 6
};

typedef void (*core_logger)(void *inst, int status, const char *category, const char *message);

/* Everything that defines the simulation at one instant (an FMU state is a copy of it). */
typedef struct {
    double v[N_VARS];
    double S[N_S];
    double t_start;
    long long n_steps;
    int mode;
    int terminated;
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
int core_check_mode(Core *c, const char *function, int allowed);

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
