/* truth_driver.c -- a stand-alone C driver of a compiled truth library, for timing it (process CPU
 * time) and counting its instructions with valgrind, without Python in the profile.  It loads the
 * library with dlopen, so two builds (e.g. main's and a branch's) can be compared in alternation.
 *
 * Data file (doubles): n_p, n_ch, n_state, n_out, p (n_p), command (4: reference_gain, offset,
 * amplitude, omega), noise_std (n_ch), state (n_state).  The nominal plant of a truth model:
 *
 *   python - eha_truth /tmp/eha_truth.bin <<'EOF'
 *   import sys, numpy as np
 *   from runtime.engine.truth import Truth
 *   t = Truth(sys.argv[1]); st = t.start(np.random.SeedSequence(0))["state"]
 *   gain = t.manifest["command"]["reference_gain"]
 *   np.array([t.p.size, len(t.columns), st.size, len(t.outputs), *t.p, gain,
 *             0.5, 0.5, 18.0, *t.noise_std, *st]).tofile(sys.argv[2])
 *   EOF
 *
 *   cc -O2 -std=c99 benchmarks/truth_driver.c -o /tmp/truth_driver -ldl
 *   /tmp/truth_driver LIB.so eha_truth /tmp/eha_truth.bin 50001 3  # min, mean ns/sample; checksum
 *   valgrind --tool=callgrind --toggle-collect=eha_truth_run /tmp/truth_driver LIB.so eha_truth \
 *     /tmp/eha_truth.bin 20000 1                                    # instructions in the loop
 *
 * LIB.so is the cached library (`python -c "from runtime.engine.truth import Truth;
 * print(Truth('eha_truth').library_path)"`) or one compiled by hand with the runtime's flags
 * (cc -O2 -fPIC -shared -std=c99 -fno-math-errno -I generated/eha_truth
 * generated/eha_truth/eha_truth_sim.c -o LIB.so -lm).  The checksum covers the bits of every
 * reading, truth output and the final state: equal checksums, equal results.
 */
#define _POSIX_C_SOURCE 199309L
#include <dlfcn.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef int (*run_fn)(int, const double *, const double *, const double *, int, const double *,
                      int, const double *, double *, uint64_t *, double *, double *, int, double *);

static uint64_t mix(uint64_t h, const double *x, long n) {
  long i;
  for (i = 0; i < n; ++i) {
    uint64_t u;
    memcpy(&u, x + i, sizeof u);
    h = (h ^ u) * 1099511628211u;
  }
  return h;
}

static int read_doubles(FILE *f, double *x, long n) {
  return fread(x, sizeof(double), (size_t)n, f) == (size_t)n;
}

int main(int argc, char **argv) {
  void *lib;
  run_fn run;
  FILE *f;
  char name[256];
  double hdr[4], cmd[4], *p, *noise, *st0, *st, *rec, *out, mem[64], best = 1e300, sum = 0.0;
  int n, reps, r, n_p, n_ch, n_st, n_out;
  uint64_t h = 14695981039346656037u;
  if (argc < 6) {
    fprintf(stderr, "usage: %s LIB MODEL DATA N REPEATS\n", argv[0]);
    return 2;
  }
  lib = dlopen(argv[1], RTLD_NOW);
  if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 1; }
  snprintf(name, sizeof name, "%s_run", argv[2]);
  *(void **)&run = dlsym(lib, name);
  if (!run) { fprintf(stderr, "%s: no symbol %s\n", argv[1], name); return 1; }
  f = fopen(argv[3], "rb");
  if (!f || !read_doubles(f, hdr, 4)) { perror(argv[3]); return 1; }
  n_p = (int)hdr[0]; n_ch = (int)hdr[1]; n_st = (int)hdr[2]; n_out = (int)hdr[3];
  p = malloc(sizeof(double) * n_p); noise = malloc(sizeof(double) * n_ch);
  st0 = malloc(sizeof(double) * n_st); st = malloc(sizeof(double) * n_st);
  if (!read_doubles(f, p, n_p) || !read_doubles(f, cmd, 4) || !read_doubles(f, noise, n_ch)
      || !read_doubles(f, st0, n_st)) { fprintf(stderr, "%s: short file\n", argv[3]); return 1; }
  fclose(f);
  n = atoi(argv[4]);
  reps = atoi(argv[5]);
  rec = malloc(sizeof(double) * (size_t)n * n_ch);
  out = malloc(sizeof(double) * (size_t)n * n_out);
  for (r = 0; r < reps; ++r) {
    uint64_t rng[6] = {0x9E3779B97F4A7C15u, 0xBF58476D1CE4E5B9u, 0x94D049BB133111EBu, 12345u, 0, 0};
    struct timespec a, b;
    double ns;
    int got;
    memcpy(st, st0, sizeof(double) * n_st);
    memset(mem, 0, sizeof mem);
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &a);
    got = run(n, p, cmd, NULL, 0, NULL, 0, noise, st, rng, mem, rec, 1, out);
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &b);
    if (got < 0) { fprintf(stderr, "non-finite at sample %d\n", -got - 1); return 1; }
    ns = ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / n;
    best = ns < best ? ns : best;
    sum += ns;
    h = mix(mix(mix(h, rec, (long)n * n_ch), out, (long)got * n_out), st, n_st);
  }
  printf("%.1f %.1f %016llx\n", best, sum / reps, (unsigned long long)h);
  return 0;
}
