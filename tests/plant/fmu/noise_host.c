/* Test host: the FMU core's sensor noise (pegvs_conditions.c pv_noise) on an image read from
 * stdin, written to stdout, to hold it to plant.sim.conditions.apply_noise bit for bit.
 * stdin: "W H READ SHOT GAIN DEFOCUS STRENGTH EXTREME SEED CAPTURE CAMERA\n" then W*H*3
 * bytes, rows top-down (as the Python plant holds images). */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "pegvs_internal.h"

void pv_log(const pv_instance* inst, int status, const char* category, const char* fmt, ...) {
  (void)inst, (void)status, (void)category, (void)fmt;
}

int main(void) {
  int w, h, extreme, cam;
  double read, shot, gain, defocus, strength;
  unsigned long long seed;
  long long capture;
  if (scanf("%d %d %lf %lf %lf %lf %lf %d %llu %lld %d", &w, &h, &read, &shot, &gain, &defocus,
            &strength, &extreme, &seed, &capture, &cam) != 11 || getchar() != '\n')
    return 2;
  size_t n = (size_t)w * (size_t)h * 3;
  uint8_t* top = malloc(n);
  uint8_t* raw = malloc(n);
  uint8_t* scratch = malloc(n);
  pv_instance* inst = calloc(1, sizeof(pv_instance));
  if (!top || !raw || !scratch || !inst || fread(top, 1, n, stdin) != n) return 2;
  inst->cfg.conditions = 1;
  inst->cfg.npins = 0;
  inst->cfg.ncam = cam + 1;
  inst->cfg.range_read = read;
  inst->cfg.range_shot = shot;
  inst->cfg.range_gain = gain;
  inst->cfg.range_defocus = defocus;
  double* c = inst->applied_var + 5 + 6 * inst->cfg.ncam;
  c[PV_C_S_NOISE] = strength;
  c[PV_C_EXTREME] = extreme;
  c[PV_C_SEED] = (double)seed;
  inst->capture_index = capture;
  size_t row = (size_t)w * 3;
  for (int y = 0; y < h; y++) memcpy(raw + (size_t)(h - 1 - y) * row, top + (size_t)y * row, row);
  pv_noise(inst, cam, raw, w, h, scratch);
  for (int y = 0; y < h; y++) memcpy(top + (size_t)y * row, raw + (size_t)(h - 1 - y) * row, row);
  fwrite(top, 1, n, stdout);
  return 0;
}
