/* anchortools minimal FMI 2.0 Co-Simulation master (pure C, no Python in the host).
 * Written for anchortools, for tests and timing of the project's FMUs.
 *
 * usage: master_fmi2 LIBRARY GUID DT N_STEPS SET OUT IN [QUIET]
 *   SET  comma-separated vr=value start values set before initialization ("-" for none)
 *   OUT  comma-separated value references printed after initialization and after every step
 *   IN   comma-separated input value references ("-" for none); then stdin holds N_STEPS lines
 *        of whitespace-separated values, line k set before step k
 *   QUIET if given (any text), print only the last line
 * Prints "time,v1,v2,..." lines with %.17g; exit code 0 on success, 2 on usage errors,
 * 3 when the FMU refuses a call (its log goes to stderr). */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define MAX_VR 512

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category, fmi2String message, ...)
{
    va_list ap;
    (void)env;
    fprintf(stderr, "[%s %d %s] ", name, (int)status, category);
    va_start(ap, message);
    vfprintf(stderr, message, ap);
    va_end(ap);
    fputc('\n', stderr);
}

static size_t parse_list(const char *text, fmi2ValueReference *vr, double *val, size_t max)
{
    size_t n = 0;
    const char *p = text;
    while (p && *p && n < max) {
        char *end;
        vr[n] = (fmi2ValueReference)strtoul(p, &end, 10);
        if (val) {
            if (*end != '=') return (size_t)-1;
            val[n] = strtod(end + 1, &end);
        }
        n++;
        p = (*end == ',') ? end + 1 : NULL;
    }
    return n;
}

#define LOAD(T, name)                                                  \
    T name = (T)dlsym(lib, #name);                                     \
    if (!name) {                                                       \
        fprintf(stderr, "missing symbol %s\n", #name);                 \
        return 3;                                                      \
    }

int main(int argc, char **argv)
{
    fmi2ValueReference set_vr[MAX_VR], out_vr[MAX_VR], in_vr[MAX_VR];
    double set_val[MAX_VR], out_val[MAX_VR], in_val[MAX_VR];
    size_t n_set = 0, n_out, n_in = 0, i;
    long k, n_steps;
    double dt, t = 0.0;
    int quiet = argc > 8;
    void *lib;
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c;
    if (argc < 8) {
        fprintf(stderr, "usage: %s LIBRARY GUID DT N_STEPS SET OUT IN [QUIET]\n", argv[0]);
        return 2;
    }
    dt = strtod(argv[3], NULL);
    n_steps = strtol(argv[4], NULL, 10);
    if (strcmp(argv[5], "-") != 0) n_set = parse_list(argv[5], set_vr, set_val, MAX_VR);
    n_out = parse_list(argv[6], out_vr, NULL, MAX_VR);
    if (strcmp(argv[7], "-") != 0) n_in = parse_list(argv[7], in_vr, NULL, MAX_VR);
    if (n_set == (size_t)-1 || n_out == (size_t)-1 || n_in == (size_t)-1 || dt <= 0 || n_steps < 0) {
        fprintf(stderr, "bad arguments\n");
        return 2;
    }
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 3;
    }
    {
        LOAD(fmi2InstantiateTYPE *, fmi2Instantiate)
        LOAD(fmi2SetupExperimentTYPE *, fmi2SetupExperiment)
        LOAD(fmi2EnterInitializationModeTYPE *, fmi2EnterInitializationMode)
        LOAD(fmi2ExitInitializationModeTYPE *, fmi2ExitInitializationMode)
        LOAD(fmi2SetRealTYPE *, fmi2SetReal)
        LOAD(fmi2GetRealTYPE *, fmi2GetReal)
        LOAD(fmi2DoStepTYPE *, fmi2DoStep)
        LOAD(fmi2TerminateTYPE *, fmi2Terminate)
        LOAD(fmi2FreeInstanceTYPE *, fmi2FreeInstance)
        c = fmi2Instantiate("master", fmi2CoSimulation, argv[2], "", &cb, fmi2False, fmi2False);
        if (!c) return 3;
        if ((n_set && fmi2SetReal(c, set_vr, n_set, set_val) != fmi2OK) || fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK ||
            fmi2EnterInitializationMode(c) != fmi2OK || fmi2ExitInitializationMode(c) != fmi2OK)
            return 3;
        for (k = 0; k <= n_steps; k++) {
            if (k > 0) {
                if (n_in) {
                    for (i = 0; i < n_in; i++)
                        if (scanf("%lf", &in_val[i]) != 1) {
                            fprintf(stderr, "missing input values for step %ld\n", k);
                            return 2;
                        }
                    if (fmi2SetReal(c, in_vr, n_in, in_val) != fmi2OK) return 3;
                }
                if (fmi2DoStep(c, t, dt, fmi2True) != fmi2OK) return 3;
                t = (double)k * dt;
            }
            if (fmi2GetReal(c, out_vr, n_out, out_val) != fmi2OK) return 3;
            if (!quiet || k == n_steps) {
                printf("%.17g", t);
                for (i = 0; i < n_out; i++) printf(",%.17g", out_val[i]);
                printf("\n");
            }
        }
        fmi2Terminate(c);
        fmi2FreeInstance(c);
    }
    dlclose(lib);
    return 0;
}
