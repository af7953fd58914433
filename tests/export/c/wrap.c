/* The bank's sample counter near the top of its range: preset to 2 K_WRAP - 3 (where a float
 * counter would soon stop advancing at 2^24), ten samples later it is back in [K_WRAP,
 * 2 K_WRAP), every estimator live and its estimates finite. */
#include <math.h>
#include <stdio.h>
#include FDD_HEADER

int main(void) {
  static FDD(state) s;
  FDD_REAL u[FDD_NU_], y[FDD_NY_];
  int c, e, i;
  double k = 0.0;
  FDD(init)(&s);
  for (e = 0; e < FDD_NEST_; ++e) s.bank[e * STATE_LEN_ + OFF_K_] = (FDD_REAL)(2.0 * K_WRAP_ - 3.0);
  for (i = 0; i < 10; ++i) {
    for (c = 0; c < FDD_NU_; ++c) u[c] = (FDD_REAL)0;
    for (c = 0; c < FDD_NY_; ++c) y[c] = (FDD_REAL)0;
    FDD(step)(&s, u, y, 0);
  }
  for (e = 0; e < FDD_NEST_; ++e) {
    k = (double)s.bank[e * STATE_LEN_ + OFF_K_];
    if (!(k >= K_WRAP_ && k < 2.0 * K_WRAP_) || !isfinite((double)FDD(estimate)(&s, e, 0))) {
      printf("FAIL estimator %d: k %.1f\n", e, k);
      return 1;
    }
  }
  if (FDD(live)(&s) != (1u << FDD_NEST_) - 1u) { printf("FAIL live %u\n", FDD(live)(&s)); return 1; }
  printf("ok k %.1f\n", k);
  return 0;
}
