/* anchortools FMI 3.0 layer (Co-Simulation or Model Exchange, chosen by FMU_IS_ME) over fmu_core.
 * Written for anchortools. Every fmi3 function of the standard is defined (importers such as FMPy
 * resolve all of them); those the FMU does not support log the reason and return fmi3Error, or
 * fmi3OK when asked for zero variables of an unused type. */
#include <stdlib.h>
#include <string.h>

#include "fmu_core.h"
/* A source build with -DFMI3_FUNCTION_PREFIX=<modelIdentifier>_ (or -DFMU_PREFIXED) names the
   functions <modelIdentifier>_fmi3..., so that several source FMUs link into one program. */
#if defined(FMU_PREFIXED) && !defined(FMI3_FUNCTION_PREFIX)
#define FMI3_FUNCTION_PREFIX CORE_PASTE(MODEL_IDENTIFIER, )
#endif
#include "fmi3Functions.h"

typedef struct {
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
} Api3;

/* Allowed states per function: FMI 3.0 state machines (sections 3.2 and 4.2). After an Error
   only fmi3SetFMUState, fmi3Reset and fmi3FreeInstance (and FMU-state housekeeping) are allowed.
   ME and CS are one source; the functions of the other interface are allowed in no state. */
#define ANY_STATE (M_INSTANTIATED | M_INIT | M_STEP | M_STEP_DISCARDED | M_EVENT | M_CONT | M_TERMINATED)
#define ME_ONLY(mask) (FMU_IS_ME ? (mask) : 0)
#define CS_ONLY(mask) (FMU_IS_ME ? 0 : (mask))
#define MASK_fmi3SetDebugLogging (ANY_STATE | M_ERROR)
#define MASK_fmi3EnterInitializationMode M_INSTANTIATED
#define MASK_fmi3ExitInitializationMode M_INIT
#define MASK_fmi3EnterEventMode ME_ONLY(M_CONT)
#define MASK_fmi3Terminate (M_EVENT | M_CONT | M_STEP | M_STEP_DISCARDED)
#define MASK_fmi3Reset (ANY_STATE | M_ERROR)
#define MASK_fmi3GetFloat64 (M_INIT | M_EVENT | M_CONT | M_STEP | M_STEP_DISCARDED | M_TERMINATED)
#define MASK_fmi3SetFloat64 (M_INSTANTIATED | M_INIT | M_EVENT | M_CONT | M_STEP)
#define MASK_GET MASK_fmi3GetFloat64 /* the getters and setters of the types this FMU has none of */
#define MASK_SET MASK_fmi3SetFloat64
#define MASK_fmi3GetFMUState ANY_STATE
#define MASK_fmi3SetFMUState (ANY_STATE | M_ERROR)
#define MASK_fmi3FreeFMUState (ANY_STATE | M_ERROR)
#define MASK_fmi3SerializedFMUStateSize (ANY_STATE | M_ERROR)
#define MASK_fmi3SerializeFMUState (ANY_STATE | M_ERROR)
#define MASK_fmi3DeserializeFMUState (ANY_STATE | M_ERROR)
#define MASK_UNSUPPORTED ANY_STATE /* the call is refused anyway, with its own message */
#define MASK_fmi3DoStep CS_ONLY(M_STEP)
#define MASK_fmi3EnterContinuousTimeMode ME_ONLY(M_EVENT)
#define MASK_fmi3UpdateDiscreteStates ME_ONLY(M_EVENT)
#define MASK_fmi3CompletedIntegratorStep ME_ONLY(M_CONT)
#define MASK_fmi3SetTime ME_ONLY(M_EVENT | M_CONT)
#define MASK_fmi3SetContinuousStates ME_ONLY(M_CONT)
#define MASK_fmi3GetContinuousStateDerivatives ME_ONLY(M_INIT | M_EVENT | M_CONT | M_TERMINATED)
#define MASK_fmi3GetEventIndicators ME_ONLY(M_INIT | M_EVENT | M_CONT | M_TERMINATED)
#define MASK_fmi3GetContinuousStates ME_ONLY(M_INIT | M_EVENT | M_CONT | M_TERMINATED)
#define MASK_fmi3GetNominalsOfContinuousStates ME_ONLY(M_INSTANTIATED | M_INIT | M_EVENT | M_CONT | M_TERMINATED)
#define MASK_fmi3GetNumberOfEventIndicators ANY_STATE
#define MASK_fmi3GetNumberOfContinuousStates ANY_STATE

#define CORE(inst) ((Core *)(inst))
/* Start of every function with an instance: refuse a NULL instance or a call in a wrong state. */
#define CHECK_STATE(name, mask)                                                         \
    do {                                                                                \
        if (!instance || !core_allowed(CORE(instance), name, mask)) return fmi3Error; \
    } while (0)
#define ASSERT_STATE(F) CHECK_STATE(#F, MASK_##F)
#define ASSERT_NOT_NULL(F, p)                                                          \
    do {                                                                               \
        if (!core_not_null(CORE(instance), #F, #p, (const void *)(p))) return fmi3Error; \
    } while (0)
#define RETURN(status) return (fmi3Status)core_status(CORE(instance), (status))

static void log_fmi3(void *inst, int status, const char *category, const char *message)
{
    Core *c = (Core *)inst;
    Api3 *a = (Api3 *)c->api;
    if (a && a->log) a->log(a->env, (fmi3Status)status, category, message);
}

static fmi3Instance instantiate(fmi3String instanceName, fmi3String token, fmi3Boolean loggingOn,
                                fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage, int want_me)
{
    Api3 *a;
    Core *c;
    if (want_me != FMU_IS_ME) {
        if (logMessage)
            logMessage(env, fmi3Error, "logStatusError",
                       FMU_IS_ME ? "this FMU supports Model Exchange only" : "this FMU supports Co-Simulation only");
        return NULL;
    }
    if (!token || strcmp(token, INSTANTIATION_TOKEN) != 0) {
        if (logMessage)
            logMessage(env, fmi3Error, "logStatusError", "instantiationToken does not match this FMU (" INSTANTIATION_TOKEN ")");
        return NULL;
    }
    a = (Api3 *)calloc(1, sizeof(Api3));
    if (!a) return NULL;
    a->env = env;
    a->log = logMessage;
    c = core_new(instanceName, a, log_fmi3, loggingOn ? 1 : 0);
    if (!c) {
        free(a);
        if (logMessage) logMessage(env, fmi3Error, "logStatusError", "out of memory");
        return NULL;
    }
    return (fmi3Instance)c;
}

/* ------------------------------------------------------------------ inquiry, logging, life cycle */
const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories, const fmi3String categories[])
{
    (void)nCategories;
    (void)categories;
    ASSERT_STATE(fmi3SetDebugLogging);
    CORE(instance)->logging_on = loggingOn ? 1 : 0;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                          fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)resourcePath;
    (void)visible;
    return instantiate(instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage, 1);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                         fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate)
{
    (void)resourcePath;
    (void)visible;
    (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables;
    (void)intermediateUpdate;
    if (eventModeUsed) {
        if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "this FMU has no event mode (hasEventMode=false)");
        return NULL;
    }
    return instantiate(instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage, 0);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                               fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instanceName;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    (void)clockUpdate;
    (void)lockPreemption;
    (void)unlockPreemption;
    if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "Scheduled Execution is not supported");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance)
{
    Core *c = CORE(instance);
    void *a;
    if (!c) return;
    a = c->api;
    core_free(c);
    free(a);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    (void)toleranceDefined;
    (void)tolerance;
    ASSERT_STATE(fmi3EnterInitializationMode);
    if (stopTimeDefined && !(stopTime >= startTime)) {
        core_logf(CORE(instance), ST_ERROR, "logStatusError", "stopTime %g is before startTime %g", stopTime, startTime);
        RETURN(ST_ERROR);
    }
    RETURN(core_enter_init(CORE(instance), startTime));
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    ASSERT_STATE(fmi3ExitInitializationMode);
    RETURN(core_exit_init(CORE(instance)));
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    ASSERT_STATE(fmi3EnterEventMode);
    CORE(instance)->st.mode = M_EVENT;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    ASSERT_STATE(fmi3Terminate);
    CORE(instance)->st.mode = M_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    ASSERT_STATE(fmi3Reset);
    core_reset(CORE(instance));
    return fmi3OK;
}

/* ------------------------------------------------------------------ variables */
fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues)
{
    ASSERT_STATE(fmi3GetFloat64);
    if (nValues != nValueReferences) {
        core_logf(CORE(instance), ST_ERROR, "logStatusError", "fmi3GetFloat64: nValues != nValueReferences (all variables are scalars)");
        RETURN(ST_ERROR);
    }
    if (nValueReferences == 0) return fmi3OK;
    ASSERT_NOT_NULL(fmi3GetFloat64, valueReferences);
    ASSERT_NOT_NULL(fmi3GetFloat64, values);
    RETURN(core_get(CORE(instance), valueReferences, nValueReferences, values));
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Float64 values[], size_t nValues)
{
    ASSERT_STATE(fmi3SetFloat64);
    if (nValues != nValueReferences) {
        core_logf(CORE(instance), ST_ERROR, "logStatusError", "fmi3SetFloat64: nValues != nValueReferences (all variables are scalars)");
        RETURN(ST_ERROR);
    }
    if (nValueReferences == 0) return fmi3OK;
    ASSERT_NOT_NULL(fmi3SetFloat64, valueReferences);
    ASSERT_NOT_NULL(fmi3SetFloat64, values);
    RETURN(core_set(CORE(instance), valueReferences, nValueReferences, values));
}

/* Variables of every other type: this FMU has none. */
static fmi3Status no_such_type(fmi3Instance instance, const char *fname, int mask, size_t nvr)
{
    CHECK_STATE(fname, mask);
    if (nvr == 0) return fmi3OK;
    core_logf(CORE(instance), ST_ERROR, "logStatusError", "%s: this FMU has no variables of that type", fname);
    RETURN(ST_ERROR);
}

#define NO_GET(T, CT)                                                                                             \
    fmi3Status fmi3Get##T(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, \
                          CT values[], size_t nValues)                                                            \
    {                                                                                                             \
        (void)valueReferences;                                                                                    \
        (void)values;                                                                                             \
        (void)nValues;                                                                                            \
        return no_such_type(instance, "fmi3Get" #T, MASK_GET, nValueReferences);                                          \
    }
#define NO_SET(T, CT)                                                                                             \
    fmi3Status fmi3Set##T(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, \
                          const CT values[], size_t nValues)                                                      \
    {                                                                                                             \
        (void)valueReferences;                                                                                    \
        (void)values;                                                                                             \
        (void)nValues;                                                                                            \
        return no_such_type(instance, "fmi3Set" #T, MASK_SET, nValueReferences);                                          \
    }
NO_GET(Float32, fmi3Float32)
NO_GET(Int8, fmi3Int8)
NO_GET(UInt8, fmi3UInt8)
NO_GET(Int16, fmi3Int16)
NO_GET(UInt16, fmi3UInt16)
NO_GET(Int32, fmi3Int32)
NO_GET(UInt32, fmi3UInt32)
NO_GET(Int64, fmi3Int64)
NO_GET(UInt64, fmi3UInt64)
NO_GET(Boolean, fmi3Boolean)
NO_GET(String, fmi3String)
NO_SET(Float32, fmi3Float32)
NO_SET(Int8, fmi3Int8)
NO_SET(UInt8, fmi3UInt8)
NO_SET(Int16, fmi3Int16)
NO_SET(UInt16, fmi3UInt16)
NO_SET(Int32, fmi3Int32)
NO_SET(UInt32, fmi3UInt32)
NO_SET(Int64, fmi3Int64)
NO_SET(UInt64, fmi3UInt64)
NO_SET(Boolean, fmi3Boolean)
NO_SET(String, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues)
{
    (void)valueReferences;
    (void)valueSizes;
    (void)values;
    (void)nValues;
    return no_such_type(instance, "fmi3GetBinary", MASK_GET, nValueReferences);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues)
{
    (void)valueReferences;
    (void)valueSizes;
    (void)values;
    (void)nValues;
    return no_such_type(instance, "fmi3SetBinary", MASK_SET, nValueReferences);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Clock values[])
{
    (void)valueReferences;
    (void)values;
    return no_such_type(instance, "fmi3GetClock", MASK_GET, nValueReferences);
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Clock values[])
{
    (void)valueReferences;
    (void)values;
    return no_such_type(instance, "fmi3SetClock", MASK_SET, nValueReferences);
}

/* ------------------------------------------------------------------ unsupported capabilities */
static fmi3Status unsupported(fmi3Instance instance, const char *fname)
{
    CHECK_STATE(fname, MASK_UNSUPPORTED);
    core_logf(CORE(instance), ST_ERROR, "logStatusError", "%s is not supported by this FMU", fname);
    RETURN(ST_ERROR);
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference, size_t *nDependencies)
{
    (void)valueReference;
    (void)nDependencies;
    return unsupported(instance, "fmi3GetNumberOfVariableDependencies");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent, size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[], size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t nDependencies)
{
    (void)dependent;
    (void)elementIndicesOfDependent;
    (void)independents;
    (void)elementIndicesOfIndependents;
    (void)dependencyKinds;
    (void)nDependencies;
    return unsupported(instance, "fmi3GetVariableDependencies");
}

#define DERIV_STUB(NAME)                                                                                      \
    fmi3Status NAME(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,              \
                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, \
                    fmi3Float64 sensitivity[], size_t nSensitivity)                                            \
    {                                                                                                         \
        (void)unknowns;                                                                                       \
        (void)nUnknowns;                                                                                      \
        (void)knowns;                                                                                         \
        (void)nKnowns;                                                                                        \
        (void)seed;                                                                                           \
        (void)nSeed;                                                                                          \
        (void)sensitivity;                                                                                    \
        (void)nSensitivity;                                                                                   \
        return unsupported(instance, #NAME);                                                                  \
    }
DERIV_STUB(fmi3GetDirectionalDerivative)
DERIV_STUB(fmi3GetAdjointDerivative)

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) { return unsupported(instance, "fmi3EnterConfigurationMode"); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) { return unsupported(instance, "fmi3ExitConfigurationMode"); }

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                  fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[])
{
    (void)valueReferences;
    (void)intervals;
    (void)qualifiers;
    return no_such_type(instance, "fmi3GetIntervalDecimal", MASK_GET, nValueReferences);
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                   fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[])
{
    (void)valueReferences;
    (void)counters;
    (void)resolutions;
    (void)qualifiers;
    return no_such_type(instance, "fmi3GetIntervalFraction", MASK_GET, nValueReferences);
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                               fmi3Float64 shifts[])
{
    (void)valueReferences;
    (void)shifts;
    return no_such_type(instance, "fmi3GetShiftDecimal", MASK_GET, nValueReferences);
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                fmi3UInt64 counters[], fmi3UInt64 resolutions[])
{
    (void)valueReferences;
    (void)counters;
    (void)resolutions;
    return no_such_type(instance, "fmi3GetShiftFraction", MASK_GET, nValueReferences);
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                  const fmi3Float64 intervals[])
{
    (void)valueReferences;
    (void)intervals;
    return no_such_type(instance, "fmi3SetIntervalDecimal", MASK_SET, nValueReferences);
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                   const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
{
    (void)valueReferences;
    (void)counters;
    (void)resolutions;
    return no_such_type(instance, "fmi3SetIntervalFraction", MASK_SET, nValueReferences);
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                               const fmi3Float64 shifts[])
{
    (void)valueReferences;
    (void)shifts;
    return no_such_type(instance, "fmi3SetShiftDecimal", MASK_SET, nValueReferences);
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
{
    (void)valueReferences;
    (void)counters;
    (void)resolutions;
    return no_such_type(instance, "fmi3SetShiftFraction", MASK_SET, nValueReferences);
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) { return unsupported(instance, "fmi3EvaluateDiscreteStates"); }
fmi3Status fmi3EnterStepMode(fmi3Instance instance) { return unsupported(instance, "fmi3EnterStepMode (no event mode)"); }

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                    const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues)
{
    (void)valueReferences;
    (void)nValueReferences;
    (void)orders;
    (void)values;
    (void)nValues;
    return unsupported(instance, "fmi3GetOutputDerivatives");
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64 activationTime)
{
    (void)clockReference;
    (void)activationTime;
    return unsupported(instance, "fmi3ActivateModelPartition");
}

/* ------------------------------------------------------------------ FMU state */
fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    CoreState *s;
    ASSERT_STATE(fmi3GetFMUState);
    ASSERT_NOT_NULL(fmi3GetFMUState, FMUState);
    s = (CoreState *)*FMUState;
    if (!s) {
        s = (CoreState *)malloc(sizeof(CoreState));
        if (!s) {
            core_logf(CORE(instance), ST_ERROR, "logStatusError", "fmi3GetFMUState: out of memory");
            RETURN(ST_ERROR);
        }
    }
    memcpy(s, &CORE(instance)->st, sizeof *s);
    *FMUState = (fmi3FMUState)s;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    ASSERT_STATE(fmi3SetFMUState);
    ASSERT_NOT_NULL(fmi3SetFMUState, FMUState);
    memcpy(&CORE(instance)->st, FMUState, sizeof(CoreState));
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    ASSERT_STATE(fmi3FreeFMUState);
    if (FMUState && *FMUState) {
        free(*FMUState);
        *FMUState = NULL;
    }
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size)
{
    (void)FMUState;
    ASSERT_STATE(fmi3SerializedFMUStateSize);
    ASSERT_NOT_NULL(fmi3SerializedFMUStateSize, size);
    *size = core_serialized_size();
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size)
{
    ASSERT_STATE(fmi3SerializeFMUState);
    ASSERT_NOT_NULL(fmi3SerializeFMUState, FMUState);
    ASSERT_NOT_NULL(fmi3SerializeFMUState, serializedState);
    if (size != core_serialized_size()) {
        core_logf(CORE(instance), ST_ERROR, "logStatusError", "fmi3SerializeFMUState: wrong buffer size %lu", (unsigned long)size);
        RETURN(ST_ERROR);
    }
    core_serialize((const CoreState *)FMUState, serializedState);
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size, fmi3FMUState *FMUState)
{
    CoreState tmp, *s;
    ASSERT_STATE(fmi3DeserializeFMUState);
    ASSERT_NOT_NULL(fmi3DeserializeFMUState, serializedState);
    ASSERT_NOT_NULL(fmi3DeserializeFMUState, FMUState);
    if (core_deserialize(CORE(instance), serializedState, size, &tmp) != ST_OK) RETURN(ST_ERROR);
    s = (CoreState *)(*FMUState ? *FMUState : malloc(sizeof(CoreState)));
    if (!s) {
        core_logf(CORE(instance), ST_ERROR, "logStatusError", "fmi3DeserializeFMUState: out of memory");
        RETURN(ST_ERROR);
    }
    memcpy(s, &tmp, sizeof tmp);
    *FMUState = (fmi3FMUState)s;
    return fmi3OK;
}

/* ------------------------------------------------------------------ Co-Simulation */
fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    double last = 0.0;
    int st;
    (void)noSetFMUStatePriorToCurrentPoint;
    ASSERT_STATE(fmi3DoStep);
    st = core_do_step(CORE(instance), currentCommunicationPoint, communicationStepSize, &last);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (terminateSimulation) *terminateSimulation = st == ST_DISCARD ? fmi3True : fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = last;
    RETURN(st);
}

/* ------------------------------------------------------------------ Model Exchange */
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    ASSERT_STATE(fmi3EnterContinuousTimeMode);
    CORE(instance)->st.mode = M_CONT;
    return fmi3OK;
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate, fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged, fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime)
{
    ASSERT_STATE(fmi3UpdateDiscreteStates);
    if (discreteStatesNeedUpdate) *discreteStatesNeedUpdate = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (nominalsOfContinuousStatesChanged) *nominalsOfContinuousStatesChanged = fmi3False;
    if (valuesOfContinuousStatesChanged) *valuesOfContinuousStatesChanged = fmi3False;
    if (nextEventTimeDefined) *nextEventTimeDefined = fmi3False;
    if (nextEventTime) *nextEventTime = 0.0;
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    ASSERT_STATE(fmi3CompletedIntegratorStep);
    if (enterEventMode) *enterEventMode = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    ASSERT_STATE(fmi3SetTime);
    RETURN(core_set_time(CORE(instance), time));
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[], size_t nContinuousStates)
{
    ASSERT_STATE(fmi3SetContinuousStates);
    ASSERT_NOT_NULL(fmi3SetContinuousStates, continuousStates);
    RETURN(core_set_states(CORE(instance), continuousStates, nContinuousStates));
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[], size_t nContinuousStates)
{
    ASSERT_STATE(fmi3GetContinuousStateDerivatives);
    ASSERT_NOT_NULL(fmi3GetContinuousStateDerivatives, derivatives);
    RETURN(core_get_derivatives(CORE(instance), derivatives, nContinuousStates));
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators)
{
    (void)eventIndicators;
    ASSERT_STATE(fmi3GetEventIndicators);
    if (nEventIndicators == 0) return fmi3OK;
    core_logf(CORE(instance), ST_ERROR, "logStatusError", "fmi3GetEventIndicators: this FMU has no event indicators");
    RETURN(ST_ERROR);
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates)
{
    ASSERT_STATE(fmi3GetContinuousStates);
    ASSERT_NOT_NULL(fmi3GetContinuousStates, continuousStates);
    RETURN(core_get_states(CORE(instance), continuousStates, nContinuousStates));
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates)
{
    size_t i;
    ASSERT_STATE(fmi3GetNominalsOfContinuousStates);
    if (nContinuousStates != N_X) {
        core_logf(CORE(instance), ST_ERROR, "logStatusError", "fmi3GetNominalsOfContinuousStates: expected %d states", N_X);
        RETURN(ST_ERROR);
    }
    ASSERT_NOT_NULL(fmi3GetNominalsOfContinuousStates, nominals);
    for (i = 0; i < nContinuousStates; i++) nominals[i] = 1.0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators)
{
    ASSERT_STATE(fmi3GetNumberOfEventIndicators);
    ASSERT_NOT_NULL(fmi3GetNumberOfEventIndicators, nEventIndicators);
    *nEventIndicators = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates)
{
    ASSERT_STATE(fmi3GetNumberOfContinuousStates);
    ASSERT_NOT_NULL(fmi3GetNumberOfContinuousStates, nContinuousStates);
    *nContinuousStates = FMU_IS_ME ? N_X : 0;
    return fmi3OK;
}
