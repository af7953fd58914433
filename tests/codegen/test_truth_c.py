"""The truth's CasADi C as the loop compiles it: the inline fmax/fmin return the C library's value
for every pair of special values (NaNs of either sign and payload, signed zeros, infinities,
subnormals) and for random bit patterns, and the library exports only the loop's entry points
of the truth functions (the rest is static, inlined into the loop)."""

from __future__ import annotations

import ctypes
import subprocess

import pytest

from modelgen.models import TRUTH_MODELS
from runtime.contract.build import CFLAGS
from runtime.contract.loader import library_path, load_manifest, model_folder

DRIVER = r"""
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#include "%(model)s_casadi.c"
double (*volatile lib_fmax)(double, double) = fmax;   /* the library's, never folded inline */
double (*volatile lib_fmin)(double, double) = fmin;
static uint64_t bits(double x) { uint64_t u; memcpy(&u, &x, 8); return u; }
static double from_bits(uint64_t u) { double x; memcpy(&x, &u, 8); return x; }
static double quiet(uint64_t u) {   /* a signalling NaN made quiet: no arithmetic makes one */
  if ((u & 0x7ff0000000000000u) == 0x7ff0000000000000u) u |= 0x0008000000000000u;
  return from_bits(u);
}
static long compare(double a, double b) {
  return (bits(casadi_fmax(a, b)) != bits(lib_fmax(a, b)))
       + (bits(casadi_fmin(a, b)) != bits(lib_fmin(a, b)));
}
int main(void) {
  const uint64_t special[] = {
    0x0000000000000000u, 0x8000000000000000u,            /* +0, -0 */
    0x3ff0000000000000u, 0xbff0000000000000u,            /* +1, -1 */
    0x3ff0000000000001u, 0x7fefffffffffffffu, 0xffefffffffffffffu,
    0x0000000000000001u, 0x8000000000000001u, 0x000fffffffffffffu,  /* subnormals */
    0x7ff0000000000000u, 0xfff0000000000000u,            /* +inf, -inf */
    0x7ff8000000000000u, 0xfff8000000000000u,            /* quiet NaNs */
    0x7ff8000000000123u, 0xfffc000000000456u};           /* quiet NaNs with payloads */
  const int n = sizeof special / sizeof special[0];
  long bad = 0, k;
  int i, j;
  uint64_t s = 88172645463325252u;
  for (i = 0; i < n; ++i)
    for (j = 0; j < n; ++j) bad += compare(from_bits(special[i]), from_bits(special[j]));
  for (k = 0; k < 2000000; ++k) {             /* random doubles, equal and opposite pairs */
    double a, b;
    s ^= s << 13; s ^= s >> 7; s ^= s << 17;
    a = quiet(s);
    s ^= s << 13; s ^= s >> 7; s ^= s << 17;
    b = k %% 3 == 0 ? a : k %% 3 == 1 ? -a : quiet(s);
    bad += compare(a, b);
  }
  printf("%%ld\n", bad);
  return 0;
}
"""


@pytest.mark.parametrize("model", sorted(TRUTH_MODELS))
def test_inline_fmax_fmin_equal_the_c_library(model, needs_cc, tmp_path):
    folder = model_folder(model)
    text = (folder / f"{model}_casadi.c").read_text()
    assert "fmax(x, y)" not in text and "fmin(x, y)" not in text   # no library call left
    src = tmp_path / "minmax.c"
    src.write_text(DRIVER % {"model": model})
    exe = tmp_path / "minmax"
    flags = [f for f in CFLAGS if f not in ("-fPIC", "-shared")]
    subprocess.run([needs_cc, *flags, "-I", str(folder), str(src), "-o", str(exe), "-lm"],
                   check=True, capture_output=True)
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout
    assert int(out) == 0


@pytest.mark.parametrize("model", sorted(TRUTH_MODELS))
def test_truth_library_exports_the_loop_not_the_inlined_functions(model, needs_cc):
    manifest = load_manifest(model)
    lib = ctypes.CDLL(str(library_path(model, manifest)))
    for entry in manifest["functions"].values():
        assert hasattr(lib, entry["symbol"])
    for key in ("rk4", "sensors", "sensor_input", "controller", "initial"):
        assert not hasattr(lib, f"{model}_{key}"), f"{model}_{key} is exported: not inlined"
