/* csvparse.c -- the runtime's own C helper (not generated): fast parsing of recording rows.
 *
 * It reads the rows after the header of a comma-separated recording, strictly: every row has
 * ncol fields; a field is blank (a missing sample, NaN) or a decimal number, `nan`, `inf` or
 * `infinity` (any case, optional sign), with blanks or tabs around it; lines end in LF, CRLF or
 * CR.  The numbers are converted by strtod (correctly rounded, as Python's float()), so a value
 * is the same double the line-by-line reader gives.  Anything else (text, a wrong field count, a
 * blank line, a byte outside ASCII) stops the parse and returns the row: the caller then reads
 * the file line by line, which accepts what Python's float() accepts and names the line of an
 * error. */
#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* Fast conversion, exact: a decimal with at most 19 significant digits and a power of ten
 * 10^k, |k| <= 27, is w * 10^k or w / 10^k with w and 10^k exact in x87 extended precision (64-bit
 * significand); the product or quotient is rounded once there.  Rounding that to double gives the
 * correctly rounded double unless the extended result lies within one of its units of a point
 * half-way between two doubles: then strtod decides.  Without a 64-bit long double significand
 * every number goes to strtod. */
#if LDBL_MANT_DIG >= 64
#define FAST_DECIMAL 1
static const long double POW10[28] = {
  1e0L, 1e1L, 1e2L, 1e3L, 1e4L, 1e5L, 1e6L, 1e7L, 1e8L, 1e9L, 1e10L, 1e11L, 1e12L, 1e13L,
  1e14L, 1e15L, 1e16L, 1e17L, 1e18L, 1e19L, 1e20L, 1e21L, 1e22L, 1e23L, 1e24L, 1e25L, 1e26L,
  1e27L};

/* 1 and *v set when w * 10^k rounds to double without doubt, else 0. */
static int fast_decimal(unsigned long long w, int k, int neg, double *v) {
  long double x, m;
  unsigned long long bits, low;
  int e;
  if (k < -27 || k > 27) return 0;
  if (w == 0) {
    *v = neg ? -0.0 : 0.0;
    return 1;
  }
  x = k >= 0 ? (long double)w * POW10[k] : (long double)w / POW10[-k];
#if LDBL_MANT_DIG == 64 && (defined(__x86_64__) || defined(__i386__))
  (void)m;
  (void)e;
  memcpy(&bits, &x, sizeof bits);            /* x87 extended: the 64-bit significand first */
#else
  m = frexpl(x, &e);                        /* x = m 2^e, m in [0.5, 1) */
  bits = (unsigned long long)ldexpl(m, 64);  /* the 64-bit significand */
#endif
  low = bits & 0x7FFULL;                     /* the 11 bits below double's 53 */
  if (low >= 0x3FFULL && low <= 0x401ULL) return 0;
  *v = (double)(neg ? -x : x);
  return 1;
}
#endif

static int is_blank(char c) { return c == ' ' || c == '\t'; }
static int is_digit(char c) { return c >= '0' && c <= '9'; }
static int lower(char c) { return (c >= 'A' && c <= 'Z') ? c - 'A' + 'a' : c; }

/* Length of a word (nan, inf, infinity) at p, case-insensitive, or 0. */
static long word_at(const char *p, const char *end, const char *w) {
  long n = 0;
  while (w[n]) {
    if (p + n >= end || lower(p[n]) != w[n]) return 0;
    ++n;
  }
  return n;
}

/* Parse one field starting at p; set *v; return the end of the field (at ',' or a line end) or
 * NULL when the field is not strictly a number or blank. */
static const char *field(const char *p, const char *end, double *v, char *tmp) {
  const char *s;
  long n;
  while (p < end && is_blank(*p)) ++p;
  if (p >= end || *p == ',' || *p == '\n' || *p == '\r') {
    *v = NAN;
    return p;
  }
  s = p;
  if (*p == '+' || *p == '-') ++p;
  if ((n = word_at(p, end, "infinity")) || (n = word_at(p, end, "inf")) ||
      (n = word_at(p, end, "nan"))) {
    p += n;
  } else {
    int digits = 0, sig = 0, frac = 0, exp = 0, exp_neg = 0, exp_digits = 0;
    unsigned long long w = 0;
    while (p < end && is_digit(*p)) {
      if (sig || *p != '0') { if (sig < 19) w = w * 10 + (unsigned)(*p - '0'); else ++frac; ++sig; }
      ++p; ++digits;
    }
    if (p < end && *p == '.') {
      ++p;
      while (p < end && is_digit(*p)) {
        if (sig || *p != '0') { if (sig < 19) { w = w * 10 + (unsigned)(*p - '0'); --frac; } ++sig; }
        else --frac;
        ++p; ++digits;
      }
    }
    if (!digits) return NULL;
    if (p < end && (*p == 'e' || *p == 'E')) {
      ++p;
      if (p < end && (*p == '+' || *p == '-')) exp_neg = *p++ == '-';
      while (p < end && is_digit(*p)) {
        if (exp < 100000) exp = exp * 10 + (*p - '0');
        ++p; ++exp_digits;
      }
      if (!exp_digits) return NULL;
    }
#ifdef FAST_DECIMAL
    if (sig <= 19) {
      const char *r = p;
      while (r < end && is_blank(*r)) ++r;
      if ((r >= end || *r == ',' || *r == '\n' || *r == '\r') &&
          fast_decimal(w, frac + (exp_neg ? -exp : exp), *s == '-', v))
        return r;
    }
#endif
  }
  n = (long)(p - s);
  if (n > 400) return NULL;                 /* absurdly long: let the line reader judge it */
  {
    long i;
    char *e;
    for (i = 0; i < n; ++i) tmp[i] = s[i];  /* strtod needs a terminated string */
    tmp[n] = '\0';
    *v = strtod(tmp, &e);
    if (e != tmp + n) return NULL;
  }
  while (p < end && is_blank(*p)) ++p;
  if (p < end && *p != ',' && *p != '\n' && *p != '\r') return NULL;
  return p;
}

/* Parse the rows of buf[0, len) (the text after the header line).  Field j of row i goes to
 * out[i * nout + keep[j]] where keep[j] >= 0 (other fields are checked, not kept).  At most
 * cap_rows rows are written.  Returns the number of rows, or -(i + 1) when row i cannot be read
 * strictly (or there are more than cap_rows rows). */
long ehafdd_parse_csv(const char *buf, long len, int ncol, const int *keep, int nout,
                      double *out, long cap_rows) {
  const char *p = buf, *end = buf + len;
  char tmp[416];
  long i = 0;
  int j;
  while (p < end) {
    double v;
    if (i >= cap_rows) return -(i + 1);
    for (j = 0; j < ncol; ++j) {
      p = field(p, end, &v, tmp);
      if (!p) return -(i + 1);
      if (keep[j] >= 0) out[i * nout + keep[j]] = v;
      if (j < ncol - 1) {
        if (p >= end || *p != ',') return -(i + 1);
        ++p;
      }
    }
    if (p < end) {
      if (*p == ',') return -(i + 1);        /* more fields than the header */
      if (*p == '\r') {                      /* CR or CRLF */
        ++p;
        if (p < end && *p == '\n') ++p;
      } else {
        ++p;                                  /* LF */
      }
    }
    ++i;
    /* a blank line (or a line end right after another) is an irregular row */
    if (p < end && (*p == '\n' || *p == '\r')) return -(i + 1);
  }
  return i;
}
