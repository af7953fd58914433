/* floor_eha.c -- the benchmark's floor: the eha EKF bank (E1 = x, pm; E2 = x; E3 = pm) written
 * by hand, specialised to the model's sparsity.  Part of the benchmark, not of the product: it is
 * what `ehafdd bench` compares the generated bank against.
 *
 * Same math as modelgen/symbolic.py (ekf_step_function) and the generated <m>_bank_run:
 *
 *   scaled state z = [x / S0, v / S1, Pm / S2, Ksd / S3, beta / S4], input state i_v (valve lag)
 *   forward Euler at T of
 *     x'   = v
 *     v'   = (-Ksd / lT^2 x - beq v - Fc v / sqrt(v^2 + v_coulomb^2) + A Pm) / m
 *     Pm'  = 4 beta / Vo * k(x) * (C1g i_v g(Pm) - A v - C2g Pm)
 *     i_v' = wv (i_c - i_v)
 *   with k(x) = 1 / max(1 - (2 A x / Vo)^2, 0.05) (two chambers, floored past the stroke),
 *   the smoothed Coulomb friction of the model (nominal Fc = 0: computed all the same, as the
 *   generated bank does, since Fc is a run-time constant that calibration sets) and
 *   g(Pm) = sqrt(max(1 - sign(i_v) Pm / Ps, 1e-6)) (square-root orifice; 1e-6 is the model's
 *   ORIFICE_FLOOR, modelgen/models/eha.py);
 *   predict  z- = f(z), F = df/dz at the previous estimate, P- = F P F' + diag(q)
 *   update   H selects rows of z- (x -> 0, pm -> 2); S = H P- H' + diag(r); Cholesky of S;
 *            K = P- H' S^-1; z+ = clip(z- + K nu, lo, hi);
 *            P+ = (I - K H) P- (I - K H)' + K diag(r) K'  (Joseph form);  nis = |L^-1 nu|^2
 *   a missing (NaN) measurement skips its update, a missing input holds the previous one;
 *   sample 0 only initialises; sample k >= 1 predicts with the input of sample k - 1 and
 *   updates with y[k].
 *
 * What is specialised by hand (and not by a general code generator):
 *   - F is I except rows 1 and 2 (F01 is the only off-diagonal entry of row 0): F P F' is three
 *     sparse row combinations; P is carried as its packed upper triangle (15 numbers), so it is
 *     exactly symmetric by construction and the generated code's final 0.5 (P + P') is the
 *     identity here;
 *   - H is a selector: H P- is rows of P-, S is entries of P-, K' = S \ (H P-) by a 2 x 2 (E1)
 *     or 1 x 1 (E2, E3) Cholesky factor; the Joseph form is expanded as
 *     P+ = (I - K H) P- (I - K H)' + K R K' = P- - K (H P-) - ((H P-)' - K S) K', upper
 *     triangle only (exact for any gain K: the optimal-gain identity that reduces it to
 *     P- - K H P- is not used, so this keeps the Joseph form's robustness);
 *   - every product of constants and scales is formed once per call, outside the time loop;
 *   - the divergence test is one isfinite() of a sum (a NaN or Inf anywhere makes it non-finite)
 *     and the sign of the five variances.
 * The result agrees with the generated bank to rounding (the benchmark checks it).
 */
#include <math.h>
#include <string.h>

#define NX 5
#define NEST 3
#define ORIFICE_FLOOR 1e-6

/* One estimator's carried state (doubles): z (5), the upper triangle of P packed row by row
 * (15: P00 P01 P02 P03 P04 P11 P12 P13 P14 P22 P23 P24 P33 P34 P44), i_v, the previous input,
 * started, status (1: diverged), global sample counter. */
#define FL_Z 0
#define FL_P 5
#define FL_W 20
#define FL_UPREV 21
#define FL_STARTED 22
#define FL_STATUS 23
#define FL_K 24
#define FL_LEN 25

/* Packed index of P[i][j] (either order); constant-folded for constant i, j. */
#define UI_(i, j) ((i) * 5 - (i) * ((i) - 1) / 2 + (j) - (i))
#define UI(i, j) ((i) <= (j) ? UI_(i, j) : UI_(j, i))

/* Straight-line code without relying on the compiler's unrolling: R5 repeats over 0..4, UPPER
 * over the 15 entries (i, j >= i). */
#define R5(M) M(0) M(1) M(2) M(3) M(4)
#define UPPER(M) M(0, 0) M(0, 1) M(0, 2) M(0, 3) M(0, 4) M(1, 1) M(1, 2) M(1, 3) M(1, 4) \
                 M(2, 2) M(2, 3) M(2, 4) M(3, 3) M(3, 4) M(4, 4)
#if defined(__GNUC__)
#define FORCE_INLINE static inline __attribute__((always_inline))
#else
#define FORCE_INLINE static inline
#endif

/* Order of the constants argument (the caller fills it by name from the manifest). */
enum { C_LT, C_M, C_A, C_VO, C_BEQ, C_C1G, C_C2G, C_PS, C_WV, C_FC, C_VC, C_N };

int floor_eha_state_length(void) { return FL_LEN; }
int floor_eha_n_constants(void) { return C_N; }

typedef struct {
  double a01;               /* F01 = T S1 / S0 */
  double k1x, f11, f12;     /* z1- = f11 z1 + k1x z3 z0 + f12 z2 */
  double kb;                /* T 4 S4 / (S2 Vo): z2- = z2 + kb z4 k(x) flow */
  double ke;                /* eps = ke z0 = 2 A x / Vo */
  double kps;               /* S2 / Ps */
  double c1g, av, c2p;      /* flow = c1g i_v g - av z1 - c2p z2 (SI) */
  double twv;               /* T wv */
  double s1, kc, fcs, vc2;  /* v = s1 z1; z1- -= kc Fc v / sqrt(v^2 + vc2); fcs = Fc s1 vc2 */
  double fc;
  double my0, my1;          /* measurement scales of x and pm */
} coeffs;

static void make_coeffs(coeffs *c, const double *k, const double *s, double T) {
  double lm = k[C_LT] * k[C_LT] * k[C_M];
  c->a01 = T * s[1] / s[0];
  c->k1x = -T * s[3] * s[0] / (s[1] * lm);
  c->f11 = 1.0 - T * k[C_BEQ] / k[C_M];
  c->f12 = T * k[C_A] * s[2] / (s[1] * k[C_M]);
  c->kb = T * 4.0 * s[4] / (s[2] * k[C_VO]);
  c->ke = 2.0 * k[C_A] * s[0] / k[C_VO];
  c->kps = s[2] / k[C_PS];
  c->c1g = k[C_C1G];
  c->av = k[C_A] * s[1];
  c->c2p = k[C_C2G] * s[2];
  c->twv = T * k[C_WV];
  c->s1 = s[1];
  c->kc = T / (s[1] * k[C_M]);
  c->fc = k[C_FC];
  c->vc2 = k[C_VC] * k[C_VC];
  c->fcs = k[C_FC] * s[1] * c->vc2;
  c->my0 = s[5];
  c->my1 = s[6];
}

/* z- = f(z), P- = F P F' + diag(q) (packed), i_v+; F at the previous estimate. */
FORCE_INLINE void predict(const coeffs *c, const double *z, const double *P, double iv,
                          double u, const double *q, double *zp, double *Pp, double *iv_next) {
  double sgn = iv < 0.0 ? -1.0 : (iv > 0.0 ? 1.0 : iv);
  double a = 1.0 - sgn * c->kps * z[2];
  double g = sqrt(a > ORIFICE_FLOOR ? a : ORIFICE_FLOOR);
  double dg = a > ORIFICE_FLOOR ? -sgn * c->kps / (2.0 * g) : 0.0;
  double eps = c->ke * z[0];
  double den = 1.0 - eps * eps, past = den < 0.05;   /* past the stroke: floored, F's entry 0 */
  double stiff = 1.0 / (past ? 0.05 : den);
  /* Coulomb friction Fc v / sqrt(v^2 + vc^2) and its derivative in z1, Fc s1 vc^2 / (.)^1.5 */
  double vel = c->s1 * z[1], rs = 1.0 / sqrt(vel * vel + c->vc2);
  double coul = c->fc * vel * rs, dcoul = c->fcs * rs * rs * rs;
  double flow = c->c1g * iv * g - c->av * z[1] - c->c2p * z[2];
  double ks = c->kb * z[4] * stiff;
  /* the non-trivial entries of F (rows 3 and 4 are identity rows) */
  double a01 = c->a01, f10 = c->k1x * z[3], f11 = c->f11 - c->kc * dcoul, f12 = c->f12;
  double f13 = c->k1x * z[0];
  double f20 = past ? 0.0 : ks * stiff * 2.0 * eps * c->ke * flow, f21 = -ks * c->av;
  double f22 = 1.0 + ks * (c->c1g * iv * dg - c->c2p), f24 = c->kb * stiff * flow;
  /* G = F P, rows 0-2 (rows 3 and 4 of F P are rows of P; G0_2 is not needed) */
  double G0_0 = P[UI(0, 0)] + a01 * P[UI(1, 0)], G0_1 = P[UI(0, 1)] + a01 * P[UI(1, 1)];
  double G0_3 = P[UI(0, 3)] + a01 * P[UI(1, 3)], G0_4 = P[UI(0, 4)] + a01 * P[UI(1, 4)];
#define G_ROWS(k) \
  double G1_##k = f10 * P[UI(0, k)] + f11 * P[UI(1, k)] + f12 * P[UI(2, k)] + f13 * P[UI(3, k)]; \
  double G2_##k = f20 * P[UI(0, k)] + f21 * P[UI(1, k)] + f22 * P[UI(2, k)] + f24 * P[UI(4, k)];
  R5(G_ROWS)
#undef G_ROWS
  /* P- = G F', upper triangle */
#define COL0(i) (G##i##_0 + a01 * G##i##_1)
#define COL1(i) (f10 * G##i##_0 + f11 * G##i##_1 + f12 * G##i##_2 + f13 * G##i##_3)
#define COL2(i) (f20 * G##i##_0 + f21 * G##i##_1 + f22 * G##i##_2 + f24 * G##i##_4)
  Pp[UI(0, 0)] = COL0(0) + q[0];
  Pp[UI(0, 1)] = COL0(1);            /* = (G F')[1][0]: row 0 of F has two entries */
  Pp[UI(0, 2)] = COL0(2);
  Pp[UI(0, 3)] = G0_3;
  Pp[UI(0, 4)] = G0_4;
  Pp[UI(1, 1)] = COL1(1) + q[1];
  Pp[UI(1, 2)] = COL2(1);
  Pp[UI(1, 3)] = G1_3;
  Pp[UI(1, 4)] = G1_4;
  Pp[UI(2, 2)] = COL2(2) + q[2];
  Pp[UI(2, 3)] = G2_3;
  Pp[UI(2, 4)] = G2_4;
  Pp[UI(3, 3)] = P[UI(3, 3)] + q[3];
  Pp[UI(3, 4)] = P[UI(3, 4)];
  Pp[UI(4, 4)] = P[UI(4, 4)] + q[4];
#undef COL0
#undef COL1
#undef COL2
  zp[0] = z[0] + a01 * z[1];
  zp[1] = c->f11 * z[1] + f10 * z[0] + f12 * z[2] - c->kc * coul;
  zp[2] = z[2] + ks * flow;
  zp[3] = z[3];
  zp[4] = z[4];
  *iv_next = iv + c->twv * (u - iv);
}

/* One scalar measurement of state row S_ (E2: x, row 0; E3: pm, row 2; E1 with one channel
 * missing).  h = row s of P- (= H P-), K = h' / S;  Joseph form
 * P+ = (I - K H) P- (I - K H)' + K r K' = P- - K h - (h' - K S) K'. */
#define DEFINE_UPDATE1(NAME) \
FORCE_INLINE double NAME(double ys, double r, const double *zp, const double *Pp, double *z, \
                         double *P) { \
  double S = Pp[UI(S_, S_)] + r, L = sqrt(S), iL = 1.0 / L, iS = iL * iL; \
  double nu = ys - zp[S_], w = nu * iL; \
  R5(GAIN1) \
  R5(RESID1) \
  UPPER(JOSEPH1) \
  R5(ZUPD1) \
  return w * w; \
}
#define GAIN1(i) double K##i = Pp[UI(S_, i)] * iS;
#define RESID1(i) double N##i = Pp[UI(i, S_)] - K##i * S;
#define JOSEPH1(i, j) P[UI(i, j)] = Pp[UI(i, j)] - K##i * Pp[UI(S_, j)] - N##i * K##j;
#define ZUPD1(i) z[i] = zp[i] + K##i * nu;
#define S_ 0
DEFINE_UPDATE1(update_x)
#undef S_
#define S_ 2
DEFINE_UPDATE1(update_pm)
#undef S_
#undef GAIN1
#undef RESID1
#undef JOSEPH1
#undef ZUPD1

/* Both measurements (E1): rows 0 and 2.  2 x 2 Cholesky L of S, K' = S \ (H P-) by forward and
 * backward substitution, Joseph form as above: P+ = P- - K (H P-) - ((H P-)' - K S) K'. */
FORCE_INLINE double update_x_pm(double y0, double y1, double r0, double r1, const double *zp,
                                const double *Pp, double *z, double *P) {
  double s00 = Pp[UI(0, 0)] + r0, s01 = Pp[UI(0, 2)], s11 = Pp[UI(2, 2)] + r1;
  double l00 = sqrt(s00), il00 = 1.0 / l00;
  double l10 = s01 * il00;
  double l11 = sqrt(s11 - l10 * l10), il11 = 1.0 / l11;
  double nu0 = y0 - zp[0], nu1 = y1 - zp[2];
  double w0 = nu0 * il00, w1 = (nu1 - l10 * w0) * il11;
#define GAIN2(i) \
  double t0_##i = Pp[UI(0, i)] * il00; \
  double K1_##i = (Pp[UI(2, i)] - l10 * t0_##i) * il11 * il11; \
  double K0_##i = (t0_##i - l10 * K1_##i) * il00;
  R5(GAIN2)
#undef GAIN2
#define RESID2(i) \
  double Na##i = Pp[UI(i, 0)] - K0_##i * s00 - K1_##i * s01; \
  double Nb##i = Pp[UI(i, 2)] - K0_##i * s01 - K1_##i * s11;
  R5(RESID2)
#undef RESID2
#define JOSEPH2(i, j) \
  P[UI(i, j)] = Pp[UI(i, j)] - K0_##i * Pp[UI(0, j)] - K1_##i * Pp[UI(2, j)] \
      - Na##i * K0_##j - Nb##i * K1_##j;
  UPPER(JOSEPH2)
#undef JOSEPH2
#define ZUPD2(i) z[i] = zp[i] + K0_##i * nu0 + K1_##i * nu1;
  R5(ZUPD2)
#undef ZUPD2
  return w0 * w0 + w1 * w1;
}

/* One predict + update of estimator e (0: E1, 1: E2, 2: E3) at a started, healthy state;
 * returns nis (NaN when the step diverged: the state is then left as it was). */
FORCE_INLINE double advance(const int e, const coeffs *c, double *st, const double *yk,
                            const double *q, const double *r, const double *lo,
                            const double *hi) {
  double zp[5], Pp[15], z[5], P[15], iv, nis = 0.0, sum;
  double yx = yk[0] / c->my0, yp = yk[1] / c->my1;
  int have_x = e != 2 && isfinite(yk[0]), have_p = e != 1 && isfinite(yk[1]);
  predict(c, st + FL_Z, st + FL_P, st[FL_W], st[FL_UPREV], q, zp, Pp, &iv);
  if (have_x && have_p) nis = update_x_pm(yx, yp, r[0], r[1], zp, Pp, z, P);
  else if (have_x) nis = update_x(yx, r[0], zp, Pp, z, P);
  else if (have_p) nis = update_pm(yp, r[1], zp, Pp, z, P);
  else {
    memcpy(z, zp, sizeof z);
    memcpy(P, Pp, sizeof P);
  }
#define CLIP(i) { double v_ = z[i] < lo[i] ? lo[i] : z[i]; z[i] = v_ > hi[i] ? hi[i] : v_; }
  R5(CLIP)
#undef CLIP
  sum = (z[0] + z[1]) + (z[2] + z[3]) + z[4] + (P[0] + P[1]) + (P[2] + P[3]) + (P[4] + P[5])
      + (P[6] + P[7]) + (P[8] + P[9]) + (P[10] + P[11]) + (P[12] + P[13]) + P[14];
  if (!isfinite(sum) || !(P[UI(0, 0)] > 0.0) || !(P[UI(1, 1)] > 0.0) || !(P[UI(2, 2)] > 0.0)
      || !(P[UI(3, 3)] > 0.0) || !(P[UI(4, 4)] > 0.0)) {
    st[FL_STATUS] = 1.0;
    return NAN;
  }
  memcpy(st + FL_Z, z, sizeof z);
  memcpy(st + FL_P, P, sizeof P);
  st[FL_W] = iv;
  return nis;
}

/* Run the hand-written bank over n samples.
 *   u (n), y (n, 2) SI; cst (C_N) constants; scale (7): the five state scales, then x and pm;
 *   T sample period; q (3, 5), r (3, 2) scaled variances; lo, hi (5) bounds of z;
 *   active bit mask of estimators; state (3, FL_LEN) carried, in/out (fresh: z0, packed P0,
 *   zeros); decim: store at global sample indices divisible by decim (0: none);
 *   z_hist (n_out, 3, 5), P_hist (n_out, 3, 5, 5) (full), nis_hist (n_out, 3): each may be NULL.
 * Returns the number of stored samples. */
int floor_eha_run(int n, const double *u, const double *y, const double *cst,
                  const double *scale, double T, const double *q, const double *r,
                  const double *lo, const double *hi, int active, double *state, int decim,
                  double *z_hist, double *P_hist, double *nis_hist) {
  coeffs c;
  int k, e, i, j, stored = 0;
  make_coeffs(&c, cst, scale, T);
  for (k = 0; k < n; ++k) {
    const double *yk = y + 2 * (long)k;
    long kg = (long)state[FL_K];
    int store = decim > 0 && kg % decim == 0;
    for (e = 0; e < NEST; ++e) {
      double *st = state + (long)e * FL_LEN, nis = NAN;
      if (active >> e & 1) {
        if (st[FL_STARTED] == 0.0) st[FL_STARTED] = 1.0;
        else if (st[FL_STATUS] == 0.0) {
          /* a constant e in each case: each is its own specialised step */
          switch (e) {
            case 0: nis = advance(0, &c, st, yk, q, r, lo, hi); break;
            case 1: nis = advance(1, &c, st, yk, q + NX, r + 2, lo, hi); break;
            default: nis = advance(2, &c, st, yk, q + 2 * NX, r + 4, lo, hi); break;
          }
        }
        if (isfinite(u[k])) st[FL_UPREV] = u[k];     /* a missing input: hold the last one */
      }
      st[FL_K] += 1.0;
      if (store) {
        long row = (long)stored * NEST + e;
        int ok = (active >> e & 1) && st[FL_STATUS] == 0.0;
        if (z_hist) for (j = 0; j < NX; ++j) z_hist[row * NX + j] = ok ? st[FL_Z + j] : NAN;
        if (P_hist)
          for (i = 0; i < NX; ++i)
            for (j = 0; j < NX; ++j)
              P_hist[(row * NX + i) * NX + j] = ok ? st[FL_P + UI(i, j)] : NAN;
        if (nis_hist) nis_hist[row] = nis;
      }
    }
    stored += store;
  }
  return stored;
}
