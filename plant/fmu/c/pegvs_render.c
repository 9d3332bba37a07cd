/* Camera crops rendered inside the FMU: an offscreen OpenGL context (EGL on a device
 * display, falling back to OSMesa), MuJoCo's renderer, and the crop extraction of
 * vsdata/crop.py re-implemented: the homography of the crop square onto the image,
 * bilinear sampling at oversample x r pixels with edge replication, then an area
 * average down to r x r.
 *
 * PEGVS_FMU_GL=egl or =osmesa in the environment restricts the choice to one backend.
 * The GL libraries are opened with dlopen when a crop is first asked for, so an FMU
 * whose cameras are never read needs no GL at all.  The host may have its own GL
 * context current (e.g. Python's mujoco.Renderer in the same process): ours is made
 * current on every call and the previous one restored afterwards.
 *
 * Instances may render on several threads at once: the GL libraries are opened once, under
 * pv_gl_lock (pegvs_fmu.c: one lock for every copy of this library in the process), and
 * MuJoCo's GL context creation (which reads MUJOCO_GL and loads the GL functions
 * process-wide, in the libmujoco all copies share) runs under the same lock; each instance
 * has its own context. */
#include <dlfcn.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* The few EGL declarations used here (Khronos egl.h / eglext.h values), so that the build
 * needs no EGL development headers; the library itself is opened at run time. */
typedef void* EGLDisplay;
typedef void* EGLContext;
typedef void* EGLSurface;
typedef void* EGLConfig;
typedef void* EGLDeviceEXT;
typedef int32_t EGLint;
typedef unsigned int EGLBoolean;
typedef unsigned int EGLenum;
typedef void (*PV_EGLproc)(void);
typedef PV_EGLproc (*PFNEGLGETPROCADDRESSPROC)(const char*);
typedef EGLBoolean (*PFNEGLQUERYDEVICESEXTPROC)(EGLint, EGLDeviceEXT*, EGLint*);
typedef EGLDisplay (*PFNEGLGETPLATFORMDISPLAYEXTPROC)(EGLenum, void*, const EGLint*);
#define EGL_NO_CONTEXT ((EGLContext)0)
#define EGL_NO_DISPLAY ((EGLDisplay)0)
#define EGL_NO_SURFACE ((EGLSurface)0)
#define EGL_TRUE 1
#define EGL_NONE 0x3038
#define EGL_ALPHA_SIZE 0x3021
#define EGL_BLUE_SIZE 0x3022
#define EGL_GREEN_SIZE 0x3023
#define EGL_RED_SIZE 0x3024
#define EGL_DEPTH_SIZE 0x3025
#define EGL_STENCIL_SIZE 0x3026
#define EGL_SURFACE_TYPE 0x3033
#define EGL_COLOR_BUFFER_TYPE 0x303F
#define EGL_RENDERABLE_TYPE 0x3040
#define EGL_DRAW 0x3059
#define EGL_READ 0x305A
#define EGL_RGB_BUFFER 0x308E
#define EGL_OPENGL_API 0x30A2
#define EGL_PBUFFER_BIT 0x0001
#define EGL_OPENGL_BIT 0x0008
#define EGL_PLATFORM_DEVICE_EXT 0x313F

#include "pegvs_internal.h"

/* ---------------------------------------------------------------- EGL by dlopen */

typedef struct {
  void* lib;
  PFNEGLGETPROCADDRESSPROC GetProcAddress;
  EGLBoolean (*Initialize)(EGLDisplay, EGLint*, EGLint*);
  EGLBoolean (*ChooseConfig)(EGLDisplay, const EGLint*, EGLConfig*, EGLint, EGLint*);
  EGLBoolean (*BindAPI)(EGLenum);
  EGLContext (*CreateContext)(EGLDisplay, EGLConfig, EGLContext, const EGLint*);
  EGLBoolean (*DestroyContext)(EGLDisplay, EGLContext);
  EGLBoolean (*MakeCurrent)(EGLDisplay, EGLSurface, EGLSurface, EGLContext);
  EGLContext (*GetCurrentContext)(void);
  EGLDisplay (*GetCurrentDisplay)(void);
  EGLSurface (*GetCurrentSurface)(EGLint);
  EGLint (*GetError)(void);
  EGLenum (*QueryAPI)(void);
  PFNEGLQUERYDEVICESEXTPROC QueryDevicesEXT;
  PFNEGLGETPLATFORMDISPLAYEXTPROC GetPlatformDisplayEXT;
  EGLDisplay display;
} pv_egl;

static pv_egl g_egl;
static int g_egl_state = 0; /* 0 untried, 1 ready, -1 unavailable; written under pv_gl_lock */
static char g_egl_why[256]; /* why EGL is unavailable */

/* OSMesa, declared here so that no OSMesa header is needed to build. */
typedef void* OSMesaContext;
#define PV_OSMESA_RGBA 0x1908
#define PV_GL_UNSIGNED_BYTE 0x1401
typedef struct {
  void* lib;
  OSMesaContext (*CreateContextExt)(unsigned, int, int, int, OSMesaContext);
  void (*DestroyContext)(OSMesaContext);
  unsigned char (*MakeCurrent)(OSMesaContext, void*, unsigned, int, int);
  OSMesaContext (*GetCurrentContext)(void);
} pv_osmesa;

static pv_osmesa g_osm;
static int g_osm_state = 0; /* as g_egl_state */
static char g_osm_why[256];

/* Idle OSMesa contexts kept for the next instance.  Mesa's OSMesaDestroyContext (22.x)
 * does not free the framebuffer that OSMesaMakeCurrent made for the context: valgrind
 * counts ~200 bytes definitely lost per destroyed context, so instantiate/free cycles
 * would grow without bound.  A freed instance's context (its MuJoCo GL objects deleted
 * by mjr_freeContext) waits here instead and is bound to the next instance's buffer;
 * only contexts beyond PV_OSM_IDLE are destroyed.  The idle ones are destroyed when this
 * library is unloaded (fmpy unloads it with every instance; the first copy loaded in a
 * process stays, pegvs_fmu.c's error guard) or the process exits: by an
 * atexit handler, which glibc runs at dlclose of the registering library, and which,
 * registered after OSMesa's own (made with its first context), runs before OSMesa tears
 * down its screen at exit.  A spin lock, since instances may be made and freed on
 * different threads. */
#define PV_OSM_IDLE 4
static OSMesaContext g_osm_idle[PV_OSM_IDLE];
static int g_osm_nidle = 0;
static int g_osm_drain_registered = 0;
static volatile char g_osm_lock = 0;

static void pv_osm_lock(void) {
  while (__atomic_test_and_set(&g_osm_lock, __ATOMIC_ACQUIRE)) {
  }
}

static void pv_osm_unlock(void) { __atomic_clear(&g_osm_lock, __ATOMIC_RELEASE); }

static void pv_osm_drain(void) {
  pv_osm_lock();
  int n = g_osm_nidle;
  OSMesaContext idle[PV_OSM_IDLE];
  memcpy(idle, g_osm_idle, sizeof(idle));
  g_osm_nidle = 0;
  pv_osm_unlock();
  for (int i = 0; i < n; i++) g_osm.DestroyContext(idle[i]);
}

static OSMesaContext pv_osm_take(void) {
  OSMesaContext c = NULL;
  pv_osm_lock();
  if (g_osm_nidle > 0) c = g_osm_idle[--g_osm_nidle];
  int need_drain = !g_osm_drain_registered;
  g_osm_drain_registered = 1;
  pv_osm_unlock();
  if (!c) c = g_osm.CreateContextExt(PV_OSMESA_RGBA, 24, 8, 0, NULL);
  if (need_drain) atexit(pv_osm_drain);
  return c;
}

static void pv_osm_give_back(OSMesaContext c) {
  if (!c) return;
  /* not current anywhere while idle (OSMesa's "release": no context, no buffer) */
  if (g_osm.GetCurrentContext() == c) g_osm.MakeCurrent(NULL, NULL, 0, 0, 0);
  pv_osm_lock();
  int kept = g_osm_nidle < PV_OSM_IDLE;
  if (kept) g_osm_idle[g_osm_nidle++] = c;
  pv_osm_unlock();
  if (!kept) g_osm.DestroyContext(c);
}

static int pv_egl_open(char* why, size_t nwhy) {
  pv_egl* e = &g_egl;
  e->lib = dlopen("libEGL.so.1", RTLD_NOW | RTLD_LOCAL);
  if (!e->lib) {
    snprintf(why, nwhy, "libEGL.so.1 not found (%s)", dlerror());
    return 0;
  }
#define SYM(field, name)                                      \
  do {                                                        \
    *(void**)(&e->field) = dlsym(e->lib, name);               \
    if (!e->field) {                                          \
      snprintf(why, nwhy, "libEGL lacks %s", name);           \
      return 0;                                               \
    }                                                         \
  } while (0)
  SYM(GetProcAddress, "eglGetProcAddress");
  SYM(Initialize, "eglInitialize");
  SYM(ChooseConfig, "eglChooseConfig");
  SYM(BindAPI, "eglBindAPI");
  SYM(CreateContext, "eglCreateContext");
  SYM(DestroyContext, "eglDestroyContext");
  SYM(MakeCurrent, "eglMakeCurrent");
  SYM(GetCurrentContext, "eglGetCurrentContext");
  SYM(GetCurrentDisplay, "eglGetCurrentDisplay");
  SYM(GetCurrentSurface, "eglGetCurrentSurface");
  SYM(GetError, "eglGetError");
  SYM(QueryAPI, "eglQueryAPI");
#undef SYM
  e->QueryDevicesEXT = (PFNEGLQUERYDEVICESEXTPROC)e->GetProcAddress("eglQueryDevicesEXT");
  e->GetPlatformDisplayEXT =
      (PFNEGLGETPLATFORMDISPLAYEXTPROC)e->GetProcAddress("eglGetPlatformDisplayEXT");
  if (!e->QueryDevicesEXT || !e->GetPlatformDisplayEXT) {
    snprintf(why, nwhy, "EGL lacks the device platform extension");
    return 0;
  }
  EGLDeviceEXT devices[16];
  EGLint ndev = 0;
  if (!e->QueryDevicesEXT(16, devices, &ndev) || ndev < 1) {
    snprintf(why, nwhy, "EGL reports no device");
    return 0;
  }
  e->display = EGL_NO_DISPLAY;
  for (int i = 0; i < ndev; i++) {
    EGLDisplay dpy = e->GetPlatformDisplayEXT(EGL_PLATFORM_DEVICE_EXT, devices[i], NULL);
    if (dpy != EGL_NO_DISPLAY && e->Initialize(dpy, NULL, NULL)) {
      e->display = dpy;
      break;
    }
  }
  if (e->display == EGL_NO_DISPLAY) {
    snprintf(why, nwhy, "no EGL device display could be initialized");
    return 0;
  }
  return 1;
}

/* Open EGL once per process (the first caller on any thread does it); 1 if ready, else 0
 * with the reason in why. */
static int pv_egl_load(char* why, size_t nwhy) {
  pv_gl_lock();
  if (!g_egl_state) g_egl_state = pv_egl_open(g_egl_why, sizeof(g_egl_why)) ? 1 : -1;
  int ok = g_egl_state > 0;
  if (!ok) snprintf(why, nwhy, "%s", g_egl_why);
  pv_gl_unlock();
  return ok;
}

static int pv_osmesa_open(char* why, size_t nwhy) {
  pv_osmesa* o = &g_osm;
  const char* names[] = {"libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"};
  for (size_t i = 0; i < sizeof(names) / sizeof(names[0]) && !o->lib; i++) {
    /* global: MuJoCo's GL loader looks OSMesaGetProcAddress up in the process */
    o->lib = dlopen(names[i], RTLD_NOW | RTLD_GLOBAL);
  }
  if (!o->lib) {
    snprintf(why, nwhy, "libOSMesa not found (Debian package libosmesa6)");
    return 0;
  }
  *(void**)(&o->CreateContextExt) = dlsym(o->lib, "OSMesaCreateContextExt");
  *(void**)(&o->DestroyContext) = dlsym(o->lib, "OSMesaDestroyContext");
  *(void**)(&o->MakeCurrent) = dlsym(o->lib, "OSMesaMakeCurrent");
  *(void**)(&o->GetCurrentContext) = dlsym(o->lib, "OSMesaGetCurrentContext");
  if (!o->CreateContextExt || !o->DestroyContext || !o->MakeCurrent || !o->GetCurrentContext) {
    snprintf(why, nwhy, "libOSMesa lacks the context functions");
    return 0;
  }
  return 1;
}

static int pv_osmesa_load(char* why, size_t nwhy) {
  pv_gl_lock();
  if (!g_osm_state) g_osm_state = pv_osmesa_open(g_osm_why, sizeof(g_osm_why)) ? 1 : -1;
  int ok = g_osm_state > 0;
  if (!ok) snprintf(why, nwhy, "%s", g_osm_why);
  pv_gl_unlock();
  return ok;
}

/* MUJOCO_GL set to our backend around mjr_makeContext, under pv_gl_lock.  A MuJoCo error
 * inside jumps past pv_gl_env_end: pv_render_crop then calls it (g_env_held says so). */
static __thread int g_env_held = 0;
static int g_env_had;
static char g_env_saved[64];

static void pv_gl_env_begin(const char* backend) {
  pv_gl_lock();
  g_env_held = 1;
  const char* gl_env = getenv("MUJOCO_GL");
  g_env_had = gl_env != NULL;
  if (g_env_had) snprintf(g_env_saved, sizeof(g_env_saved), "%s", gl_env);
  setenv("MUJOCO_GL", backend, 1);
}

static void pv_gl_env_end(void) {
  if (!g_env_held) return;
  if (g_env_had) setenv("MUJOCO_GL", g_env_saved, 1);
  else unsetenv("MUJOCO_GL");
  g_env_held = 0;
  pv_gl_unlock();
}

/* ---------------------------------------------------------------- per instance */

typedef struct pv_render {
  int backend; /* 1 EGL, 2 OSMesa */
  EGLContext egl_ctx;
  OSMesaContext osm_ctx;
  void* osm_buffer;
  int osm_w, osm_h;
  /* previous context, restored after each call */
  EGLDisplay prev_dpy;
  EGLSurface prev_draw, prev_read;
  EGLContext prev_ctx;
  EGLenum prev_api;
  OSMesaContext prev_osm;

  mjvScene scn;
  mjvOption opt;
  mjvCamera cam;
  mjrContext con;
  int have_scene, have_mjr; /* set before the make call: a MuJoCo error inside it leaves a
                               partly made scene/context that pv_render_free still frees */
  int cam_id[PV_MAX_CAMERAS];
  uint64_t crop_gen[PV_MAX_CAMERAS]; /* generation each crop was rendered at, 0 = never */
  uint8_t* crop[PV_MAX_CAMERAS];
  uint8_t* rgb;   /* raw read-back, bottom-up rows */
  uint8_t* scratch; /* the read-back before the sensor noise (pegvs_conditions.c) */
  uint8_t* big;   /* oversampled crop */
  uint32_t* acc[PV_MAX_CAMERAS]; /* an exposure's sums of its sub-frames (made on need) */
  uint8_t* seg_occ; /* segmentation: per scene geom index + 1, whether it is an occluder's */
  uint8_t* seg_crop; /* the crop of the occluders' mask */
  uint8_t* eye;     /* the eye-in-hand image, top-down rows (a turning export's) */
  uint64_t eye_gen; /* generation it was rendered at, 0 = never */
  int max_w, max_h;
  int ready;      /* pv_render_create finished */
} pv_render;

static int pv_make_current(pv_render* r) {
  if (r->backend == 1) {
    r->prev_api = g_egl.QueryAPI();
    r->prev_ctx = g_egl.GetCurrentContext();
    r->prev_dpy = g_egl.GetCurrentDisplay();
    r->prev_draw = g_egl.GetCurrentSurface(EGL_DRAW);
    r->prev_read = g_egl.GetCurrentSurface(EGL_READ);
    if (r->prev_api != EGL_OPENGL_API) g_egl.BindAPI(EGL_OPENGL_API);
    return g_egl.MakeCurrent(g_egl.display, EGL_NO_SURFACE, EGL_NO_SURFACE, r->egl_ctx) ==
           EGL_TRUE;
  }
  r->prev_osm = g_osm.GetCurrentContext();
  return g_osm.MakeCurrent(r->osm_ctx, r->osm_buffer, PV_GL_UNSIGNED_BYTE, r->osm_w, r->osm_h);
}

static void pv_restore_current(pv_render* r) {
  if (r->backend == 1) {
    if (r->prev_ctx != EGL_NO_CONTEXT && r->prev_ctx != r->egl_ctx) {
      g_egl.MakeCurrent(r->prev_dpy, r->prev_draw, r->prev_read, r->prev_ctx);
    } else if (r->prev_ctx == EGL_NO_CONTEXT) {
      g_egl.MakeCurrent(g_egl.display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
    }
    if (r->prev_api != EGL_OPENGL_API && r->prev_api != EGL_NONE) g_egl.BindAPI(r->prev_api);
  }
  /* OSMesa has no "release"; a host using OSMesa makes its own context current itself. */
}

static int pv_render_create(pv_instance* inst) {
  const pv_config* cfg = &inst->cfg;
  pv_render* r = calloc(1, sizeof(pv_render));
  if (!r) return PV_ERROR;
  inst->render = r;
  r->max_w = inst->m0->vis.global.offwidth;
  r->max_h = inst->m0->vis.global.offheight;
  for (int j = 0; j < cfg->ncam; j++) {
    if (cfg->cam[j].width > r->max_w || cfg->cam[j].height > r->max_h) {
      pv_log(inst, PV_ERROR, "logError",
             "camera %s image %dx%d exceeds the offscreen buffer %dx%d of the model",
             cfg->cam[j].name, cfg->cam[j].width, cfg->cam[j].height, r->max_w, r->max_h);
      return PV_ERROR;
    }
    r->cam_id[j] = mj_name2id(inst->m0, mjOBJ_CAMERA, cfg->cam[j].name);
  }
  if (cfg->eye && (cfg->eye_width > r->max_w || cfg->eye_height > r->max_h)) {
    pv_log(inst, PV_ERROR, "logError",
           "eye-in-hand camera %s image %dx%d exceeds the offscreen buffer %dx%d of the model",
           cfg->eye_name, cfg->eye_width, cfg->eye_height, r->max_w, r->max_h);
    return PV_ERROR;
  }
  char why_egl[256] = "", why_osm[256] = "";
  /* PEGVS_FMU_GL=egl|osmesa picks one backend; by default EGL, falling back to OSMesa. */
  const char* only = getenv("PEGVS_FMU_GL");
  int try_egl = !only || !*only || strcmp(only, "egl") == 0;
  int try_osm = !only || !*only || strcmp(only, "osmesa") == 0;
  if (!try_egl) snprintf(why_egl, sizeof(why_egl), "not tried (PEGVS_FMU_GL=%s)", only);
  if (!try_osm) snprintf(why_osm, sizeof(why_osm), "not tried (PEGVS_FMU_GL=%s)", only);
  if (try_egl && pv_egl_load(why_egl, sizeof(why_egl))) {
    static const EGLint attr[] = {EGL_RED_SIZE, 8, EGL_GREEN_SIZE, 8, EGL_BLUE_SIZE, 8,
                                  EGL_ALPHA_SIZE, 8, EGL_DEPTH_SIZE, 24, EGL_STENCIL_SIZE, 8,
                                  EGL_COLOR_BUFFER_TYPE, EGL_RGB_BUFFER, EGL_SURFACE_TYPE,
                                  EGL_PBUFFER_BIT, EGL_RENDERABLE_TYPE, EGL_OPENGL_BIT, EGL_NONE};
    EGLConfig config;
    EGLint nconfig = 0;
    EGLenum api = g_egl.QueryAPI();
    if (g_egl.ChooseConfig(g_egl.display, attr, &config, 1, &nconfig) && nconfig > 0 &&
        g_egl.BindAPI(EGL_OPENGL_API)) {
      r->egl_ctx = g_egl.CreateContext(g_egl.display, config, EGL_NO_CONTEXT, NULL);
      if (r->egl_ctx != EGL_NO_CONTEXT) r->backend = 1;
      else snprintf(why_egl, sizeof(why_egl), "eglCreateContext failed (0x%x)", g_egl.GetError());
    } else {
      snprintf(why_egl, sizeof(why_egl), "no suitable EGL config");
    }
    if (api != EGL_OPENGL_API && api != EGL_NONE) g_egl.BindAPI(api);
  }
  if (!r->backend && try_osm && pv_osmesa_load(why_osm, sizeof(why_osm))) {
    r->osm_w = r->max_w;
    r->osm_h = r->max_h;
    r->osm_buffer = malloc((size_t)r->osm_w * (size_t)r->osm_h * 4);
    r->osm_ctx = r->osm_buffer ? pv_osm_take() : NULL;
    if (r->osm_ctx) r->backend = 2;
    else snprintf(why_osm, sizeof(why_osm), "OSMesaCreateContextExt failed");
  }
  if (!r->backend) {
    pv_log(inst, PV_ERROR, "logError", "no offscreen OpenGL: EGL: %s; OSMesa: %s", why_egl,
           why_osm);
    return PV_ERROR;
  }
  if (!pv_make_current(r)) {
    pv_log(inst, PV_ERROR, "logError", "cannot make the OpenGL context current");
    return PV_ERROR;
  }
  mjv_defaultScene(&r->scn);
  mjv_defaultOption(&r->opt);
  mjv_defaultCamera(&r->cam);
  mjr_defaultContext(&r->con);
  r->have_scene = 1;
  mjv_makeScene(inst->m, &r->scn, 10000);
  /* plant/render.py SceneRenderer: shadows as the card says, no reflections, no skybox */
  r->scn.flags[mjRND_SHADOW] = (mjtByte)(cfg->render_shadows != 0);
  r->scn.flags[mjRND_REFLECTION] = 0;
  r->scn.flags[mjRND_SKYBOX] = 0;
  /* MuJoCo's GL loader picks its proc-address lookup from MUJOCO_GL: let it match ours */
  pv_gl_env_begin(r->backend == 1 ? "egl" : "osmesa");
  r->have_mjr = 1;
  mjr_makeContext(inst->m, &r->con, mjFONTSCALE_150);
  pv_gl_env_end();
  mjr_setBuffer(mjFB_OFFSCREEN, &r->con);
  pv_restore_current(r);
  if (r->con.currentBuffer != mjFB_OFFSCREEN) {
    pv_log(inst, PV_ERROR, "logError", "MuJoCo could not create its offscreen framebuffer");
    return PV_ERROR;
  }
  size_t big = (size_t)cfg->crop_r * (size_t)cfg->crop_oversample;
  r->rgb = malloc((size_t)r->max_w * (size_t)r->max_h * 3);
  r->scratch = malloc((size_t)r->max_w * (size_t)r->max_h * 3);
  r->big = malloc(big * big * 3);
  for (int j = 0; j < cfg->ncam; j++) {
    r->crop[j] = malloc((size_t)cfg->crop_r * (size_t)cfg->crop_r * 3);
    if (!r->crop[j]) return PV_ERROR;
  }
  r->seg_occ = malloc((size_t)r->scn.maxgeom + 1);
  r->seg_crop = malloc((size_t)cfg->crop_r * (size_t)cfg->crop_r * 3);
  if (!r->rgb || !r->big || !r->scratch || !r->seg_occ || !r->seg_crop) return PV_ERROR;
  if (cfg->eye) {
    r->eye = malloc((size_t)cfg->eye_width * (size_t)cfg->eye_height * 3);
    if (!r->eye) return PV_ERROR;
  }
  r->ready = 1;
  pv_log(inst, PV_OK, "logInfo", "rendering with %s", r->backend == 1 ? "EGL" : "OSMesa");
  return PV_OK;
}

void pv_render_free(pv_instance* inst) {
  pv_render* r = inst->render;
  if (!r) return;
  /* the GL objects of MuJoCo's context can only be deleted with our context current */
  if (r->have_mjr && r->backend && pv_make_current(r)) {
    mjr_freeContext(&r->con);
    pv_restore_current(r);
  }
  if (r->have_scene) mjv_freeScene(&r->scn);
  if (r->backend == 1) {
    if (g_egl.GetCurrentContext() == r->egl_ctx) {
      g_egl.MakeCurrent(g_egl.display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
    }
    g_egl.DestroyContext(g_egl.display, r->egl_ctx);
  } else if (r->backend == 2) {
    pv_osm_give_back(r->osm_ctx);
  }
  free(r->osm_buffer);
  free(r->rgb);
  free(r->scratch);
  free(r->big);
  free(r->seg_occ);
  free(r->seg_crop);
  free(r->eye);
  for (int j = 0; j < PV_MAX_CAMERAS; j++) {
    free(r->crop[j]);
    free(r->acc[j]);
  }
  free(r);
  inst->render = NULL;
}

/* ---------------------------------------------------------------- crop extraction
 * What cv2.warpPerspective(INTER_LINEAR, BORDER_REPLICATE) does for 8-bit images in
 * the OpenCV the Python plant uses (5.x, universal-intrinsics kernels): the inverse map
 * (crop pixel -> image pixel) in float32 with fused multiply-adds, floor for the tap,
 * float bilinear weights, round-to-nearest-even on store; then resize(INTER_AREA) by an
 * integer factor, the rounded box mean.  `inv` maps big-crop pixel centres to image
 * pixel centres of the top-down image; `raw` holds bottom-up rows (glReadPixels order). */

static inline int clampi(int v, int lo, int hi) { return v < lo ? lo : (v > hi ? hi : v); }

static inline __attribute__((always_inline)) void pv_warp_body(const uint8_t* raw, int w, int h,
                                                               const double* inv, int big,
                                                               uint8_t* out) {
  float M[9];
  for (int i = 0; i < 9; i++) M[i] = (float)inv[i];
  for (int y = 0; y < big; y++) {
    const float mx = fmaf((float)y, M[1], M[2]);
    const float my = fmaf((float)y, M[4], M[5]);
    const float mw = fmaf((float)y, M[7], M[8]);
    for (int x = 0; x < big; x++) {
      const float fx = (float)x;
      float sw = fmaf(M[6], fx, mw);
      float sx = fmaf(M[0], fx, mx) / sw;
      float sy = fmaf(M[3], fx, my) / sw;
      int ix = (int)floorf(sx), iy = (int)floorf(sy);
      float ax = sx - (float)ix, ay = sy - (float)iy;
      int x0 = clampi(ix, 0, w - 1), x1 = clampi(ix + 1, 0, w - 1);
      int y0 = clampi(iy, 0, h - 1), y1 = clampi(iy + 1, 0, h - 1);
      const uint8_t* p00 = raw + ((size_t)(h - 1 - y0) * (size_t)w + (size_t)x0) * 3;
      const uint8_t* p01 = raw + ((size_t)(h - 1 - y0) * (size_t)w + (size_t)x1) * 3;
      const uint8_t* p10 = raw + ((size_t)(h - 1 - y1) * (size_t)w + (size_t)x0) * 3;
      const uint8_t* p11 = raw + ((size_t)(h - 1 - y1) * (size_t)w + (size_t)x1) * 3;
      uint8_t* o = out + ((size_t)y * (size_t)big + (size_t)x) * 3;
      for (int ch = 0; ch < 3; ch++) {
        float a = p00[ch], b = p01[ch], c = p10[ch], d = p11[ch];
        float v0 = fmaf(ax, b - a, a);
        float v1 = fmaf(ax, d - c, c);
        float v = fmaf(ay, v1 - v0, v0);
        o[ch] = (uint8_t)clampi((int)lrintf(v), 0, 255);
      }
    }
  }
}

/* The same code compiled twice: with hardware FMA where the CPU has it (fmaf then is one
 * instruction instead of a libm call); both give identical, correctly rounded results. */
__attribute__((target("fma"))) static void pv_warp_fma(const uint8_t* raw, int w, int h,
                                                        const double* inv, int big, uint8_t* out) {
  pv_warp_body(raw, w, h, inv, big, out);
}

static void pv_warp_generic(const uint8_t* raw, int w, int h, const double* inv, int big,
                            uint8_t* out) {
  pv_warp_body(raw, w, h, inv, big, out);
}

static void pv_warp(const uint8_t* raw, int w, int h, const double* inv, int big, uint8_t* out) {
  static int has_fma = -1; /* every thread computes the same value: a relaxed atomic suffices */
  int fma = __atomic_load_n(&has_fma, __ATOMIC_RELAXED);
  if (fma < 0) {
    __builtin_cpu_init();
    fma = __builtin_cpu_supports("fma") ? 1 : 0;
    __atomic_store_n(&has_fma, fma, __ATOMIC_RELAXED);
  }
  if (fma) pv_warp_fma(raw, w, h, inv, big, out);
  else pv_warp_generic(raw, w, h, inv, big, out);
}

static void pv_area_down(const uint8_t* big, int r, int s, uint8_t* out) {
  const int nb = r * s, area = s * s;
  for (int y = 0; y < r; y++) {
    for (int x = 0; x < r; x++) {
      for (int ch = 0; ch < 3; ch++) {
        int sum = 0;
        for (int dy = 0; dy < s; dy++) {
          const uint8_t* row = big + ((size_t)(y * s + dy) * (size_t)nb + (size_t)(x * s)) * 3;
          for (int dx = 0; dx < s; dx++) sum += row[dx * 3 + ch];
        }
        out[((size_t)y * (size_t)r + (size_t)x) * 3 + ch] = (uint8_t)((sum + area / 2) / area);
      }
    }
  }
}

typedef struct {
  int cam;
} pv_render_args;

/* The renderer, made on first need. */
static int pv_render_ready(pv_instance* inst) {
  if (!inst->render && pv_render_create(inst) != PV_OK) {
    pv_render_free(inst);
    return PV_ERROR;
  }
  return PV_OK;
}

/* The eye-in-hand view's occluders are in a geom group of their own that only the eye camera
 * renders (eye_plant.py EYE_OCCLUDER_GROUP, EYE_GROUPS): shown for cam_id the eye, hidden for
 * a fixed camera.  A group the default option shows (0-2) is left as it is. */
static void pv_eye_groups(pv_instance* inst, int cam_id) {
  if (!inst->cfg.eye_occ) return;
  const int g = inst->m->geom_group[inst->eye_occ_geom[0]];
  if (g > 2 && g < mjNGROUP) inst->render->opt.geomgroup[g] = cam_id == inst->eye_id;
}

/* Model camera cam_id's w x h image of the current state into r->rgb (bottom-up rows). */
static int pv_render_camera(pv_instance* inst, int cam_id, int w, int h) {
  pv_render* r = inst->render;
  if (!pv_make_current(r)) {
    pv_log(inst, PV_ERROR, "logError", "cannot make the OpenGL context current");
    return PV_ERROR;
  }
  r->cam.type = mjCAMERA_FIXED;
  r->cam.fixedcamid = cam_id;
  pv_eye_groups(inst, cam_id);
  mjv_updateScene(inst->m, inst->d, &r->opt, NULL, &r->cam, mjCAT_ALL, &r->scn);
  mjrRect rect = {0, 0, w, h};
  mjr_render(rect, &r->scn, &r->con);
  mjr_readPixels(r->rgb, NULL, rect, &r->con);
  pv_restore_current(r);
  return PV_OK;
}

/* Camera j's image of the current state into r->rgb (bottom-up rows), no noise. */
static int pv_render_raw(pv_instance* inst, int j) {
  const pv_camera_cfg* c = &inst->cfg.cam[j];
  return pv_render_camera(inst, inst->render->cam_id[j], c->width, c->height);
}

/* Camera j's crop of `raw` (its image, bottom-up rows) into `out` (vsdata/crop.py). */
static void pv_crop_of(pv_instance* inst, int j, const uint8_t* raw, uint8_t* out) {
  pv_render* r = inst->render;
  const pv_config* cfg = &inst->cfg;
  const pv_camera_cfg* c = &cfg->cam[j];
  int s = cfg->crop_oversample, big = cfg->crop_r * s;
  if (s == 1) {
    pv_warp(raw, c->width, c->height, c->homography, big, out);
  } else {
    pv_warp(raw, c->width, c->height, c->homography, big, r->big);
    pv_area_down(r->big, cfg->crop_r, s, out);
  }
}

/* r->rgb of camera j through the current capture's sensor noise into its crop. */
static void pv_finish_crop(pv_instance* inst, int j) {
  pv_render* r = inst->render;
  const pv_camera_cfg* c = &inst->cfg.cam[j];
  pv_noise(inst, j, r->rgb, c->width, c->height, r->scratch); /* before the crop */
  pv_crop_of(inst, j, r->rgb, r->crop[j]);
}

/* Whether geom g is one of the occluders' boxes: the fixed cameras' and, when it is in
 * view, the eye-in-hand view's (which only the eye camera renders: pv_eye_groups). */
static int pv_is_occluder_geom(const pv_instance* inst, int g) {
  for (int j = 0; j < inst->cfg.nocc; j++) {
    for (int s = 0; s < PV_OCC_SLOTS; s++) {
      if (inst->occ_geom[j][s] == g) return 1;
    }
  }
  for (int s = 0; s < PV_OCC_SLOTS && inst->cfg.eye_occ && inst->eye_occ_in_view; s++) {
    if (inst->eye_occ_geom[s] == g) return 1;
  }
  return 0;
}

/* Model camera cam_id's w x h segmentation render of the current state (mjRND_SEGMENT +
 * mjRND_IDCOLOR: every geom flat in the colour of its scene index + 1, decoded as
 * mujoco.Renderer does) into r->rgb as the occluders' mask: 255 where an occluder's geom is
 * seen and 0 elsewhere on all three channels, bottom-up rows (render.py SceneRenderer.segment,
 * then np.isin of the occluder geoms). */
static int pv_segment_mask(pv_instance* inst, int cam_id, int w, int h) {
  pv_render* r = inst->render;
  if (!pv_make_current(r)) {
    pv_log(inst, PV_ERROR, "logError", "cannot make the OpenGL context current");
    return PV_ERROR;
  }
  r->cam.type = mjCAMERA_FIXED;
  r->cam.fixedcamid = cam_id;
  pv_eye_groups(inst, cam_id);
  mjv_updateScene(inst->m, inst->d, &r->opt, NULL, &r->cam, mjCAT_ALL, &r->scn);
  r->scn.flags[mjRND_SEGMENT] = 1;
  r->scn.flags[mjRND_IDCOLOR] = 1;
  mjrRect rect = {0, 0, w, h};
  mjr_render(rect, &r->scn, &r->con);
  r->scn.flags[mjRND_SEGMENT] = 0;
  r->scn.flags[mjRND_IDCOLOR] = 0;
  mjr_readPixels(r->rgb, NULL, rect, &r->con);
  pv_restore_current(r);
  const int n = r->scn.ngeom;
  memset(r->seg_occ, 0, (size_t)n + 1);
  for (int i = 0; i < n; i++) { /* the lookup of render.py SceneRenderer.segment */
    const mjvGeom* g = &r->scn.geoms[i];
    if (g->segid >= 0 && g->segid < n && g->objtype == mjOBJ_GEOM) {
      r->seg_occ[g->segid + 1] = (uint8_t)pv_is_occluder_geom(inst, g->objid);
    }
  }
  const size_t npix = (size_t)w * (size_t)h;
  uint8_t* p = r->rgb;
  for (size_t i = 0; i < npix; i++, p += 3) { /* the mask in place */
    uint32_t seg = (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16);
    uint8_t v = seg <= (uint32_t)n && r->seg_occ[seg] ? 255 : 0;
    p[0] = p[1] = p[2] = v;
  }
  return PV_OK;
}

/* The share of camera j's crop the occluders cover in the current state, as
 * plant/sim/physics.py Plant._measure_occlusion measures it: the occluders' mask of its
 * image cropped like the image, the mean of its first channel over 255.  The sum of the
 * crop's bytes is exact, so the mean divides like numpy's. */
static int pv_segment_covered(pv_instance* inst, int j, double* value) {
  pv_render* r = inst->render;
  const pv_camera_cfg* c = &inst->cfg.cam[j];
  if (pv_segment_mask(inst, r->cam_id[j], c->width, c->height) != PV_OK) return PV_ERROR;
  pv_crop_of(inst, j, r->rgb, r->seg_crop);
  const size_t ncrop = (size_t)inst->cfg.crop_r * (size_t)inst->cfg.crop_r;
  uint64_t sum = 0;
  for (size_t i = 0; i < ncrop; i++) sum += r->seg_crop[3 * i];
  *value = (double)sum / (double)ncrop / 255.0;
  return PV_OK;
}

/* Camera j's covered fraction in the capture the model shows: 0 without an occluder in
 * its view (no render; a fixed camera does not see the eye-in-hand view's), else a
 * segmentation render (the renderer made on need). */
static int pv_measure_covered(pv_instance* inst, int j, double* value) {
  *value = 0.0;
  if (j >= inst->cfg.nocc || !inst->occ_in_view[j]) return PV_OK;
  if (pv_render_ready(inst) != PV_OK) return PV_ERROR;
  return pv_segment_covered(inst, j, value);
}

static int pv_render_impl(pv_instance* inst, void* arg) {
  int j = ((pv_render_args*)arg)->cam;
  if (pv_render_ready(inst) != PV_OK) return PV_ERROR;
  pv_capture(inst); /* a new state: its lights and occluders (pegvs_conditions.c) */
  if (pv_render_raw(inst, j) != PV_OK) return PV_ERROR;
  pv_finish_crop(inst, j);
  inst->render->crop_gen[j] = inst->generation;
  return PV_OK;
}

/* Values of camera j's sums: its image, not the offscreen buffer (the FMU state holds them). */
static size_t pv_acc_count(const pv_instance* inst, int j) {
  return (size_t)inst->cfg.cam[j].width * (size_t)inst->cfg.cam[j].height * 3;
}

/* The renderer and every camera's sums, made on first need. */
static int pv_exposure_ready(pv_instance* inst) {
  if (pv_render_ready(inst) != PV_OK) return PV_ERROR;
  pv_render* r = inst->render;
  for (int j = 0; j < inst->cfg.ncam; j++) {
    if (!r->acc[j]) r->acc[j] = malloc(pv_acc_count(inst, j) * sizeof(uint32_t));
    if (!r->acc[j]) {
      pv_log(inst, PV_ERROR, "logError", "out of memory for the exposure sums of camera %s",
             inst->cfg.cam[j].name);
      return PV_ERROR;
    }
  }
  return PV_OK;
}

int pv_exposure_begin(pv_instance* inst) {
  if (pv_exposure_ready(inst) != PV_OK) return PV_ERROR;
  pv_render* r = inst->render;
  for (int j = 0; j < inst->cfg.ncam; j++) {
    memset(r->acc[j], 0, pv_acc_count(inst, j) * sizeof(uint32_t));
  }
  pv_capture(inst); /* the exposure is one capture: its lights, occluders and noise */
  inst->exp_capture = inst->capture_index;
  /* its covered fractions: those of its capture, the state it began at (Plant.occlusion
     read after Plant.begin_exposure), before the state moves on */
  for (int j = 0; j < inst->cfg.ncam; j++) {
    if (pv_measure_covered(inst, j, &inst->exp_covered[j]) != PV_OK) return PV_ERROR;
  }
  return PV_OK;
}

int pv_exposure_subframe(pv_instance* inst) {
  pv_render* r = inst->render;
  for (int j = 0; j < inst->cfg.ncam; j++) {
    if (pv_render_raw(inst, j) != PV_OK) return PV_ERROR;
    size_t n = pv_acc_count(inst, j);
    uint32_t* acc = r->acc[j];
    for (size_t i = 0; i < n; i++) acc[i] += r->rgb[i];
  }
  return PV_OK;
}

int pv_exposure_finish(pv_instance* inst) {
  pv_render* r = inst->render;
  const uint32_t k = (uint32_t)inst->cfg.subframes;
  int64_t index = inst->capture_index;
  inst->capture_index = inst->exp_capture; /* the noise of the exposure's capture */
  for (int j = 0; j < inst->cfg.ncam; j++) {
    const pv_camera_cfg* c = &inst->cfg.cam[j];
    size_t n = (size_t)c->width * (size_t)c->height * 3;
    const uint32_t* acc = r->acc[j];
    for (size_t i = 0; i < n; i++) r->rgb[i] = (uint8_t)((acc[i] + k / 2) / k); /* half up */
    pv_finish_crop(inst, j);
    inst->covered[j] = inst->exp_covered[j];
  }
  inst->capture_index = index;
  return PV_OK;
}

/* ------------------------------------------------------ exposures in the FMU state */

size_t pv_exposure_sums_size(const pv_instance* inst) {
  size_t n = 0;
  for (int j = 0; j < inst->cfg.ncam; j++) n += pv_acc_count(inst, j);
  return n * sizeof(uint32_t) + (size_t)inst->cfg.ncam * sizeof(double);
}

size_t pv_exposure_crops_size(const pv_instance* inst) {
  return (size_t)inst->cfg.ncam * ((size_t)inst->cfg.crop_r * (size_t)inst->cfg.crop_r * 3 +
                                   sizeof(double));
}

void pv_exposure_save(const pv_instance* inst, uint8_t* sums, uint8_t* crops) {
  const pv_render* r = inst->render;
  const size_t ncrop = (size_t)inst->cfg.crop_r * (size_t)inst->cfg.crop_r * 3;
  for (int j = 0; j < inst->cfg.ncam; j++) {
    if (sums) {
      size_t n = pv_acc_count(inst, j) * sizeof(uint32_t);
      memcpy(sums, r->acc[j], n);
      sums += n;
    }
    if (crops) {
      memcpy(crops, r->crop[j], ncrop);
      crops += ncrop;
    }
  }
  const size_t ncov = (size_t)inst->cfg.ncam * sizeof(double); /* unaligned: memcpy */
  if (sums) memcpy(sums, inst->exp_covered, ncov);
  if (crops) memcpy(crops, inst->covered, ncov);
}

int pv_exposure_load(pv_instance* inst, const uint8_t* sums, const uint8_t* crops) {
  if (!sums && !crops) return PV_OK;
  if ((sums ? pv_exposure_ready(inst) : pv_render_ready(inst)) != PV_OK) return PV_ERROR;
  pv_render* r = inst->render;
  const size_t ncrop = (size_t)inst->cfg.crop_r * (size_t)inst->cfg.crop_r * 3;
  for (int j = 0; j < inst->cfg.ncam; j++) {
    if (sums) {
      size_t n = pv_acc_count(inst, j) * sizeof(uint32_t);
      memcpy(r->acc[j], sums, n);
      sums += n;
    }
    if (crops) {
      memcpy(r->crop[j], crops, ncrop);
      crops += ncrop;
    }
  }
  const size_t ncov = (size_t)inst->cfg.ncam * sizeof(double);
  if (sums) memcpy(inst->exp_covered, sums, ncov);
  if (crops) memcpy(inst->covered, crops, ncov);
  return PV_OK;
}

void pv_render_after_guard(pv_instance* inst) {
  pv_gl_env_end(); /* still held only if a MuJoCo error left mjr_makeContext */
  /* a MuJoCo error inside pv_render_create jumps past its clean-up: free the half-made
     renderer here, so that it neither leaks nor is used by the next call */
  if (inst->render && !inst->render->ready) pv_render_free(inst);
}

static int pv_covered_impl(pv_instance* inst, void* arg) {
  int j = ((pv_render_args*)arg)->cam;
  pv_capture(inst); /* a new state: its capture, as a crop read makes it (Plant.occlusion) */
  if (pv_measure_covered(inst, j, &inst->covered[j]) != PV_OK) return PV_ERROR;
  inst->covered_gen[j] = inst->generation;
  return PV_OK;
}

int pv_render_covered(pv_instance* inst, int cam, double* value) {
  /* a triggered camera: its last finished exposure's (measured when it began) */
  if (!inst->exposed && inst->covered_gen[cam] != inst->generation) {
    pv_render_args a = {cam};
    int status = pv_guarded(inst, pv_covered_impl, &a);
    pv_render_after_guard(inst);
    if (status != PV_OK) return status;
  }
  *value = inst->covered[cam];
  return PV_OK;
}

int pv_render_crop(pv_instance* inst, int cam, const uint8_t** bytes, size_t* n) {
  pv_render* r = inst->render;
  if (inst->exposed && r) { /* a triggered camera: its last finished exposure */
    *bytes = r->crop[cam];
    *n = (size_t)inst->cfg.crop_r * (size_t)inst->cfg.crop_r * 3;
    return PV_OK;
  }
  if (!r || r->crop_gen[cam] != inst->generation) {
    pv_render_args a = {cam};
    int status = pv_guarded(inst, pv_render_impl, &a);
    pv_render_after_guard(inst);
    if (status != PV_OK) return status;
    r = inst->render;
  }
  *bytes = r->crop[cam];
  *n = (size_t)inst->cfg.crop_r * (size_t)inst->cfg.crop_r * 3;
  return PV_OK;
}

/* ------------------------------------------------------ the eye-in-hand camera
 * plant/sim/eye_plant.py EyePlant.render_eye: the image of the current state under its
 * capture's lights and occluders (the state made a capture, as a crop read makes it), no
 * sensor noise, no exposure; rows top-down (SceneRenderer.render flips the read-back). */

static int pv_eye_impl(pv_instance* inst, void* arg) {
  (void)arg;
  if (pv_render_ready(inst) != PV_OK) return PV_ERROR;
  pv_capture(inst);
  const int w = inst->cfg.eye_width, h = inst->cfg.eye_height;
  if (pv_render_camera(inst, inst->eye_id, w, h) != PV_OK) return PV_ERROR;
  pv_render* r = inst->render;
  const size_t row = (size_t)w * 3;
  for (int y = 0; y < h; y++) memcpy(r->eye + (size_t)y * row, r->rgb + (size_t)(h - 1 - y) * row, row);
  r->eye_gen = inst->generation;
  return PV_OK;
}

int pv_render_eye(pv_instance* inst, const uint8_t** bytes, size_t* n) {
  pv_render* r = inst->render;
  if (!r || r->eye_gen != inst->generation) {
    int status = pv_guarded(inst, pv_eye_impl, NULL);
    pv_render_after_guard(inst);
    if (status != PV_OK) return status;
    r = inst->render;
  }
  *bytes = r->eye;
  *n = (size_t)inst->cfg.eye_width * (size_t)inst->cfg.eye_height * 3;
  return PV_OK;
}

/* EyePlant.eye_occlusion: the share of the whole eye-in-hand image (not the pose net's
 * resolution view) the occluders cover at the current state's capture, the mean of the
 * occluders' mask (pixels seen / pixels, exact as numpy's mean of booleans); 0 without the
 * eye view's occluder in view, with no render (an occluder of a fixed camera alone counts
 * nothing, as in Python). */
static int pv_eye_covered_impl(pv_instance* inst, void* arg) {
  (void)arg;
  pv_capture(inst);
  inst->eye_covered = 0.0;
  if (inst->cfg.eye_occ && inst->eye_occ_in_view) {
    if (pv_render_ready(inst) != PV_OK) return PV_ERROR;
    const int w = inst->cfg.eye_width, h = inst->cfg.eye_height;
    if (pv_segment_mask(inst, inst->eye_id, w, h) != PV_OK) return PV_ERROR;
    const size_t npix = (size_t)w * (size_t)h;
    size_t seen = 0;
    for (size_t i = 0; i < npix; i++) seen += inst->render->rgb[3 * i] != 0;
    inst->eye_covered = (double)seen / (double)npix;
  }
  inst->eye_covered_gen = inst->generation;
  return PV_OK;
}

int pv_render_eye_covered(pv_instance* inst, double* value) {
  if (inst->eye_covered_gen != inst->generation) {
    int status = pv_guarded(inst, pv_eye_covered_impl, NULL);
    pv_render_after_guard(inst);
    if (status != PV_OK) return status;
  }
  *value = inst->eye_covered;
  return PV_OK;
}
