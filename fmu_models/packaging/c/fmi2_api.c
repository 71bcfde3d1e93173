/* anchortools FMI 2.0 Co-Simulation layer over fmu_core. Written for anchortools.
 * Defines the common and the Co-Simulation functions of FMI 2.0 (no Model Exchange). */
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmu_core.h"

typedef struct {
    fmi2CallbackFunctions cb;
} Api2;

#define ALL_MODES (M_INSTANTIATED | M_INIT | M_STEP | M_TERMINATED | M_ERROR)
#define CORE(comp) ((Core *)(comp))
#define REQUIRE(fname, allowed)                                          \
    do {                                                                 \
        if (!c) return fmi2Error;                                        \
        if (!core_check_mode(CORE(c), fname, allowed)) return fmi2Error; \
    } while (0)

/* The FMI 2 logger takes a printf format: pass the message with every '%' doubled. */
static void log_fmi2(void *inst, int status, const char *category, const char *message)
{
    Core *core = (Core *)inst;
    Api2 *a = (Api2 *)core->api;
    char buf[2048];
    size_t i = 0;
    const char *p;
    if (!a || !a->cb.logger) return;
    for (p = message; *p && i + 2 < sizeof buf; p++) {
        if (*p == '%') buf[i++] = '%';
        buf[i++] = *p;
    }
    buf[i] = '\0';
    a->cb.logger(a->cb.componentEnvironment, core->instance_name, (fmi2Status)status, category, buf);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories, const fmi2String categories[])
{
    (void)nCategories;
    (void)categories;
    if (!c) return fmi2Error;
    CORE(c)->logging_on = loggingOn ? 1 : 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID, fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean loggingOn)
{
    Api2 *a;
    Core *core;
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !functions->logger) return NULL;
    if (fmuType != fmi2CoSimulation) {
        functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                          "this FMU supports Co-Simulation only");
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, INSTANTIATION_TOKEN) != 0) {
        functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                          "fmuGUID does not match this FMU");
        return NULL;
    }
    a = (Api2 *)calloc(1, sizeof(Api2));
    if (!a) return NULL;
    a->cb = *functions;
    core = core_new(instanceName, a, log_fmi2, loggingOn ? 1 : 0);
    if (!core) {
        free(a);
        functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError", "out of memory");
        return NULL;
    }
    return (fmi2Component)core;
}

void fmi2FreeInstance(fmi2Component c)
{
    void *a;
    if (!c) return;
    a = CORE(c)->api;
    core_free(CORE(c));
    free(a);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    (void)toleranceDefined;
    (void)tolerance;
    REQUIRE("fmi2SetupExperiment", M_INSTANTIATED);
    if (stopTimeDefined && !(stopTime >= startTime)) {
        core_logf(CORE(c), ST_ERROR, "logStatusError", "stopTime %g is before startTime %g", stopTime, startTime);
        return fmi2Error;
    }
    CORE(c)->st.t_start = startTime;
    CORE(c)->st.v[VR_TIME] = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    REQUIRE("fmi2EnterInitializationMode", M_INSTANTIATED);
    return (fmi2Status)core_enter_init(CORE(c), CORE(c)->st.t_start);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    REQUIRE("fmi2ExitInitializationMode", M_INIT);
    return (fmi2Status)core_exit_init(CORE(c));
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    REQUIRE("fmi2Terminate", M_STEP | M_ERROR);
    CORE(c)->st.mode = M_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    REQUIRE("fmi2Reset", ALL_MODES);
    core_reset(CORE(c));
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    REQUIRE("fmi2GetReal", ALL_MODES & ~M_ERROR);
    return (fmi2Status)core_get(CORE(c), vr, nvr, value);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    REQUIRE("fmi2SetReal", M_INSTANTIATED | M_INIT | M_STEP);
    return (fmi2Status)core_set(CORE(c), vr, nvr, value);
}

static fmi2Status no_such_type(fmi2Component c, const char *fname, size_t nvr)
{
    if (!c) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    core_logf(CORE(c), ST_ERROR, "logStatusError", "%s: this FMU has no variables of that type", fname);
    return fmi2Error;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    (void)vr;
    (void)value;
    return no_such_type(c, "fmi2GetInteger", nvr);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    (void)vr;
    (void)value;
    return no_such_type(c, "fmi2GetBoolean", nvr);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    (void)vr;
    (void)value;
    return no_such_type(c, "fmi2GetString", nvr);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    (void)vr;
    (void)value;
    return no_such_type(c, "fmi2SetInteger", nvr);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    (void)vr;
    (void)value;
    return no_such_type(c, "fmi2SetBoolean", nvr);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    (void)vr;
    (void)value;
    return no_such_type(c, "fmi2SetString", nvr);
}

/* ------------------------------------------------------------------ FMU state */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    CoreState *s;
    REQUIRE("fmi2GetFMUstate", ALL_MODES & ~M_ERROR);
    if (!FMUstate) return fmi2Error;
    s = (CoreState *)*FMUstate;
    if (!s) s = (CoreState *)malloc(sizeof(CoreState));
    if (!s) {
        core_logf(CORE(c), ST_ERROR, "logStatusError", "fmi2GetFMUstate: out of memory");
        return fmi2Error;
    }
    memcpy(s, &CORE(c)->st, sizeof *s);
    *FMUstate = (fmi2FMUstate)s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    REQUIRE("fmi2SetFMUstate", ALL_MODES & ~M_ERROR);
    if (!FMUstate) {
        core_logf(CORE(c), ST_ERROR, "logStatusError", "fmi2SetFMUstate: NULL state");
        return fmi2Error;
    }
    memcpy(&CORE(c)->st, FMUstate, sizeof(CoreState));
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    if (!c) return fmi2Error;
    if (FMUstate && *FMUstate) {
        free(*FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    (void)FMUstate;
    if (!c || !size) return fmi2Error;
    *size = core_serialized_size();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    if (!c) return fmi2Error;
    if (!FMUstate || size != core_serialized_size()) {
        core_logf(CORE(c), ST_ERROR, "logStatusError", "fmi2SerializeFMUstate: NULL state or wrong buffer size %lu",
                  (unsigned long)size);
        return fmi2Error;
    }
    core_serialize((const CoreState *)FMUstate, (unsigned char *)serializedState);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size, fmi2FMUstate *FMUstate)
{
    CoreState tmp, *s;
    if (!c || !FMUstate) return fmi2Error;
    if (core_deserialize(CORE(c), (const unsigned char *)serializedState, size, &tmp) != ST_OK) return fmi2Error;
    s = (CoreState *)(*FMUstate ? *FMUstate : malloc(sizeof(CoreState)));
    if (!s) return fmi2Error;
    memcpy(s, &tmp, sizeof tmp);
    *FMUstate = (fmi2FMUstate)s;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[])
{
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    if (c) core_logf(CORE(c), ST_ERROR, "logStatusError", "fmi2GetDirectionalDerivative is not supported");
    return fmi2Error;
}

/* ------------------------------------------------------------------ Co-Simulation */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[])
{
    (void)vr;
    (void)order;
    (void)value;
    if (!c) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    core_logf(CORE(c), ST_ERROR, "logStatusError", "input derivatives are not supported (canInterpolateInputs=false)");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[])
{
    (void)vr;
    (void)order;
    (void)value;
    if (!c) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    core_logf(CORE(c), ST_ERROR, "logStatusError", "output derivatives are not supported (maxOutputDerivativeOrder=0)");
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    double last = 0.0;
    (void)noSetFMUStatePriorToCurrentPoint;
    REQUIRE("fmi2DoStep", M_STEP);
    return (fmi2Status)core_do_step(CORE(c), currentCommunicationPoint, communicationStepSize, &last);
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    if (c) core_logf(CORE(c), ST_ERROR, "logStatusError", "fmi2CancelStep: doStep never returns fmi2Pending");
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    if (!c || !value) return fmi2Error;
    if (s == fmi2DoStepStatus) {
        *value = CORE(c)->st.terminated ? fmi2Discard : fmi2OK;
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    if (!c || !value) return fmi2Error;
    if (s == fmi2LastSuccessfulTime) {
        *value = CORE(c)->st.v[VR_TIME];
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s;
    (void)value;
    return c ? fmi2Discard : fmi2Error;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    if (!c || !value) return fmi2Error;
    if (s == fmi2Terminated) {
        *value = CORE(c)->st.terminated ? fmi2True : fmi2False;
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)s;
    (void)value;
    return c ? fmi2Discard : fmi2Error;
}
