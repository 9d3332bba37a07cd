/* The plant's conditions in the FMU: plant/sim/conditions.py and plant/sim/variation.py
 * (writes 6 to 9) re-implemented operation for operation, so that the same parameters give
 * the same model and the same crops bit for bit; in the turning eye-in-hand export also
 * plant/sim/eye_plant.py EyePlant._place_eye_conditions (the eye view's lamps, dimming and
 * occluder), so that its eye image is EyePlant.render_eye's bit for bit.  Built with -ffp-contract=off: every
 * double expression below rounds like Python's, in the same order; sin, cos and sqrt are
 * libm's on both sides; the image noise is integer arithmetic.
 *
 * The counter-based generator (conditions.py's docstring):
 *   mix64(z)        splitmix64's finaliser
 *   key(s, c, t)    mix64(mix64(mix64(s ^ SALT) + (c + 1) G) + (t + 1) G)
 *   draw(key, k)    mix64(key + (k + 1) G);  uniform = (draw >> 11) * 2^-53 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "pegvs_internal.h"

#define PV_GOLDEN 0x9E3779B97F4A7C15ULL
#define PV_SALT 0x7065677673434E44ULL
#define PV_TAU 6.283185307179586
#define PV_STREAM_LIGHTS 1
#define PV_STREAM_OCCLUDERS 2
#define PV_STREAM_NOISE 3
#define PV_STREAM_PIXELS0 16
#define PV_IRWIN_HALL_MEAN 131070
#define PV_NOISE_SHIFT 26
#define PV_SIGMA_SCALE (67108864.0 / 37837.0)

static inline uint64_t pv_mix64(uint64_t z) {
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}

static uint64_t pv_key(uint64_t seed, int64_t capture, int stream) {
  uint64_t k = pv_mix64(seed ^ PV_SALT);
  k = pv_mix64(k + ((uint64_t)capture + 1u) * PV_GOLDEN);
  return pv_mix64(k + ((uint64_t)stream + 1u) * PV_GOLDEN);
}

static inline uint64_t pv_draw(uint64_t key, uint64_t k) {
  return pv_mix64(key + (k + 1u) * PV_GOLDEN);
}

static inline double pv_uniform(uint64_t key, uint64_t k) {
  return (double)(pv_draw(key, k) >> 11) * 0x1p-53;
}

/* numpy's norm of a short float64 vector: a chain of fused multiply-adds from 0 (OpenBLAS
 * ddot on this CPU) */
double pv_norm(const double* v, int n) {
  double s = 0.0;
  for (int i = 0; i < n; i++) s = fma(v[i], v[i], s);
  return sqrt(s);
}

static const double* pv_cond(const pv_instance* inst, const double* var) {
  return var + 5 + 2 * inst->cfg.npins + 6 * inst->cfg.ncam;
}

/* ------------------------------------------------------------------ ids */

int pv_find_condition_ids(pv_instance* inst) {
  const mjModel* m = inst->m0;
  const pv_config* cfg = &inst->cfg;
  char name[PV_NAME + 16];
  for (int i = 0; i < cfg->nlocal; i++) {
    snprintf(name, sizeof(name), "local%d", i);
    if ((inst->local_id[i] = mj_name2id(m, mjOBJ_LIGHT, name)) < 0) goto missing;
  }
  inst->shadow_id = -1;
  if (cfg->shadow) {
    snprintf(name, sizeof(name), "shadow");
    if ((inst->shadow_id = mj_name2id(m, mjOBJ_LIGHT, name)) < 0) goto missing;
  }
  inst->clutter_id = -1;
  if (cfg->nclutter > 0) {
    snprintf(name, sizeof(name), "clutter");
    if ((inst->clutter_id = mj_name2id(m, mjOBJ_BODY, name)) < 0) goto missing;
    for (int k = 0; k < cfg->nclutter; k++) {
      snprintf(name, sizeof(name), "clutter%d", k);
      if ((inst->clutter_body[k] = mj_name2id(m, mjOBJ_BODY, name)) < 0) goto missing;
    }
  }
  for (int j = 0; j < cfg->nocc; j++) {
    for (int s = 0; s < PV_OCC_SLOTS; s++) {
      snprintf(name, sizeof(name), "occ%d_%d", j, s);
      if ((inst->occ_body[j][s] = mj_name2id(m, mjOBJ_BODY, name)) < 0) goto missing;
      if ((inst->occ_geom[j][s] = mj_name2id(m, mjOBJ_GEOM, name)) < 0) goto missing;
    }
  }
  for (int i = 0; i < cfg->eye_nlamp; i++) {
    snprintf(name, sizeof(name), "%s%d", cfg->eye_lamp_prefix, i);
    if ((inst->eye_lamp_id[i] = mj_name2id(m, mjOBJ_LIGHT, name)) < 0) goto missing;
  }
  for (int i = 0; i < cfg->eye_ndimmed; i++) {
    snprintf(name, sizeof(name), "%s", cfg->eye_dimmed[i]);
    if ((inst->eye_dimmed_id[i] = mj_name2id(m, mjOBJ_LIGHT, name)) < 0) goto missing;
  }
  for (int s = 0; s < PV_OCC_SLOTS && cfg->eye_occ; s++) {
    snprintf(name, sizeof(name), "%s%d", cfg->eye_occ_prefix, s);
    if ((inst->eye_occ_body[s] = mj_name2id(m, mjOBJ_BODY, name)) < 0) goto missing;
    if ((inst->eye_occ_geom[s] = mj_name2id(m, mjOBJ_GEOM, name)) < 0) goto missing;
  }
  return PV_OK;
missing:
  pv_log(inst, PV_ERROR, "logError", "model has no '%s' (the conditions of pegvs.cfg)", name);
  return PV_ERROR;
}

/* ------------------------------------------------------ per insertion (variation.py 6-9) */

void pv_apply_conditions(pv_instance* inst, const double* var) {
  const pv_config* cfg = &inst->cfg;
  if (!cfg->conditions) return;
  mjModel* m = inst->m;
  const double* c = pv_cond(inst, var);
  /* the eye view's dimmed lights as the variation left them (EyePlant._undimmed) */
  for (int i = 0; i < cfg->eye_ndimmed; i++) {
    const int id = inst->eye_dimmed_id[i];
    for (int k = 0; k < 3; k++) {
      inst->eye_undimmed[i][0][k] = m->light_diffuse[3 * id + k];
      inst->eye_undimmed[i][1][k] = m->light_ambient[3 * id + k];
    }
  }
  for (int k = 0; k < 3; k++) {
    inst->eye_head_undimmed[0][k] = m->vis.headlight.diffuse[k];
    inst->eye_head_undimmed[1][k] = m->vis.headlight.ambient[k];
  }
  /* 6. the part's yaw and tilt */
  double yaw = c[PV_C_YAW], tx = c[PV_C_TILT_X], ty = c[PV_C_TILT_Y];
  double qy[4] = {cos(yaw / 2), 0.0, 0.0, sin(yaw / 2)};
  double theta = sqrt(tx * tx + ty * ty);
  double qt[4] = {1.0, 0.0, 0.0, 0.0};
  if (theta > 0.0) {
    double s = sin(theta / 2);
    qt[0] = cos(theta / 2);
    qt[1] = s * tx / theta;
    qt[2] = s * ty / theta;
  }
  mju_mulQuat(&m->body_quat[4 * inst->part_id], qt, qy);
  /* 7. the board's height */
  m->body_pos[3 * inst->board_id + 2] = c[PV_C_HEIGHT];
  /* 8. the shadow light */
  if (inst->shadow_id >= 0) {
    int i = inst->shadow_id;
    double intensity = c[PV_C_SHADOW_I];
    for (int k = 0; k < 3; k++) {
      double d = c[PV_C_SHADOW_D + k];
      m->light_dir[3 * i + k] = d;
      m->light_pos[3 * i + k] = 0.0 - cfg->shadow_distance * d;
      m->light_diffuse[3 * i + k] = (float)intensity;
    }
    m->light_active[i] = intensity > 0 ? 1 : 0;
  }
  /* 9. the clutter */
  if (inst->clutter_id >= 0) {
    double psi = c[PV_C_CLUTTER_YAW];
    double* q = &m->body_quat[4 * inst->clutter_id];
    q[0] = cos(psi / 2);
    q[1] = 0.0;
    q[2] = 0.0;
    q[3] = sin(psi / 2);
    for (int k = 0; k < cfg->nclutter; k++) {
      if (!(c[PV_C_SLOTS + k] > 0.0)) {
        double* z = &m->body_pos[3 * inst->clutter_body[k] + 2];
        *z = *z - cfg->clutter_hide;
      }
    }
  }
}

/* ------------------------------------------------------ per capture */

static uint64_t pv_capture_seed(const pv_instance* inst) {
  return (uint64_t)(int64_t)pv_cond(inst, inst->applied_var)[PV_C_SEED];
}

typedef struct {
  int slot;
  double a0, a1, b0, b1;
} pv_rect;

/* conditions.py _occluder: the boxes of the occluder of the camera drawn as j (its draws
 * 8 j ..) at this capture, placed in frame fr for the camera pose (c_true, q) into the bodies
 * and geoms body[s], geom[s]: each box's quaternion `quat`, or (NULL) q times the compiled
 * body's.  Returns whether the occluder is in view (CaptureDraw.occluded). */
static int pv_place_occluder(pv_instance* inst, const pv_occ_frame* fr, int j, uint64_t key,
                             double s_r, int ext, const double* c_true, const double* q,
                             const int* body, const int* geom, const double* quat) {
  const pv_config* cfg = &inst->cfg;
  mjModel* m = inst->m;
  double u[7];
  for (int i = 0; i < 7; i++) u[i] = pv_uniform(key, (uint64_t)(8 * j + i));
  int present[PV_OCC_SLOTS] = {0, 0, 0, 0};
  pv_rect rects[2];
  int nrect = 0;
  double p0[3] = {0.0, 0.0, 0.0};
  if (s_r > 0.0 && (ext || u[0] < cfg->occ_present)) {
    int kind = (int)(u[1] * 3.0);
    double f = s_r * (ext ? 1.0 : u[2]);
    int edge = (int)(u[3] * 4.0);
    double lam = cfg->occ_plane[0] + (cfg->occ_plane[1] - cfg->occ_plane[0]) * u[6];
    for (int k = 0; k < 3; k++) p0[k] = fr->h[k] + lam * (fr->c[k] - fr->h[k]);
    double side = fr->side * (1.0 - lam);
    double half = 0.5 * side;
    double far = half + side;
    if (kind == 0) {
      double width = f * side;
      double mid = -half + 0.5 * width + u[4] * (side - width);
      if (edge < 2) rects[nrect++] = (pv_rect){0, mid - 0.5 * width, mid + 0.5 * width, -far, far};
      else rects[nrect++] = (pv_rect){0, -far, far, mid - 0.5 * width, mid + 0.5 * width};
    } else if (kind == 1) {
      double depth = f * side;
      if (edge == 0) rects[nrect++] = (pv_rect){1, -far, -half + depth, -far, far};
      else if (edge == 1) rects[nrect++] = (pv_rect){1, half - depth, far, -far, far};
      else if (edge == 2) rects[nrect++] = (pv_rect){1, -far, far, -far, -half + depth};
      else rects[nrect++] = (pv_rect){1, -far, far, half - depth, far};
    } else {
      double delta = cfg->occ_depth[0] + (cfg->occ_depth[1] - cfg->occ_depth[0]) * u[5];
      double width = fmin(f * side / (2.0 * delta), 0.25 * side);
      double reach = delta * side;
      const double thirds[2] = {1.0 / 3.0, 2.0 / 3.0};
      for (int k = 0; k < 2; k++) {
        double mid = -half + thirds[k] * side;
        double lo = mid - 0.5 * width, hi = mid + 0.5 * width;
        if (edge == 0) rects[nrect++] = (pv_rect){2 + k, -far, -half + reach, lo, hi};
        else if (edge == 1) rects[nrect++] = (pv_rect){2 + k, half - reach, far, lo, hi};
        else if (edge == 2) rects[nrect++] = (pv_rect){2 + k, lo, hi, -far, -half + reach};
        else rects[nrect++] = (pv_rect){2 + k, lo, hi, half - reach, far};
      }
    }
  }
  for (int r = 0; r < nrect; r++) {
    const pv_rect* rc = &rects[r];
    double ac = 0.5 * (rc->a0 + rc->a1), bc = 0.5 * (rc->b0 + rc->b1);
    int b = body[rc->slot], g = geom[rc->slot];
    double rel[3], turned[3];
    for (int k = 0; k < 3; k++) {
      double first = p0[k] + ac * fr->u[k];
      double nominal = first + bc * fr->v[k];
      rel[k] = nominal - fr->c[k];
    }
    mju_rotVecQuat(turned, rel, q);
    for (int k = 0; k < 3; k++) m->body_pos[3 * b + k] = c_true[k] + turned[k];
    if (quat) for (int k = 0; k < 4; k++) m->body_quat[4 * b + k] = quat[k];
    else mju_mulQuat(&m->body_quat[4 * b], q, &inst->m0->body_quat[4 * b]);
    m->geom_size[3 * g + 0] = 0.5 * (rc->a1 - rc->a0);
    m->geom_size[3 * g + 1] = 0.5 * (rc->b1 - rc->b0);
    m->geom_size[3 * g + 2] = 0.5 * cfg->occ_thickness;
    present[rc->slot] = 1;
  }
  for (int s = 0; s < PV_OCC_SLOTS; s++) {
    if (present[s]) continue;
    int b = body[s];
    for (int k = 0; k < 3; k++) m->body_pos[3 * b + k] = cfg->occ_away[k];
  }
  return nrect > 0;
}

/* Fixed camera j's occluder, placed for the true camera (conditions.py CameraPose: its
 * centre, and the turn q from the nominal camera). */
static void pv_occluder(pv_instance* inst, int j, uint64_t key, double s_r, int ext) {
  const mjModel* m = inst->m;
  const int cam = inst->cam_id[j];
  double conj[4], q[4];
  mju_negQuat(conj, &inst->m0->cam_quat[4 * cam]);
  mju_mulQuat(q, &m->cam_quat[4 * cam], conj);
  inst->occ_in_view[j] = pv_place_occluder(inst, &inst->cfg.occ[j], j, key, s_r, ext,
                                           &m->cam_pos[3 * cam], q, inst->occ_body[j],
                                           inst->occ_geom[j], NULL);
}

/* eye_plant.py EyePlant._place_eye_conditions: the eye-in-hand view's lamps (stream
 * eye_lamp_stream), the dimming of the eye_dimmed lights and of the headlight, and its
 * occluder (conditions.draw_occluder: camera eye_occ_cam, the nominal pose of the frame). */
static void pv_eye_conditions(pv_instance* inst, const double* c, uint64_t seed, int ext) {
  const pv_config* cfg = &inst->cfg;
  mjModel* m = inst->m;
  const pv_occ_frame* f = &cfg->eye_occ_frame;
  const double strength = c[PV_C_S_LIGHTS] * cfg->range_lights;
  const uint64_t key = pv_key(seed, inst->capture_index, (int)cfg->eye_lamp_stream);
  for (int i = 0; i < cfg->eye_nlamp; i++) {
    double u[6];
    for (int k = 0; k < 6; k++) u[k] = pv_uniform(key, (uint64_t)(8 * i + k));
    double at[2] = {(u[0] - 0.5) * f->side, (u[1] - 0.5) * f->side};
    double lo = cfg->eye_lamp_height[0], hi = cfg->eye_lamp_height[1];
    double z = lo + (hi - lo) * u[4];
    double lean = cfg->eye_lamp_lean * z;
    double pos[3] = {f->h[0] + at[0], f->h[1] + at[1], f->h[2] + z};
    double aim[3] = {(2.0 * u[2] - 1.0) * lean, (2.0 * u[3] - 1.0) * lean, -z};
    double gain = cfg->eye_lamp_gain * strength * (ext ? 1.0 : u[5]);
    double norm = pv_norm(aim, 3);
    int id = inst->eye_lamp_id[i];
    for (int k = 0; k < 3; k++) {
      m->light_pos[3 * id + k] = pos[k];
      m->light_dir[3 * id + k] = aim[k] / norm;
      m->light_diffuse[3 * id + k] = (float)gain;
      m->light_specular[3 * id + k] = (float)gain;
    }
    m->light_active[id] = gain > 0 ? 1 : 0;
  }
  if (cfg->eye_ndimmed > 0) {
    double share = ext ? 1.0 : pv_uniform(key, (uint64_t)(8 * cfg->eye_nlamp));
    const float dim = (float)(1.0 - cfg->eye_dim * c[PV_C_S_LIGHTS] * share);
    for (int i = 0; i < cfg->eye_ndimmed; i++) {
      int id = inst->eye_dimmed_id[i];
      for (int k = 0; k < 3; k++) {
        m->light_diffuse[3 * id + k] = inst->eye_undimmed[i][0][k] * dim;
        m->light_ambient[3 * id + k] = inst->eye_undimmed[i][1][k] * dim;
      }
    }
    for (int k = 0; k < 3; k++) {
      m->vis.headlight.diffuse[k] = inst->eye_head_undimmed[0][k] * dim;
      m->vis.headlight.ambient[k] = inst->eye_head_undimmed[1][k] * dim;
    }
  }
  inst->eye_occ_in_view = 0;
  if (cfg->eye_occ) {
    const uint64_t okey = pv_key(seed, inst->capture_index, PV_STREAM_OCCLUDERS);
    const double one[4] = {1.0, 0.0, 0.0, 0.0};
    inst->eye_occ_in_view = pv_place_occluder(
        inst, f, cfg->eye_occ_cam, okey, c[PV_C_S_OCCLUDERS] * cfg->range_occluders, ext, f->c,
        one, inst->eye_occ_body, inst->eye_occ_geom, cfg->eye_quat);
  }
}

/* The lights and occluders of capture inst->capture_index written into inst->m: a pure
 * function of that index and the applied variation. */
static void pv_capture_writes(pv_instance* inst) {
  const pv_config* cfg = &inst->cfg;
  if (!cfg->conditions ||
      (cfg->nlocal == 0 && cfg->nocc == 0 && cfg->eye_nlamp == 0 && cfg->eye_ndimmed == 0 &&
       !cfg->eye_occ))
    return;
  const double* c = pv_cond(inst, inst->applied_var);
  const int ext = c[PV_C_EXTREME] > 0.5;
  const uint64_t seed = pv_capture_seed(inst);
  mjModel* m = inst->m;
  if (cfg->nlocal > 0) {
    uint64_t key = pv_key(seed, inst->capture_index, PV_STREAM_LIGHTS);
    double range = c[PV_C_S_LIGHTS] * cfg->range_lights;
    for (int i = 0; i < cfg->nlocal; i++) {
      double u[4];
      for (int k = 0; k < 4; k++) u[k] = pv_uniform(key, (uint64_t)(4 * i + k));
      double az = PV_TAU * u[0];
      double el = cfg->local_el[0] + (cfg->local_el[1] - cfg->local_el[0]) * u[1];
      double dist = cfg->local_dist[0] + (cfg->local_dist[1] - cfg->local_dist[0]) * u[2];
      double intensity = range * (ext ? 1.0 : u[3]);
      double ce = cos(el);
      double d[3] = {ce * cos(az), ce * sin(az), sin(el)};
      int id = inst->local_id[i];
      for (int k = 0; k < 3; k++) {
        m->light_pos[3 * id + k] = cfg->nominal_hole[k] + dist * d[k];
        m->light_dir[3 * id + k] = -d[k];
        m->light_diffuse[3 * id + k] = (float)intensity;
        m->light_specular[3 * id + k] = (float)intensity;
      }
      m->light_active[id] = intensity > 0 ? 1 : 0;
    }
  }
  if (cfg->nocc > 0) {
    uint64_t key = pv_key(seed, inst->capture_index, PV_STREAM_OCCLUDERS);
    double range = c[PV_C_S_OCCLUDERS] * cfg->range_occluders;
    for (int j = 0; j < cfg->nocc; j++) pv_occluder(inst, j, key, range, ext);
  }
  pv_eye_conditions(inst, c, seed, ext);
  mj_kinematics(m, inst->d);
  mj_camlight(m, inst->d);
}

void pv_capture(pv_instance* inst) {
  if (inst->capture_gen == inst->generation) return;
  inst->capture_index = inst->captures++;
  inst->capture_gen = inst->generation;
  pv_capture_writes(inst);
}

void pv_capture_show(pv_instance* inst, int64_t index) {
  inst->capture_index = index;
  pv_capture_writes(inst);
}

/* ------------------------------------------------------ image noise (conditions.apply_noise) */

/* floor(a / 2^s) for any sign (not relying on >> of a negative number) */
static inline int64_t pv_floor_shift(int64_t a, int s) {
  return a >= 0 ? a >> s : -(((-a) + ((INT64_C(1) << s) - 1)) >> s);
}

void pv_noise(const pv_instance* inst, int cam, uint8_t* rgb, int w, int h, uint8_t* scratch) {
  const pv_config* cfg = &inst->cfg;
  if (!cfg->conditions) return;
  const double* c = pv_cond(inst, inst->applied_var);
  const double s = c[PV_C_S_NOISE];
  const double read = s * cfg->range_read, shot = s * cfg->range_shot;
  const double gain_r = s * cfg->range_gain, defocus_r = s * cfg->range_defocus;
  if (!(fmax(fmax(read, shot), fmax(gain_r, defocus_r)) > 0.0)) return;
  const int ext = c[PV_C_EXTREME] > 0.5;
  const uint64_t seed = pv_capture_seed(inst);
  uint64_t key = pv_key(seed, inst->capture_index, PV_STREAM_NOISE);
  double ug = pv_uniform(key, (uint64_t)(4 * cam + 0));
  double ud = pv_uniform(key, (uint64_t)(4 * cam + 1));
  double us = pv_uniform(key, (uint64_t)(4 * cam + 2));
  double jitter = ext ? (us >= 0.5 ? 1.0 : -1.0) : 2.0 * ug - 1.0;
  double g = 1.0 + gain_r * jitter;
  int64_t gain = (int64_t)floor(g * 4096.0 + 0.5);
  double blur = defocus_r * (ext ? 1.0 : ud);
  int64_t t = (int64_t)floor(blur * 256.0 + 0.5);
  int64_t sigma[256];
  int have_sigma = read > 0.0 || shot > 0.0;
  for (int v = 0; v < 256 && have_sigma; v++) {
    double sd = sqrt(read * read + shot * (double)v);
    sigma[v] = (int64_t)floor(sd * PV_SIGMA_SCALE + 0.5);
  }
  const size_t n = (size_t)w * (size_t)h * 3;
  memcpy(scratch, rgb, n);
  uint64_t pkey = pv_key(seed, inst->capture_index, PV_STREAM_PIXELS0 + cam);
  for (int row = 0; row < h; row++) {
    const int y = h - 1 - row; /* rgb holds bottom-up rows; the draws count top-down */
    for (int x = 0; x < w; x++) {
      for (int ch = 0; ch < 3; ch++) {
        const size_t at = ((size_t)row * (size_t)w + (size_t)x) * 3 + (size_t)ch;
        int64_t v = scratch[at];
        if (t > 0) {
          int64_t b = 0;
          static const int wt[3] = {1, 2, 1};
          for (int dy = -1; dy <= 1; dy++) {
            int rr = row + dy < 0 ? 0 : (row + dy >= h ? h - 1 : row + dy);
            for (int dx = -1; dx <= 1; dx++) {
              int xx = x + dx < 0 ? 0 : (x + dx >= w ? w - 1 : x + dx);
              b += (int64_t)wt[dy + 1] * wt[dx + 1] *
                   scratch[((size_t)rr * (size_t)w + (size_t)xx) * 3 + (size_t)ch];
            }
          }
          v = ((256 - t) * 16 * v + t * b + 2048) >> 12;
        }
        v = (v * gain + 2048) >> 12;
        if (v > 255) v = 255;
        if (have_sigma) {
          uint64_t z = pv_draw(pkey, ((uint64_t)y * (uint64_t)w + (uint64_t)x) * 3u + (uint64_t)ch);
          int64_t sum = (int64_t)(z & 0xFFFF) + (int64_t)((z >> 16) & 0xFFFF) +
                        (int64_t)((z >> 32) & 0xFFFF) + (int64_t)(z >> 48);
          int64_t num = sigma[v] * (sum - PV_IRWIN_HALL_MEAN) + (INT64_C(1) << (PV_NOISE_SHIFT - 1));
          v += pv_floor_shift(num, PV_NOISE_SHIFT);
        }
        rgb[at] = (uint8_t)(v < 0 ? 0 : (v > 255 ? 255 : v));
      }
    }
  }
}
