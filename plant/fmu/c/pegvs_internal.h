/* Internal structures of the pegvs FMU core, shared by pegvs_fmu.c, pegvs_config.c and
 * pegvs_render.c.  Not part of any public interface. */
#ifndef PEGVS_INTERNAL_H
#define PEGVS_INTERNAL_H

#include <setjmp.h>
#include <stdint.h>

#include <mujoco/mujoco.h>

#include "pegvs_fmu.h"

#define PV_NAME 128
#define PV_MAX_PINS 32
#define PV_MAX_LIGHTS 8
#define PV_MAX_SEEDS 4096
#define PV_MAX_LOCAL 4     /* local lights of the lights condition */
#define PV_MAX_CLUTTER 16  /* clutter components */
#define PV_OCC_SLOTS 4     /* occluder boxes per camera */

/* The condition parameters follow the variation's (plant/fmu/_variables.py), from
 * 5 + 2 npins + 6 ncam on: */
enum {
  PV_C_YAW = 0, PV_C_TILT_X = 1, PV_C_TILT_Y = 2, PV_C_HEIGHT = 3,
  PV_C_SHADOW_I = 4, PV_C_SHADOW_D = 5, /* .. 7 */
  PV_C_CLUTTER_YAW = 8, PV_C_S_LIGHTS = 9, PV_C_S_OCCLUDERS = 10, PV_C_S_NOISE = 11,
  PV_C_EXTREME = 12, PV_C_SEED = 13, PV_C_SLOTS = 14, /* .. 14 + nclutter - 1 */
  PV_C_FIXED = 14
};

typedef struct {
  double c[3], h[3], u[3], v[3], w[3], side; /* plant/sim/conditions.py OccluderFrame */
} pv_occ_frame;

typedef struct {
  char name[PV_NAME];
  double start, min, max;
} pv_param;

typedef struct {
  char name[PV_NAME];    /* MuJoCo camera name */
  int width, height;
  double homography[9];  /* image pixel -> oversampled crop pixel (cv2.getPerspectiveTransform) */
} pv_camera_cfg;

typedef struct {
  char guid[PV_NAME];         /* instantiation token of the model description */
  char model_file[PV_NAME];
  char actuator[3][PV_NAME];
  double target_min[3], target_max[3], start_position[3];
  char sensor_tcp[PV_NAME], sensor_force[PV_NAME], sensor_depth[PV_NAME];
  int force_component, depth_component;  /* which value of the 3-vector sensors */
  double inserted_depth;      /* inserted when depth > this (metres) */
  char hole_site[PV_NAME];    /* world position of this site is the true hole */
  double nominal_hole[3];
  int forward_before_output;  /* call mj_forward after stepping, before outputs/rendering */
  int nparam;
  pv_param param[PV_MAX_VARIATION];
  /* the variation's model-field writes (plant/variation.py documents them) */
  char part_body[PV_NAME], board_body[PV_NAME];
  int npins;                  /* bodies and geoms pin0 .. pin{npins-1} */
  int nlights;
  char light[PV_MAX_LIGHTS][PV_NAME];
  int64_t seed_start;
  int nseed;                  /* rows of the seed table: seed s -> variation values */
  int64_t *seed_ids;          /* [nseed] */
  double *seed_values;        /* [nseed * nparam] */
  int ncam;
  pv_camera_cfg cam[PV_MAX_CAMERAS];
  int crop_r, crop_oversample;
  int exposure_steps;         /* physics steps of an exposure (the card's exposure time) */
  int subframes;              /* renders averaged over an exposure (motion blur), >= 1 */
  int render_shadows;
  int render;                 /* 0: exported without camera outputs, never renders */
  /* conditions (plant/sim/conditions.py); 0 in the pegvs.cfg of an FMU made before them */
  int conditions;
  double range_lights, range_occluders, range_read, range_shot, range_gain, range_defocus;
  int nlocal;                 /* local lights local0 .. */
  double local_el[2], local_dist[2];
  int shadow;                 /* the light "shadow" */
  double shadow_distance;
  int nocc;                   /* cameras with occluders occ{j}_{s} */
  pv_occ_frame occ[PV_MAX_CAMERAS];
  double occ_present, occ_plane[2], occ_depth[2], occ_thickness, occ_away[3];
  int nclutter;               /* bodies clutter, clutter0 .. */
  double clutter_hide;
  /* the turning eye-in-hand export (pegvs_fmu.h PV_VR_ROT_TARGET_X ..); 0 otherwise */
  int nhinge;                 /* 0 or 3: the hinges' position actuators */
  char hinge_actuator[3][PV_NAME];
  double hinge_min[3], hinge_max[3];  /* the rotation targets' range (radians) */
  int eye;                    /* the eye-in-hand camera is an output */
  char eye_name[PV_NAME];
  int eye_width, eye_height;
  /* the eye-in-hand view's conditions (plant/sim/eye_plant.py _place_eye_conditions) */
  int eye_frame;              /* eye_occ_frame and eye_quat given */
  pv_occ_frame eye_occ_frame; /* eye_occluder_frame: the eye camera at r0 */
  double eye_quat[4];         /* the eye occluder bodies' quaternion (of that frame) */
  int eye_nlamp;              /* lamps eye_lamp_prefix 0 .. */
  char eye_lamp_prefix[PV_NAME];
  uint64_t eye_lamp_stream;
  double eye_lamp_gain, eye_lamp_height[2], eye_lamp_lean, eye_dim;
  int eye_ndimmed;            /* the lights dimmed per capture (and the headlight) */
  char eye_dimmed[PV_MAX_LIGHTS][PV_NAME];
  int eye_occ;                /* occluder bodies and geoms eye_occ_prefix 0 .. 3 */
  char eye_occ_prefix[PV_NAME];
  int eye_occ_cam;            /* the occluder stream's camera index of the eye view */
} pv_config;

typedef enum { PV_MODE_INSTANTIATED, PV_MODE_INIT, PV_MODE_STEP, PV_MODE_TERMINATED,
               PV_MODE_ERROR } pv_mode;

struct pv_render;  /* pegvs_render.c */

/* A guarded call's entry for MuJoCo's messages (pegvs_fmu.c).  Its layout is shared with
 * the other copies of this library in the process: change it only with PV_GUARD_VERSION. */
typedef struct pv_frame {
  void (*on_message)(struct pv_frame* frame, const mjLogMessage* msg);
} pv_frame;

struct pv_instance {
  char name[PV_NAME];
  char resource_dir[4096];
  pv_log_fn log;
  void* log_env;
  int debug;
  int want_render;
  pv_config cfg;

  mjModel* m0;   /* the model as compiled, never written */
  mjModel* m;    /* m0 plus the variation writes */
  mjData* d;

  int act_id[3];
  int act_qpos[3];            /* qpos address of the joint each actuator drives */
  int part_id, board_id, pin_body[PV_MAX_PINS], pin_geom[PV_MAX_PINS];
  int light_id[PV_MAX_LIGHTS], cam_id[PV_MAX_CAMERAS];
  int tcp_adr, force_adr, depth_adr, hole_site;
  int local_id[PV_MAX_LOCAL], shadow_id, clutter_id, clutter_body[PV_MAX_CLUTTER];
  int occ_body[PV_MAX_CAMERAS][PV_OCC_SLOTS], occ_geom[PV_MAX_CAMERAS][PV_OCC_SLOTS];
  int hinge_id[3], hinge_qpos[3];  /* the hinges' actuators and joints' qpos addresses */
  int eye_id;                 /* the eye-in-hand camera, -1: none */
  int eye_lamp_id[PV_MAX_LOCAL], eye_dimmed_id[PV_MAX_LIGHTS];
  float eye_undimmed[PV_MAX_LIGHTS][2][3];  /* diffuse, ambient after the variation */
  float eye_head_undimmed[2][3];            /* the headlight's */
  int eye_occ_body[PV_OCC_SLOTS], eye_occ_geom[PV_OCC_SLOTS];
  int eye_occ_in_view;        /* the capture the model shows has the eye's occluder in view */

  /* variables */
  double target[3];
  double start[3];            /* where the TCP rests at time 0 */
  int target_set;             /* target given since instantiation/reset */
  double rot_target[3];       /* the hinges' targets (radians) */
  double start_rot[3];        /* the hinges' angles at rest at time 0 (radians) */
  int rot_target_set;         /* a rotation target given since instantiation/reset */
  int64_t seed;
  double var[PV_MAX_VARIATION];
  double applied_var[PV_MAX_VARIATION];  /* what the model currently has */

  /* time */
  double t_start, t_master;
  int64_t steps_done;
  uint64_t generation;      /* bumped whenever the physics state changes */

  /* captures (plant/sim/physics.py): the states rendered since the reset */
  int64_t captures;         /* captures made; the next one gets this index */
  int64_t capture_index;    /* the index of the capture at capture_gen */
  uint64_t capture_gen;     /* the generation last captured (0: none) */

  /* exposures while moving (plant/cell/loop.py _Exposure): sub-frames at the steps
   * (2k + 1) n / 2K of the n = exposure_steps after the trigger, averaged per camera */
  int64_t expose;            /* the input counter */
  int64_t expose_seen;       /* its value when the last exposure began */
  int exposing;              /* an exposure is open */
  int exposed;               /* an exposure was triggered since the reset: the crop
                                outputs are those of the last finished exposure */
  int64_t exp_elapsed;       /* steps since the exposure began */
  int exp_next;              /* the next sub-frame */
  int64_t exp_capture;       /* the exposure's capture index (its noise) */
  double exp_t0;             /* time the exposure began */
  double capture_time;       /* mid-exposure time of the last finished exposure, -1: none */

  /* the covered fractions (plant/sim/physics.py Plant.occlusion): per camera, the share of
   * its crop an occluder covers at the capture its crop output shows */
  int occ_in_view[PV_MAX_CAMERAS];       /* the capture the model shows has an occluder in
                                            camera j's view (pegvs_conditions.c) */
  double covered[PV_MAX_CAMERAS];        /* the outputs: of the state's capture, or once an
                                            exposure was triggered, of the last finished one */
  uint64_t covered_gen[PV_MAX_CAMERAS];  /* generation covered[j] was measured at, 0 = never */
  double exp_covered[PV_MAX_CAMERAS];    /* the open exposure's, measured when it began */
  /* the eye-in-hand image's (EyePlant.eye_occlusion), of the current state's capture */
  double eye_covered;
  uint64_t eye_covered_gen;              /* generation it was measured at, 0 = never */

  pv_mode mode;
  uint64_t warned_bits;     /* MuJoCo warnings already logged once */

  /* error guard */
  pv_frame frame;
  jmp_buf jmp;
  int armed;
  char mj_error[1024];

  struct pv_render* render;
};

/* pegvs_config.c */
int pv_config_load(pv_instance* inst, const char* path);
void pv_config_free(pv_config* cfg);

/* pegvs_render.c */
int pv_render_crop(pv_instance* inst, int cam, const uint8_t** bytes, size_t* n);
/* the eye-in-hand camera's image of the current state, rendered when stale (guarded) */
int pv_render_eye(pv_instance* inst, const uint8_t** bytes, size_t* n);
/* camera cam's covered fraction (inst->covered), measured when stale (guarded) */
int pv_render_covered(pv_instance* inst, int cam, double* value);
/* the eye-in-hand image's covered fraction (inst->eye_covered), measured when stale (guarded) */
int pv_render_eye_covered(pv_instance* inst, double* value);
/* an exposure: its capture and the renderer (begin), one sub-frame of every camera added
 * to the sums (subframe), the rounded means through noise and crop into the outputs
 * (finish); called inside a guarded step */
int pv_exposure_begin(pv_instance* inst);
int pv_exposure_subframe(pv_instance* inst);
int pv_exposure_finish(pv_instance* inst);
/* the FMU state's exposure sections (pegvs_fmu.c): the open exposure's sums (uint32, every
 * camera's image in turn, then its f64 covered fractions) and the last finished exposure's
 * crops (every camera's in turn, then its f64 covered fractions);
 * save copies them out (either pointer may be NULL; the renderer exists when they are
 * asked for), load copies them in, making the renderer and the sums on need (guarded) */
size_t pv_exposure_sums_size(const pv_instance* inst);
size_t pv_exposure_crops_size(const pv_instance* inst);
void pv_exposure_save(const pv_instance* inst, uint8_t* sums, uint8_t* crops);
int pv_exposure_load(pv_instance* inst, const uint8_t* sums, const uint8_t* crops);
/* after a guarded call that may have made the renderer: the clean-up of a MuJoCo error
 * inside it (the GL environment lock, a half-made renderer) */
void pv_render_after_guard(pv_instance* inst);
void pv_render_free(pv_instance* inst);

/* pegvs_conditions.c: the per-insertion condition writes (after the variation's), the
 * capture of the current state (its lights and occluders written into inst->m, then
 * mj_kinematics and mj_camlight) and camera cam's sensor noise on its image (bottom-up
 * rows, as read back; scratch: w * h * 3 bytes). */
int pv_find_condition_ids(pv_instance* inst);
void pv_apply_conditions(pv_instance* inst, const double* var);
void pv_capture(pv_instance* inst);
/* capture `index` made the current one again: its writes into inst->m, the capture count
 * untouched (a restored FMU state) */
void pv_capture_show(pv_instance* inst, int64_t index);
void pv_noise(const pv_instance* inst, int cam, uint8_t* rgb, int w, int h, uint8_t* scratch);

/* pegvs_conditions.c: numpy's norm of a short float64 vector (a chain of fused multiply-adds) */
double pv_norm(const double* v, int n);
/* pegvs_fmu.c: run fn(inst, arg) with MuJoCo errors turned into PV_ERROR. */
int pv_guarded(pv_instance* inst, int (*fn)(pv_instance*, void*), void* arg);
/* pegvs_fmu.c: the lock of GL set-up, shared by every copy of this library in the process
 * (they share libmujoco, whose GL loader is process-wide, and the environment). */
void pv_gl_lock(void);
void pv_gl_unlock(void);

#endif
