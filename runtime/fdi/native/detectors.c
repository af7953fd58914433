/* detectors.c -- the runtime's own C (not generated): the residual tests of one run on its stored
 * histories, in one pass per test and column.
 *
 * The reference is runtime/fdi/detectors.py (evaluate_run): every statistic here is the same
 * IEEE arithmetic in the same order (sequential prefix sums as numpy's cumsum, the same products
 * and quotients, exact minima and maxima), so the peaks and flags are bit for bit the Python
 * ones; tests/campaign/test_native_detectors.py compares both on real runs.  Sizes come from the
 * arguments (the caller reads them from the manifest): nothing here names a model's parameter,
 * sensor or estimator.
 *
 * Layouts (row-major, time first): est (n_t, n_e, n_x) estimates in SI; nis (n_t, n_e); the
 * parameter columns of a test are in D-matrix order, column c = p * n_e + e. */
#include <float.h>
#include <limits.h>
#include <math.h>
#include <stdlib.h>

#define NEG_INF (-HUGE_VAL)

/* Largest minimum of any n_on-long window of x[0..n) that ends before `split` (pre) and at or
 * after it (post); -inf where there is none.  Van Herk / Gil-Werman: minima running forward and
 * backward within blocks of n_on samples, min(back[k - n_on + 1], fwd[k]) is the window's
 * minimum (no branches on the data; minima are exact, so this is runtime.fdi.detectors.window_min
 * of any order). fwd, back: work arrays of n. */
static double min2(double a, double b) { return b < a ? b : a; }
static double max2(double a, double b) { return b > a ? b : a; }

static void persisted_peaks(const double *x, long n, long n_on, long split, double *fwd,
                            double *back, double *pre, double *post) {
  long k;
  double a = NEG_INF, b = NEG_INF;
  if (n_on == 1) {                                   /* the samples themselves */
    for (k = 0; k < n && k < split; ++k) a = max2(a, x[k]);
    for (k = split > 0 ? split : 0; k < n; ++k) b = max2(b, x[k]);
    *pre = a;
    *post = b;
    return;
  }
  if (n_on > n) { *pre = a; *post = b; return; }
  long a0;
  for (a0 = 0; a0 < n; a0 += n_on) {                 /* block [a0, a1) */
    const long a1 = a0 + n_on < n ? a0 + n_on : n;
    fwd[a0] = x[a0];
    for (k = a0 + 1; k < a1; ++k) fwd[k] = min2(fwd[k - 1], x[k]);
    back[a1 - 1] = x[a1 - 1];
    for (k = a1 - 2; k >= a0; --k) back[k] = min2(back[k + 1], x[k]);
  }
  for (k = n_on - 1; k < n && k < split; ++k) a = max2(a, min2(back[k - n_on + 1], fwd[k]));
  for (k = split > n_on - 1 ? split : n_on - 1; k < n; ++k)
    b = max2(b, min2(back[k - n_on + 1], fwd[k]));
  *pre = a;
  *post = b;
}

/* Hysteresis in time of stat > thr: a flag rises after n_on samples above, falls after n_off
 * below (runtime.fdi.residuals.persist). */
static void persist_flags(const double *x, long n, long stride, double thr, long n_on,
                          long n_off, unsigned char *out, long out_stride) {
  long k, run = 0;
  int level = -1, flag = 0;
  for (k = 0; k < n; ++k) {
    const int raw = x[k * stride] > thr;
    if (raw == level) ++run;
    else { level = raw; run = 1; }
    if (raw != flag && run >= (raw ? n_on : n_off)) flag = raw;
    out[k * out_stride] = (unsigned char)flag;
  }
}

/* The windowed GLR of one column on the grid from sample kw (before it, and once invalid: -inf):
 * g_j = h max_{1 <= m <= min(W, j + 1)} fl(fl(b_m^2) / m), b_m = S_{j+1} - S_{j+1-m} with the
 * prefix sums S of z from kw -- numpy's glr_mean_shift, quotient for quotient.  The ages are
 * visited in aligned blocks of GLR_BLOCK prefix sums: with lo, hi the block's smallest and
 * largest S_i, fl(max(|S_{j+1} - lo|, |S_{j+1} - hi|)^2) / m_min bounds every quotient of the
 * block from above (rounding is monotone), so a block whose bound is not above the best so far
 * is skipped: the same maximum, a fraction of the divisions.  Non-finite or huge sums take the
 * plain loop (NaN propagates as in np.maximum). */
#define GLR_BLOCK 8
static void glr_column(const double *zc, long n_g, long kw, long W, double h, long bad, long d,
                       double *S, double *lo, double *hi, double *col) {
  const long n = n_g > kw ? n_g - kw : 0;
  long g, i, b;
  int finite = 1;
  S[0] = 0.0;
  for (g = kw; g < n_g; ++g) {
    S[g - kw + 1] = S[g - kw] + zc[g];
    finite &= fabs(S[g - kw + 1]) <= 1e150;
  }
  for (b = 0; b * GLR_BLOCK <= n; ++b) {
    const long i1 = (b + 1) * GLR_BLOCK <= n + 1 ? (b + 1) * GLR_BLOCK : n + 1;
    double l = S[b * GLR_BLOCK], u = l;
    for (i = b * GLR_BLOCK + 1; i < i1; ++i) { l = min2(l, S[i]); u = max2(u, S[i]); }
    lo[b] = l;
    hi[b] = u;
  }
  long i_best = 0;                 /* start of the best window at the previous sample */
  for (g = 0; g < kw && g < n_g; ++g) col[g] = NEG_INF;
  for (g = kw; g < n_g; ++g) {
    const long j = g - kw, top = W < j + 1 ? W : j + 1, i_lo = j + 1 - top;
    const double sj = S[j + 1];
    double best = 0.0;
    long i_new = i_best;
    if (!finite) {
      long m;
      for (m = 1; m <= top; ++m) {
        const double e = sj - S[j + 1 - m];
        const double v = e * e / (double)m;
        if (v > best || isnan(v)) best = v;
      }
    } else {
      /* seeded with the window that started where the previous sample's best one did (a
       * change keeps its start), then the blocks, oldest first */
      if (i_best >= i_lo && i_best <= j) {
        const double e = sj - S[i_best];
        best = e * e / (double)(j + 1 - i_best);
      }
      for (b = i_lo / GLR_BLOCK; b * GLR_BLOCK <= j; ++b) {
        const long a0 = b * GLR_BLOCK > i_lo ? b * GLR_BLOCK : i_lo;
        const long a1 = (b + 1) * GLR_BLOCK - 1 < j ? (b + 1) * GLR_BLOCK - 1 : j;
        const double el = sj - lo[b], eh = sj - hi[b];
        const double big = max2(el * el, eh * eh) / (double)(j + 1 - a1);
        if (!(big > best)) continue;
        for (i = a0; i <= a1; ++i) {
          const double e = sj - S[i];
          const double v = e * e / (double)(j + 1 - i);
          if (v > best) { best = v; i_new = i; }
        }
      }
      i_best = i_new;
    }
    best = h * best;
    col[g] = (g * d >= bad || isnan(best)) ? NEG_INF : best;
  }
}

/* The residual tests of one run (runtime.fdi.detectors.evaluate_run).
 *   idx (n_p)          parameter columns of est; nominal (n_p) their nominal values;
 *   scale (n_p)        the residual that makes the normalised z = 1
 *   first_invalid (n_e) first stored sample at which estimator e is invalid (n_t: never)
 *   k_warm, split      first stored sample after the warm-up; first at or after the fault start
 *   n_on_thr           persistence of the paper's test, stored samples
 *   d, kw, split_g     the detector grid (every d-th stored sample), its first sample after the
 *                      warm-up and at or after the fault start
 *   drift, dtg         CUSUM reference value; grid period, s
 *   glr_w, nis_w       GLR window (grid samples); NIS averaging window (stored samples)
 *   thr                thresholds: CUSUM (n_pc), GLR (n_pc), NIS (n_e)
 *   n_on, n_off (3)    persistence and clearing of CUSUM, GLR, NIS, grid samples
 * Outputs (n_g = (n_t - 1) / d + 1 grid samples):
 *   peaks      (3, 2, n_pc) pre and post peaks of the threshold test, CUSUM and GLR
 *   nis_peaks  (2, n_e) the same of the NIS test
 *   flags      (2, n_g, n_pc) flags of CUSUM and GLR; nis_flags (n_g, n_e) of the NIS test
 * Returns 0, or -1 when out of memory. */
int ehafdd_detectors(long n_t, int n_e, int n_x, int n_p, const double *est, const double *nis,
                     const int *idx, const double *nominal, const double *scale,
                     const long *first_invalid, long k_warm, long split, long n_on_thr,
                     long d, long kw, long split_g, double drift, double dtg, long glr_w,
                     long nis_w, const double *thr, const long *n_on, const long *n_off,
                     double *peaks, double *nis_peaks, unsigned char *flags,
                     unsigned char *nis_flags) {
  const long n_pc = (long)n_p * n_e;
  const long n_g = n_t > 0 ? (n_t - 1) / d + 1 : 0;
  const long row = (long)n_e * n_x;
  const long len = n_t > n_g + 1 ? n_t + 1 : n_g + 1;
  const double h = 0.5 * dtg;
  double *col = malloc(sizeof(double) * (size_t)len);     /* one column of a statistic */
  double *zc = malloc(sizeof(double) * (size_t)len);      /* one column of z on the grid */
  double *sc = malloc(sizeof(double) * (size_t)len);      /* prefix sums */
  double *lo = malloc(sizeof(double) * (size_t)(len / GLR_BLOCK + 2));
  double *hi = malloc(sizeof(double) * (size_t)(len / GLR_BLOCK + 2));
  double *fw = malloc(sizeof(double) * (size_t)len), *bw = malloc(sizeof(double) * (size_t)len);
  /* the paper's test's |r| of every column, column after column: filled in one pass over est in
   * time order (a pass per column strided through the whole history, n_e * n_x doubles a sample, and
   * stalled on its loads) */
  double *r_all = malloc(sizeof(double) * (size_t)(n_pc > 0 ? n_pc : 1) * (size_t)(n_t > 0 ? n_t : 1));
  double *nom_c = malloc(sizeof(double) * (size_t)(n_pc > 0 ? n_pc : 1));
  long *off = malloc(sizeof(long) * (size_t)(n_pc > 0 ? n_pc : 1));
  long *end_c = malloc(sizeof(long) * (size_t)(n_pc > 0 ? n_pc : 1));
  long c, k, g;
  int status = 0;
  if (!col || !zc || !sc || !lo || !hi || !fw || !bw || !r_all || !nom_c || !off || !end_c) {
    status = -1;
    goto done;
  }

  /* the paper's test: |r| at every stored sample, masked before the warm-up and once invalid
   * (each column's offset in a sample, nominal and end of validity looked up once) */
  for (c = 0; c < n_pc; ++c) {
    const int p = (int)(c / n_e), e = (int)(c % n_e);
    off[c] = (long)e * n_x + idx[p];
    nom_c[c] = nominal[p];
    end_c[c] = first_invalid[e] < n_t ? first_invalid[e] : n_t;
  }
  for (c = 0; c < n_pc; ++c)
    for (k = 0; k < n_t && k < k_warm; ++k) r_all[c * n_t + k] = NEG_INF;
  for (k = k_warm > 0 ? k_warm : 0; k < n_t; ++k) {
    const double *xk = est + k * row;
    for (c = 0; c < n_pc; ++c) {
      const double v = fabs(xk[off[c]] / nom_c[c] - 1.0);
      r_all[c * n_t + k] = (k >= end_c[c] || isnan(v)) ? NEG_INF : v;
    }
  }
  for (c = 0; c < n_pc; ++c) {
    const int p = (int)(c / n_e), e = (int)(c % n_e);
    const long bad = first_invalid[e];
    const double nom = nominal[p], s = scale[p];
    const double *x = est + e * n_x + idx[p];
    persisted_peaks(r_all + c * n_t, n_t, n_on_thr, split, fw, bw, peaks + c, peaks + n_pc + c);
    /* z = r / scale on the grid, non-finite or invalid -> 0 */
    for (g = 0; g < n_g; ++g) {
      const double v = (x[g * d * row] / nom - 1.0) / s;
      zc[g] = (!isfinite(v) || g * d >= bad) ? 0.0 : v;
    }
    /* CUSUM (Lindley): g_k = C_k - min(0, min_{j<=k} C_j), two-sided, from kw */
    {
      double cp = 0.0, cm = 0.0, mp = 0.0, mm = 0.0;
      for (g = 0; g < n_g; ++g) {
        double best = 0.0;
        if (g >= kw) {
          const double xp = (zc[g] - drift) * dtg, xm = (-zc[g] - drift) * dtg;
          double gp, gm;
          cp = g == kw ? xp : cp + xp;
          cm = g == kw ? xm : cm + xm;
          mp = g == kw ? cp : (cp < mp ? cp : mp);
          mm = g == kw ? cm : (cm < mm ? cm : mm);
          gp = cp - (mp < 0.0 ? mp : 0.0);
          gm = cm - (mm < 0.0 ? mm : 0.0);
          if (gp > best || isnan(gp)) best = gp;           /* np.maximum: NaN propagates */
          if (gm > best || isnan(gm)) best = gm;
        }
        col[g] = (g < kw || g * d >= bad || isnan(best)) ? NEG_INF : best;
      }
      persisted_peaks(col, n_g, n_on[0], split_g, fw, bw, peaks + 2 * n_pc + c,
                      peaks + 3 * n_pc + c);
      persist_flags(col, n_g, 1, thr[c], n_on[0], n_off[0], flags + c, n_pc);
    }
    /* windowed GLR: max over ages m <= glr_w of (sum of the last m z)^2 / m, times dt / 2 */
    glr_column(zc, n_g, kw, glr_w, h, bad, d, sc, lo, hi, col);
    persisted_peaks(col, n_g, n_on[1], split_g, fw, bw, peaks + 4 * n_pc + c,
                    peaks + 5 * n_pc + c);
    persist_flags(col, n_g, 1, thr[n_pc + c], n_on[1], n_off[1], flags + n_g * n_pc + c, n_pc);
  }

  /* NIS: mean of the last nis_w samples (NaN counts as 0; NaN until a full window), on the grid */
  for (c = 0; c < n_e; ++c) {
    const long bad = first_invalid[c];
    sc[0] = 0.0;
    for (k = 0; k < n_t; ++k) {
      const double v = nis[k * n_e + c];
      sc[k + 1] = sc[k] + (isnan(v) ? 0.0 : v);
    }
    for (g = 0; g < n_g; ++g) {
      const long kk = g * d;
      double v = NAN;
      if (nis_w <= n_t && kk >= nis_w - 1) v = (sc[kk + 1] - sc[kk + 1 - nis_w]) / (double)nis_w;
      col[g] = (isnan(v) || g < kw || kk >= bad) ? NEG_INF : v;
    }
    persisted_peaks(col, n_g, n_on[2], split_g, fw, bw, nis_peaks + c, nis_peaks + n_e + c);
    persist_flags(col, n_g, 1, thr[2 * n_pc + c], n_on[2], n_off[2], nis_flags + c, n_e);
  }
done:
  free(col); free(zc); free(sc); free(lo); free(hi); free(fw); free(bw); free(r_all);
  free(nom_c); free(off); free(end_c);
  return status;
}

/* Gate flags and code each row as an integer (runtime.fdi.residuals.evaluate, settle).
 *   flags (n_t, width) 0/1, column c of the result read from flags[k * width + src[c]] (src NULL:
 *   src[c] = c, width = n_cols); est_of (n_cols) the estimator of each column; valid (n_t, n_e)
 *   0/1 or NULL (every estimator live); enabled (n_t) 0/1 or NULL (every sample excited);
 *   informed (n_t, width) 0/1 or NULL (none), read like flags: the filter still knows that
 *   parameter (the flag may be reassessed without excitation).
 * Writes out (n_t, n_cols): 0 where the column's estimator is not live; the flag where the
 * sample is excited or the column informed; else the column's previous output, held (0 before
 * the first sample): lost excitation neither raises nor clears a flag.  out may be flags only when src is
 * NULL.  code[k] = sum_c out[k, c] << c (n_cols <= 64): a change of the signature is a change of
 * the code. */
void ehafdd_gate_flags(long n_t, int n_cols, int n_e, long width, const int *src,
                       const unsigned char *flags, const int *est_of, const unsigned char *valid,
                       const unsigned char *enabled, const unsigned char *informed,
                       unsigned char *out, unsigned long long *code) {
  int s[64], e[64];   /* the columns read and their estimators */
  unsigned char prev[64];
  long k;
  int c;
  if (n_cols > 64) return;
  for (c = 0; c < n_cols; ++c) {
    s[c] = src ? src[c] : c;
    e[c] = valid ? est_of[c] : 0;
    prev[c] = 0;
  }
  for (k = 0; k < n_t; ++k) {
    const unsigned char *row = flags + k * width;
    const unsigned char *vk = valid ? valid + k * n_e : 0;
    const int excited = !enabled || enabled[k];
    unsigned char *o = out + k * n_cols;
    unsigned long long v = 0;
    for (c = 0; c < n_cols; ++c) {
      unsigned char f;
      if (vk && !vk[e[c]]) f = 0;
      else if (excited || (informed && informed[k * width + s[c]]))
        f = (unsigned char)(row[s[c]] != 0);
      else f = prev[c];
      prev[c] = f;
      o[c] = f;
      v |= (unsigned long long)f << c;
    }
    code[k] = v;
  }
}

/* The excitation monitor in constant memory (runtime.fdi.health.ExcitationMonitor): per input,
 * the variance over the last nb - 1 complete blocks of L samples and the block being filled
 * (blocks start at global samples divisible by L), from per-block sums about the block's first
 * value combined pairwise (Chan et al.).  A missing (non-finite) input holds the last finite one
 * (0 before any).  state (n_u, EXC_STATE(nb)) carries everything across calls:
 *   [0] n_b  [1] ref  [2] s1  [3] s2  [4] cn  [5] cmean  [6] cM2  [7] ring count  [8] ring head
 *   [9] held value  [10 + 3 i ..] ring block i: n, mean, M2
 * u (n, n_u) the chunk's inputs; k0 its first global sample; limit2 (n_u) the variance limits;
 * pos (n_pos, ascending) the chunk positions whose excitation is written to ok; excited counts
 * the excited samples at global samples >= warm_n (saturating).  Excited: the input's samples
 * n >= min_n and every input's variance above its limit. */
#define EXC_HEAD 10
void ehafdd_excitation_blocks(long n, int n_u, const double *u, long k0, long L, int nb,
                              long min_n, const double *limit2, double *state, long n_pos,
                              const long *pos, unsigned char *ok, long warm_n, long *excited) {
  const long stride = EXC_HEAD + 3L * (nb - 1);
  long k, ip = 0;
  int j;
  for (k = 0; k < n; ++k) {
    int all = 1;
    for (j = 0; j < n_u; ++j) {
      double *st = state + j * stride;
      double v = u[k * n_u + j], d, nbk, mean_b, m2_b, tot_n, m2, var;
      if (isfinite(v)) st[9] = v;
      else v = st[9];
      if (st[0] == 0.0) { st[1] = v; st[2] = 0.0; st[3] = 0.0; }
      d = v - st[1];
      st[2] += d;
      st[3] += d * d;
      st[0] += 1.0;
      nbk = st[0];
      mean_b = st[1] + st[2] / nbk;
      m2_b = st[3] - st[2] * st[2] / nbk;
      if (st[4] == 0.0) {
        tot_n = nbk;
        m2 = m2_b;
      } else {
        const double delta = mean_b - st[5];
        tot_n = st[4] + nbk;
        m2 = st[6] + m2_b + delta * delta * (st[4] * nbk / tot_n);
      }
      var = m2 / tot_n;
      if (!(tot_n >= (double)min_n && var > limit2[j])) all = 0;
      if (nbk == (double)L) {
        /* the block is complete: into the ring (the oldest dropped), the ring recombined */
        const int cap = nb - 1;
        if (cap > 0) {
          int head = (int)st[8], count = (int)st[7], i;
          double *blk = st + EXC_HEAD + 3 * ((head + count) % cap);
          if (count == cap) { blk = st + EXC_HEAD + 3 * head; head = (head + 1) % cap; }
          else count += 1;
          blk[0] = nbk; blk[1] = mean_b; blk[2] = m2_b;
          st[7] = (double)count; st[8] = (double)head;
          st[4] = 0.0; st[5] = 0.0; st[6] = 0.0;
          for (i = 0; i < count; ++i) {
            const double *b = st + EXC_HEAD + 3 * ((head + i) % cap);
            if (st[4] == 0.0) { st[4] = b[0]; st[5] = b[1]; st[6] = b[2]; }
            else {
              const double na = st[4], tn = na + b[0], delta = b[1] - st[5];
              st[5] = st[5] + delta * (b[0] / tn);
              st[6] = st[6] + b[2] + delta * delta * (na * b[0] / tn);
              st[4] = tn;
            }
          }
        }
        st[0] = 0.0;
      }
    }
    if (all && k0 + k >= warm_n && *excited < LONG_MAX) *excited += 1;
    while (ip < n_pos && pos[ip] == k) ok[ip++] = (unsigned char)all;
  }
}

/* The noise monitor (runtime.fdi.health.NoiseTracker, the exported FDD's the same): per
 * channel the squared difference of consecutive present samples summed in order over blocks of
 * `block` samples; at a block's end the channel is noisy when at least half its differences
 * were present and their mean is above limit[c], its level sqrt(mean / 2).
 *   y (n, n_c) the chunk; state (n_c, 5): last value, sum, count, noisy, level; *pos the
 *   samples of the current block so far (carried). */
void ehafdd_noise_blocks(long n, int n_c, const double *y, long block, const double *limit,
                         double *state, long *pos) {
  long k;
  int c;
  for (k = 0; k < n; ++k) {
    for (c = 0; c < n_c; ++c) {
      double *st = state + 5 * c;
      const double x = y[k * n_c + c];
      if (x == x && st[0] == st[0]) {
        const double d = x - st[0], d2 = d * d;
        if (isfinite(d2)) { st[1] += d2; st[2] += 1.0; }
      }
      st[0] = x;
    }
    if (++*pos == block) {
      for (c = 0; c < n_c; ++c) {
        double *st = state + 5 * c;
        const int enough = st[2] >= (double)(block / 2);
        const double ms = st[2] > 0.0 ? st[1] / st[2] : 0.0;
        st[3] = enough && ms > limit[c] ? 1.0 : 0.0;
        st[4] = enough ? sqrt(ms / 2.0) : NAN;
        st[1] = 0.0;
        st[2] = 0.0;
      }
      *pos = 0;
    }
  }
}
