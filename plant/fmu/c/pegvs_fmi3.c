/* FMI 3.0 co-simulation interface of the pegvs plant over the core in pegvs_fmu.c.
 * Every function of fmi3Functions.h is exported (hosts such as fmpy resolve them all);
 * those of Model Exchange, Scheduled Execution and clocks report fmi3Error. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "pegvs_fmu.h"

typedef struct {
  pv_instance* core;
  fmi3InstanceEnvironment env;
  fmi3LogMessageCallback log;
  char name[256];
} fmi3_wrap;

static void fmi3_log(void* env, const char* instance_name, int status, const char* category,
                     const char* message) {
  (void)instance_name;
  fmi3_wrap* w = (fmi3_wrap*)env;
  if (w && w->log) w->log(w->env, (fmi3Status)status, category, message);
}

#define CORE(i) (((fmi3_wrap*)(i))->core)
#define CHECK(i)                   \
  do {                             \
    if (!(i)) return fmi3Error;    \
  } while (0)
#define UNSUPPORTED(i, what)                                                 \
  do {                                                                       \
    if (i) pv_log(CORE(i), fmi3Error, "logError", "%s is not supported", what); \
    return fmi3Error;                                                        \
  } while (0)

const char* fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
  (void)nCategories; (void)categories;
  CHECK(instance);
  pv_set_debug_logging(CORE(instance), loggingOn);
  return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
  (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible;
  (void)loggingOn;
  if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logError",
                             "this FMU supports co-simulation only");
  return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
    fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
    size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
  (void)visible; (void)earlyReturnAllowed; (void)requiredIntermediateVariables;
  (void)nRequiredIntermediateVariables; (void)intermediateUpdate;
  fmi3_wrap* w = calloc(1, sizeof(fmi3_wrap));
  if (!w) return NULL;
  w->env = instanceEnvironment;
  w->log = logMessage;
  snprintf(w->name, sizeof(w->name), "%s", instanceName ? instanceName : "pegvs");
  if (eventModeUsed) {
    fmi3_log(w, w->name, fmi3Error, "logError", "event mode is not supported");
  } else if (!resourcePath || !resourcePath[0]) {
    fmi3_log(w, w->name, fmi3Error, "logError", "no resource path given");
  } else {
    w->core = pv_new(w->name, resourcePath, 1, fmi3_log, w);
    if (w->core) {
      pv_set_debug_logging(w->core, loggingOn);
      if (instantiationToken && strcmp(instantiationToken, pv_guid(w->core)) != 0) {
        fmi3_log(w, w->name, fmi3Error, "logError",
                 "instantiation token does not match the resources of this FMU");
        pv_free(w->core);
        w->core = NULL;
      }
    }
  }
  if (!w->core) {
    free(w);
    return NULL;
  }
  return w;
}

fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
  (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible;
  (void)loggingOn; (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
  if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logError",
                             "this FMU supports co-simulation only");
  return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
  if (!instance) return;
  pv_free(CORE(instance));
  free(instance);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
  (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
  CHECK(instance);
  return (fmi3Status)pv_enter_initialization(CORE(instance), startTime);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
  CHECK(instance);
  return (fmi3Status)pv_exit_initialization(CORE(instance));
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) { UNSUPPORTED(instance, "event mode"); }

fmi3Status fmi3Terminate(fmi3Instance instance) {
  CHECK(instance);
  return (fmi3Status)pv_terminate(CORE(instance));
}

fmi3Status fmi3Reset(fmi3Instance instance) {
  CHECK(instance);
  return (fmi3Status)pv_reset(CORE(instance));
}

/* ---------------------------------------------------------------- getters / setters */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues) {
  CHECK(instance);
  if (nValues < nValueReferences) return fmi3Error;
  for (size_t i = 0; i < nValueReferences; i++) {
    int s = pv_get_real(CORE(instance), valueReferences[i], &values[i]);
    if (s) return (fmi3Status)s;
  }
  return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues) {
  CHECK(instance);
  if (nValues < nValueReferences) return fmi3Error;
  for (size_t i = 0; i < nValueReferences; i++) {
    int s = pv_set_real(CORE(instance), valueReferences[i], values[i]);
    if (s) return (fmi3Status)s;
  }
  return fmi3OK;
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Int32 values[], size_t nValues) {
  CHECK(instance);
  if (nValues < nValueReferences) return fmi3Error;
  for (size_t i = 0; i < nValueReferences; i++) {
    if (valueReferences[i] != PV_VR_SEED && valueReferences[i] != PV_VR_EXPOSE) {
      pv_log(CORE(instance), fmi3Error, "logError", "no Int32 variable with value reference %u",
             valueReferences[i]);
      return fmi3Error;
    }
    int64_t v;
    int s = pv_get_int(CORE(instance), valueReferences[i], &v);
    if (s) return (fmi3Status)s;
    values[i] = (fmi3Int32)v;
  }
  return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Int32 values[], size_t nValues) {
  CHECK(instance);
  if (nValues < nValueReferences) return fmi3Error;
  for (size_t i = 0; i < nValueReferences; i++) {
    int s = pv_set_int(CORE(instance), valueReferences[i], values[i]);
    if (s) return (fmi3Status)s;
  }
  return fmi3OK;
}

fmi3Status fmi3GetInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Int64 values[], size_t nValues) {
  CHECK(instance);
  if (nValues < nValueReferences) return fmi3Error;
  for (size_t i = 0; i < nValueReferences; i++) {
    if (valueReferences[i] != PV_VR_STEPS) {
      pv_log(CORE(instance), fmi3Error, "logError", "no Int64 variable with value reference %u",
             valueReferences[i]);
      return fmi3Error;
    }
    int64_t v;
    int s = pv_get_int(CORE(instance), valueReferences[i], &v);
    if (s) return (fmi3Status)s;
    values[i] = v;
  }
  return fmi3OK;
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Boolean values[], size_t nValues) {
  CHECK(instance);
  if (nValues < nValueReferences) return fmi3Error;
  for (size_t i = 0; i < nValueReferences; i++) {
    int v;
    int s = pv_get_bool(CORE(instance), valueReferences[i], &v);
    if (s) return (fmi3Status)s;
    values[i] = v ? fmi3True : fmi3False;
  }
  return fmi3OK;
}

fmi3Status fmi3GetUInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3UInt8 values[], size_t nValues) {
  CHECK(instance);
  size_t at = 0;
  for (size_t i = 0; i < nValueReferences; i++) {
    const uint8_t* bytes;
    size_t n;
    if (pv_vr_is_binary(valueReferences[i])) {
      pv_log(CORE(instance), fmi3Error, "logError", "no UInt8 variable with value reference %u",
             valueReferences[i]);
      return fmi3Error;
    }
    int s = pv_get_crop(CORE(instance), valueReferences[i], &bytes, &n);
    if (s) return (fmi3Status)s;
    if (at + n > nValues) {
      pv_log(CORE(instance), fmi3Error, "logError", "fmi3GetUInt8: %zu values do not hold the crops",
             nValues);
      return fmi3Error;
    }
    memcpy(values + at, bytes, n);
    at += n;
  }
  return fmi3OK;
}

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, size_t valueSizes[], fmi3Binary values[],
                         size_t nValues) {
  CHECK(instance);
  if (nValues < nValueReferences) return fmi3Error;
  for (size_t i = 0; i < nValueReferences; i++) {
    const uint8_t* bytes;
    size_t n;
    if (!pv_vr_is_binary(valueReferences[i])) {
      pv_log(CORE(instance), fmi3Error, "logError", "no Binary variable with value reference %u",
             valueReferences[i]);
      return fmi3Error;
    }
    int s = pv_get_crop(CORE(instance), valueReferences[i], &bytes, &n);
    if (s) return (fmi3Status)s;
    values[i] = bytes; /* valid until the next call that changes the state */
    valueSizes[i] = n;
  }
  return fmi3OK;
}

#define NO_GET(T, NAME)                                                                        \
  fmi3Status fmi3Get##NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[],  \
                           size_t nValueReferences, T values[], size_t nValues) {              \
    (void)values; (void)nValues;                                                               \
    CHECK(instance);                                                                           \
    if (nValueReferences == 0) return fmi3OK;                                                  \
    pv_log(CORE(instance), fmi3Error, "logError", "no " #NAME " variable with value reference %u", \
           valueReferences[0]);                                                                \
    return fmi3Error;                                                                          \
  }
#define NO_SET(T, NAME)                                                                        \
  fmi3Status fmi3Set##NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[],  \
                           size_t nValueReferences, const T values[], size_t nValues) {        \
    (void)values; (void)nValues;                                                               \
    CHECK(instance);                                                                           \
    if (nValueReferences == 0) return fmi3OK;                                                  \
    pv_log(CORE(instance), fmi3Error, "logError",                                              \
           "no settable " #NAME " variable with value reference %u", valueReferences[0]);      \
    return fmi3Error;                                                                          \
  }

NO_GET(fmi3Float32, Float32)
NO_GET(fmi3Int8, Int8)
NO_GET(fmi3Int16, Int16)
NO_GET(fmi3UInt16, UInt16)
NO_GET(fmi3UInt32, UInt32)
NO_GET(fmi3UInt64, UInt64)
NO_GET(fmi3String, String)
NO_SET(fmi3Float32, Float32)
NO_SET(fmi3Int8, Int8)
NO_SET(fmi3UInt8, UInt8)
NO_SET(fmi3Int16, Int16)
NO_SET(fmi3UInt16, UInt16)
NO_SET(fmi3UInt32, UInt32)
NO_SET(fmi3Int64, Int64)
NO_SET(fmi3UInt64, UInt64)
NO_SET(fmi3Boolean, Boolean)
NO_SET(fmi3String, String)

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
  (void)valueReferences; (void)valueSizes; (void)values; (void)nValues;
  CHECK(instance);
  if (nValueReferences == 0) return fmi3OK;
  UNSUPPORTED(instance, "setting a Binary variable");
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Clock values[]) {
  (void)valueReferences; (void)nValueReferences; (void)values;
  UNSUPPORTED(instance, "clocks");
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Clock values[]) {
  (void)valueReferences; (void)nValueReferences; (void)values;
  UNSUPPORTED(instance, "clocks");
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance,
                                               fmi3ValueReference valueReference,
                                               size_t* nDependencies) {
  (void)valueReference; (void)nDependencies;
  UNSUPPORTED(instance, "variable dependency queries");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
  (void)dependent; (void)elementIndicesOfDependent; (void)independents;
  (void)elementIndicesOfIndependents; (void)dependencyKinds; (void)nDependencies;
  UNSUPPORTED(instance, "variable dependency queries");
}

/* ---------------------------------------------------------------- FMU state */

typedef struct {
  size_t size;
  uint8_t bytes[];
} fmi3_state;

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState* FMUState) {
  CHECK(instance);
  if (!FMUState) return fmi3Error;
  size_t n = pv_state_size(CORE(instance));
  fmi3_state* s = (fmi3_state*)*FMUState;
  if (!s || s->size != n) {
    free(s);
    s = malloc(sizeof(fmi3_state) + n);
    if (!s) return fmi3Error;
    s->size = n;
  }
  *FMUState = s;
  return (fmi3Status)pv_state_get(CORE(instance), s->bytes, n);
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
  CHECK(instance);
  fmi3_state* s = (fmi3_state*)FMUState;
  if (!s) return fmi3Error;
  return (fmi3Status)pv_state_set(CORE(instance), s->bytes, s->size);
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState* FMUState) {
  (void)instance;
  if (FMUState) {
    free(*FMUState);
    *FMUState = NULL;
  }
  return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t* size) {
  CHECK(instance);
  fmi3_state* s = (fmi3_state*)FMUState;
  if (!s || !size) return fmi3Error;
  *size = s->size;
  return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                 fmi3Byte serializedState[], size_t size) {
  CHECK(instance);
  fmi3_state* s = (fmi3_state*)FMUState;
  if (!s || size < s->size) return fmi3Error;
  memcpy(serializedState, s->bytes, s->size);
  return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState* FMUState) {
  CHECK(instance);
  if (!FMUState || !serializedState) return fmi3Error;
  /* the size follows from the header (an open exposure makes it larger): checked there */
  if (pv_state_check(CORE(instance), (const uint8_t*)serializedState, size) != PV_OK) {
    return fmi3Error;
  }
  fmi3_state* s = malloc(sizeof(fmi3_state) + size);
  if (!s) return fmi3Error;
  s->size = size;
  memcpy(s->bytes, serializedState, size);
  free(*FMUState);
  *FMUState = s;
  return fmi3OK;
}

/* ---------------------------------------------------------------- derivatives, clocks */

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[],
                                        size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                        fmi3Float64 sensitivity[], size_t nSensitivity) {
  (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
  (void)sensitivity; (void)nSensitivity;
  UNSUPPORTED(instance, "directional derivatives");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[],
                                    size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sensitivity[], size_t nSensitivity) {
  (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
  (void)sensitivity; (void)nSensitivity;
  UNSUPPORTED(instance, "adjoint derivatives");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
  UNSUPPORTED(instance, "configuration mode");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
  UNSUPPORTED(instance, "configuration mode");
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
  (void)valueReferences; (void)nValueReferences; (void)intervals; (void)qualifiers;
  UNSUPPORTED(instance, "clocks");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance,
                                   const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[],
                                   fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]) {
  (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
  (void)qualifiers;
  UNSUPPORTED(instance, "clocks");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[]) {
  (void)valueReferences; (void)nValueReferences; (void)shifts;
  UNSUPPORTED(instance, "clocks");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[],
                                fmi3UInt64 resolutions[]) {
  (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
  UNSUPPORTED(instance, "clocks");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[]) {
  (void)valueReferences; (void)nValueReferences; (void)intervals;
  UNSUPPORTED(instance, "clocks");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance,
                                   const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
  (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
  UNSUPPORTED(instance, "clocks");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[]) {
  (void)valueReferences; (void)nValueReferences; (void)shifts;
  UNSUPPORTED(instance, "clocks");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[]) {
  (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
  UNSUPPORTED(instance, "clocks");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
  UNSUPPORTED(instance, "event mode");
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean* discreteStatesNeedUpdate,
                                    fmi3Boolean* terminateSimulation,
                                    fmi3Boolean* nominalsOfContinuousStatesChanged,
                                    fmi3Boolean* valuesOfContinuousStatesChanged,
                                    fmi3Boolean* nextEventTimeDefined,
                                    fmi3Float64* nextEventTime) {
  (void)discreteStatesNeedUpdate; (void)terminateSimulation;
  (void)nominalsOfContinuousStatesChanged; (void)valuesOfContinuousStatesChanged;
  (void)nextEventTimeDefined; (void)nextEventTime;
  UNSUPPORTED(instance, "event mode");
}

/* ---------------------------------------------------------------- Model Exchange */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
  UNSUPPORTED(instance, "model exchange");
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance,
                                       fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean* enterEventMode,
                                       fmi3Boolean* terminateSimulation) {
  (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
  UNSUPPORTED(instance, "model exchange");
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
  (void)time;
  UNSUPPORTED(instance, "model exchange");
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
  (void)continuousStates; (void)nContinuousStates;
  UNSUPPORTED(instance, "model exchange");
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
  (void)derivatives; (void)nContinuousStates;
  UNSUPPORTED(instance, "model exchange");
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[],
                                  size_t nEventIndicators) {
  (void)eventIndicators; (void)nEventIndicators;
  UNSUPPORTED(instance, "model exchange");
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
  (void)continuousStates; (void)nContinuousStates;
  UNSUPPORTED(instance, "model exchange");
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
  (void)nominals; (void)nContinuousStates;
  UNSUPPORTED(instance, "model exchange");
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t* nEventIndicators) {
  CHECK(instance);
  if (nEventIndicators) *nEventIndicators = 0;
  return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t* nContinuousStates) {
  CHECK(instance);
  if (nContinuousStates) *nContinuousStates = 0;
  return fmi3OK;
}

/* ---------------------------------------------------------------- Co-Simulation */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
  CHECK(instance);
  return fmi3OK; /* without event mode, exitInitializationMode already enters step mode */
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[],
                                    fmi3Float64 values[], size_t nValues) {
  (void)valueReferences; (void)nValueReferences; (void)orders; (void)values; (void)nValues;
  UNSUPPORTED(instance, "output derivatives");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean* eventHandlingNeeded, fmi3Boolean* terminateSimulation,
                      fmi3Boolean* earlyReturn, fmi3Float64* lastSuccessfulTime) {
  (void)noSetFMUStatePriorToCurrentPoint;
  CHECK(instance);
  int s = pv_do_step(CORE(instance), currentCommunicationPoint, communicationStepSize);
  if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
  if (terminateSimulation) *terminateSimulation = fmi3False;
  if (earlyReturn) *earlyReturn = fmi3False;
  if (lastSuccessfulTime) *lastSuccessfulTime = pv_master_time(CORE(instance));
  return (fmi3Status)s;
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
  (void)clockReference; (void)activationTime;
  UNSUPPORTED(instance, "scheduled execution");
}
