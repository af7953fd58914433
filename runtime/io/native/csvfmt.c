/* csvfmt.c -- the runtime's own C helper (not generated): fast CSV formatting of recordings.
 * Rows are "t,c1,c2,...\n" with 17 significant digits, so a value read back is the same double. */
#include <stdio.h>
#include <stddef.h>

/* Format n rows of t[i] and data[i*ncol + j] into buf (capacity cap bytes).
 * Returns the number of bytes written, or -1 if buf is too small. */
long ehafdd_format_csv(long n, int ncol, double t0, double dt, long k0, const double *data,
                       char *buf, long cap) {
  long i, off = 0;
  int j;
  for (i = 0; i < n; ++i) {
    if (cap - off < (long)(26 * (ncol + 1) + 2)) return -1;
    off += sprintf(buf + off, "%.17g", t0 + (double)(k0 + i) * dt);
    for (j = 0; j < ncol; ++j) off += sprintf(buf + off, ",%.17g", data[i * ncol + j]);
    buf[off++] = '\n';
  }
  return off;
}
