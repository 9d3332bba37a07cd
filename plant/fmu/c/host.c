/* A plain C FMI host for the pegvs FMU: dlopen, no Python, runs under an empty environment.
 *
 *   host FMU_DIR [--steps N] [--dt S] [--seed S] [--target X Y Z] [--ramp X Y Z]
 *                [--trace] [--cycles K [--rss-every M]] [--crops K] [--threads BAD_DIR]
 *
 * FMU_DIR is an unpacked FMU (FMI 2.0 or 3.0, found from binaries/).  The host sets the
 * seed, then the target (or, with --ramp, moves the target linearly from the start
 * position to X Y Z over the run), takes N communication steps of S seconds and prints
 * one JSON line: the final outputs, the wall time and steps per second.  --trace prints
 * "t tcp.x tcp.y tcp.z force depth inserted" after every step first.  --cycles K
 * instantiates, initializes, steps once and frees the FMU K times (with --crops, every
 * camera crop is read in each cycle too, so each cycle creates and destroys a GL context)
 * after one warm-up cycle, and reports the resident set size before and after and, with
 * --rss-every M, after every M cycles: "rss_kib", "heap_bytes" and "fds", each a list of
 * readings after 0, M, 2M, ... cycles.  rss_kib is the resident set size read after
 * malloc_trim(0) has returned the allocator's free memory to the system, so that it counts
 * memory in use rather than free heap the allocator kept; heap_bytes is what glibc's
 * mallinfo2 says is allocated and not freed (every arena, mmapped blocks included; -1
 * without glibc 2.33; exact only with GLIBC_TUNABLES=glibc.malloc.tcache_count=0, since
 * chunks parked in the per-thread cache count as allocated); fds is the number of open
 * file descriptors.  The stepping run reports the same two readings (rss_*_kib,
 * heap_*_bytes) before and after its N steps.  --crops K
 * (FMI 3.0, without --cycles) reads every camera crop K times, re-stepping in between,
 * and reports milliseconds per image.  --threads BAD_DIR runs two instances of the one
 * loaded library at once, each on its own thread: "good" does the stepping run above
 * while "bad", instantiated from BAD_DIR's resources (a copy of the FMU whose MJCF makes
 * MuJoCo fail, e.g. an arena too small for the contacts), steps towards the board again and
 * again until each episode ends in a MuJoCo error, as long as "good" runs.  The JSON line
 * then also has "bad_episodes", "bad_errors" (doSteps that returned fmiError), the MuJoCo
 * errors the FMU logged for each instance ("mj_errors_good", "mj_errors_bad") and
 * "handler_restored": whether MuJoCo's log handler is the host's (MuJoCo's default) again
 * once both are done.  Exit code 0 on success, 1 on an FMI error. */
#define _GNU_SOURCE
#include <dirent.h>
#include <dlfcn.h>
#ifdef __GLIBC__
#include <malloc.h>
#endif
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

/* The few FMI types the host needs (ABI of fmi2Functions.h / fmi3Functions.h). */
typedef void* fmiInstance;
typedef unsigned int fmiVR;
typedef struct {
  void (*logger)(void*, const char*, int, const char*, const char*, ...);
  void* (*allocateMemory)(size_t, size_t);
  void (*freeMemory)(void*);
  void (*stepFinished)(void*, int);
  void* componentEnvironment;
} fmi2Callbacks;

enum { VR_TARGET = 1, VR_START = 4, VR_TCP = 11, VR_FORCE = 14, VR_DEPTH = 15,
       VR_INSERTED = 16, VR_STEPS = 21, VR_SEED = 100, VR_CROP0 = 1000 };

static int g_fmi = 0;
static int g_ncam = 0; /* camera crops in the model description (FMI 3.0) */
static void* g_lib = NULL;

/* FMI 2.0 */
static fmiInstance (*fmi2Instantiate)(const char*, int, const char*, const char*,
                                      const fmi2Callbacks*, int, int);
static void (*fmi2FreeInstance)(fmiInstance);
static int (*fmi2SetupExperiment)(fmiInstance, int, double, double, int, double);
static int (*fmi2EnterInitializationMode)(fmiInstance);
static int (*fmi2ExitInitializationMode)(fmiInstance);
static int (*fmi2Terminate)(fmiInstance);
static int (*fmi2GetReal)(fmiInstance, const fmiVR*, size_t, double*);
static int (*fmi2SetReal)(fmiInstance, const fmiVR*, size_t, const double*);
static int (*fmi2GetBoolean)(fmiInstance, const fmiVR*, size_t, int*);
static int (*fmi2SetInteger)(fmiInstance, const fmiVR*, size_t, const int*);
static int (*fmi2GetInteger)(fmiInstance, const fmiVR*, size_t, int*);
static int (*fmi2DoStep)(fmiInstance, double, double, int);

/* FMI 3.0 */
static fmiInstance (*fmi3InstantiateCoSimulation)(const char*, const char*, const char*, int, int,
                                                  int, int, const fmiVR*, size_t, void*,
                                                  void (*)(void*, int, const char*, const char*),
                                                  void*);
static void (*fmi3FreeInstance)(fmiInstance);
static int (*fmi3EnterInitializationMode)(fmiInstance, int, double, double, int, double);
static int (*fmi3ExitInitializationMode)(fmiInstance);
static int (*fmi3Terminate)(fmiInstance);
static int (*fmi3GetFloat64)(fmiInstance, const fmiVR*, size_t, double*, size_t);
static int (*fmi3SetFloat64)(fmiInstance, const fmiVR*, size_t, const double*, size_t);
static int (*fmi3GetBoolean)(fmiInstance, const fmiVR*, size_t, _Bool*, size_t);
static int (*fmi3SetInt32)(fmiInstance, const fmiVR*, size_t, const int32_t*, size_t);
static int (*fmi3GetInt64)(fmiInstance, const fmiVR*, size_t, int64_t*, size_t);
static int (*fmi3GetUInt8)(fmiInstance, const fmiVR*, size_t, uint8_t*, size_t);
static int (*fmi3DoStep)(fmiInstance, double, double, int, _Bool*, _Bool*, _Bool*, double*);

static void die(const char* fmt, ...) {
  va_list ap;
  va_start(ap, fmt);
  fprintf(stderr, "host: error: ");
  vfprintf(stderr, fmt, ap);
  fprintf(stderr, "\n");
  va_end(ap);
  exit(1);
}

/* MuJoCo errors the FMU logged, per instance name ("good", "bad", any other). */
static pthread_mutex_t g_log_lock = PTHREAD_MUTEX_INITIALIZER;
static long g_mj_errors[3];

static void count_mj_error(const char* name, int status, const char* msg) {
  if (status < 3 || !strstr(msg, "MuJoCo error")) return;
  int k = !name ? 2 : !strcmp(name, "good") ? 0 : !strcmp(name, "bad") ? 1 : 2;
  pthread_mutex_lock(&g_log_lock);
  g_mj_errors[k]++;
  pthread_mutex_unlock(&g_log_lock);
}

static void host_log2(void* env, const char* name, int status, const char* category, const char* msg,
                 ...) {
  (void)env;
  count_mj_error(name, status, msg);
  if (status >= 1) fprintf(stderr, "[%s] %s %s: %s\n", category, name, status >= 3 ? "ERROR" : "", msg);
}

/* FMI 3.0 passes no instance name: the host gives each instance its name as environment. */
static void host_log3(void* env, int status, const char* category, const char* msg) {
  const char* name = (const char*)env;
  count_mj_error(name, status, msg);
  if (status >= 1) fprintf(stderr, "[%s] %s: %s\n", category, name ? name : "?", msg);
}

static void* sym(const char* name) {
  void* p = dlsym(g_lib, name);
  if (!p) die("the FMU lacks %s", name);
  return p;
}

static char* read_file(const char* path) {
  FILE* f = fopen(path, "rb");
  if (!f) die("cannot open %s", path);
  fseek(f, 0, SEEK_END);
  long n = ftell(f);
  fseek(f, 0, SEEK_SET);
  char* buf = malloc((size_t)n + 1);
  if (!buf || fread(buf, 1, (size_t)n, f) != (size_t)n) die("cannot read %s", path);
  buf[n] = 0;
  fclose(f);
  return buf;
}

static void attribute(const char* xml, const char* name, char* out, size_t nout) {
  char key[64];
  snprintf(key, sizeof(key), " %s=\"", name);
  const char* p = strstr(xml, key);
  if (!p) die("modelDescription.xml has no %s", name);
  p += strlen(key);
  const char* e = strchr(p, '"');
  size_t n = (size_t)(e - p) < nout - 1 ? (size_t)(e - p) : nout - 1;
  memcpy(out, p, n);
  out[n] = 0;
}

static double now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Bytes malloc'd and not yet freed, in every arena (glibc), or -1 where unknown. */
static long long heap_bytes(void) {
#if defined(__GLIBC__) && __GLIBC_PREREQ(2, 33)
  struct mallinfo2 mi = mallinfo2();
  return (long long)(mi.uordblks + mi.hblkhd);
#else
  return -1;
#endif
}

static long open_fds(void) {
  long n = 0;
  DIR* d = opendir("/proc/self/fd");
  if (!d) return -1;
  for (struct dirent* e = readdir(d); e; e = readdir(d)) n += e->d_name[0] != '.';
  closedir(d);
  return n - 1; /* the directory stream's own descriptor */
}

static long rss_kib(void) {
#ifdef __GLIBC__
  malloc_trim(0);
#endif
  FILE* f = fopen("/proc/self/statm", "r");
  long pages = 0, resident = 0;
  if (f) {
    if (fscanf(f, "%ld %ld", &pages, &resident) != 2) resident = 0;
    fclose(f);
  }
  return resident * (sysconf(_SC_PAGESIZE) / 1024);
}

#define CHECK(call)                                             \
  do {                                                          \
    int s_ = (call);                                            \
    if (s_ > 1) die("%s returned status %d", #call, s_);        \
  } while (0)

static char g_guid[256], g_resources[8192], g_uri[8200];
static char g_bad_resources[8192], g_bad_uri[8200]; /* --threads */

/* An instance whose resources are at `resources` (FMI 3.0 path) / `uri` (FMI 2.0 URI). */
static fmiInstance instantiate_at(const char* name, const char* resources, const char* uri) {
  fmiInstance c;
  if (g_fmi == 2) {
    static fmi2Callbacks cb = {host_log2, calloc, free, NULL, NULL};
    c = fmi2Instantiate(name, 1 /* fmi2CoSimulation */, g_guid, uri, &cb, 0, 0);
  } else {
    c = fmi3InstantiateCoSimulation(name, g_guid, resources, 0, 0, 0, 0, NULL, 0, (void*)name,
                                    host_log3, NULL);
  }
  if (!c) die("instantiation failed");
  return c;
}

static fmiInstance instantiate(const char* name) { return instantiate_at(name, g_resources, g_uri); }

static void initialize(fmiInstance c, int seed, const double* target) {
  fmiVR vt[3] = {VR_TARGET, VR_TARGET + 1, VR_TARGET + 2};
  fmiVR vs = VR_SEED;
  if (g_fmi == 2) {
    CHECK(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0));
    CHECK(fmi2SetInteger(c, &vs, 1, &seed));
    if (target) CHECK(fmi2SetReal(c, vt, 3, target));
    CHECK(fmi2EnterInitializationMode(c));
    CHECK(fmi2ExitInitializationMode(c));
  } else {
    int32_t s = seed;
    CHECK(fmi3EnterInitializationMode(c, 0, 0.0, 0.0, 0, 0.0));
    CHECK(fmi3SetInt32(c, &vs, 1, &s, 1));
    if (target) CHECK(fmi3SetFloat64(c, vt, 3, target, 3));
    CHECK(fmi3ExitInitializationMode(c));
  }
}

static void get_real(fmiInstance c, const fmiVR* vr, size_t n, double* v) {
  if (g_fmi == 2) CHECK(fmi2GetReal(c, vr, n, v));
  else CHECK(fmi3GetFloat64(c, vr, n, v, n));
}

static void set_real(fmiInstance c, const fmiVR* vr, size_t n, const double* v) {
  if (g_fmi == 2) CHECK(fmi2SetReal(c, vr, n, v));
  else CHECK(fmi3SetFloat64(c, vr, n, v, n));
}

static int inserted(fmiInstance c) {
  fmiVR vr = VR_INSERTED;
  if (g_fmi == 2) {
    int b;
    CHECK(fmi2GetBoolean(c, &vr, 1, &b));
    return b != 0;
  }
  _Bool b;
  CHECK(fmi3GetBoolean(c, &vr, 1, &b, 1));
  return b;
}

static long long steps_taken(fmiInstance c) {
  fmiVR vr = VR_STEPS;
  if (g_fmi == 2) {
    int v;
    CHECK(fmi2GetInteger(c, &vr, 1, &v));
    return v;
  }
  int64_t v;
  CHECK(fmi3GetInt64(c, &vr, 1, &v, 1));
  return (long long)v;
}

static int do_step_status(fmiInstance c, double t, double h) {
  if (g_fmi == 2) return fmi2DoStep(c, t, h, 1);
  _Bool ev, term, early;
  double last;
  return fmi3DoStep(c, t, h, 1, &ev, &term, &early, &last);
}

static void do_step(fmiInstance c, double t, double h) { CHECK(do_step_status(c, t, h)); }

static void free_instance(fmiInstance c) {
  if (g_fmi == 2) {
    fmi2Terminate(c);
    fmi2FreeInstance(c);
  } else {
    fmi3Terminate(c);
    fmi3FreeInstance(c);
  }
}

/* --threads: "bad" steps towards the board in episodes, each ending in a MuJoCo error,
 * for as long as "good" runs (and at least once). */
static int g_good_done = 0;
static long g_bad_episodes = 0, g_bad_errors = 0;

static void* bad_thread(void* arg) {
  (void)arg;
  static const double onto_board[3] = {5e-4, 3e-4, -1e-3};
  do {
    fmiInstance c = instantiate_at("bad", g_bad_resources, g_bad_uri);
    initialize(c, 0, onto_board);
    double t = 0.0;
    for (int i = 0; i < 400; i++) { /* up to 2 s: MuJoCo fails once the part touches the board */
      int s = do_step_status(c, t, 0.005);
      if (s == 3) {
        g_bad_errors++;
        break;
      }
      if (s > 1) die("bad: doStep returned status %d", s);
      t += 0.005;
    }
    free_instance(c);
    g_bad_episodes++;
  } while (!__atomic_load_n(&g_good_done, __ATOMIC_ACQUIRE));
  return NULL;
}

/* Is MuJoCo's log handler its default one (the host installed none)?  The FMU's library
 * holds libmujoco, so dlsym on it finds MuJoCo's functions. */
static int default_log_handler_installed(void) {
  typedef void* (*set_handler_fn)(void*);
  set_handler_fn set;
  *(void**)&set = dlsym(g_lib, "mju_setLogHandler");
  if (!set) die("libmujoco lacks mju_setLogHandler");
  void* current = set(NULL); /* installs the default, returns what was there */
  void* fallback = set(current);
  return current == fallback;
}

int main(int argc, char** argv) {
  if (argc < 2 || strcmp(argv[1], "--help") == 0) {
    fprintf(stderr, "usage: host FMU_DIR [--steps N] [--dt S] [--seed S] [--target X Y Z] "
                    "[--ramp X Y Z] [--trace] [--cycles K [--rss-every M]] [--crops K] "
                    "[--threads BAD_DIR]\n");
    return argc < 2 ? 2 : 0;
  }
  const char* dir = argv[1];
  long steps = 1000, cycles = 0, crops = 0, rss_every = 0;
  double dt = 0.001, target[3] = {0, 0, 0}, ramp[3] = {0, 0, 0};
  int seed = 0, have_target = 0, have_ramp = 0, trace = 0;
  const char* bad_dir = NULL;
  for (int i = 2; i < argc; i++) {
    if (!strcmp(argv[i], "--steps") && i + 1 < argc) steps = atol(argv[++i]);
    else if (!strcmp(argv[i], "--dt") && i + 1 < argc) dt = atof(argv[++i]);
    else if (!strcmp(argv[i], "--seed") && i + 1 < argc) seed = atoi(argv[++i]);
    else if (!strcmp(argv[i], "--cycles") && i + 1 < argc) cycles = atol(argv[++i]);
    else if (!strcmp(argv[i], "--crops") && i + 1 < argc) crops = atol(argv[++i]);
    else if (!strcmp(argv[i], "--rss-every") && i + 1 < argc) rss_every = atol(argv[++i]);
    else if (!strcmp(argv[i], "--trace")) trace = 1;
    else if (!strcmp(argv[i], "--threads") && i + 1 < argc) bad_dir = argv[++i];
    else if ((!strcmp(argv[i], "--target") || !strcmp(argv[i], "--ramp")) && i + 3 < argc) {
      double* dst = !strcmp(argv[i], "--target") ? target : ramp;
      if (dst == target) have_target = 1;
      else have_ramp = 1;
      for (int k = 0; k < 3; k++) dst[k] = atof(argv[i + 1 + k]);
      i += 3;
    } else {
      fprintf(stderr, "host: error: unknown or incomplete option %s\n", argv[i]);
      return 2;
    }
  }

  char path[8192];
  snprintf(path, sizeof(path), "%s/modelDescription.xml", dir);
  char* xml = read_file(path);
  char version[16], identifier[128];
  attribute(xml, "fmiVersion", version, sizeof(version));
  attribute(xml, "modelIdentifier", identifier, sizeof(identifier));
  g_fmi = version[0] == '3' ? 3 : 2;
  attribute(xml, g_fmi == 2 ? "guid" : "instantiationToken", g_guid, sizeof(g_guid));
  for (const char* p = strstr(xml, ".crop\""); p; p = strstr(p + 1, ".crop\"")) g_ncam++;
  free(xml);
  char real[4096];
  if (!realpath(dir, real)) die("cannot resolve %s", dir);
  snprintf(g_resources, sizeof(g_resources), "%s/resources/", real);
  snprintf(g_uri, sizeof(g_uri), "file://%s/resources", real);
  if (bad_dir) {
    char bad_real[4096];
    if (!realpath(bad_dir, bad_real)) die("cannot resolve %s", bad_dir);
    snprintf(g_bad_resources, sizeof(g_bad_resources), "%s/resources/", bad_real);
    snprintf(g_bad_uri, sizeof(g_bad_uri), "file://%s/resources", bad_real);
  }
  snprintf(path, sizeof(path), "%s/binaries/%s/%s.so", real, g_fmi == 2 ? "linux64" : "x86_64-linux",
           identifier);
  g_lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
  if (!g_lib) die("dlopen %s: %s", path, dlerror());
  if (g_fmi == 2) {
    *(void**)&fmi2Instantiate = sym("fmi2Instantiate");
    *(void**)&fmi2FreeInstance = sym("fmi2FreeInstance");
    *(void**)&fmi2SetupExperiment = sym("fmi2SetupExperiment");
    *(void**)&fmi2EnterInitializationMode = sym("fmi2EnterInitializationMode");
    *(void**)&fmi2ExitInitializationMode = sym("fmi2ExitInitializationMode");
    *(void**)&fmi2Terminate = sym("fmi2Terminate");
    *(void**)&fmi2GetReal = sym("fmi2GetReal");
    *(void**)&fmi2SetReal = sym("fmi2SetReal");
    *(void**)&fmi2GetBoolean = sym("fmi2GetBoolean");
    *(void**)&fmi2SetInteger = sym("fmi2SetInteger");
    *(void**)&fmi2GetInteger = sym("fmi2GetInteger");
    *(void**)&fmi2DoStep = sym("fmi2DoStep");
  } else {
    *(void**)&fmi3InstantiateCoSimulation = sym("fmi3InstantiateCoSimulation");
    *(void**)&fmi3FreeInstance = sym("fmi3FreeInstance");
    *(void**)&fmi3EnterInitializationMode = sym("fmi3EnterInitializationMode");
    *(void**)&fmi3ExitInitializationMode = sym("fmi3ExitInitializationMode");
    *(void**)&fmi3Terminate = sym("fmi3Terminate");
    *(void**)&fmi3GetFloat64 = sym("fmi3GetFloat64");
    *(void**)&fmi3SetFloat64 = sym("fmi3SetFloat64");
    *(void**)&fmi3GetBoolean = sym("fmi3GetBoolean");
    *(void**)&fmi3SetInt32 = sym("fmi3SetInt32");
    *(void**)&fmi3GetInt64 = sym("fmi3GetInt64");
    *(void**)&fmi3GetUInt8 = sym("fmi3GetUInt8");
    *(void**)&fmi3DoStep = sym("fmi3DoStep");
  }

  if (cycles > 0) {
    /* warm up once so that lazily allocated library state is not counted as growth */
    {
      fmiInstance w = instantiate("warmup");
      initialize(w, seed, NULL);
      if (crops > 0 && g_fmi == 3) {
        uint8_t* wb = malloc((size_t)64 << 20);
        for (int j = 0; j < g_ncam; j++) {
          fmiVR vr = VR_CROP0 + (fmiVR)j;
          if (fmi3GetUInt8(w, &vr, 1, wb, (size_t)64 << 20) > 1) die("fmi3GetUInt8 failed");
        }
        free(wb);
      }
      free_instance(w);
    }
    long nsample = rss_every > 0 ? cycles / rss_every + 1 : 0;
    long* rss = nsample ? calloc((size_t)nsample, sizeof(long)) : NULL;
    long* fds = nsample ? calloc((size_t)nsample, sizeof(long)) : NULL;
    long long* heap = nsample ? calloc((size_t)nsample, sizeof(long long)) : NULL;
    if (nsample && (!rss || !fds || !heap)) die("out of memory");
    uint8_t* buf = crops > 0 ? malloc((size_t)64 << 20) : NULL;
    if (crops > 0 && !buf) die("out of memory");
    long before = rss_kib();
    if (nsample) {
      rss[0] = before;
      heap[0] = heap_bytes();
      fds[0] = open_fds();
    }
    double t0 = now();
    for (long i = 0; i < cycles; i++) {
      fmiInstance c = instantiate("cycle");
      initialize(c, seed, NULL);
      do_step(c, 0.0, dt);
      if (buf) { /* with --crops: render every camera once per cycle (GL context and all) */
        if (g_fmi != 3) die("--crops needs an FMI 3.0 FMU");
        for (int j = 0; j < g_ncam; j++) {
          fmiVR vr = VR_CROP0 + (fmiVR)j;
          if (fmi3GetUInt8(c, &vr, 1, buf, (size_t)64 << 20) > 1) die("fmi3GetUInt8 failed");
        }
      }
      free_instance(c);
      if (nsample && (i + 1) % rss_every == 0) {
        long k = (i + 1) / rss_every;
        rss[k] = rss_kib();
        heap[k] = heap_bytes();
        fds[k] = open_fds();
      }
    }
    double wall = now() - t0;
    free(buf);
    long after = rss_kib();
    printf("{\"fmi\": %d, \"cycles\": %ld, \"crops\": %s, \"rss_before_kib\": %ld, "
           "\"rss_after_kib\": %ld, \"seconds\": %.6f, \"rss_every\": %ld",
           g_fmi, cycles, crops > 0 ? "true" : "false", before, after, wall, rss_every);
    printf(", \"rss_kib\": [");
    for (long k = 0; k < nsample; k++) printf("%s%ld", k ? ", " : "", rss[k]);
    printf("], \"heap_bytes\": [");
    for (long k = 0; k < nsample; k++) printf("%s%lld", k ? ", " : "", heap[k]);
    printf("], \"fds\": [");
    for (long k = 0; k < nsample; k++) printf("%s%ld", k ? ", " : "", fds[k]);
    printf("]}\n");
    free(rss);
    free(heap);
    free(fds);
    return 0;
  }

  pthread_t bad;
  if (bad_dir) {
    if (cycles > 0 || crops > 0) die("--threads goes with a stepping run only");
    if (pthread_create(&bad, NULL, bad_thread, NULL) != 0) die("cannot start a thread");
  }
  fmiInstance c = instantiate(bad_dir ? "good" : "host");
  fmiVR vt[3] = {VR_TARGET, VR_TARGET + 1, VR_TARGET + 2};
  fmiVR vs[3] = {VR_START, VR_START + 1, VR_START + 2};
  initialize(c, seed, have_target ? target : NULL);
  double start[3];
  get_real(c, vs, 3, start);
  fmiVR vo[5] = {VR_TCP, VR_TCP + 1, VR_TCP + 2, VR_FORCE, VR_DEPTH};
  double out[5];
  long rss0 = rss_kib();
  long long heap0 = heap_bytes();
  double t = 0.0, t0 = now();
  for (long i = 0; i < steps; i++) {
    if (have_ramp) {
      double a = (double)(i + 1) / (double)steps, tg[3];
      for (int k = 0; k < 3; k++) tg[k] = start[k] + a * (ramp[k] - start[k]);
      set_real(c, vt, 3, tg);
    }
    do_step(c, t, dt);
    t = (double)(i + 1) * dt;
    get_real(c, vo, 5, out); /* what a master reads every tick */
    if (trace) {
      printf("%.17g %.17g %.17g %.17g %.17g %.17g %d\n", t, out[0], out[1], out[2], out[3], out[4],
             inserted(c));
    }
  }
  double wall = now() - t0;
  int handler_restored = -1;
  if (bad_dir) {
    __atomic_store_n(&g_good_done, 1, __ATOMIC_RELEASE);
    pthread_join(bad, NULL);
    handler_restored = default_log_handler_installed();
  }
  long rss1 = rss_kib();
  long long heap1 = heap_bytes();
  get_real(c, vo, 5, out);
  double crop_ms = -1.0;
  if (crops > 0) {
    if (g_fmi != 3) die("--crops needs an FMI 3.0 FMU");
    size_t nbuf = (size_t)64 << 20;
    uint8_t* buf = malloc(nbuf);
    if (!buf) die("out of memory");
    double tc = 0.0;
    long images = 0;
    for (int j = 0; j < g_ncam; j++) { /* the first read creates the GL context: not timed */
      fmiVR vr = VR_CROP0 + (fmiVR)j;
      if (fmi3GetUInt8(c, &vr, 1, buf, nbuf) > 1) die("fmi3GetUInt8 failed");
    }
    for (long k = 0; k < crops; k++) {
      do_step(c, t, dt);
      t += dt;
      for (int j = 0; j < g_ncam; j++) {
        fmiVR vr = VR_CROP0 + (fmiVR)j;
        double a = now();
        int s = fmi3GetUInt8(c, &vr, 1, buf, nbuf);
        tc += now() - a;
        if (s > 1) die("fmi3GetUInt8 failed");
        images++;
      }
    }
    free(buf);
    crop_ms = 1e3 * tc / (double)images;
  }
  printf("{\"fmi\": %d, \"steps\": %ld, \"mujoco_steps\": %lld, \"dt\": %.9g, \"seconds\": %.6f, "
         "\"steps_per_s\": %.1f, \"tcp\": [%.17g, %.17g, %.17g], \"force\": %.17g, "
         "\"depth\": %.17g, \"inserted\": %s, \"rss_start_kib\": %ld, \"rss_end_kib\": %ld, "
         "\"heap_start_bytes\": %lld, \"heap_end_bytes\": %lld, \"crop_ms\": %.4f",
         g_fmi, steps, steps_taken(c), dt, wall, (double)steps / (wall > 0 ? wall : 1e-12), out[0],
         out[1], out[2], out[3], out[4], inserted(c) ? "true" : "false", rss0, rss1, heap0, heap1,
         crop_ms);
  if (bad_dir) {
    printf(", \"bad_episodes\": %ld, \"bad_errors\": %ld, \"mj_errors_good\": %ld, "
           "\"mj_errors_bad\": %ld, \"mj_errors_other\": %ld, \"handler_restored\": %s",
           g_bad_episodes, g_bad_errors, g_mj_errors[0], g_mj_errors[1], g_mj_errors[2],
           handler_restored ? "true" : "false");
  }
  printf("}\n");
  free_instance(c);
  return 0;
}
