/* FMI 2.0 co-simulation interface of the pegvs plant over the core in pegvs_fmu.c. */
#include <ctype.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "pegvs_fmu.h"

typedef struct {
  pv_instance* core;
  fmi2CallbackFunctions cb;
  char name[256];
} fmi2_wrap;

/* Our messages are plain text, but FMI 2.0 loggers take a printf format: no '%' may pass. */
static void fmi2_log(void* env, const char* instance_name, int status, const char* category,
                     const char* message) {
  fmi2_wrap* w = (fmi2_wrap*)env;
  if (!w || !w->cb.logger) return;
  char safe[2048];
  size_t i = 0;
  for (const char* p = message; *p && i + 1 < sizeof(safe); p++) safe[i++] = *p == '%' ? '#' : *p;
  safe[i] = 0;
  w->cb.logger(w->cb.componentEnvironment, instance_name, (fmi2Status)status, category, safe);
}

/* Decode an FMI 2.0 resource location: file:/p, file:///p, file://localhost/p, %-escapes. */
static int uri_to_path(const char* uri, char* out, size_t nout) {
  const char* p = uri;
  if (strncmp(p, "file:", 5) != 0) return 0;
  p += 5;
  if (strncmp(p, "//", 2) == 0) {
    p += 2;
    if (strncmp(p, "localhost/", 10) == 0) p += 9;
    else if (*p != '/') return 0; /* a remote host */
  }
  if (*p != '/') return 0;
  size_t n = 0;
  while (*p && n + 1 < nout) {
    if (p[0] == '%' && isxdigit((unsigned char)p[1]) && isxdigit((unsigned char)p[2])) {
      char hex[3] = {p[1], p[2], 0};
      out[n++] = (char)strtol(hex, NULL, 16);
      p += 3;
    } else {
      out[n++] = *p++;
    }
  }
  out[n] = 0;
  return *p == 0;
}

#define CORE(c) (((fmi2_wrap*)(c))->core)
#define CHECK(c)                     \
  do {                               \
    if (!(c)) return fmi2Error;      \
  } while (0)

const char* fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char* fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
  (void)nCategories;
  (void)categories;
  CHECK(c);
  pv_set_debug_logging(CORE(c), loggingOn);
  return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions* functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
  (void)visible;
  if (!functions) return NULL;
  fmi2_wrap* w = calloc(1, sizeof(fmi2_wrap));
  if (!w) return NULL;
  w->cb = *functions;
  snprintf(w->name, sizeof(w->name), "%s", instanceName ? instanceName : "pegvs");
  char path[4096];
  if (fmuType != fmi2CoSimulation) {
    fmi2_log(w, w->name, fmi2Error, "logError", "this FMU supports co-simulation only");
  } else if (!fmuResourceLocation || !uri_to_path(fmuResourceLocation, path, sizeof(path))) {
    fmi2_log(w, w->name, fmi2Error, "logError", "resource location is not a local file: URI");
  } else {
    w->core = pv_new(w->name, path, 0, fmi2_log, w);
    if (w->core) {
      pv_set_debug_logging(w->core, loggingOn);
      if (fmuGUID && strcmp(fmuGUID, pv_guid(w->core)) != 0) {
        fmi2_log(w, w->name, fmi2Error, "logError",
                 "GUID does not match the resources of this FMU");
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

void fmi2FreeInstance(fmi2Component c) {
  if (!c) return;
  pv_free(CORE(c));
  free(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined,
                               fmi2Real stopTime) {
  (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
  CHECK(c);
  return (fmi2Status)pv_enter_initialization(CORE(c), startTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
  CHECK(c);
  return fmi2OK; /* the start time came with fmi2SetupExperiment */
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
  CHECK(c);
  return (fmi2Status)pv_exit_initialization(CORE(c));
}

fmi2Status fmi2Terminate(fmi2Component c) {
  CHECK(c);
  return (fmi2Status)pv_terminate(CORE(c));
}

fmi2Status fmi2Reset(fmi2Component c) {
  CHECK(c);
  return (fmi2Status)pv_reset(CORE(c));
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
  CHECK(c);
  for (size_t i = 0; i < nvr; i++) {
    int s = pv_get_real(CORE(c), vr[i], &value[i]);
    if (s != 0) return (fmi2Status)s;
  }
  return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
  CHECK(c);
  for (size_t i = 0; i < nvr; i++) {
    int64_t v;
    int s = pv_get_int(CORE(c), vr[i], &v);
    if (s != 0) return (fmi2Status)s;
    value[i] = (fmi2Integer)v;
  }
  return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
  CHECK(c);
  for (size_t i = 0; i < nvr; i++) {
    int v;
    int s = pv_get_bool(CORE(c), vr[i], &v);
    if (s != 0) return (fmi2Status)s;
    value[i] = v ? fmi2True : fmi2False;
  }
  return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
  (void)value;
  CHECK(c);
  if (nvr == 0) return fmi2OK;
  pv_log(CORE(c), fmi2Error, "logError", "no String variable with value reference %u", vr[0]);
  return fmi2Error;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
  CHECK(c);
  for (size_t i = 0; i < nvr; i++) {
    int s = pv_set_real(CORE(c), vr[i], value[i]);
    if (s != 0) return (fmi2Status)s;
  }
  return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
  CHECK(c);
  for (size_t i = 0; i < nvr; i++) {
    int s = pv_set_int(CORE(c), vr[i], value[i]);
    if (s != 0) return (fmi2Status)s;
  }
  return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
  (void)value;
  CHECK(c);
  if (nvr == 0) return fmi2OK;
  pv_log(CORE(c), fmi2Error, "logError", "no settable Boolean variable with value reference %u",
         vr[0]);
  return fmi2Error;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
  (void)value;
  CHECK(c);
  if (nvr == 0) return fmi2OK;
  pv_log(CORE(c), fmi2Error, "logError", "no String variable with value reference %u", vr[0]);
  return fmi2Error;
}

/* FMU state: a malloc'd copy of the core's self-contained state bytes, size first. */
typedef struct {
  size_t size;
  uint8_t bytes[];
} fmi2_state;

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate* FMUstate) {
  CHECK(c);
  if (!FMUstate) return fmi2Error;
  size_t n = pv_state_size(CORE(c));
  fmi2_state* s = (fmi2_state*)*FMUstate;
  if (!s || s->size != n) {
    free(s);
    s = malloc(sizeof(fmi2_state) + n);
    if (!s) return fmi2Error;
    s->size = n;
  }
  *FMUstate = s;
  return (fmi2Status)pv_state_get(CORE(c), s->bytes, n);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
  CHECK(c);
  fmi2_state* s = (fmi2_state*)FMUstate;
  if (!s) return fmi2Error;
  return (fmi2Status)pv_state_set(CORE(c), s->bytes, s->size);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate* FMUstate) {
  (void)c;
  if (FMUstate) {
    free(*FMUstate);
    *FMUstate = NULL;
  }
  return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t* size) {
  CHECK(c);
  fmi2_state* s = (fmi2_state*)FMUstate;
  if (!s || !size) return fmi2Error;
  *size = s->size;
  return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
  CHECK(c);
  fmi2_state* s = (fmi2_state*)FMUstate;
  if (!s || size < s->size) return fmi2Error;
  memcpy(serializedState, s->bytes, s->size);
  return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate* FMUstate) {
  CHECK(c);
  if (!FMUstate || !serializedState) return fmi2Error;
  /* the size follows from the header (an open exposure makes it larger): checked there */
  if (pv_state_check(CORE(c), (const uint8_t*)serializedState, size) != PV_OK) return fmi2Error;
  fmi2_state* s = malloc(sizeof(fmi2_state) + size);
  if (!s) return fmi2Error;
  s->size = size;
  memcpy(s->bytes, serializedState, size);
  free(*FMUstate);
  *FMUstate = s;
  return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
  (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown;
  (void)dvUnknown;
  CHECK(c);
  pv_log(CORE(c), fmi2Error, "logError", "directional derivatives are not provided");
  return fmi2Error;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
  (void)vr; (void)nvr; (void)order; (void)value;
  CHECK(c);
  pv_log(CORE(c), fmi2Error, "logError", "input derivatives are not supported");
  return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[], fmi2Real value[]) {
  (void)vr; (void)nvr; (void)order; (void)value;
  CHECK(c);
  pv_log(CORE(c), fmi2Error, "logError", "output derivatives are not provided");
  return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
  (void)noSetFMUStatePriorToCurrentPoint;
  CHECK(c);
  return (fmi2Status)pv_do_step(CORE(c), currentCommunicationPoint, communicationStepSize);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
  CHECK(c);
  return fmi2OK; /* doStep is synchronous: nothing to cancel */
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status* value) {
  (void)s; (void)value;
  CHECK(c);
  return fmi2Discard; /* only meaningful for asynchronous doStep */
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real* value) {
  CHECK(c);
  if (s == fmi2LastSuccessfulTime && value) {
    *value = pv_master_time(CORE(c));
    return fmi2OK;
  }
  return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer* value) {
  (void)s; (void)value;
  CHECK(c);
  return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean* value) {
  (void)s; (void)value;
  CHECK(c);
  return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String* value) {
  (void)s; (void)value;
  CHECK(c);
  return fmi2Discard;
}
