/* anchortools FMI 2.0 Co-Simulation layer over fmu_core. Written for anchortools.
 * Defines the common and the Co-Simulation functions of FMI 2.0 (no Model Exchange).
 * A source build with -DFMI2_FUNCTION_PREFIX=<modelIdentifier>_ (or -DFMU_PREFIXED) names them
 * <modelIdentifier>_fmi2..., so that several source FMUs link into one program. */
#include <stdlib.h>
#include <string.h>

#include "fmu_core.h"
#if defined(FMU_PREFIXED) && !defined(FMI2_FUNCTION_PREFIX)
#define FMI2_FUNCTION_PREFIX CORE_PASTE(MODEL_IDENTIFIER, )
#endif
#include "fmi2Functions.h"
#if defined(FMI2_FUNCTION_PREFIX) && !defined(fmi2Paste)
#error "this fmi2Functions.h ignores FMI2_FUNCTION_PREFIX: compile with the standard FMI 2 headers"
#endif

typedef struct {
    fmi2CallbackFunctions cb;
} Api2;

/* Allowed states per function: FMI 2.0.4 section 4.2.4 (Co-Simulation state table). */
#define ANY_STATE (M_INSTANTIATED | M_INIT | M_STEP | M_STEP_DISCARDED | M_TERMINATED | M_ERROR)
#define MASK_fmi2SetDebugLogging ANY_STATE
#define MASK_fmi2SetupExperiment M_INSTANTIATED
#define MASK_fmi2EnterInitializationMode M_INSTANTIATED
#define MASK_fmi2ExitInitializationMode M_INIT
#define MASK_fmi2Terminate (M_STEP | M_STEP_DISCARDED)
#define MASK_fmi2Reset ANY_STATE
#define MASK_fmi2GetReal (M_INIT | M_STEP | M_STEP_DISCARDED | M_TERMINATED | M_ERROR)
#define MASK_fmi2GetInteger MASK_fmi2GetReal
#define MASK_fmi2GetBoolean MASK_fmi2GetReal
#define MASK_fmi2GetString MASK_fmi2GetReal
#define MASK_fmi2SetReal (M_INSTANTIATED | M_INIT | M_STEP)
#define MASK_fmi2SetInteger MASK_fmi2SetReal
#define MASK_fmi2SetBoolean MASK_fmi2SetReal
#define MASK_fmi2SetString MASK_fmi2SetReal
#define MASK_fmi2GetFMUstate ANY_STATE
#define MASK_fmi2SetFMUstate ANY_STATE
#define MASK_fmi2FreeFMUstate ANY_STATE
#define MASK_fmi2SerializedFMUstateSize ANY_STATE
#define MASK_fmi2SerializeFMUstate ANY_STATE
#define MASK_fmi2DeSerializeFMUstate ANY_STATE
#define MASK_fmi2GetDirectionalDerivative (M_INIT | M_STEP | M_STEP_DISCARDED | M_TERMINATED | M_ERROR)
#define MASK_fmi2SetRealInputDerivatives (M_INSTANTIATED | M_INIT | M_STEP)
#define MASK_fmi2GetRealOutputDerivatives (M_STEP | M_STEP_DISCARDED | M_TERMINATED | M_ERROR)
#define MASK_fmi2DoStep M_STEP
#define MASK_fmi2CancelStep 0 /* only in stepInProgress, which this FMU never enters */
#define MASK_fmi2GetStatus (M_STEP | M_STEP_DISCARDED | M_TERMINATED)
#define MASK_fmi2GetRealStatus MASK_fmi2GetStatus
#define MASK_fmi2GetIntegerStatus MASK_fmi2GetStatus
#define MASK_fmi2GetBooleanStatus MASK_fmi2GetStatus
#define MASK_fmi2GetStringStatus MASK_fmi2GetStatus

#define CORE(comp) ((Core *)(comp))
/* Start of every function with an instance: refuse a NULL instance or a call in a wrong state. */
#define ASSERT_STATE(F)                                                \
    do {                                                               \
        if (!c || !core_allowed(CORE(c), #F, MASK_##F)) return fmi2Error; \
    } while (0)
#define ASSERT_NOT_NULL(F, p)                                                 \
    do {                                                                      \
        if (!core_not_null(CORE(c), #F, #p, (const void *)(p))) return fmi2Error; \
    } while (0)
#define RETURN(status) return (fmi2Status)core_status(CORE(c), (status))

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
    ASSERT_STATE(fmi2SetDebugLogging);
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
    ASSERT_STATE(fmi2SetupExperiment);
    if (stopTimeDefined && !(stopTime >= startTime)) {
        core_logf(CORE(c), ST_ERROR, "logStatusError", "stopTime %g is before startTime %g", stopTime, startTime);
        RETURN(ST_ERROR);
    }
    CORE(c)->st.t_start = startTime;
    CORE(c)->st.v[VR_TIME] = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    ASSERT_STATE(fmi2EnterInitializationMode);
    RETURN(core_enter_init(CORE(c), CORE(c)->st.t_start));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    ASSERT_STATE(fmi2ExitInitializationMode);
    RETURN(core_exit_init(CORE(c)));
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    ASSERT_STATE(fmi2Terminate);
    CORE(c)->st.mode = M_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    ASSERT_STATE(fmi2Reset);
    core_reset(CORE(c));
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    ASSERT_STATE(fmi2GetReal);
    if (nvr == 0) return fmi2OK;
    ASSERT_NOT_NULL(fmi2GetReal, vr);
    ASSERT_NOT_NULL(fmi2GetReal, value);
    RETURN(core_get(CORE(c), vr, nvr, value));
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    ASSERT_STATE(fmi2SetReal);
    if (nvr == 0) return fmi2OK;
    ASSERT_NOT_NULL(fmi2SetReal, vr);
    ASSERT_NOT_NULL(fmi2SetReal, value);
    RETURN(core_set(CORE(c), vr, nvr, value));
}

/* Variables of every other type: this FMU has none. */
#define NO_SUCH_TYPE(F, CONST, T)                                                                  \
    fmi2Status F(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, CONST T value[])      \
    {                                                                                              \
        (void)vr;                                                                                  \
        (void)value;                                                                               \
        if (!c || !core_allowed(CORE(c), #F, MASK_##F)) return fmi2Error; /* F not expanded */     \
        if (nvr == 0) return fmi2OK;                                                               \
        core_logf(CORE(c), ST_ERROR, "logStatusError", "%s: this FMU has no variables of that type", #F); \
        RETURN(ST_ERROR);                                                                          \
    }
NO_SUCH_TYPE(fmi2GetInteger, , fmi2Integer)
NO_SUCH_TYPE(fmi2GetBoolean, , fmi2Boolean)
NO_SUCH_TYPE(fmi2GetString, , fmi2String)
NO_SUCH_TYPE(fmi2SetInteger, const, fmi2Integer)
NO_SUCH_TYPE(fmi2SetBoolean, const, fmi2Boolean)
NO_SUCH_TYPE(fmi2SetString, const, fmi2String)

/* ------------------------------------------------------------------ FMU state */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    CoreState *s;
    ASSERT_STATE(fmi2GetFMUstate);
    ASSERT_NOT_NULL(fmi2GetFMUstate, FMUstate);
    s = (CoreState *)*FMUstate;
    if (!s) s = (CoreState *)malloc(sizeof(CoreState));
    if (!s) {
        core_logf(CORE(c), ST_ERROR, "logStatusError", "fmi2GetFMUstate: out of memory");
        RETURN(ST_ERROR);
    }
    memcpy(s, &CORE(c)->st, sizeof *s);
    *FMUstate = (fmi2FMUstate)s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    ASSERT_STATE(fmi2SetFMUstate);
    ASSERT_NOT_NULL(fmi2SetFMUstate, FMUstate);
    memcpy(&CORE(c)->st, FMUstate, sizeof(CoreState));
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    ASSERT_STATE(fmi2FreeFMUstate);
    if (FMUstate && *FMUstate) {
        free(*FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    (void)FMUstate;
    ASSERT_STATE(fmi2SerializedFMUstateSize);
    ASSERT_NOT_NULL(fmi2SerializedFMUstateSize, size);
    *size = core_serialized_size();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    ASSERT_STATE(fmi2SerializeFMUstate);
    ASSERT_NOT_NULL(fmi2SerializeFMUstate, FMUstate);
    ASSERT_NOT_NULL(fmi2SerializeFMUstate, serializedState);
    if (size != core_serialized_size()) {
        core_logf(CORE(c), ST_ERROR, "logStatusError", "fmi2SerializeFMUstate: wrong buffer size %lu", (unsigned long)size);
        RETURN(ST_ERROR);
    }
    core_serialize((const CoreState *)FMUstate, (unsigned char *)serializedState);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size, fmi2FMUstate *FMUstate)
{
    CoreState tmp, *s;
    ASSERT_STATE(fmi2DeSerializeFMUstate);
    ASSERT_NOT_NULL(fmi2DeSerializeFMUstate, serializedState);
    ASSERT_NOT_NULL(fmi2DeSerializeFMUstate, FMUstate);
    if (core_deserialize(CORE(c), (const unsigned char *)serializedState, size, &tmp) != ST_OK) RETURN(ST_ERROR);
    s = (CoreState *)(*FMUstate ? *FMUstate : malloc(sizeof(CoreState)));
    if (!s) {
        core_logf(CORE(c), ST_ERROR, "logStatusError", "fmi2DeSerializeFMUstate: out of memory");
        RETURN(ST_ERROR);
    }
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
    ASSERT_STATE(fmi2GetDirectionalDerivative);
    core_logf(CORE(c), ST_ERROR, "logStatusError", "fmi2GetDirectionalDerivative is not supported");
    RETURN(ST_ERROR);
}

/* ------------------------------------------------------------------ Co-Simulation */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[])
{
    (void)vr;
    (void)order;
    (void)value;
    ASSERT_STATE(fmi2SetRealInputDerivatives);
    if (nvr == 0) return fmi2OK;
    core_logf(CORE(c), ST_ERROR, "logStatusError", "input derivatives are not supported (canInterpolateInputs=false)");
    RETURN(ST_ERROR);
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[])
{
    (void)vr;
    (void)order;
    (void)value;
    ASSERT_STATE(fmi2GetRealOutputDerivatives);
    if (nvr == 0) return fmi2OK;
    core_logf(CORE(c), ST_ERROR, "logStatusError", "output derivatives are not supported (maxOutputDerivativeOrder=0)");
    RETURN(ST_ERROR);
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    double last = 0.0;
    (void)noSetFMUStatePriorToCurrentPoint;
    ASSERT_STATE(fmi2DoStep);
    RETURN(core_do_step(CORE(c), currentCommunicationPoint, communicationStepSize, &last));
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    ASSERT_STATE(fmi2CancelStep);
    return fmi2OK;
}

/* Status inquiries answer Discard for the kinds this FMU cannot report (not an error). */
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    ASSERT_STATE(fmi2GetStatus);
    ASSERT_NOT_NULL(fmi2GetStatus, value);
    if (s != fmi2DoStepStatus) return fmi2Discard;
    *value = CORE(c)->st.mode == M_STEP_DISCARDED ? fmi2Discard : fmi2OK;
    return fmi2OK;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    ASSERT_STATE(fmi2GetRealStatus);
    ASSERT_NOT_NULL(fmi2GetRealStatus, value);
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *value = CORE(c)->st.v[VR_TIME];
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s;
    (void)value;
    ASSERT_STATE(fmi2GetIntegerStatus);
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    ASSERT_STATE(fmi2GetBooleanStatus);
    ASSERT_NOT_NULL(fmi2GetBooleanStatus, value);
    if (s != fmi2Terminated) return fmi2Discard;
    *value = CORE(c)->st.mode == M_STEP_DISCARDED ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)s;
    (void)value;
    ASSERT_STATE(fmi2GetStringStatus);
    return fmi2Discard;
}
