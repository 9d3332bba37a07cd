/* pegvs plant core: the MuJoCo insertion cell behind the FMI 2.0 and 3.0 wrappers.
 *
 * The core knows nothing of FMI.  It loads resources/model.xml (the MJCF the
 * Python plant uses) and resources/pegvs.cfg (names, ranges, the variation
 * write program, camera crop homographies), applies the per-insertion
 * variation as model-field writes, steps MuJoCo, answers value references and
 * renders camera crops.  Every call that enters MuJoCo is guarded: a MuJoCo
 * error is turned into PV_ERROR with a logged message instead of ending the
 * host process.
 *
 * Step-size rule: the physics advances in whole MuJoCo steps.  After a
 * communication step ending at master time t, the number of MuJoCo steps done
 * since the start is round((t - t_start) / timestep); the physics therefore
 * never lags or leads the master by more than half a timestep, and the
 * remainder is carried to the next communication step instead of being lost.
 */
#ifndef PEGVS_FMU_H
#define PEGVS_FMU_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

enum { PV_OK = 0, PV_WARNING = 1, PV_DISCARD = 2, PV_ERROR = 3, PV_FATAL = 4 };

/* Value references (fixed; the model description is generated with the same numbers). */
enum {
  PV_VR_TIME = 0,              /* the master's time (FMI 3.0's independent variable) */
  PV_VR_TARGET_X = 1, PV_VR_TARGET_Y = 2, PV_VR_TARGET_Z = 3,
  PV_VR_START_X = 4, PV_VR_START_Y = 5, PV_VR_START_Z = 6,
  PV_VR_TCP_X = 11, PV_VR_TCP_Y = 12, PV_VR_TCP_Z = 13,
  PV_VR_FORCE = 14, PV_VR_DEPTH = 15, PV_VR_INSERTED = 16,
  PV_VR_TRUE_HOLE_X = 17, PV_VR_TRUE_HOLE_Y = 18, PV_VR_TRUE_HOLE_Z = 19,
  PV_VR_SIM_TIME = 20, PV_VR_STEPS = 21,
  PV_VR_EXPOSE = 22,           /* input: each increment starts an exposure (FMI 3.0 cameras) */
  PV_VR_CAPTURE_TIME = 23,     /* output: mid-exposure time of the last finished exposure */
  PV_VR_SEED = 100,
  PV_VR_VARIATION0 = 101,      /* 101 .. 101 + nvariation - 1 */
  PV_VR_CROP0 = 1000,          /* UInt8 array [r, r, 3] of camera j at 1000 + j (FMI 3.0) */
  PV_VR_CROP_BINARY0 = 2000,   /* same bytes as one Binary value at 2000 + j (FMI 3.0) */
  PV_VR_COVERED0 = 3000,       /* Float64: the share of camera j's crop an occluder covers at
                                  the capture its crop shows, at 3000 + j (FMI 3.0) */
  /* The turning eye-in-hand export only (vsplant export-fmu --eye-in-hand; pegvs.cfg's
   * "hinges" and "eye"): the TCP's three hinges tcp_jrx, tcp_jry, tcp_jrz after its slides,
   * wRtcp = Rx(rx) Ry(ry) Rz(rz) (intrinsic x-y-z, radians: plant/sim/eye_plant.py), and
   * the eye-in-hand camera.  An FMU without them answers these references with an error. */
  PV_VR_ROT_TARGET_X = 5000, PV_VR_ROT_TARGET_Y = 5001, PV_VR_ROT_TARGET_Z = 5002, /* inputs */
  /* parameters: the hinges' angles at rest at the start time; the targets follow them */
  PV_VR_START_RX = 5003, PV_VR_START_RY = 5004, PV_VR_START_RZ = 5005,
  PV_VR_TCP_RX = 5010, PV_VR_TCP_RY = 5011, PV_VR_TCP_RZ = 5012, /* measured hinge angles */
  PV_VR_EYE = 5100,            /* UInt8 array [H, W, 3] of the eye-in-hand camera (FMI 3.0) */
  PV_VR_EYE_BINARY = 5101,     /* the same bytes as one Binary value (FMI 3.0) */
  PV_VR_EYE_COVERED = 5102     /* Float64: the share of the eye-in-hand image the occluders
                                  cover at the current state's capture (FMI 3.0) */
};

/* Whether an image value reference is one of the Binary ones (else a UInt8 array's). */
static inline int pv_vr_is_binary(uint32_t vr) {
  return (vr >= PV_VR_CROP_BINARY0 && vr < PV_VR_COVERED0) || vr == PV_VR_EYE_BINARY;
}

#define PV_MAX_VARIATION 256
#define PV_MAX_CAMERAS 8

/* Log sink: status is one of PV_*, category e.g. "logError", "logWarning", "logInfo". */
typedef void (*pv_log_fn)(void* env, const char* instance_name, int status, const char* category,
                          const char* message);

typedef struct pv_instance pv_instance;

/* Create an instance from an unpacked resources directory (a plain path).
 * Returns NULL on failure after logging why.  want_render enables the cameras. */
pv_instance* pv_new(const char* instance_name, const char* resource_dir, int want_render,
                    pv_log_fn log, void* log_env);
void pv_free(pv_instance* inst);
/* The instantiation token (GUID) the resources were exported with. */
const char* pv_guid(const pv_instance* inst);
void pv_set_debug_logging(pv_instance* inst, int on);

/* Life cycle. */
int pv_enter_initialization(pv_instance* inst, double start_time);
int pv_exit_initialization(pv_instance* inst);
int pv_reset(pv_instance* inst);
int pv_terminate(pv_instance* inst);

/* Advance from master time t by h (the step-size rule above). */
int pv_do_step(pv_instance* inst, double t, double h);
double pv_master_time(const pv_instance* inst);

/* Variable access by value reference. */
int pv_get_real(pv_instance* inst, uint32_t vr, double* value);
int pv_set_real(pv_instance* inst, uint32_t vr, double value);
int pv_get_int(pv_instance* inst, uint32_t vr, int64_t* value);
int pv_set_int(pv_instance* inst, uint32_t vr, int64_t value);
int pv_get_bool(pv_instance* inst, uint32_t vr, int* value);
/* The crop of camera j ([r, r, 3] bytes, row-major, rows top-down), rendered when stale;
 * or, at PV_VR_EYE / PV_VR_EYE_BINARY, the eye-in-hand camera's image ([H, W, 3] bytes, rows
 * top-down) of the current state, rendered when stale (its capture: lights and occluders;
 * no sensor noise, no exposure: plant/sim/eye_plant.py EyePlant.render_eye). */
int pv_get_crop(pv_instance* inst, uint32_t vr, const uint8_t** bytes, size_t* nbytes);
/* The share of camera j's crop an occluder covers (vr PV_VR_COVERED0 + j), measured by a
 * segmentation render when stale and the capture has an occluder in that camera's view; or,
 * at PV_VR_EYE_COVERED, the share of the eye-in-hand image, measured when stale and the eye
 * view's occluder is in view (plant/sim/eye_plant.py EyePlant.eye_occlusion). */
int pv_get_covered(pv_instance* inst, uint32_t vr, double* value);
int pv_num_cameras(const pv_instance* inst);
int pv_num_variation(const pv_instance* inst);

/* FMU state: an opaque, self-contained byte buffer (also the serialized form).  Its size is
 * that of the instance's current state (larger while an exposure is open); pv_state_check
 * logs why a buffer is not a state of this FMU (version, the MuJoCo that saved it, size,
 * dimensions). */
size_t pv_state_size(const pv_instance* inst);
int pv_state_get(pv_instance* inst, uint8_t* buffer, size_t size);
int pv_state_check(const pv_instance* inst, const uint8_t* buffer, size_t size);
int pv_state_set(pv_instance* inst, const uint8_t* buffer, size_t size);

/* Log through the instance's sink (used by the wrappers). */
void pv_log(const pv_instance* inst, int status, const char* category, const char* fmt, ...)
    __attribute__((format(printf, 4, 5)));

#ifdef __cplusplus
}
#endif
#endif
