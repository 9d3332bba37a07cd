/* pegvs plant core: model loading, variation writes, stepping, variables and state.
 * See pegvs_fmu.h for the contract and the step-size rule. */
#define _GNU_SOURCE /* dladdr, dl_iterate_phdr, RTLD_NODELETE */
#include <dlfcn.h>
#include <link.h>
#include <math.h>
#include <pthread.h>
#include <stddef.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "pegvs_internal.h"

/* ------------------------------------------------------------------ logging */

void pv_log(const pv_instance* inst, int status, const char* category, const char* fmt, ...) {
  if (!inst || !inst->log) return;
  if (status == PV_OK && !inst->debug) return;
  char buf[2048];
  va_list ap;
  va_start(ap, fmt);
  vsnprintf(buf, sizeof(buf), fmt, ap);
  va_end(ap);
  inst->log(inst->log_env, inst->name, status, category, buf);
}

/* ------------------------------------------------------------ error guard
 * MuJoCo reports errors through its log handler and, when a handler returns,
 * goes on after the error; the default handler ends the process and writes
 * MUJOCO_LOG.TXT.  While a guarded call runs, our handler is installed: an
 * error jumps back to pv_guarded (which returns PV_ERROR), a warning is
 * logged.
 *
 * MuJoCo has one log handler for the whole process, while guarded calls may run
 * at once on several threads, and from several copies of this library: every FMU
 * (and fmpy's every unpacking of one) loads its own pegvs_plant.so, but they all
 * share the one libmujoco of that soname.  So the copies share one guard, the
 * pv_guard of the first copy loaded, which later copies find (pegvs_fmu_guard_v1)
 * when they are loaded, and which stays loaded so that the guard and its handler
 * never dangle.  The guard counts the guarded calls in flight under its lock: the
 * first to start installs the guard's dispatcher, the last to end puts back the
 * host's handler (the host may have loaded libmujoco itself, e.g. Python's mujoco
 * bindings).  The dispatcher sends a message to the innermost guarded call of the
 * calling thread (a pv_frame, kept in a thread-specific slot of the guard, whose
 * function belongs to the frame's own copy), or, on a thread inside no guarded
 * call (the host using MuJoCo meanwhile), on to the host's handler.  Saving and
 * restoring the handler in every call instead loses the host's handler as soon
 * as two calls overlap: the one that ends last restores ours for good, and once
 * its library is unloaded the process crashes at MuJoCo's next message. */

#define PV_GUARD_MAGIC 0x70764755u /* "pvGU" */
#define PV_GUARD_VERSION 1u        /* bump when pv_guard or pv_frame change */

typedef struct {
  uint32_t magic, version;
  pthread_mutex_t lock;
  int users;               /* guarded calls in flight: every copy, every thread */
  mjfLogHandler host;      /* the handler installed before the first of them */
  mjfLogHandler dispatch;  /* the owning copy's pv_dispatch */
  pthread_key_t active;    /* per thread: the innermost guarded call's pv_frame */
  pthread_mutex_t gl_lock; /* pegvs_render.c: GL set-up, process-wide state in libmujoco */
} pv_guard;

static pv_guard g_own_guard = {PV_GUARD_MAGIC, PV_GUARD_VERSION, PTHREAD_MUTEX_INITIALIZER,
                               0, NULL, NULL, 0, PTHREAD_MUTEX_INITIALIZER};
static pv_guard* g_guard = &g_own_guard;  /* set once, in pv_guard_init */
static int g_guard_shared = 0;            /* g_guard has its thread-specific slot */
static __thread pv_frame* g_frame_tls;    /* the slot when it could not be created */

/* The guard of this process, published for the copies loaded later. */
__attribute__((visibility("default"))) pv_guard* pegvs_fmu_guard_v1 = NULL;

static pv_frame* pv_frame_get(void) {
  return g_guard_shared ? (pv_frame*)pthread_getspecific(g_guard->active) : g_frame_tls;
}

static void pv_frame_set(pv_frame* frame) {
  if (g_guard_shared) pthread_setspecific(g_guard->active, frame);
  else g_frame_tls = frame;
}

/* The handler while guarded calls are in flight (only the owning copy's is installed). */
static void pv_dispatch(const mjLogMessage* msg) {
  pv_frame* frame = pv_frame_get();
  if (frame) {
    frame->on_message(frame, msg);
    return;
  }
  mjfLogHandler host = __atomic_load_n(&g_guard->host, __ATOMIC_ACQUIRE);
  if (host && host != pv_dispatch) host(msg);
}

/* A message for an instance of this copy, inside one of its guarded calls. */
static void pv_on_message(pv_frame* frame, const mjLogMessage* msg) {
  pv_instance* inst = (pv_instance*)(void*)((char*)frame - offsetof(pv_instance, frame));
  if (msg->level >= mjLOG_ERROR) {
    snprintf(inst->mj_error, sizeof(inst->mj_error), "%s", msg->subject);
    if (inst->armed) {
      inst->armed = 0;
      longjmp(inst->jmp, 1);
    }
  } else if (msg->level == mjLOG_WARNING) {
    pv_log(inst, PV_WARNING, "logWarning", "MuJoCo: %s", msg->subject);
  }
}

/* Names of the loaded objects (collected first: dlopen is not called while iterating). */
#define PV_MAX_OBJECTS 4096
static const char* g_objects[PV_MAX_OBJECTS];

static int pv_collect_object(struct dl_phdr_info* info, size_t size, void* data) {
  (void)size;
  int* n = (int*)data;
  if (info->dlpi_name && info->dlpi_name[0] && *n < PV_MAX_OBJECTS) {
    g_objects[(*n)++] = info->dlpi_name;
  }
  return 0;
}

/* At load (constructors run one at a time, under the dynamic loader's lock): take the
 * guard of a copy loaded before, else make this copy's the process's and keep this copy
 * loaded for good. */
__attribute__((constructor)) static void pv_guard_init(void) {
  Dl_info self;
  if (!dladdr((void*)&pegvs_fmu_guard_v1, &self)) self.dli_fname = NULL;
  int n = 0;
  dl_iterate_phdr(pv_collect_object, &n);
  for (int i = 0; i < n; i++) {
    if (self.dli_fname && strcmp(g_objects[i], self.dli_fname) == 0) continue;
    void* h = dlopen(g_objects[i], RTLD_LAZY | RTLD_NOLOAD);
    if (!h) continue;
    pv_guard** theirs = (pv_guard**)dlsym(h, "pegvs_fmu_guard_v1");
    pv_guard* g = theirs ? *theirs : NULL;
    dlclose(h);
    if (g && g != &g_own_guard && g->magic == PV_GUARD_MAGIC && g->version == PV_GUARD_VERSION) {
      g_guard = g;
      g_guard_shared = 1;
      pegvs_fmu_guard_v1 = g;
      return;
    }
  }
  g_own_guard.dispatch = pv_dispatch;
  if (pthread_key_create(&g_own_guard.active, NULL) != 0) return; /* this copy on its own */
  if (!self.dli_fname || !dlopen(self.dli_fname, RTLD_LAZY | RTLD_NOLOAD | RTLD_NODELETE)) {
    return; /* cannot stay loaded: a guard others used could dangle, so publish none */
  }
  g_guard_shared = 1;
  pegvs_fmu_guard_v1 = &g_own_guard;
}

void pv_gl_lock(void) { pthread_mutex_lock(&g_guard->gl_lock); }
void pv_gl_unlock(void) { pthread_mutex_unlock(&g_guard->gl_lock); }

static void pv_handler_acquire(void) {
  pv_guard* g = g_guard;
  pthread_mutex_lock(&g->lock);
  if (g->users++ == 0) {
    mjfLogHandler host = mju_setLogHandler(g->dispatch);
    __atomic_store_n(&g->host, host, __ATOMIC_RELEASE);
  }
  pthread_mutex_unlock(&g->lock);
}

static void pv_handler_release(void) {
  pv_guard* g = g_guard;
  pthread_mutex_lock(&g->lock);
  if (--g->users == 0) {
    mjfLogHandler current = mju_setLogHandler(g->host);
    if (current != g->dispatch) mju_setLogHandler(current); /* the host set its own meanwhile */
  }
  pthread_mutex_unlock(&g->lock);
}

int pv_guarded(pv_instance* inst, int (*fn)(pv_instance*, void*), void* arg) {
  pv_frame* volatile previous = pv_frame_get();
  volatile int was_armed = inst->armed;
  volatile int status;
  inst->frame.on_message = pv_on_message;
  pv_handler_acquire();
  pv_frame_set(&inst->frame);
  inst->mj_error[0] = 0;
  if (setjmp(inst->jmp) == 0) {
    inst->armed = 1;
    status = fn(inst, arg);
  } else {
    pv_log(inst, PV_ERROR, "logError", "MuJoCo error: %s", inst->mj_error);
    inst->mode = PV_MODE_ERROR;
    status = PV_ERROR;
  }
  inst->armed = was_armed;
  pv_frame_set(previous);
  pv_handler_release();
  return status;
}

/* ------------------------------------------------------- variation writes
 * The model-field writes of plant/variation.py, operation for operation, so that the
 * same parameter values give bit-identical models.  Parameter vector layout:
 *   [0,1] grasp offset x y          [2,3] board offset x y
 *   [4 + 2k, 5 + 2k] tip deflection of pin k
 *   [4 + 2P] light gain
 *   [5 + 2P + 3j ..] position error of camera j (world)
 *   [5 + 2P + 3C + 3j ..] rotation-vector error of camera j (camera frame)
 * numpy's norm of a short float64 vector is a chain of fused multiply-adds from 0
 * (OpenBLAS ddot on this CPU); pv_norm (pegvs_conditions.c) does the same. */

static int pv_apply_variation(pv_instance* inst, const double* var) {
  const pv_config* cfg = &inst->cfg;
  mjModel* m = inst->m;
  mj_copyModel(m, inst->m0);
  const int P = cfg->npins, C = cfg->ncam;
  mjtNum* bp = m->body_pos;
  bp[3 * inst->part_id + 0] = var[0];
  bp[3 * inst->part_id + 1] = var[1];
  bp[3 * inst->part_id + 2] = 0.0;
  bp[3 * inst->board_id + 0] = var[2];
  bp[3 * inst->board_id + 1] = var[3];
  bp[3 * inst->board_id + 2] = 0.0;
  for (int k = 0; k < P; k++) {
    double dx = var[4 + 2 * k], dy = var[5 + 2 * k];
    double length = 2.0 * m->geom_size[3 * inst->pin_geom[k] + 1];
    if (dx * dx + dy * dy >= length * length) {
      pv_log(inst, PV_ERROR, "logError", "pin %d: tip deflection exceeds the pin length", k);
      return PV_ERROR;
    }
    double c = sqrt(length * length - dx * dx - dy * dy);
    double q[4] = {1.0 + c / length, dy / length, -dx / length, 0.0};
    double nq = pv_norm(q, 4);
    for (int i = 0; i < 4; i++) m->body_quat[4 * inst->pin_body[k] + i] = q[i] / nq;
  }
  const float gain = (float)var[4 + 2 * P];
  for (int i = 0; i < cfg->nlights; i++) {
    float* diffuse = &m->light_diffuse[3 * inst->light_id[i]];
    for (int c = 0; c < 3; c++) diffuse[c] = gain * diffuse[c];
  }
  for (int j = 0; j < C; j++) {
    const double* dp = &var[5 + 2 * P + 3 * j];
    const double* w = &var[5 + 2 * P + 3 * C + 3 * j];
    int id = inst->cam_id[j];
    for (int c = 0; c < 3; c++) m->cam_pos[3 * id + c] = m->cam_pos[3 * id + c] + dp[c];
    double theta = pv_norm(w, 3);
    double dq[4] = {1.0, 0.0, 0.0, 0.0};
    if (theta > 0.0) {
      double s = sin(theta / 2);
      dq[0] = cos(theta / 2);
      for (int c = 0; c < 3; c++) dq[1 + c] = s * w[c] / theta;
    }
    double nominal[4], q[4];
    for (int c = 0; c < 4; c++) nominal[c] = m->cam_quat[4 * id + c];
    mju_mulQuat(q, nominal, dq);
    double nq = pv_norm(q, 4);
    for (int c = 0; c < 4; c++) m->cam_quat[4 * id + c] = q[c] / nq;
  }
  pv_apply_conditions(inst, var); /* pegvs_conditions.c: writes 6 to 9 */
  memcpy(inst->applied_var, var, sizeof(double) * (size_t)cfg->nparam);
  return PV_OK;
}

/* ---------------------------------------------------------------- physics */

static void pv_compute_outputs(pv_instance* inst) {
  if (inst->cfg.forward_before_output) mj_forward(inst->m, inst->d);
}

/* Reset data to the initial state of the (varied) model, targets at their start. */
static int pv_reset_physics(pv_instance* inst) {
  mj_resetData(inst->m, inst->d);
  for (int k = 0; k < 3; k++) {
    inst->d->qpos[inst->act_qpos[k]] = inst->start[k];
    inst->d->ctrl[inst->act_id[k]] = inst->target[k];
  }
  for (int k = 0; k < inst->cfg.nhinge; k++) { /* at rest turned (EyePlant.reset) */
    inst->d->qpos[inst->hinge_qpos[k]] = inst->start_rot[k];
    inst->d->ctrl[inst->hinge_id[k]] = inst->rot_target[k];
  }
  mj_forward(inst->m, inst->d);
  inst->steps_done = 0;
  inst->warned_bits = 0;
  inst->generation++;
  inst->captures = 0; /* a reset starts the capture count again (plant/sim/physics.py) */
  return PV_OK;
}

static int pv_check_warnings(pv_instance* inst, const int* before) {
  const mjData* d = inst->d;
  static const char* what[] = {"near-singular inertia", "contact buffer full",
                               "constraint buffer full", "bad qpos", "bad qvel",
                               "bad qacc (simulation unstable)", "bad ctrl"};
  int status = PV_OK;
  for (int w = 0; w < mjNWARNING; w++) {
    if (d->warning[w].number == before[w]) continue;
    const char* name = (w < (int)(sizeof(what) / sizeof(what[0])) && what[w]) ? what[w] : "warning";
    if (w == mjWARN_BADQPOS || w == mjWARN_BADQVEL || w == mjWARN_BADQACC || w == mjWARN_BADCTRL) {
      /* MuJoCo has reset the data; the trajectory is lost. */
      pv_log(inst, PV_ERROR, "logError",
             "MuJoCo: %s at t=%.6f s (index %d); the simulation cannot continue", name,
             d->time, d->warning[w].lastinfo);
      return PV_ERROR;
    }
    if (!(inst->warned_bits & (1ULL << w))) {
      pv_log(inst, PV_WARNING, "logWarning", "MuJoCo: %s at t=%.6f s", name, d->time);
      inst->warned_bits |= 1ULL << w;
    }
    status = PV_WARNING;
  }
  return status;
}

typedef struct {
  double t, h;
} pv_step_args;

/* Take the sub-frames due after exp_elapsed steps of the open exposure, and finish it once
 * the exposure time is over (plant/cell/loop.py _Exposure: the same offsets). */
static int pv_exposure_advance(pv_instance* inst) {
  const int64_t k = inst->cfg.subframes, n = inst->cfg.exposure_steps;
  while (inst->exp_next < k && (2 * inst->exp_next + 1) * n / (2 * k) <= inst->exp_elapsed) {
    mj_forward(inst->m, inst->d); /* the state as it is now (Plant._sync) */
    if (pv_exposure_subframe(inst) != PV_OK) return PV_ERROR;
    inst->exp_next++;
  }
  if (inst->exp_next == k && inst->exp_elapsed >= n) {
    if (pv_exposure_finish(inst) != PV_OK) return PV_ERROR;
    inst->exposing = 0;
    inst->capture_time = inst->exp_t0 + 0.5 * (double)n * inst->m->opt.timestep;
  }
  return PV_OK;
}

static int pv_do_step_impl(pv_instance* inst, void* arg) {
  pv_step_args* a = (pv_step_args*)arg;
  const double dt = inst->m->opt.timestep;
  const double t_end = a->t + a->h;
  const int64_t target_steps = (int64_t)llround((t_end - inst->t_start) / dt);
  int64_t n = target_steps - inst->steps_done;
  for (int k = 0; k < 3; k++) inst->d->ctrl[inst->act_id[k]] = inst->target[k];
  for (int k = 0; k < inst->cfg.nhinge; k++) inst->d->ctrl[inst->hinge_id[k]] = inst->rot_target[k];
  int before[mjNWARNING];
  for (int w = 0; w < mjNWARNING; w++) before[w] = inst->d->warning[w].number;
  int status = PV_OK;
  if (inst->expose != inst->expose_seen) { /* the master triggered an exposure */
    inst->expose_seen = inst->expose;
    if (pv_exposure_begin(inst) != PV_OK) return PV_ERROR;
    inst->exposing = 1;
    inst->exposed = 1;
    inst->exp_elapsed = 0;
    inst->exp_next = 0;
    inst->exp_t0 = inst->d->time;
    if (pv_exposure_advance(inst) != PV_OK) return PV_ERROR;
  }
  for (int64_t i = 0; i < n; i++) {
    mj_step(inst->m, inst->d);
    inst->steps_done++;
    if (inst->exposing) {
      inst->exp_elapsed++;
      if (pv_exposure_advance(inst) != PV_OK) return PV_ERROR;
    }
  }
  if (n > 0) {
    status = pv_check_warnings(inst, before);
    if (status == PV_ERROR) {
      inst->mode = PV_MODE_ERROR;
      return status;
    }
    pv_compute_outputs(inst);
    inst->generation++;
  }
  inst->t_master = t_end;
  return status;
}

int pv_do_step(pv_instance* inst, double t, double h) {
  if (inst->mode != PV_MODE_STEP) {
    pv_log(inst, PV_ERROR, "logError", "doStep called outside step mode");
    return PV_ERROR;
  }
  if (!isfinite(t) || !isfinite(h) || h < 0) {
    pv_log(inst, PV_ERROR, "logError", "doStep: bad step t=%g h=%g", t, h);
    return PV_ERROR;
  }
  double dt = inst->m->opt.timestep;
  if (fabs(t - inst->t_master) > 1e-9 * fmax(1.0, fabs(t)) + 1e-12) {
    pv_log(inst, PV_ERROR, "logError",
           "doStep: communication point %.12g does not continue from %.12g", t, inst->t_master);
    return PV_ERROR;
  }
  if (h > 0 && fabs(h / dt - nearbyint(h / dt)) > 1e-6 && inst->debug) {
    pv_log(inst, PV_OK, "logInfo",
           "step %.9g is not a multiple of the timestep %.9g: the remainder is carried", h, dt);
  }
  pv_step_args a = {t, h};
  int status = pv_guarded(inst, pv_do_step_impl, &a);
  pv_render_after_guard(inst); /* an exposure may have made the renderer */
  return status;
}

double pv_master_time(const pv_instance* inst) { return inst->t_master; }

/* ---------------------------------------------------------------- life cycle */

static int pv_find_ids(pv_instance* inst) {
  const mjModel* m = inst->m0;
  const pv_config* cfg = &inst->cfg;
  for (int k = 0; k < 3; k++) {
    inst->act_id[k] = mj_name2id(m, mjOBJ_ACTUATOR, cfg->actuator[k]);
    if (inst->act_id[k] < 0 || m->actuator_trntype[inst->act_id[k]] != mjTRN_JOINT) {
      pv_log(inst, PV_ERROR, "logError", "model has no joint actuator '%s'", cfg->actuator[k]);
      return PV_ERROR;
    }
    inst->act_qpos[k] = m->jnt_qposadr[m->actuator_trnid[2 * inst->act_id[k]]];
  }
  for (int k = 0; k < cfg->nhinge; k++) {
    int a = mj_name2id(m, mjOBJ_ACTUATOR, cfg->hinge_actuator[k]);
    int j = a >= 0 && m->actuator_trntype[a] == mjTRN_JOINT ? m->actuator_trnid[2 * a] : -1;
    if (j < 0 || m->jnt_type[j] != mjJNT_HINGE) {
      pv_log(inst, PV_ERROR, "logError", "model has no hinge actuator '%s'",
             cfg->hinge_actuator[k]);
      return PV_ERROR;
    }
    inst->hinge_id[k] = a;
    inst->hinge_qpos[k] = m->jnt_qposadr[j];
  }
  inst->eye_id = -1;
  if (cfg->eye) {
    inst->eye_id = mj_name2id(m, mjOBJ_CAMERA, cfg->eye_name);
    if (inst->eye_id < 0) {
      pv_log(inst, PV_ERROR, "logError", "model has no camera '%s'", cfg->eye_name);
      return PV_ERROR;
    }
  }
  struct {
    int type;
    const char* name;
    int* id;
  } named[2 + 2 * PV_MAX_PINS + PV_MAX_LIGHTS + PV_MAX_CAMERAS];
  char pin_names[PV_MAX_PINS][32];
  int nn = 0;
  named[nn++] = (__typeof__(named[0])){mjOBJ_BODY, cfg->part_body, &inst->part_id};
  named[nn++] = (__typeof__(named[0])){mjOBJ_BODY, cfg->board_body, &inst->board_id};
  for (int k = 0; k < cfg->npins; k++) {
    snprintf(pin_names[k], sizeof(pin_names[k]), "pin%d", k);
    named[nn++] = (__typeof__(named[0])){mjOBJ_BODY, pin_names[k], &inst->pin_body[k]};
    named[nn++] = (__typeof__(named[0])){mjOBJ_GEOM, pin_names[k], &inst->pin_geom[k]};
  }
  for (int i = 0; i < cfg->nlights; i++) {
    named[nn++] = (__typeof__(named[0])){mjOBJ_LIGHT, cfg->light[i], &inst->light_id[i]};
  }
  for (int j = 0; j < cfg->ncam; j++) {
    named[nn++] = (__typeof__(named[0])){mjOBJ_CAMERA, cfg->cam[j].name, &inst->cam_id[j]};
  }
  for (int i = 0; i < nn; i++) {
    *named[i].id = mj_name2id(m, named[i].type, named[i].name);
    if (*named[i].id < 0) {
      pv_log(inst, PV_ERROR, "logError", "model has no %s '%s'", mju_type2Str(named[i].type),
             named[i].name);
      return PV_ERROR;
    }
  }
  struct {
    const char* name;
    int dim;
    int* adr;
  } sensors[3] = {{cfg->sensor_tcp, 3, &inst->tcp_adr},
                  {cfg->sensor_force, 3, &inst->force_adr},
                  {cfg->sensor_depth, 3, &inst->depth_adr}};
  for (int i = 0; i < 3; i++) {
    int id = mj_name2id(m, mjOBJ_SENSOR, sensors[i].name);
    if (id < 0 || m->sensor_dim[id] != sensors[i].dim) {
      pv_log(inst, PV_ERROR, "logError", "model has no %d-dimensional sensor '%s'",
             sensors[i].dim, sensors[i].name);
      return PV_ERROR;
    }
    *sensors[i].adr = m->sensor_adr[id];
  }
  inst->force_adr += cfg->force_component;
  inst->depth_adr += cfg->depth_component;
  inst->hole_site = mj_name2id(m, mjOBJ_SITE, cfg->hole_site);
  if (inst->hole_site < 0) {
    pv_log(inst, PV_ERROR, "logError", "model has no site '%s'", cfg->hole_site);
    return PV_ERROR;
  }
  return pv_find_condition_ids(inst);
}

typedef struct {
  const char* xml_path;
} pv_load_args;

static int pv_load_impl(pv_instance* inst, void* arg) {
  pv_load_args* a = (pv_load_args*)arg;
  char err[1024] = "";
  inst->m0 = mj_loadXML(a->xml_path, NULL, err, sizeof(err));
  if (!inst->m0) {
    pv_log(inst, PV_ERROR, "logError", "cannot load %s: %s", a->xml_path, err);
    return PV_ERROR;
  }
  if (pv_find_ids(inst) != PV_OK) return PV_ERROR;
  inst->m = mj_copyModel(NULL, inst->m0);
  if (!inst->m) return PV_ERROR;
  inst->d = mj_makeData(inst->m);
  if (!inst->d) return PV_ERROR;
  if (pv_apply_variation(inst, inst->var) != PV_OK) return PV_ERROR;
  return pv_reset_physics(inst);
}

static void pv_set_defaults(pv_instance* inst) {
  const pv_config* cfg = &inst->cfg;
  for (int k = 0; k < 3; k++) inst->target[k] = inst->start[k] = cfg->start_position[k];
  inst->target_set = 0;
  for (int k = 0; k < 3; k++) inst->rot_target[k] = inst->start_rot[k] = 0.0;
  inst->rot_target_set = 0;
  inst->seed = cfg->seed_start;
  for (int i = 0; i < cfg->nparam; i++) inst->var[i] = cfg->param[i].start;
  inst->t_start = 0.0;
  inst->t_master = 0.0;
  inst->expose = inst->expose_seen = 0;
  inst->exposing = inst->exposed = 0;
  inst->capture_time = -1.0;
  memset(inst->covered, 0, sizeof(inst->covered));
  memset(inst->covered_gen, 0, sizeof(inst->covered_gen));
  memset(inst->exp_covered, 0, sizeof(inst->exp_covered));
  inst->eye_covered = 0.0;
  inst->eye_covered_gen = 0;
}

pv_instance* pv_new(const char* instance_name, const char* resource_dir, int want_render,
                    pv_log_fn log, void* log_env) {
  pv_instance* inst = calloc(1, sizeof(pv_instance));
  if (!inst) return NULL;
  snprintf(inst->name, sizeof(inst->name), "%s", instance_name ? instance_name : "pegvs");
  inst->log = log;
  inst->log_env = log_env;
  inst->want_render = want_render;
  inst->mode = PV_MODE_INSTANTIATED;
  if (!resource_dir || !resource_dir[0]) {
    pv_log(inst, PV_ERROR, "logError", "no resource location given");
    free(inst);
    return NULL;
  }
  size_t len = strlen(resource_dir);
  snprintf(inst->resource_dir, sizeof(inst->resource_dir), "%s%s", resource_dir,
           resource_dir[len - 1] == '/' ? "" : "/");
  char path[4400];
  snprintf(path, sizeof(path), "%spegvs.cfg", inst->resource_dir);
  if (pv_config_load(inst, path) != PV_OK) {
    free(inst);
    return NULL;
  }
  if (!inst->cfg.render) inst->want_render = 0;
  pv_set_defaults(inst);
  snprintf(path, sizeof(path), "%s%s", inst->resource_dir, inst->cfg.model_file);
  pv_load_args a = {path};
  if (pv_guarded(inst, pv_load_impl, &a) != PV_OK) {
    pv_free(inst);
    return NULL;
  }
  inst->mode = PV_MODE_INSTANTIATED;
  return inst;
}

void pv_free(pv_instance* inst) {
  if (!inst) return;
  pv_render_free(inst);
  if (inst->d) mj_deleteData(inst->d);
  if (inst->m) mj_deleteModel(inst->m);
  if (inst->m0) mj_deleteModel(inst->m0);
  pv_config_free(&inst->cfg);
  free(inst);
}

void pv_set_debug_logging(pv_instance* inst, int on) { inst->debug = on; }

const char* pv_guid(const pv_instance* inst) { return inst->cfg.guid; }

int pv_enter_initialization(pv_instance* inst, double start_time) {
  if (inst->mode != PV_MODE_INSTANTIATED) {
    pv_log(inst, PV_ERROR, "logError", "enterInitializationMode called twice");
    return PV_ERROR;
  }
  if (!isfinite(start_time)) {
    pv_log(inst, PV_ERROR, "logError", "start time is not finite");
    return PV_ERROR;
  }
  inst->t_start = start_time;
  inst->t_master = start_time;
  inst->mode = PV_MODE_INIT;
  return PV_OK;
}

/* The variation values a seed selects, or NULL when the explicit parameters apply. */
static const double* pv_seed_row(pv_instance* inst, int* status) {
  const pv_config* cfg = &inst->cfg;
  *status = PV_OK;
  if (inst->seed < 0) return NULL;
  for (int i = 0; i < cfg->nseed; i++) {
    if (cfg->seed_ids[i] == inst->seed) return &cfg->seed_values[(size_t)i * (size_t)cfg->nparam];
  }
  pv_log(inst, PV_ERROR, "logError",
         "seed %lld is not in this FMU's seed table (%d seeds exported); set seed = -1 and the "
         "variation parameters instead",
         (long long)inst->seed, cfg->nseed);
  *status = PV_ERROR;
  return NULL;
}

static int pv_exit_init_impl(pv_instance* inst, void* arg) {
  (void)arg;
  int status;
  const double* row = pv_seed_row(inst, &status);
  if (status != PV_OK) return status;
  if (row) memcpy(inst->var, row, sizeof(double) * (size_t)inst->cfg.nparam);
  /* a target never given follows the start: the TCP rests where and as it starts */
  if (!inst->target_set) memcpy(inst->target, inst->start, sizeof(inst->target));
  if (!inst->rot_target_set) memcpy(inst->rot_target, inst->start_rot, sizeof(inst->rot_target));
  if (memcmp(inst->var, inst->applied_var, sizeof(double) * (size_t)inst->cfg.nparam) != 0) {
    if (pv_apply_variation(inst, inst->var) != PV_OK) return PV_ERROR;
  }
  return pv_reset_physics(inst);
}

int pv_exit_initialization(pv_instance* inst) {
  if (inst->mode != PV_MODE_INIT) {
    pv_log(inst, PV_ERROR, "logError", "exitInitializationMode outside initialization mode");
    return PV_ERROR;
  }
  int status = pv_guarded(inst, pv_exit_init_impl, NULL);
  if (status == PV_OK) inst->mode = PV_MODE_STEP;
  return status;
}

static int pv_reset_impl(pv_instance* inst, void* arg) {
  (void)arg;
  pv_set_defaults(inst);
  if (pv_apply_variation(inst, inst->var) != PV_OK) return PV_ERROR;
  return pv_reset_physics(inst);
}

int pv_reset(pv_instance* inst) {
  inst->mode = PV_MODE_INSTANTIATED;
  int status = pv_guarded(inst, pv_reset_impl, NULL);
  if (status != PV_OK) inst->mode = PV_MODE_ERROR;
  else inst->mode = PV_MODE_INSTANTIATED;
  return status;
}

int pv_terminate(pv_instance* inst) {
  inst->mode = PV_MODE_TERMINATED;
  return PV_OK;
}

/* ---------------------------------------------------------------- variables */

int pv_num_cameras(const pv_instance* inst) { return inst->cfg.ncam; }
int pv_num_variation(const pv_instance* inst) { return inst->cfg.nparam; }

static int pv_is_variation(const pv_instance* inst, uint32_t vr) {
  return vr >= PV_VR_VARIATION0 && vr < (uint32_t)(PV_VR_VARIATION0 + inst->cfg.nparam);
}

int pv_get_real(pv_instance* inst, uint32_t vr, double* value) {
  const mjData* d = inst->d;
  switch (vr) {
    case PV_VR_TIME:
      *value = inst->t_master;
      return PV_OK;
    case PV_VR_TARGET_X: case PV_VR_TARGET_Y: case PV_VR_TARGET_Z:
      *value = inst->target[vr - PV_VR_TARGET_X];
      return PV_OK;
    case PV_VR_START_X: case PV_VR_START_Y: case PV_VR_START_Z:
      *value = inst->start[vr - PV_VR_START_X];
      return PV_OK;
    case PV_VR_TCP_X: case PV_VR_TCP_Y: case PV_VR_TCP_Z:
      *value = d->sensordata[inst->tcp_adr + (int)(vr - PV_VR_TCP_X)];
      return PV_OK;
    case PV_VR_FORCE:
      *value = d->sensordata[inst->force_adr];
      return PV_OK;
    case PV_VR_DEPTH:
      *value = d->sensordata[inst->depth_adr];
      return PV_OK;
    case PV_VR_TRUE_HOLE_X: case PV_VR_TRUE_HOLE_Y: case PV_VR_TRUE_HOLE_Z: {
      int k = (int)(vr - PV_VR_TRUE_HOLE_X);
      *value = d->site_xpos[3 * inst->hole_site + k] - inst->cfg.nominal_hole[k];
      return PV_OK;
    }
    case PV_VR_SIM_TIME:
      *value = d->time;
      return PV_OK;
    case PV_VR_CAPTURE_TIME:
      *value = inst->capture_time;
      return PV_OK;
    case PV_VR_ROT_TARGET_X: case PV_VR_ROT_TARGET_Y: case PV_VR_ROT_TARGET_Z:
      if (!inst->cfg.nhinge) break;
      *value = inst->rot_target[vr - PV_VR_ROT_TARGET_X];
      return PV_OK;
    case PV_VR_START_RX: case PV_VR_START_RY: case PV_VR_START_RZ:
      if (!inst->cfg.nhinge) break;
      *value = inst->start_rot[vr - PV_VR_START_RX];
      return PV_OK;
    case PV_VR_TCP_RX: case PV_VR_TCP_RY: case PV_VR_TCP_RZ:
      if (!inst->cfg.nhinge) break;
      *value = d->qpos[inst->hinge_qpos[vr - PV_VR_TCP_RX]];
      return PV_OK;
    default:
      break;
  }
  if (pv_is_variation(inst, vr)) {
    *value = inst->var[vr - PV_VR_VARIATION0];
    return PV_OK;
  }
  if ((vr >= PV_VR_COVERED0 && vr < (uint32_t)(PV_VR_COVERED0 + inst->cfg.ncam)) ||
      (vr == PV_VR_EYE_COVERED && inst->cfg.eye)) {
    return pv_get_covered(inst, vr, value);
  }
  pv_log(inst, PV_ERROR, "logError", "no Real variable with value reference %u", vr);
  return PV_ERROR;
}

/* A rotation target tcp.target.r* or a start rotation start.r* (the turning export): finite,
 * within the hinge range, a start only before initialization ends (as start.x ..). */
static int pv_set_hinge(pv_instance* inst, uint32_t vr, double value) {
  const pv_config* cfg = &inst->cfg;
  const int is_start = vr >= PV_VR_START_RX;
  const int k = (int)(vr - (is_start ? PV_VR_START_RX : PV_VR_ROT_TARGET_X));
  static const char* axis[3] = {"rx", "ry", "rz"};
  const char* what = is_start ? "start" : "tcp.target";
  if (is_start && inst->mode != PV_MODE_INSTANTIATED && inst->mode != PV_MODE_INIT) {
    pv_log(inst, PV_ERROR, "logError", "start.%s can only be set before initialization ends",
           axis[k]);
    return PV_ERROR;
  }
  if (!isfinite(value)) {
    pv_log(inst, PV_ERROR, "logError", "%s.%s = %g rejected: not a finite number", what, axis[k],
           value);
    return PV_ERROR;
  }
  if (value < cfg->hinge_min[k] || value > cfg->hinge_max[k]) {
    pv_log(inst, PV_ERROR, "logError",
           "%s.%s = %.9g rad (%.6g deg) rejected: outside the hinge range [%.9g, %.9g] rad", what,
           axis[k], value, value * 180.0 / M_PI, cfg->hinge_min[k], cfg->hinge_max[k]);
    return PV_ERROR;
  }
  if (is_start) {
    inst->start_rot[k] = value;
  } else {
    inst->rot_target[k] = value;
    inst->rot_target_set = 1;
  }
  return PV_OK;
}

int pv_set_real(pv_instance* inst, uint32_t vr, double value) {
  const pv_config* cfg = &inst->cfg;
  if (vr >= PV_VR_TARGET_X && vr <= PV_VR_START_Z) {
    int is_start = vr >= PV_VR_START_X;
    int k = (int)(vr - (is_start ? PV_VR_START_X : PV_VR_TARGET_X));
    const char* what = is_start ? "start" : "target";
    static const char axis[3] = {'x', 'y', 'z'};
    if (is_start && inst->mode != PV_MODE_INSTANTIATED && inst->mode != PV_MODE_INIT) {
      pv_log(inst, PV_ERROR, "logError", "start.%c can only be set before initialization ends",
             axis[k]);
      return PV_ERROR;
    }
    if (!isfinite(value)) {
      pv_log(inst, PV_ERROR, "logError", "%s.%c = %g rejected: not a finite number", what,
             axis[k], value);
      return PV_ERROR;
    }
    if (value < cfg->target_min[k] || value > cfg->target_max[k]) {
      pv_log(inst, PV_ERROR, "logError",
             "%s.%c = %.9g m rejected: outside the workspace [%.9g, %.9g] m", what, axis[k],
             value, cfg->target_min[k], cfg->target_max[k]);
      return PV_ERROR;
    }
    if (is_start) {
      inst->start[k] = value;
    } else {
      inst->target[k] = value;
      inst->target_set = 1;
    }
    return PV_OK;
  }
  if (cfg->nhinge && vr >= PV_VR_ROT_TARGET_X && vr <= PV_VR_START_RZ) {
    return pv_set_hinge(inst, vr, value);
  }
  if (pv_is_variation(inst, vr)) {
    const pv_param* p = &cfg->param[vr - PV_VR_VARIATION0];
    if (inst->mode != PV_MODE_INSTANTIATED && inst->mode != PV_MODE_INIT) {
      pv_log(inst, PV_ERROR, "logError", "parameter %s can only be set before initialization ends",
             p->name);
      return PV_ERROR;
    }
    if (!isfinite(value) || value < p->min || value > p->max) {
      pv_log(inst, PV_ERROR, "logError", "parameter %s = %g rejected: outside [%g, %g]", p->name,
             value, p->min, p->max);
      return PV_ERROR;
    }
    inst->var[vr - PV_VR_VARIATION0] = value;
    return PV_OK;
  }
  pv_log(inst, PV_ERROR, "logError", "no settable Real variable with value reference %u", vr);
  return PV_ERROR;
}

int pv_get_int(pv_instance* inst, uint32_t vr, int64_t* value) {
  if (vr == PV_VR_SEED) {
    *value = inst->seed;
    return PV_OK;
  }
  if (vr == PV_VR_STEPS) {
    *value = inst->steps_done;
    return PV_OK;
  }
  if (vr == PV_VR_EXPOSE) {
    *value = inst->expose;
    return PV_OK;
  }
  pv_log(inst, PV_ERROR, "logError", "no Integer variable with value reference %u", vr);
  return PV_ERROR;
}

int pv_set_int(pv_instance* inst, uint32_t vr, int64_t value) {
  if (vr == PV_VR_EXPOSE) {
    if (!inst->want_render) {
      pv_log(inst, PV_ERROR, "logError", "camera.expose: this instance renders no cameras");
      return PV_ERROR;
    }
    if (value < 0) {
      pv_log(inst, PV_ERROR, "logError", "camera.expose = %lld rejected: a counter >= 0",
             (long long)value);
      return PV_ERROR;
    }
    inst->expose = value;
    return PV_OK;
  }
  if (vr != PV_VR_SEED) {
    pv_log(inst, PV_ERROR, "logError", "no settable Integer variable with value reference %u", vr);
    return PV_ERROR;
  }
  if (inst->mode != PV_MODE_INSTANTIATED && inst->mode != PV_MODE_INIT) {
    pv_log(inst, PV_ERROR, "logError", "seed can only be set before initialization ends");
    return PV_ERROR;
  }
  if (value < -1 || value > 2147483647LL) {
    pv_log(inst, PV_ERROR, "logError", "seed = %lld rejected: must be -1 or a seed >= 0",
           (long long)value);
    return PV_ERROR;
  }
  inst->seed = value;
  return PV_OK;
}

int pv_get_bool(pv_instance* inst, uint32_t vr, int* value) {
  if (vr == PV_VR_INSERTED) {
    *value = inst->d->sensordata[inst->depth_adr] > inst->cfg.inserted_depth;
    return PV_OK;
  }
  pv_log(inst, PV_ERROR, "logError", "no Boolean variable with value reference %u", vr);
  return PV_ERROR;
}

int pv_get_crop(pv_instance* inst, uint32_t vr, const uint8_t** bytes, size_t* nbytes) {
  int j;
  if ((vr == PV_VR_EYE || vr == PV_VR_EYE_BINARY) && inst->cfg.eye) {
    if (!inst->want_render) {
      pv_log(inst, PV_ERROR, "logError", "this instance was created without cameras");
      return PV_ERROR;
    }
    return pv_render_eye(inst, bytes, nbytes);
  }
  if (vr >= PV_VR_CROP0 && vr < (uint32_t)(PV_VR_CROP0 + inst->cfg.ncam)) j = (int)(vr - PV_VR_CROP0);
  else if (vr >= PV_VR_CROP_BINARY0 && vr < (uint32_t)(PV_VR_CROP_BINARY0 + inst->cfg.ncam))
    j = (int)(vr - PV_VR_CROP_BINARY0);
  else {
    pv_log(inst, PV_ERROR, "logError", "no camera crop with value reference %u", vr);
    return PV_ERROR;
  }
  if (!inst->want_render) {
    pv_log(inst, PV_ERROR, "logError", "%s",
           inst->cfg.render ? "this instance was created without cameras"
                            : "this FMU was exported without camera outputs");
    return PV_ERROR;
  }
  return pv_render_crop(inst, j, bytes, nbytes);
}

int pv_get_covered(pv_instance* inst, uint32_t vr, double* value) {
  const int eye = vr == PV_VR_EYE_COVERED && inst->cfg.eye;
  if (!eye && (vr < PV_VR_COVERED0 || vr >= (uint32_t)(PV_VR_COVERED0 + inst->cfg.ncam))) {
    pv_log(inst, PV_ERROR, "logError", "no covered fraction with value reference %u", vr);
    return PV_ERROR;
  }
  if (!inst->want_render) {
    pv_log(inst, PV_ERROR, "logError", "%s",
           inst->cfg.render ? "this instance was created without cameras"
                            : "this FMU was exported without camera outputs");
    return PV_ERROR;
  }
  if (eye) return pv_render_eye_covered(inst, value);
  return pv_render_covered(inst, (int)(vr - PV_VR_COVERED0), value);
}

/* ---------------------------------------------------------------- FMU state
 * Layout (native byte order, this machine only):
 *   magic "PVST" | u32 version | u32 nparam | u32 nstate | u32 nsensordata | u32 flags
 *   | u64 state signature
 *   f64 t_start | f64 t_master | i64 steps_done | i64 seed | u64 warned_bits
 *   i64 target_set | f64 target[3] | f64 start[3] | i64 captures
 *   i64 capture_index | i64 expose | i64 expose_seen | i64 exp_elapsed | i64 exp_next
 *   | i64 exp_capture | f64 exp_t0 | f64 capture_time (version 3)
 *   | f64 var[nparam] | f64 mjstate[nstate] | f64 sensordata[nsensordata]
 *   | f64 rot_target[3], the hinges' targets, then f64 start_rot[3], their start angles
 *     (the turning eye-in-hand export only: its pegvs.cfg has "hinges"; the hinges' angles,
 *     speeds and controls are in mjstate)
 *   | u32 sums of the open exposure, every camera's image in turn, then f64 covered[ncam],
 *     the open exposure's covered fractions (flags & PV_ST_EXPOSING; version 4)
 *   | u8 crops of the last finished exposure, every camera's in turn, then f64 covered[ncam],
 *     its covered fractions (flags & PV_ST_EXPOSED; version 4)
 * The capture count travels with the state: after a restore the next new state rendered
 * is capture number `captures`, as it would have been; a state whose capture was made
 * (PV_ST_CAPTURED) is that capture again, its lights, occluders and noise.
 * The sensor values are kept so that the outputs after a restore are exactly those seen
 * when the state was taken (MuJoCo computes them before the last integration).
 *
 * An exposure open when the state is taken travels with it (its trigger counter, sub-frame
 * counter, start, capture and the sums of the sub-frames so far), and so do the crops of
 * the last finished exposure (the crop outputs of a triggered camera): restoring gives the
 * same sub-frames, crops, covered fractions and mid-exposure time as going on from the save
 * (an exposure's covered fractions are measured when it begins, so they travel with it;
 * those of a state's own capture are measured again on need, from the same capture of the
 * same state), and a state saved with no exposure open closes the one open in the
 * instance.  The size therefore
 * depends on the flags in the header, not on the FMU alone: the sums are 4 bytes per
 * image value (the LED card: 2 cameras of 160 x 160 px, 614,400 bytes) against a state of
 * under a kilobyte without them, and a master that saves the state at every communication
 * point (rollback) saves it mostly outside exposures; reserving the sums in every state
 * would make each one hundreds of times larger.  The size is still exact: the FMU's
 * dimensions and the header's flags fix it, and pv_state_check (also used by the
 * wrappers' deserialization) accepts a buffer only of that size. */

#define PV_STATE_SIG mjSTATE_INTEGRATION
#define PV_STATE_VERSION 5u
#define PV_STATE_MUJOCO 16 /* bytes of the MuJoCo version string in the header */

enum {
  PV_ST_EXPOSING = 1u, /* an exposure is open: its sums follow */
  PV_ST_EXPOSED = 2u,  /* an exposure was triggered since the reset: its crops follow */
  PV_ST_CAPTURED = 4u, /* the state was captured: capture_index is its capture */
  PV_ST_FLAGS = 7u
};

typedef struct {
  char magic[4];
  uint32_t version, nparam, nstate, nsensordata, flags;
  uint64_t sig;
  double t_start, t_master;
  int64_t steps_done, seed;
  uint64_t warned_bits;
  int64_t target_set;
  double target[3], start[3];
  int64_t captures;
  int64_t capture_index, expose, expose_seen, exp_elapsed, exp_next, exp_capture;
  double exp_t0, capture_time;
  char mujoco[PV_STATE_MUJOCO]; /* mj_versionString() of the library that saved it */
} pv_state_header;

/* Doubles after the sensor values: the hinges' targets and start angles of a turning export
 * (else none). */
static size_t pv_state_extra(const pv_instance* inst) { return inst->cfg.nhinge ? 6u : 0u; }

static size_t pv_state_size_for(const pv_instance* inst, uint32_t flags) {
  size_t nstate = (size_t)mj_stateSize(inst->m, PV_STATE_SIG);
  size_t n = sizeof(pv_state_header) +
             sizeof(double) * ((size_t)inst->cfg.nparam + nstate + (size_t)inst->m->nsensordata +
                               pv_state_extra(inst));
  if (flags & PV_ST_EXPOSING) n += pv_exposure_sums_size(inst);
  if (flags & PV_ST_EXPOSED) n += pv_exposure_crops_size(inst);
  return n;
}

static uint32_t pv_state_flags(const pv_instance* inst) {
  uint32_t flags = 0;
  if (inst->render && inst->exposing) flags |= PV_ST_EXPOSING;
  if (inst->render && inst->exposed) flags |= PV_ST_EXPOSED;
  if (inst->capture_gen != 0 && inst->capture_gen == inst->generation) flags |= PV_ST_CAPTURED;
  return flags;
}

size_t pv_state_size(const pv_instance* inst) { return pv_state_size_for(inst, pv_state_flags(inst)); }

int pv_state_get(pv_instance* inst, uint8_t* buffer, size_t size) {
  const uint32_t flags = pv_state_flags(inst);
  if (size < pv_state_size_for(inst, flags)) {
    pv_log(inst, PV_ERROR, "logError", "state buffer too small");
    return PV_ERROR;
  }
  pv_state_header h;
  memset(&h, 0, sizeof(h));
  memcpy(h.magic, "PVST", 4);
  h.version = PV_STATE_VERSION;
  h.nparam = (uint32_t)inst->cfg.nparam;
  h.nstate = (uint32_t)mj_stateSize(inst->m, PV_STATE_SIG);
  h.sig = PV_STATE_SIG;
  h.nsensordata = (uint32_t)inst->m->nsensordata;
  h.flags = flags;
  h.t_start = inst->t_start;
  h.t_master = inst->t_master;
  h.steps_done = inst->steps_done;
  h.seed = inst->seed;
  h.warned_bits = inst->warned_bits;
  h.target_set = inst->target_set;
  memcpy(h.target, inst->target, sizeof(h.target));
  memcpy(h.start, inst->start, sizeof(h.start));
  h.captures = inst->captures;
  h.capture_index = inst->capture_index;
  h.expose = inst->expose;
  h.expose_seen = inst->expose_seen;
  h.exp_elapsed = inst->exp_elapsed;
  h.exp_next = inst->exp_next;
  h.exp_capture = inst->exp_capture;
  h.exp_t0 = inst->exp_t0;
  h.capture_time = inst->capture_time;
  strncpy(h.mujoco, mj_versionString(), PV_STATE_MUJOCO - 1);
  memcpy(buffer, &h, sizeof(h));
  double* p = (double*)(void*)(buffer + sizeof(h));
  memcpy(p, inst->applied_var, sizeof(double) * h.nparam);
  mj_getState(inst->m, inst->d, p + h.nparam, PV_STATE_SIG);
  memcpy(p + h.nparam + h.nstate, inst->d->sensordata, sizeof(double) * h.nsensordata);
  double* extra = p + h.nparam + h.nstate + h.nsensordata;
  if (pv_state_extra(inst)) {
    memcpy(extra, inst->rot_target, sizeof(inst->rot_target));
    memcpy(extra + 3, inst->start_rot, sizeof(inst->start_rot));
  }
  uint8_t* sums = (uint8_t*)(extra + pv_state_extra(inst));
  uint8_t* crops = sums + ((flags & PV_ST_EXPOSING) ? pv_exposure_sums_size(inst) : 0);
  pv_exposure_save(inst, (flags & PV_ST_EXPOSING) ? sums : NULL,
                   (flags & PV_ST_EXPOSED) ? crops : NULL);
  return PV_OK;
}

int pv_state_check(const pv_instance* inst, const uint8_t* buffer, size_t size) {
  pv_state_header h;
  if (size < 8) {
    pv_log(inst, PV_ERROR, "logError", "FMU state truncated: %zu bytes, not even a header", size);
    return PV_ERROR;
  }
  memcpy(&h, buffer, 8); /* magic and version: every version starts with them */
  if (memcmp(h.magic, "PVST", 4) != 0) {
    pv_log(inst, PV_ERROR, "logError", "not a pegvs FMU state (%zu bytes, no PVST magic)", size);
    return PV_ERROR;
  }
  if (h.version != PV_STATE_VERSION) {
    pv_log(inst, PV_ERROR, "logError",
           "FMU state of version %u: this FMU reads version %u only (a state saved by another "
           "build of the pegvs FMU)",
           h.version, PV_STATE_VERSION);
    return PV_ERROR;
  }
  if (size < sizeof(h)) {
    pv_log(inst, PV_ERROR, "logError", "FMU state truncated: %zu bytes, its header has %zu",
           size, sizeof(h));
    return PV_ERROR;
  }
  memcpy(&h, buffer, sizeof(h));
  h.mujoco[PV_STATE_MUJOCO - 1] = '\0';
  if (strncmp(h.mujoco, mj_versionString(), PV_STATE_MUJOCO - 1) != 0) {
    pv_log(inst, PV_ERROR, "logError",
           "FMU state saved under MuJoCo %s: this FMU runs MuJoCo %s (a state holds MuJoCo's "
           "integration state, which only the same MuJoCo restores)",
           h.mujoco, mj_versionString());
    return PV_ERROR;
  }
  size_t nstate = (size_t)mj_stateSize(inst->m, PV_STATE_SIG);
  if (h.nparam != (uint32_t)inst->cfg.nparam || h.nstate != nstate || h.sig != PV_STATE_SIG ||
      h.nsensordata != (uint32_t)inst->m->nsensordata) {
    pv_log(inst, PV_ERROR, "logError",
           "FMU state does not belong to this FMU (%u parameters, %u state and %u sensor values; "
           "this FMU has %d, %zu and %lld)",
           h.nparam, h.nstate, h.nsensordata, inst->cfg.nparam, nstate,
           (long long)inst->m->nsensordata);
    return PV_ERROR;
  }
  if (h.flags & ~(uint32_t)PV_ST_FLAGS) {
    pv_log(inst, PV_ERROR, "logError", "FMU state has unknown flags 0x%x", h.flags);
    return PV_ERROR;
  }
  size_t want = pv_state_size_for(inst, h.flags);
  if (size != want) {
    pv_log(inst, PV_ERROR, "logError", "FMU state %s: %zu bytes, its header says %zu%s",
           size < want ? "truncated" : "too long", size, want,
           (h.flags & PV_ST_EXPOSING) ? " (with an open exposure's sums)" : "");
    return PV_ERROR;
  }
  if ((h.flags & (PV_ST_EXPOSING | PV_ST_EXPOSED)) && !inst->want_render) {
    pv_log(inst, PV_ERROR, "logError",
           "FMU state holds a camera exposure, but this instance renders no cameras");
    return PV_ERROR;
  }
  if ((h.flags & PV_ST_EXPOSING) &&
      (!(h.flags & PV_ST_EXPOSED) || h.exp_next < 0 || h.exp_next > inst->cfg.subframes ||
       h.exp_elapsed < 0 || h.exp_elapsed > inst->cfg.exposure_steps || h.exp_capture < 0 ||
       h.exp_capture >= h.captures)) {
    pv_log(inst, PV_ERROR, "logError",
           "FMU state has an inconsistent open exposure (sub-frame %lld of %d after %lld of %d "
           "steps, capture %lld of %lld)",
           (long long)h.exp_next, inst->cfg.subframes, (long long)h.exp_elapsed,
           inst->cfg.exposure_steps, (long long)h.exp_capture, (long long)h.captures);
    return PV_ERROR;
  }
  if (h.expose < 0 || h.expose_seen < 0) {
    pv_log(inst, PV_ERROR, "logError", "FMU state has a negative exposure counter");
    return PV_ERROR;
  }
  return PV_OK;
}

typedef struct {
  const pv_state_header* h;
  const double* var;
  const double* mjstate;
  const double* sensordata;
  const double* hinges; /* rot_target[3], start_rot[3]; NULL: not a turning export */
  const uint8_t* sums;   /* NULL: no open exposure */
  const uint8_t* crops;  /* NULL: no exposure since the reset */
} pv_set_state_args;

static int pv_state_set_impl(pv_instance* inst, void* arg) {
  pv_set_state_args* a = (pv_set_state_args*)arg;
  const pv_state_header* h = a->h;
  /* first what may fail without MuJoCo's help (the renderer, on a fresh instance) */
  if (pv_exposure_load(inst, a->sums, a->crops) != PV_OK) return PV_ERROR;
  size_t nvar = (size_t)inst->cfg.nparam;
  if (memcmp(a->var, inst->applied_var, sizeof(double) * nvar) != 0) {
    if (pv_apply_variation(inst, a->var) != PV_OK) return PV_ERROR;
  }
  memcpy(inst->var, a->var, sizeof(double) * nvar);
  mj_resetData(inst->m, inst->d);
  mj_setState(inst->m, inst->d, a->mjstate, PV_STATE_SIG);
  mj_forward(inst->m, inst->d);
  memcpy(inst->d->sensordata, a->sensordata, sizeof(double) * (size_t)inst->m->nsensordata);
  inst->t_start = h->t_start;
  inst->t_master = h->t_master;
  inst->steps_done = h->steps_done;
  inst->seed = h->seed;
  inst->warned_bits = h->warned_bits;
  inst->target_set = (int)h->target_set;
  memcpy(inst->target, h->target, sizeof(inst->target));
  memcpy(inst->start, h->start, sizeof(inst->start));
  if (a->hinges) {
    memcpy(inst->rot_target, a->hinges, sizeof(inst->rot_target));
    memcpy(inst->start_rot, a->hinges + 3, sizeof(inst->start_rot));
  }
  inst->captures = h->captures;
  inst->expose = h->expose;
  inst->expose_seen = h->expose_seen;
  inst->exposing = (h->flags & PV_ST_EXPOSING) != 0;
  inst->exposed = (h->flags & PV_ST_EXPOSED) != 0;
  inst->exp_elapsed = h->exp_elapsed;
  inst->exp_next = (int)h->exp_next;
  inst->exp_capture = h->exp_capture;
  inst->exp_t0 = h->exp_t0;
  inst->capture_time = h->capture_time;
  inst->generation++;
  /* the model shows the capture the state was in: the open exposure's (its sub-frames to
     come) or the state's own, as when the state was taken */
  if (inst->exposing) pv_capture_show(inst, h->exp_capture);
  else if (h->flags & PV_ST_CAPTURED) pv_capture_show(inst, h->capture_index);
  inst->capture_index = h->capture_index;
  inst->capture_gen = (h->flags & PV_ST_CAPTURED) ? inst->generation : 0;
  return PV_OK;
}

int pv_state_set(pv_instance* inst, const uint8_t* buffer, size_t size) {
  if (pv_state_check(inst, buffer, size) != PV_OK) return PV_ERROR;
  pv_state_header h;
  memcpy(&h, buffer, sizeof(h));
  /* copy out of the (possibly unaligned) buffer */
  size_t nd = (size_t)h.nparam + h.nstate + h.nsensordata + pv_state_extra(inst);
  double* vals = malloc(sizeof(double) * (nd ? nd : 1));
  if (!vals) return PV_ERROR;
  memcpy(vals, buffer + sizeof(h), sizeof(double) * nd);
  const uint8_t* sums = buffer + sizeof(h) + sizeof(double) * nd;
  const uint8_t* crops = sums + ((h.flags & PV_ST_EXPOSING) ? pv_exposure_sums_size(inst) : 0);
  pv_set_state_args a = {&h,
                         vals,
                         vals + h.nparam,
                         vals + h.nparam + h.nstate,
                         pv_state_extra(inst) ? vals + h.nparam + h.nstate + h.nsensordata : NULL,
                         (h.flags & PV_ST_EXPOSING) ? sums : NULL,
                         (h.flags & PV_ST_EXPOSED) ? crops : NULL};
  int status = pv_guarded(inst, pv_state_set_impl, &a);
  pv_render_after_guard(inst);
  free(vals);
  if (status == PV_OK) inst->mode = PV_MODE_STEP;
  return status;
}
