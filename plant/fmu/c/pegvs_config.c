/* Parser of resources/pegvs.cfg: one "key value..." entry per line, '#' starts a comment.
 * The file is written by plant/fmu/export.py from the card and the compiled MJCF. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "pegvs_internal.h"

#define MAX_TOKENS 300

static int tokenize(char* line, char** tok) {
  int n = 0;
  char* hash = strchr(line, '#');
  if (hash) *hash = 0;
  char* save = NULL; /* strtok_r: instances may load their configurations on several threads */
  for (char* p = strtok_r(line, " \t\r\n", &save); p && n < MAX_TOKENS;
       p = strtok_r(NULL, " \t\r\n", &save)) {
    tok[n++] = p;
  }
  return n;
}

static int parse_double(const char* s, double* out) {
  char* end = NULL;
  errno = 0;
  *out = strtod(s, &end);
  return errno == 0 && end && *end == 0 && end != s;
}

static int parse_int(const char* s, int64_t* out) {
  char* end = NULL;
  errno = 0;
  *out = strtoll(s, &end, 10);
  return errno == 0 && end && *end == 0 && end != s;
}

static void copy_name(char* dst, const char* src) {
  snprintf(dst, PV_NAME, "%s", src);
}

static int find_param(const pv_config* cfg, const char* name) {
  for (int i = 0; i < cfg->nparam; i++) {
    if (strcmp(cfg->param[i].name, name) == 0) return i;
  }
  return -1;
}

#define FAIL(...)                                                             \
  do {                                                                        \
    char why_[512];                                                           \
    snprintf(why_, sizeof(why_), __VA_ARGS__);                                \
    pv_log(inst, PV_ERROR, "logError", "%s:%d: %s", path, lineno, why_);      \
    goto fail;                                                                \
  } while (0)

#define NEED(count)                                                                 \
  do {                                                                              \
    if (n != (count)) FAIL("'%s' takes %d values, got %d", key, (count) - 1, n - 1); \
  } while (0)

#define DOUBLE(i, dst)                                                       \
  do {                                                                       \
    if (!parse_double(tok[i], &(dst))) FAIL("'%s': not a number: %s", key, tok[i]); \
  } while (0)

int pv_config_load(pv_instance* inst, const char* path) {
  pv_config* cfg = &inst->cfg;
  memset(cfg, 0, sizeof(*cfg));
  cfg->crop_oversample = 1;
  cfg->render = 1;
  cfg->subframes = 1;
  FILE* f = fopen(path, "r");
  if (!f) {
    pv_log(inst, PV_ERROR, "logError", "cannot open %s: %s", path, strerror(errno));
    return PV_ERROR;
  }
  static __thread char line[32768];
  char* tok[MAX_TOKENS];
  int lineno = 0, have_version = 0, seed_rows = 0;
  while (fgets(line, sizeof(line), f)) {
    lineno++;
    int n = tokenize(line, tok);
    if (n == 0) continue;
    const char* key = tok[0];
    if (strcmp(key, "pegvs_config") == 0) {
      NEED(2);
      if (strcmp(tok[1], "1") != 0) FAIL("unsupported config version %s", tok[1]);
      have_version = 1;
    } else if (strcmp(key, "guid") == 0) {
      NEED(2);
      copy_name(cfg->guid, tok[1]);
    } else if (strcmp(key, "model") == 0) {
      NEED(2);
      copy_name(cfg->model_file, tok[1]);
    } else if (strcmp(key, "actuators") == 0) {
      NEED(4);
      for (int k = 0; k < 3; k++) copy_name(cfg->actuator[k], tok[1 + k]);
    } else if (strcmp(key, "target_min") == 0 || strcmp(key, "target_max") == 0 ||
               strcmp(key, "start_position") == 0 || strcmp(key, "nominal_hole") == 0) {
      NEED(4);
      double* dst = strcmp(key, "target_min") == 0   ? cfg->target_min
                    : strcmp(key, "target_max") == 0 ? cfg->target_max
                    : strcmp(key, "start_position") == 0 ? cfg->start_position
                                                       : cfg->nominal_hole;
      for (int k = 0; k < 3; k++) DOUBLE(1 + k, dst[k]);
    } else if (strcmp(key, "sensor_tcp") == 0) {
      NEED(2);
      copy_name(cfg->sensor_tcp, tok[1]);
    } else if (strcmp(key, "sensor_force") == 0 || strcmp(key, "sensor_depth") == 0) {
      /* sensor_force NAME COMPONENT: the output is sensordata[adr + COMPONENT] */
      NEED(3);
      int force = strcmp(key, "sensor_force") == 0;
      int64_t comp;
      if (!parse_int(tok[2], &comp) || comp < 0 || comp > 2) FAIL("bad component %s", tok[2]);
      copy_name(force ? cfg->sensor_force : cfg->sensor_depth, tok[1]);
      if (force) cfg->force_component = (int)comp;
      else cfg->depth_component = (int)comp;
    } else if (strcmp(key, "exposure") == 0) {
      /* exposure STEPS SUBFRAMES; absent in the pegvs.cfg of an FMU made before: 0 1 */
      NEED(3);
      int64_t steps, sub;
      if (!parse_int(tok[1], &steps) || steps < 0 || steps > 1000000) FAIL("bad exposure %s", tok[1]);
      if (!parse_int(tok[2], &sub) || sub < 1 || sub > 1000) FAIL("bad subframes %s", tok[2]);
      cfg->exposure_steps = (int)steps;
      cfg->subframes = (int)sub;
    } else if (strcmp(key, "inserted_depth") == 0) {
      NEED(2);
      DOUBLE(1, cfg->inserted_depth);
    } else if (strcmp(key, "hole_site") == 0) {
      NEED(2);
      copy_name(cfg->hole_site, tok[1]);
    } else if (strcmp(key, "forward_before_output") == 0) {
      NEED(2);
      cfg->forward_before_output = strcmp(tok[1], "0") != 0;
    } else if (strcmp(key, "render_shadows") == 0) {
      NEED(2);
      cfg->render_shadows = strcmp(tok[1], "0") != 0;
    } else if (strcmp(key, "render") == 0) {
      /* render 0: an FMU exported without its camera outputs (no GL is ever opened) */
      NEED(2);
      cfg->render = strcmp(tok[1], "0") != 0;
    } else if (strcmp(key, "param") == 0) {
      /* param NAME START MIN MAX */
      NEED(5);
      if (cfg->nparam >= PV_MAX_VARIATION) FAIL("too many variation parameters");
      if (find_param(cfg, tok[1]) >= 0) FAIL("duplicate parameter %s", tok[1]);
      pv_param* p = &cfg->param[cfg->nparam];
      copy_name(p->name, tok[1]);
      DOUBLE(2, p->start);
      DOUBLE(3, p->min);
      DOUBLE(4, p->max);
      cfg->nparam++;
    } else if (strcmp(key, "variation_bodies") == 0) {
      /* variation_bodies PART BOARD */
      NEED(3);
      copy_name(cfg->part_body, tok[1]);
      copy_name(cfg->board_body, tok[2]);
    } else if (strcmp(key, "variation_pins") == 0) {
      NEED(2);
      int64_t np;
      if (!parse_int(tok[1], &np) || np < 0 || np > PV_MAX_PINS) FAIL("bad pin count %s", tok[1]);
      cfg->npins = (int)np;
    } else if (strcmp(key, "variation_lights") == 0) {
      if (n - 1 > PV_MAX_LIGHTS) FAIL("too many lights");
      cfg->nlights = n - 1;
      for (int k = 1; k < n; k++) copy_name(cfg->light[k - 1], tok[k]);
    } else if (strcmp(key, "seed_start") == 0) {
      NEED(2);
      if (!parse_int(tok[1], &cfg->seed_start)) FAIL("bad seed %s", tok[1]);
    } else if (strcmp(key, "seed_table") == 0) {
      NEED(2);
      int64_t rows;
      if (!parse_int(tok[1], &rows) || rows < 0 || rows > PV_MAX_SEEDS) FAIL("bad seed table size");
      if (cfg->nparam == 0 && rows > 0) FAIL("seed_table before the parameters");
      cfg->nseed = (int)rows;
      free(cfg->seed_ids);
      free(cfg->seed_values);
      cfg->seed_ids = calloc((size_t)rows + 1, sizeof(int64_t));
      cfg->seed_values = calloc(((size_t)rows + 1) * (size_t)cfg->nparam, sizeof(double));
      if (!cfg->seed_ids || !cfg->seed_values) FAIL("out of memory");
    } else if (strcmp(key, "seed") == 0) {
      /* seed S V1 .. VK */
      NEED(2 + cfg->nparam);
      if (seed_rows >= cfg->nseed) FAIL("more seed rows than seed_table announced");
      if (!parse_int(tok[1], &cfg->seed_ids[seed_rows])) FAIL("bad seed %s", tok[1]);
      for (int k = 0; k < cfg->nparam; k++) {
        DOUBLE(2 + k, cfg->seed_values[(size_t)seed_rows * (size_t)cfg->nparam + (size_t)k]);
      }
      seed_rows++;
    } else if (strcmp(key, "camera") == 0) {
      /* camera NAME WIDTH HEIGHT H00 .. H22 */
      NEED(13);
      if (cfg->ncam >= PV_MAX_CAMERAS) FAIL("too many cameras");
      pv_camera_cfg* c = &cfg->cam[cfg->ncam];
      copy_name(c->name, tok[1]);
      int64_t w, h;
      if (!parse_int(tok[2], &w) || !parse_int(tok[3], &h) || w <= 0 || h <= 0 || w > 8192 ||
          h > 8192)
        FAIL("bad camera image size");
      c->width = (int)w;
      c->height = (int)h;
      for (int k = 0; k < 9; k++) DOUBLE(4 + k, c->homography[k]);
      cfg->ncam++;
    } else if (strcmp(key, "conditions") == 0) {
      /* conditions 1: the condition parameters follow the variation's (pegvs_internal.h) */
      NEED(2);
      cfg->conditions = strcmp(tok[1], "0") != 0;
    } else if (strcmp(key, "condition_ranges") == 0) {
      /* condition_ranges LIGHTS OCCLUDERS READ SHOT GAIN DEFOCUS (the card's) */
      NEED(7);
      DOUBLE(1, cfg->range_lights);
      DOUBLE(2, cfg->range_occluders);
      DOUBLE(3, cfg->range_read);
      DOUBLE(4, cfg->range_shot);
      DOUBLE(5, cfg->range_gain);
      DOUBLE(6, cfg->range_defocus);
    } else if (strcmp(key, "local_lights") == 0) {
      /* local_lights N EL0 EL1 DIST0 DIST1 */
      NEED(6);
      int64_t nl;
      if (!parse_int(tok[1], &nl) || nl < 0 || nl > PV_MAX_LOCAL) FAIL("bad local light count");
      cfg->nlocal = (int)nl;
      DOUBLE(2, cfg->local_el[0]);
      DOUBLE(3, cfg->local_el[1]);
      DOUBLE(4, cfg->local_dist[0]);
      DOUBLE(5, cfg->local_dist[1]);
    } else if (strcmp(key, "shadow_light") == 0) {
      /* shadow_light DISTANCE: the model has the light "shadow" */
      NEED(2);
      cfg->shadow = 1;
      DOUBLE(1, cfg->shadow_distance);
    } else if (strcmp(key, "occluder_geometry") == 0) {
      /* occluder_geometry PRESENT PLANE0 PLANE1 DEPTH0 DEPTH1 THICKNESS AWAY_X AWAY_Y AWAY_Z */
      NEED(10);
      DOUBLE(1, cfg->occ_present);
      DOUBLE(2, cfg->occ_plane[0]);
      DOUBLE(3, cfg->occ_plane[1]);
      DOUBLE(4, cfg->occ_depth[0]);
      DOUBLE(5, cfg->occ_depth[1]);
      DOUBLE(6, cfg->occ_thickness);
      for (int k = 0; k < 3; k++) DOUBLE(7 + k, cfg->occ_away[k]);
    } else if (strcmp(key, "occluder_frame") == 0) {
      /* occluder_frame C3 H3 U3 V3 W3 SIDE, one per camera in order */
      NEED(17);
      if (cfg->nocc >= PV_MAX_CAMERAS) FAIL("too many occluder frames");
      pv_occ_frame* fr = &cfg->occ[cfg->nocc];
      double* dst[5] = {fr->c, fr->h, fr->u, fr->v, fr->w};
      for (int v = 0; v < 5; v++)
        for (int k = 0; k < 3; k++) DOUBLE(1 + 3 * v + k, dst[v][k]);
      DOUBLE(16, fr->side);
      cfg->nocc++;
    } else if (strcmp(key, "clutter") == 0) {
      /* clutter K HIDE: bodies clutter and clutter0 .. clutter{K-1} */
      NEED(3);
      int64_t k;
      if (!parse_int(tok[1], &k) || k < 0 || k > PV_MAX_CLUTTER) FAIL("bad clutter count");
      cfg->nclutter = (int)k;
      DOUBLE(2, cfg->clutter_hide);
    } else if (strcmp(key, "hinges") == 0) {
      /* hinges ACT_RX ACT_RY ACT_RZ: the turning TCP's position actuators (--eye-in-hand) */
      NEED(4);
      cfg->nhinge = 3;
      for (int k = 0; k < 3; k++) copy_name(cfg->hinge_actuator[k], tok[1 + k]);
    } else if (strcmp(key, "hinge_min") == 0 || strcmp(key, "hinge_max") == 0) {
      NEED(4);
      double* dst = strcmp(key, "hinge_min") == 0 ? cfg->hinge_min : cfg->hinge_max;
      for (int k = 0; k < 3; k++) DOUBLE(1 + k, dst[k]);
    } else if (strcmp(key, "eye") == 0) {
      /* eye NAME WIDTH HEIGHT: the eye-in-hand camera's image output */
      NEED(4);
      int64_t w, h;
      if (!parse_int(tok[2], &w) || !parse_int(tok[3], &h) || w <= 0 || h <= 0 || w > 8192 ||
          h > 8192)
        FAIL("bad eye-in-hand image size");
      cfg->eye = 1;
      copy_name(cfg->eye_name, tok[1]);
      cfg->eye_width = (int)w;
      cfg->eye_height = (int)h;
    } else if (strcmp(key, "eye_frame") == 0) {
      /* eye_frame C3 H3 U3 V3 W3 SIDE Q4: where the eye-in-hand view's lamps and occluder go
       * (eye_plant.py eye_occluder_frame) and the occluder bodies' quaternion */
      NEED(21);
      pv_occ_frame* fr = &cfg->eye_occ_frame;
      double* dst[5] = {fr->c, fr->h, fr->u, fr->v, fr->w};
      for (int v = 0; v < 5; v++)
        for (int k = 0; k < 3; k++) DOUBLE(1 + 3 * v + k, dst[v][k]);
      DOUBLE(16, fr->side);
      for (int k = 0; k < 4; k++) DOUBLE(17 + k, cfg->eye_quat[k]);
      cfg->eye_frame = 1;
    } else if (strcmp(key, "eye_lamps") == 0) {
      /* eye_lamps PREFIX N STREAM GAIN HEIGHT0 HEIGHT1 LEAN DIM: lights PREFIX0 .. */
      NEED(9);
      int64_t nl, stream;
      if (!parse_int(tok[2], &nl) || nl < 1 || nl > PV_MAX_LOCAL) FAIL("bad eye lamp count");
      if (!parse_int(tok[3], &stream) || stream < 0) FAIL("bad eye lamp stream %s", tok[3]);
      copy_name(cfg->eye_lamp_prefix, tok[1]);
      cfg->eye_nlamp = (int)nl;
      cfg->eye_lamp_stream = (uint64_t)stream;
      DOUBLE(4, cfg->eye_lamp_gain);
      DOUBLE(5, cfg->eye_lamp_height[0]);
      DOUBLE(6, cfg->eye_lamp_height[1]);
      DOUBLE(7, cfg->eye_lamp_lean);
      DOUBLE(8, cfg->eye_dim);
    } else if (strcmp(key, "eye_dimmed") == 0) {
      /* eye_dimmed NAME ..: the lights dimmed per capture with the headlight */
      if (n - 1 > PV_MAX_LIGHTS) FAIL("too many dimmed lights");
      cfg->eye_ndimmed = n - 1;
      for (int k = 1; k < n; k++) copy_name(cfg->eye_dimmed[k - 1], tok[k]);
    } else if (strcmp(key, "eye_occluders") == 0) {
      /* eye_occluders PREFIX J: bodies and geoms PREFIX0 .. 3, drawn as camera J */
      NEED(3);
      int64_t j;
      if (!parse_int(tok[2], &j) || j < 0 || j > 1000) FAIL("bad eye occluder camera %s", tok[2]);
      copy_name(cfg->eye_occ_prefix, tok[1]);
      cfg->eye_occ = 1;
      cfg->eye_occ_cam = (int)j;
    } else if (strcmp(key, "crop") == 0) {
      /* crop RESOLUTION OVERSAMPLE */
      NEED(3);
      int64_t r, o;
      if (!parse_int(tok[1], &r) || !parse_int(tok[2], &o) || r <= 0 || r > 2048 || o <= 0 ||
          o > 8)
        FAIL("bad crop resolution/oversample");
      cfg->crop_r = (int)r;
      cfg->crop_oversample = (int)o;
    } else {
      FAIL("unknown key '%s'", key);
    }
  }
  fclose(f);
  f = NULL;
  lineno = 0;
  if (!have_version) FAIL("missing 'pegvs_config 1'");
  if (!cfg->model_file[0] || !cfg->actuator[0][0] || !cfg->sensor_tcp[0] ||
      !cfg->sensor_force[0] || !cfg->sensor_depth[0] || !cfg->hole_site[0] || !cfg->guid[0] ||
      !cfg->part_body[0])
    FAIL("incomplete: guid, model, actuators, sensors, hole_site, variation_bodies are required");
  {
    int need = 4 + 2 * cfg->npins + 1 + 6 * cfg->ncam;
    if (cfg->conditions) need += PV_C_FIXED + cfg->nclutter;
    if (cfg->nparam != need)
      FAIL("%d variation parameters given; %d pins, %d cameras and %d clutter components need %d",
           cfg->nparam, cfg->npins, cfg->ncam, cfg->nclutter, need);
  }
  if (!cfg->conditions && (cfg->nlocal || cfg->shadow || cfg->nocc || cfg->nclutter))
    FAIL("condition elements given without 'conditions 1'");
  if (cfg->nocc != 0 && cfg->nocc != cfg->ncam) FAIL("one occluder frame per camera, or none");
  if ((cfg->eye_nlamp || cfg->eye_ndimmed || cfg->eye_occ) &&
      !(cfg->conditions && cfg->eye && cfg->eye_frame))
    FAIL("the eye view's conditions need 'conditions 1', 'eye' and 'eye_frame'");
  if (cfg->eye_occ && cfg->eye_occ_cam < cfg->ncam)
    FAIL("the eye view's occluder camera index %d is a fixed camera's", cfg->eye_occ_cam);
  if (seed_rows != cfg->nseed) FAIL("seed table has %d rows, announced %d", seed_rows, cfg->nseed);
  if (cfg->ncam > 0 && cfg->crop_r <= 0) FAIL("cameras given without 'crop'");
  for (int k = 0; k < 3; k++) {
    if (!(cfg->target_min[k] < cfg->target_max[k])) FAIL("target_min must be below target_max");
    if (cfg->nhinge && !(cfg->hinge_min[k] < cfg->hinge_max[k]))
      FAIL("hinge_min must be below hinge_max");
  }
  return PV_OK;
fail:
  if (f) fclose(f);
  pv_config_free(cfg);
  return PV_ERROR;
}

void pv_config_free(pv_config* cfg) {
  free(cfg->seed_ids);
  free(cfg->seed_values);
  cfg->seed_ids = NULL;
  cfg->seed_values = NULL;
  cfg->nseed = 0;
}
