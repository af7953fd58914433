/* profile_driver.c -- a stand-alone C driver for profiling the generated bank or the floor with
 * perf or valgrind (no Python in the profile).  `python benchmarks/run_bench.py --profile-data F`
 * writes the data file; then, from the repository root:
 *
 *   cc -O2 -std=c99 -fno-math-errno -DUSE_BANK -I generated/eha benchmarks/profile_driver.c \
 *      -o /tmp/drv_bank -lm
 *   cc -O2 -std=c99 -fno-math-errno -DUSE_FLOOR benchmarks/profile_driver.c -o /tmp/drv_floor -lm
 *   perf stat -e cycles,instructions /tmp/drv_bank F 20
 *   valgrind --tool=callgrind /tmp/drv_bank F 1
 *
 * Data file (doubles): N, u (N), y (N, 2), the floor's constants (11), scales (7), T, q (3, 5),
 * r (3, 2), lo (5), hi (5), z0 (3, 5), P0 (3, 5, 5), the bank's constants (13, manifest order).
 * DECIM > 0 keeps the histories of z and nis every DECIM samples (as a study does; default none).
 * Prints the median ns per sample over the repeats.
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#if defined(USE_BANK)
#include "eha_bank.c"
#define NEST_ 3
#define LEN_ EHA_STATE_LEN
#elif defined(USE_FLOOR)
#include "floor_eha.c"
#define NEST_ 3
#define LEN_ FL_LEN
#else
#error "define USE_BANK or USE_FLOOR"
#endif

static double now_ns(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec * 1e9 + ts.tv_nsec;
}

static int cmp(const void *a, const void *b) {
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

int main(int argc, char **argv) {
  FILE *f;
  long size, n;
  int reps, r, e, active = argc > 3 ? atoi(argv[3]) : 7, decim = argc > 4 ? atoi(argv[4]) : 0;
  double *blob, *u, *y, *cst, *sc, T, *q, *rr, *lo, *hi, *z0, *P0, *p, *times, *zh = NULL, *nh = NULL;
  double state[NEST_ * LEN_];
  if (argc < 3) {
    fprintf(stderr, "usage: %s DATA REPEATS [ACTIVE_MASK [DECIM]]\n", argv[0]);
    return 2;
  }
  reps = atoi(argv[2]);
  f = fopen(argv[1], "rb");
  if (!f) { perror(argv[1]); return 1; }
  fseek(f, 0, SEEK_END);
  size = ftell(f) / (long)sizeof(double);
  fseek(f, 0, SEEK_SET);
  blob = malloc(size * sizeof(double));
  if (fread(blob, sizeof(double), size, f) != (size_t)size) {
    fprintf(stderr, "short read\n");
    return 1;
  }
  fclose(f);
  n = (long)blob[0];
  u = blob + 1; y = u + n; cst = y + 2 * n; sc = cst + 11; T = sc[7]; q = sc + 8; rr = q + 15;
  lo = rr + 6; hi = lo + 5; z0 = hi + 5; P0 = z0 + 15; p = P0 + 75;
  times = malloc(reps * sizeof(double));
  if (decim > 0) {                 /* keep the histories of z and nis, as a study does */
    zh = malloc(((n + decim - 1) / decim) * NEST_ * 5 * sizeof(double));
    nh = malloc(((n + decim - 1) / decim) * NEST_ * sizeof(double));
  }
  for (r = 0; r < reps; ++r) {
    double t0;
    memset(state, 0, sizeof state);
    for (e = 0; e < NEST_; ++e) {
      memcpy(state + e * LEN_, z0 + 5 * e, 5 * sizeof(double));
#if defined(USE_BANK)
      memcpy(state + e * LEN_ + 5, P0 + 25 * e, 25 * sizeof(double));
#else
      {
        int i, j;
        for (i = 0; i < 5; ++i)
          for (j = i; j < 5; ++j) state[e * LEN_ + FL_P + UI(i, j)] = P0[25 * e + 5 * i + j];
      }
#endif
    }
    t0 = now_ns();
#if defined(USE_BANK)
    (void)cst; (void)sc; (void)T;
    eha_bank_run((int)n, u, y, p, q, rr, lo, hi, active, state, decim, zh, NULL, NULL, nh);
#else
    (void)p;
    floor_eha_run((int)n, u, y, cst, sc, T, q, rr, lo, hi, active, state, decim, zh, NULL, nh);
#endif
    times[r] = (now_ns() - t0) / (double)n;
  }
  qsort(times, reps, sizeof(double), cmp);
  printf("%.2f ns per sample (median of %d; min %.2f) z_E1[3] = %.12f\n", times[reps / 2], reps,
         times[0], state[3]);
  free(times);
  free(zh);
  free(nh);
  free(blob);
  return 0;
}
