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
 *   0/1 or NULL (all valid); enabled (n_t) 0/1 or NULL (every sample enabled).
 * Writes out (n_t, n_cols) = flags and valid and enabled (out may be flags only when src is
 * NULL), and code[k] = sum_c out[k, c] << c (n_cols <= 64): a change of the signature is a
 * change of the code. */
void ehafdd_gate_flags(long n_t, int n_cols, int n_e, long width, const int *src,
                       const unsigned char *flags, const int *est_of, const unsigned char *valid,
                       const unsigned char *enabled, unsigned char *out,
                       unsigned long long *code) {
  int s[64], e[64];   /* the columns read and their estimators */
  long k;
  int c;
  if (n_cols > 64) return;
  for (c = 0; c < n_cols; ++c) {
    s[c] = src ? src[c] : c;
    e[c] = valid ? est_of[c] : 0;
  }
  for (k = 0; k < n_t; ++k) {
    const unsigned char *row = flags + k * width;
    unsigned char *o = out + k * n_cols;
    unsigned long long v = 0;
    if (enabled && !enabled[k]) {
      for (c = 0; c < n_cols; ++c) o[c] = 0;
    } else if (valid) {
      const unsigned char *vk = valid + k * n_e;
      for (c = 0; c < n_cols; ++c) {
        const unsigned char f = (unsigned char)(row[s[c]] != 0 && vk[e[c]] != 0);
        o[c] = f;
        v |= (unsigned long long)f << c;
      }
    } else {
      for (c = 0; c < n_cols; ++c) {
        const unsigned char f = (unsigned char)(row[s[c]] != 0);
        o[c] = f;
        v |= (unsigned long long)f << c;
      }
    }
    code[k] = v;
  }
}

/* The excitation at the stored samples of a chunk (runtime.fdi.health.ExcitationMonitor.update):
 *   full (n_full, n_u)  the monitor's tail then the chunk's inputs; non-finite values are
 *                       replaced in place as np.nan_to_num does (NaN -> 0, +-inf -> +-DBL_MAX)
 *   pos (n_k)           positions in full of the stored samples
 *   window, limits (n_u) rolling window (samples) and the limit of each input's std
 * ok[i] = every input's rolling std over the last min(window, pos + 1) samples above its limit,
 * and at least window / 10 samples.  Prefix sums of x and x^2 in order, as numpy's cumsum.
 * Returns 0, or -1 when out of memory. */
int ehafdd_excitation(long n_full, int n_u, double *full, long n_k, const long *pos, long window,
                      const double *limits, unsigned char *ok) {
  double *c1 = malloc(sizeof(double) * (size_t)(n_full + 1));
  double *c2 = malloc(sizeof(double) * (size_t)(n_full + 1));
  long i, k;
  int j;
  if (!c1 || !c2) { free(c1); free(c2); return -1; }
  for (i = 0; i < n_k; ++i) ok[i] = (unsigned char)(pos[i] + 1 - (pos[i] + 1 - window > 0 ?
                                                    pos[i] + 1 - window : 0) >= window / 10);
  for (j = 0; j < n_u; ++j) {
    c1[0] = 0.0;
    c2[0] = 0.0;
    for (k = 0; k < n_full; ++k) {
      double v = full[k * n_u + j];
      if (isnan(v)) v = 0.0;
      else if (isinf(v)) v = v > 0 ? DBL_MAX : -DBL_MAX;
      full[k * n_u + j] = v;
      c1[k + 1] = c1[k] + v;
      c2[k + 1] = c2[k] + v * v;
    }
    for (i = 0; i < n_k; ++i) {
      const long b = pos[i] + 1, a = b - window > 0 ? b - window : 0;
      const double n = (double)(b - a);
      const double mean = (c1[b] - c1[a]) / n;
      double var = (c2[b] - c2[a]) / n - mean * mean;
      if (!(var > 0.0 || isnan(var))) var = 0.0;
      if (!(sqrt(var) > limits[j])) ok[i] = 0;
    }
  }
  free(c1);
  free(c2);
  return 0;
}
