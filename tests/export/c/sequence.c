/* The isolation and sequence monitors alone (test hooks): read segments "length dead flags..."
 * from stdin, feed them sample by sample, print the single-fault candidate at each segment's
 * first sample, then the diagnoses list and the final sequence diagnosis. */
#include <stdio.h>
#include FDD_HEADER

int main(void) {
  static FDD(state) s;
  unsigned char f[FDD_NFLAGS_];
  long len, i;
  unsigned dead;
  int j, v, n, codes[FDD_NFLAGS_ + 16], code, nc;
  FDD(init)(&s);
  while (scanf("%ld %u", &len, &dead) == 2) {
    for (j = 0; j < FDD_NFLAGS_; ++j) {
      if (scanf("%d", &v) != 1) return 2;
      f[j] = (unsigned char)v;
    }
    for (i = 0; i < len; ++i) {
      FDD(test_feed)(&s, f, dead);
      if (!i) printf("cand %d\n", s.candidate);
    }
  }
  n = FDD(n_diagnoses)(&s);
  printf("diagnoses %d\n", n);
  for (j = 0; j < n; ++j) {
    int fault;
    long long a, b, c;
    FDD(diagnosis_entry)(&s, j, &fault, &a, &b, &c);
    printf("%d %lld %lld %lld\n", fault, a, b, c);
  }
  code = FDD(flag_diagnosis)(&s, codes, &nc);
  printf("final %d", code);
  for (j = 0; j < nc; ++j) printf(" %d", codes[j]);
  printf("\n");
  return 0;
}
