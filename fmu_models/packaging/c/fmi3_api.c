/* anchortools FMI 3.0 layer (Co-Simulation or Model Exchange, chosen by FMU_IS_ME) over fmu_core.
 * Written for anchortools. Every fmi3 function of the standard is defined (importers such as FMPy
 * resolve all of them); those the FMU does not support log the reason and return fmi3Error, or
 * fmi3OK when asked for zero variables of an unused type. */
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "fmu_core.h"

typedef struct {
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
} Api3;

#define ALL_MODES (M_INSTANTIATED | M_INIT | M_STEP | M_EVENT | M_CONT | M_TERMINATED | M_ERROR)
#define CORE(inst) ((Core *)(inst))
#define REQUIRE(fname, allowed)                                      \
    do {                                                             \
        if (!instance) return fmi3Error;                             \
        if (!core_check_mode(CORE(instance), fname, allowed)) return fmi3Error; \
    } while (0)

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
    if (!instance) return fmi3Error;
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
    REQUIRE("fmi3EnterInitializationMode", M_INSTANTIATED);
    if (stopTimeDefined && !(stopTime >= startTime)) {
        core_logf(CORE(instance), ST_ERROR, "logStatusError", "stopTime %g is before startTime %g", stopTime, startTime);
        return fmi3Error;
    }
    return (fmi3Status)core_enter_init(CORE(instance), startTime);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    REQUIRE("fmi3ExitInitializationMode", M_INIT);
    return (fmi3Status)core_exit_init(CORE(instance));
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    REQUIRE("fmi3EnterEventMode", FMU_IS_ME ? (M_CONT | M_EVENT) : 0);
    CORE(instance)->st.mode = M_EVENT;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    REQUIRE("fmi3Terminate", M_INIT | M_STEP | M_EVENT | M_CONT | M_ERROR);
    CORE(instance)->st.mode = M_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    REQUIRE("fmi3Reset", ALL_MODES);
    core_reset(CORE(instance));
    return fmi3OK;
}

/* ------------------------------------------------------------------ variables */
fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues)
{
    REQUIRE("fmi3GetFloat64", ALL_MODES & ~M_ERROR);
    if (nValues != nValueReferences) {
        core_logf(CORE(instance), ST_ERROR, "logStatusError", "fmi3GetFloat64: nValues != nValueReferences (all variables are scalars)");
        return fmi3Error;
    }
    return (fmi3Status)core_get(CORE(instance), valueReferences, nValueReferences, values);
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Float64 values[], size_t nValues)
{
    REQUIRE("fmi3SetFloat64", M_INSTANTIATED | M_INIT | M_STEP | M_EVENT | M_CONT);
    if (nValues != nValueReferences) {
        core_logf(CORE(instance), ST_ERROR, "logStatusError", "fmi3SetFloat64: nValues != nValueReferences (all variables are scalars)");
        return fmi3Error;
    }
    return (fmi3Status)core_set(CORE(instance), valueReferences, nValueReferences, values);
}

/* Variables of every other type: this FMU has none. */
static fmi3Status no_such_type(fmi3Instance instance, const char *fname, size_t nvr)
{
    if (!instance) return fmi3Error;
    if (nvr == 0) return fmi3OK;
    core_logf(CORE(instance), ST_ERROR, "logStatusError", "%s: this FMU has no variables of that type", fname);
    return fmi3Error;
}

#define NO_GET(T, CT)                                                                                             \
    fmi3Status fmi3Get##T(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, \
                          CT values[], size_t nValues)                                                            \
    {                                                                                                             \
        (void)valueReferences;                                                                                    \
        (void)values;                                                                                             \
        (void)nValues;                                                                                            \
        return no_such_type(instance, "fmi3Get" #T, nValueReferences);                                          \
    }
#define NO_SET(T, CT)                                                                                             \
    fmi3Status fmi3Set##T(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, \
                          const CT values[], size_t nValues)                                                      \
    {                                                                                                             \
        (void)valueReferences;                                                                                    \
        (void)values;                                                                                             \
        (void)nValues;                                                                                            \
        return no_such_type(instance, "fmi3Set" #T, nValueReferences);                                          \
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
    return no_such_type(instance, "fmi3GetBinary", nValueReferences);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues)
{
    (void)valueReferences;
    (void)valueSizes;
    (void)values;
    (void)nValues;
    return no_such_type(instance, "fmi3SetBinary", nValueReferences);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Clock values[])
{
    (void)valueReferences;
    (void)values;
    return no_such_type(instance, "fmi3GetClock", nValueReferences);
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Clock values[])
{
    (void)valueReferences;
    (void)values;
    return no_such_type(instance, "fmi3SetClock", nValueReferences);
}

/* ------------------------------------------------------------------ unsupported capabilities */
static fmi3Status unsupported(fmi3Instance instance, const char *fname)
{
    if (instance) core_logf(CORE(instance), ST_ERROR, "logStatusError", "%s is not supported by this FMU", fname);
    return fmi3Error;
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
    return no_such_type(instance, "fmi3GetIntervalDecimal", nValueReferences);
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                   fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[])
{
    (void)valueReferences;
    (void)counters;
    (void)resolutions;
    (void)qualifiers;
    return no_such_type(instance, "fmi3GetIntervalFraction", nValueReferences);
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                               fmi3Float64 shifts[])
{
    (void)valueReferences;
    (void)shifts;
    return no_such_type(instance, "fmi3GetShiftDecimal", nValueReferences);
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                fmi3UInt64 counters[], fmi3UInt64 resolutions[])
{
    (void)valueReferences;
    (void)counters;
    (void)resolutions;
    return no_such_type(instance, "fmi3GetShiftFraction", nValueReferences);
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                  const fmi3Float64 intervals[])
{
    (void)valueReferences;
    (void)intervals;
    return no_such_type(instance, "fmi3SetIntervalDecimal", nValueReferences);
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                   const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
{
    (void)valueReferences;
    (void)counters;
    (void)resolutions;
    return no_such_type(instance, "fmi3SetIntervalFraction", nValueReferences);
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                               const fmi3Float64 shifts[])
{
    (void)valueReferences;
    (void)shifts;
    return no_such_type(instance, "fmi3SetShiftDecimal", nValueReferences);
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
{
    (void)valueReferences;
    (void)counters;
    (void)resolutions;
    return no_such_type(instance, "fmi3SetShiftFraction", nValueReferences);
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
    REQUIRE("fmi3GetFMUState", ALL_MODES & ~M_ERROR);
    if (!FMUState) return fmi3Error;
    s = (CoreState *)*FMUState;
    if (!s) {
        s = (CoreState *)malloc(sizeof(CoreState));
        if (!s) {
            core_logf(CORE(instance), ST_ERROR, "logStatusError", "fmi3GetFMUState: out of memory");
            return fmi3Error;
        }
    }
    memcpy(s, &CORE(instance)->st, sizeof *s);
    *FMUState = (fmi3FMUState)s;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    REQUIRE("fmi3SetFMUState", ALL_MODES & ~M_ERROR);
    if (!FMUState) {
        core_logf(CORE(instance), ST_ERROR, "logStatusError", "fmi3SetFMUState: NULL state");
        return fmi3Error;
    }
    memcpy(&CORE(instance)->st, FMUState, sizeof(CoreState));
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    if (!instance) return fmi3Error;
    if (FMUState && *FMUState) {
        free(*FMUState);
        *FMUState = NULL;
    }
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size)
{
    (void)FMUState;
    if (!instance || !size) return fmi3Error;
    *size = core_serialized_size();
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size)
{
    if (!instance) return fmi3Error;
    if (!FMUState || size != core_serialized_size()) {
        core_logf(CORE(instance), ST_ERROR, "logStatusError", "fmi3SerializeFMUState: NULL state or wrong buffer size %lu",
                  (unsigned long)size);
        return fmi3Error;
    }
    core_serialize((const CoreState *)FMUState, serializedState);
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size, fmi3FMUState *FMUState)
{
    CoreState tmp, *s;
    if (!instance || !FMUState) return fmi3Error;
    if (core_deserialize(CORE(instance), serializedState, size, &tmp) != ST_OK) return fmi3Error;
    s = (CoreState *)(*FMUState ? *FMUState : malloc(sizeof(CoreState)));
    if (!s) return fmi3Error;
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
    REQUIRE("fmi3DoStep", FMU_IS_ME ? 0 : M_STEP);
    st = core_do_step(CORE(instance), currentCommunicationPoint, communicationStepSize, &last);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (terminateSimulation) *terminateSimulation = st == ST_DISCARD ? fmi3True : fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = last;
    return (fmi3Status)st;
}

/* ------------------------------------------------------------------ Model Exchange */
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    REQUIRE("fmi3EnterContinuousTimeMode", FMU_IS_ME ? M_EVENT : 0);
    CORE(instance)->st.mode = M_CONT;
    return fmi3OK;
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate, fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged, fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime)
{
    REQUIRE("fmi3UpdateDiscreteStates", FMU_IS_ME ? M_EVENT : 0);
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
    REQUIRE("fmi3CompletedIntegratorStep", FMU_IS_ME ? M_CONT : 0);
    if (enterEventMode) *enterEventMode = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    REQUIRE("fmi3SetTime", FMU_IS_ME ? (M_EVENT | M_CONT) : 0);
    return (fmi3Status)core_set_time(CORE(instance), time);
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[], size_t nContinuousStates)
{
    REQUIRE("fmi3SetContinuousStates", FMU_IS_ME ? (M_EVENT | M_CONT) : 0);
    return (fmi3Status)core_set_states(CORE(instance), continuousStates, nContinuousStates);
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[], size_t nContinuousStates)
{
    REQUIRE("fmi3GetContinuousStateDerivatives", FMU_IS_ME ? (M_INIT | M_EVENT | M_CONT | M_TERMINATED) : 0);
    return (fmi3Status)core_get_derivatives(CORE(instance), derivatives, nContinuousStates);
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators)
{
    (void)eventIndicators;
    if (!instance) return fmi3Error;
    if (nEventIndicators == 0) return fmi3OK;
    core_logf(CORE(instance), ST_ERROR, "logStatusError", "fmi3GetEventIndicators: this FMU has no event indicators");
    return fmi3Error;
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates)
{
    REQUIRE("fmi3GetContinuousStates", FMU_IS_ME ? (M_INIT | M_EVENT | M_CONT | M_TERMINATED) : 0);
    return (fmi3Status)core_get_states(CORE(instance), continuousStates, nContinuousStates);
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates)
{
    size_t i;
    REQUIRE("fmi3GetNominalsOfContinuousStates", FMU_IS_ME ? ALL_MODES & ~M_ERROR : 0);
    if (nContinuousStates != N_X) {
        core_logf(CORE(instance), ST_ERROR, "logStatusError", "fmi3GetNominalsOfContinuousStates: expected %d states", N_X);
        return fmi3Error;
    }
    for (i = 0; i < nContinuousStates; i++) nominals[i] = 1.0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators)
{
    if (!instance || !nEventIndicators) return fmi3Error;
    *nEventIndicators = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates)
{
    if (!instance || !nContinuousStates) return fmi3Error;
    *nContinuousStates = FMU_IS_ME ? N_X : 0;
    return fmi3OK;
}
