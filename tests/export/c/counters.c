/* Counters at their caps: step a package's FDD with every saturating counter preset to
 * LLONG_MAX - 1 (and the stuck runs at their cap) and bad samples; built with
 * -fsanitize=undefined -fno-sanitize-recover=all, an overflow aborts. */
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include FDD_HEADER

int main(void) {
  static FDD(state) s;
  FDD_REAL u[FDD_NU_], y[FDD_NY_];
  int c, i;
  FDD(init)(&s);
  s.k = LLONG_MAX - 1;
  s.unexcited_n = s.excited_after_warmup = LLONG_MAX - 1;
  s.diagnoses_overflow = LLONG_MAX - 1;
  for (c = 0; c < FDD_NCHAN_; ++c) {
    s.missing[c] = s.rejected[c] = s.drop_run[c] = s.drop_longest[c] = LLONG_MAX - 1;
    s.drop_run_start[c] = s.drop_longest_start[c] = 0;
    s.stuck_run[c] = FDD_STUCK_N_;
  }
  for (i = 0; i < 5; ++i) {
    for (c = 0; c < FDD_NU_; ++c) u[c] = (FDD_REAL)(i % 2 ? HUGE_VAL : NAN);
    for (c = 0; c < FDD_NY_; ++c) y[c] = (FDD_REAL)(i % 2 ? -HUGE_VAL : NAN);
    FDD(step)(&s, u, y, 0);
  }
  for (c = 0; c < FDD_NCHAN_; ++c)
    if (s.missing[c] != LLONG_MAX || s.drop_run[c] != LLONG_MAX || s.rejected[c] != LLONG_MAX) {
      printf("FAIL channel %d: %lld %lld %lld\n", c, s.missing[c], s.drop_run[c], s.rejected[c]);
      return 1;
    }
  if (s.k != LLONG_MAX || s.unexcited_n != LLONG_MAX) { printf("FAIL k %lld\n", s.k); return 1; }
  printf("ok k %lld missing %lld\n", s.k, s.missing[0]);
  return 0;
}
