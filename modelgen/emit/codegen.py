"""C code generation for an estimator model: ``emit(spec) -> {relative path: text}``.

``emit`` is pure and deterministic (sorted iteration, no hashes of objects, no time stamps, no
absolute paths); :func:`write` is the one function that touches the disk.

Files per model ``<m>`` (in ``generated/<m>/``):

``<m>_casadi.c``
    CasADi-generated straight-line functions: the fused EKF step of every estimator for every
    subset of its measurements (``<m>_<e>_step_m<mask>``), the model step, its Jacobian and the
    measurement function.  Only ``<math.h>``; no allocation.  The reference of the bank's own
    steps (``tests/codegen/test_stepgen.py``) and what ``casadi.external`` loads.
``<m>_bank.c``
    The batch loop over time for the whole bank (one call for N samples), written here from a
    template, with the fused steps emitted from the same CasADi expression graphs by
    :mod:`modelgen.emit.stepgen` (invariants hoisted out of the sample loop, the state updated in
    place).  Self-contained: it does not include ``<m>_casadi.c``.
``<m>.h``
    The C API with its documentation.
``manifest.json``
    Names, units, scales, dimensions, the bank, the state-buffer layout, the function signatures,
    tool versions and the sha256 of each file (written by :mod:`modelgen.emit.manifest`).

Single precision (``emit(spec, "float")``, ``ehafdd generate --precision float``) writes the same
bank as the separate model ``<m>_f32`` (every symbol prefixed ``<m>_f32``; the manifest says
``"precision": "float32"`` and ``"variant_of": "<m>"``), for embedded targets: self-contained
C99, no allocation, fixed-size arrays, ``<math.h>`` only (``memcpy`` becomes a loop).  CasADi's
``casadi_real = float`` only changes the typedef: its code still calls ``sqrt``, ``fmax``,
``fabs``, ``fmin`` and prints constants as double literals, which a microcontroller without a
double-precision FPU would emulate in software.  :func:`single_precision` rewrites the calls to
``sqrtf``, ``fmaxf``, ... and suffixes every floating literal with ``f`` (comments untouched), so
no double arithmetic is left.
"""

from __future__ import annotations

import dataclasses
import json
import re

import casadi as ca

from ehafdd.contract import FLOAT_SUFFIX   # the contract's, shared with the runtime
from ehafdd.template import fill
from ehafdd.template import template_text as shared_template_text

from ..errors import ModelSpecError
from .manifest import build_manifest, dumps
from ..spec import ModelSpec
from .stepgen import emit_step
from ..derive.symbolic import (discrete_model, ekf_step_function, mask_members, masks,
                       measurement_indices, model_functions)

STEP_ARGS = ("z", "P", "w", "u", "y", "p", "q", "r", "lo", "hi")
META_FIELDS = ("started", "status", "k", "diverged_k")
# Recovery without init, one double each after the estimator's own z0 (n_x) and P0 (n_x^2):
# samples of clean data that re-initialise a diverged estimator (0: never), the samples its
# flags stay down after a rejoin, the clean samples counted so far, the global sample index
# its flags may rise from, how often it re-initialised and when it last did.
RECOVERY_FIELDS = ("recover_n", "rejoin_warmup_n", "clean_run", "warm_until", "recoveries",
                   "recovered_k")
STATUS_BITS = {"nonfinite": 1, "not_positive_definite": 2}
# the bank loop tests one estimator's covariance for positive definiteness (an LDL' of n_x
# pivots, about as costly as a fused step) every PD_STRIDE global samples, the estimators in
# turn (each every PD_STRIDE * n_est samples; no sample pays two, which a target's worst-case
# step time needs); the finiteness of the state and the signs of the variances are tested at
# every sample.  An embedding may define BANK_PD_STRIDE itself (0: none).
PD_STRIDE = 16


PRECISIONS = {"double": "double", "float": "float"}     # --precision value -> C type
MATH_FUNCTIONS = ("sqrt", "fabs", "fmax", "fmin", "exp", "log", "log10", "pow", "sin", "cos",
                  "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh", "floor",
                  "ceil", "fmod", "round", "trunc", "copysign", "hypot", "erf", "cbrt")
_FLOAT_LITERAL = re.compile(r"(?<![\w.])((?:\d+\.\d*|\.\d+)(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)"
                            r"(?![\w.])")
_COMMENT = re.compile(r"/\*.*?\*/|//[^\n]*", re.S)
_MATH_CALL = re.compile(r"\b(" + "|".join(MATH_FUNCTIONS) + r")\(")
_MEMCPY = re.compile(r"memcpy\(([^,;]+), ([^,;]+), (?:sizeof (\w+)|(\w+) \* sizeof\(double\))\)")


def casadi_options(real: str = "double") -> dict:
    """CasADi ``CodeGenerator`` options: no header or export macros, ``real``
    (``double``/``float``) as ``casadi_real``."""
    return {"with_header": False, "with_export": False, "verbose": False,
            "casadi_real": real, "casadi_int": "int", "include_math": True}


def float_variant(spec: ModelSpec) -> ModelSpec:
    """The spec of the single-precision build: same model, named ``<name>_f32``."""
    return dataclasses.replace(spec, name=spec.name + FLOAT_SUFFIX,
                               description=spec.description + " (single precision)")


def single_precision(code: str) -> str:
    """Rewrite double-precision C (ours or CasADi's) to single precision, comments untouched.

    ``double`` -> ``float``; calls of the <math.h> functions -> their ``f`` forms (``sqrt`` ->
    ``sqrtf``; CasADi's helpers such as ``casadi_fmax`` keep their names and call ``fmaxf``);
    floating literals get the ``f`` suffix (``1.2570000000000001e-01f``: rounded to float by the
    compiler, no double arithmetic at run time); ``memcpy`` becomes ``copy_real`` (no
    ``<string.h>``).
    """
    def body(text: str) -> str:
        text = re.sub(r"\bdouble\b", "float", text)
        text = _MATH_CALL.sub(lambda m: m.group(1) + "f(", text)
        return _FLOAT_LITERAL.sub(lambda m: _float_literal(m.group(1)), text)

    def copy(m: re.Match) -> str:
        n = f"sizeof {m.group(3)} / sizeof {m.group(3)}[0]" if m.group(3) else m.group(4)
        return f"copy_real({m.group(1)}, {m.group(2)}, {n})"

    code = _MEMCPY.sub(copy, code)
    out, last = [], 0
    for m in _COMMENT.finditer(code):
        out.append(body(code[last:m.start()]))
        out.append(m.group(0))
        last = m.end()
    out.append(body(code[last:]))
    return "".join(out)


FLT_MAX, FLT_MIN = "3.40282347e+38f", "1.17549435e-38f"


def _float_literal(text: str) -> str:
    """``text`` as a float literal; beyond float's range (CasADi's ``1e300`` caps) it becomes
    ``FLT_MAX`` (or ``FLT_MIN`` below the smallest normal), written out: no <float.h>."""
    v = abs(float(text))
    if v > 3.40282347e38:
        return FLT_MAX
    if 0 < v < 1.17549435e-38:
        return FLT_MIN
    return text + "f"


_COPY_REAL = r"""/* memcpy without <string.h>: n reals from src to dst */
static void copy_real(float *dst, const float *src, int n) {
  int i;
  for (i = 0; i < n; ++i) dst[i] = src[i];
}
"""


def step_functions(spec: ModelSpec) -> dict[str, list[ca.Function]]:
    """The EKF step functions of every estimator, indexed by mask."""
    dm = discrete_model(spec, scaled=True)
    return {e.name: [ekf_step_function(dm, e, m) for m in masks(e)] for e in spec.bank}


def emitted_steps(spec: ModelSpec, steps: dict[str, list[ca.Function]]) -> dict:
    """The C of every fused step (:mod:`modelgen.emit.stepgen`), per estimator and mask, with
    each mask's offset into the estimator's coefficient cache."""
    n_w = len(spec.input_states)
    out = {}
    for e in spec.bank:
        idx = measurement_indices(spec, e)
        lname = f"{spec.name}_{e.name.lower()}"
        off, codes = 0, []
        for mask, f in zip(masks(e), steps[e.name]):
            code = emit_step(f, f"{lname}_step_m{mask}", mask_members(e, mask), idx, spec.n_x, n_w)
            codes.append((mask, code, off))
            off += max(code.n_coef, 1)
        out[e.name] = codes
    return out


def coef_length(emitted: dict) -> int:
    """Doubles of the coefficient cache: the largest estimator's, all its masks."""
    return max(off + max(code.n_coef, 1) for codes in emitted.values()
               for _, code, off in codes[-1:])


def coef_key_length(spec: ModelSpec) -> int:
    """The inputs the coefficients derive from: p, q and r of every estimator, lo, hi (the key
    is kept in estimator 0's row; the other rows leave the space unused)."""
    return (len(spec.constants) + len(spec.bank) * (spec.n_x + len(spec.measurements))
            + 2 * spec.n_x)


def state_layout(spec: ModelSpec, n_coef: int = 0) -> dict[str, int]:
    """Offsets into one estimator's carried-state buffer (doubles).

    ``z0`` (n_x) and ``P0`` (n_x^2) are the estimate (its parameters, and its physical states
    when no live estimator can give them) and the covariance a diverged estimator restarts
    from, ``recover_n`` ... ``recovered_k`` its recovery (:data:`RECOVERY_FIELDS`; a zero
    buffer never recovers).  ``informed`` (per parameter) is whether the filter still knows the
    parameter to ``informed_frac2^(1/2)`` of its flag threshold.  ``coef`` (``n_coef`` doubles) caches the step coefficients,
    valid for the inputs in ``coef_key`` and the masks in the bits of ``coef_have`` (0 in a
    fresh buffer: none)."""
    n_x, n_w, n_u, n_y = spec.n_x, len(spec.input_states), len(spec.inputs), len(spec.measurements)
    lay = {"z": 0, "P": n_x, "w": n_x + n_x * n_x}
    lay["u_prev"] = lay["w"] + n_w
    off = lay["u_prev"] + n_u
    for name in META_FIELDS:
        lay[name] = off
        off += 1
    lay["missing"] = off
    off += n_y
    lay["missing_u"] = off
    off += n_u
    n_par = len(spec.parameters)
    for key in ("flag_run", "flag_raw", "flag", "informed"):
        lay[key] = off
        off += n_par
    lay["informed_frac2"] = off
    off += 1
    lay["z0"] = off
    lay["P0"] = off + n_x
    off += n_x + n_x * n_x
    for name in RECOVERY_FIELDS:
        lay[name] = off
        off += 1
    if n_coef:
        lay["coef_have"] = off
        lay["coef_key"] = off + 1
        lay["coef"] = off + 1 + coef_key_length(spec)
        off = lay["coef"] + n_coef
    lay["length"] = off
    return lay


def _casadi_source(spec: ModelSpec, steps: dict[str, list[ca.Function]], real: str) -> str:
    cg = ca.CodeGenerator(f"{spec.name}_casadi.c", casadi_options(real))
    for e in spec.bank:
        for f in steps[e.name]:
            cg.add(f)
    for _, f in sorted(model_functions(discrete_model(spec, scaled=True)).items()):
        cg.add(f)
    banner = (f"/* {spec.name}_casadi.c -- generated by ehafdd from the model spec {spec.name!r}.\n"
              f" * Do not edit: change the model and run `ehafdd generate`.\n"
              f" * CasADi's NULL checks of arguments and results are removed: every pointer passed\n"
              f" * to these functions must be valid (the bank loop always passes all of them). */\n")
    return banner + without_null_checks(cg.dump())


_ARG_READ = re.compile(r"arg\[(\d+)\]\? arg\[\1\]\[(\d+)\] : 0")
_RES_WRITE = re.compile(r"if \(res\[(\d+)\]!=0\) (res\[\1\]\[)")


def without_null_checks(code: str) -> str:
    """Drop CasADi's per-element ``arg[i] ? ... : 0`` and ``if (res[i]!=0)`` tests.

    They cost a compare and a branch for every input read and output write of a straight-line
    step (a sixth of its instructions); the bank never passes NULL.
    """
    return _RES_WRITE.sub(r"\2", _ARG_READ.sub(r"arg[\1][\2]", code))


BANK_TEMPLATE = "bank.c"


def template_text(name: str) -> str:
    """A template of ``modelgen/emit/templates/`` without its ``//@`` note lines
    (:func:`ehafdd.template.template_text`)."""
    return shared_template_text("modelgen.emit", name, note_prefix="//@")


def _bank_source(spec: ModelSpec, emitted: dict) -> str:
    """``<m>_bank.c``: the template ``templates/bank.c`` filled with the model's sizes, its
    estimators' fused steps and their calls in the loop."""
    m = spec.name
    n_x, n_w, n_u, n_y = spec.n_x, len(spec.input_states), len(spec.inputs), len(spec.measurements)
    lay = state_layout(spec, coef_length(emitted))
    defines = [f"#define NX {n_x}", f"#define NXX {n_x * n_x}", f"#define NW {n_w}", f"#define NWA {max(n_w, 1)}",
               f"#define NU {n_u}", f"#define NY {n_y}", f"#define NEST {len(spec.bank)}",
               f"#define NSTATE {len(spec.states)}", f"#define NPAR {len(spec.parameters)}",
               f"#define ST_LEN {lay['length']}", f"#define NP {len(spec.constants)}"]
    for key in ("z", "P", "w", "u_prev", *META_FIELDS, "missing", "missing_u", "flag_run",
                "flag_raw", "flag", "informed", "informed_frac2", "z0", "P0", *RECOVERY_FIELDS,
                "coef_have", "coef_key", "coef"):
        defines.append(f"#define OFF_{key.upper()} {lay[key]}")
    for key, bit in STATUS_BITS.items():
        defines.append(f"#define STATUS_{key.upper()} {bit}")
    out, cases = [], []
    for ei, e in enumerate(spec.bank):
        out += _estimator_source(spec, e, emitted[e.name])
        lname = f"{m}_{e.name.lower()}"
        cases.append(f"        case {ei}: bad = {lname}_advance(st, yk, p, q + {ei} * NX, r + {ei} * NY,"
                     f" lo, hi, nu_row, &nis); break;")
    return fill(template_text(BANK_TEMPLATE), {
        "MODEL": m, "DEFINES": "\n".join(defines), "PD_STRIDE": PD_STRIDE,
        "POSITIVE_DEFINITE": positive_definite_source(n_x), "COEF_KEY": coef_key_source(spec),
        "OWN_FINITE": own_finite_source(spec),
        "ESTIMATORS": "\n".join(out), "CASES": "\n".join(cases)}, BANK_TEMPLATE)


def _estimator_source(spec: ModelSpec, e, emitted: list) -> list[str]:
    """One estimator's fused steps (one per measurement subset, with the coefficients they
    share per call) and ``<m>_<e>_advance``, which picks the subset of the sample's finite
    measurements."""
    lname = f"{spec.name}_{e.name.lower()}"
    out = [f"/* {e.name}: measurements {', '.join(e.measurements)} */"]
    for mask, code, off in emitted:
        names = ", ".join(e.measurements[j] for j in mask_members(e, mask)) or "prediction only"
        out.append(f"/* {lname}_step_m{mask}: {names}; {code.counts['per_sample']} operations"
                   f" per sample, {code.counts['per_call']} per call into"
                   f" {code.n_coef} coefficients (state[OFF_COEF + {off}]) */")
        out.append(code.coef)
        out.append(code.step)
    out.append(f"static int {lname}_advance(double *st, const double *y, const double *p,"
               " const double *q,")
    out.append("    const double *r, const double *lo, const double *hi, double *nu_row,"
               " double *nis) {")
    out.append("  int mask = 0, have;")
    for j, i in enumerate(measurement_indices(spec, e)):
        out.append(f"  if (isfinite(y[{i}])) mask |= {1 << j}; else st[OFF_MISSING + {i}] += 1.0;")
    out.append("  /* this subset's coefficients, computed at its first use with these inputs */")
    out.append("  have = (int)st[OFF_COEF_HAVE];")
    out.append("  if (!(have >> mask & 1)) {")
    out.append("    switch (mask) {")
    for mask, _, off in emitted:
        out.append(f"      case {mask}: {lname}_coef_m{mask}(p, q, r, lo, hi, st + OFF_COEF + {off}); break;")
    out.append("      default: break;")
    out.append("    }")
    out.append("    st[OFF_COEF_HAVE] = (double)(have | 1 << mask);")
    out.append("  }")
    out.append("  switch (mask) {")
    for mask, _, off in emitted:
        out.append(f"    case {mask}: return {lname}_step_m{mask}(st, y, st + OFF_COEF + {off}, nu_row, nis);")
    out.append("    default: return 1;")
    out.append("  }")
    out.append("}")
    out.append("")
    return out


def own_finite_source(spec: ModelSpec) -> str:
    """``own_finite(e, y)``: whether every measurement estimator ``e`` uses is finite at this
    sample (written out per estimator; the recovery's test of a clean sample)."""
    lines = ["/* every measurement of estimator e finite (its clean sample, with the inputs) */",
             "static int own_finite(int e, const double *y) {", "  switch (e) {"]
    for ei, e in enumerate(spec.bank):
        test = " && ".join(f"isfinite(y[{i}])" for i in measurement_indices(spec, e))
        lines.append(f"    case {ei}: return {test};")
    lines += ["    default: return 0;", "  }", "}", ""]
    return "\n".join(lines)


def coef_key_source(spec: ModelSpec) -> str:
    """``check_coef_key``: keep the cached coefficients only while the inputs they derive from are
    the ones in the key (one compare per input, written out: the exported step calls the bank once
    per sample, so this runs at every sample there)."""
    n_x, n_y, n_e = spec.n_x, len(spec.measurements), len(spec.bank)
    parts = [("p", len(spec.constants)), ("q", n_e * n_x), ("r", n_e * n_y), ("lo", n_x),
             ("hi", n_x)]
    compares, copies, off = [], [], 0
    for name, n in parts:
        for i in range(n):
            compares.append(f"key[{off + i}] == {name}[{i}]")
            copies.append(f"  key[{off + i}] = {name}[{i}];")
        off += n
    chain = " &&\n      ".join(compares)
    return "\n".join([
        "/* The coefficients cached in the state hold for the inputs in the key (kept in estimator",
        " * 0's row: the constants, q and r of every estimator, the bounds); other inputs clear",
        " * every estimator's coefficients.  A fresh (zero) buffer has none. */",
        "static void check_coef_key(double *state, const double *p, const double *q,",
        "    const double *r, const double *lo, const double *hi) {",
        "  double *key = state + OFF_COEF_KEY;",
        "  int e;",
        f"  if ({chain}) return;",
        *copies,
        "  for (e = 0; e < NEST; ++e) state[(long)e * ST_LEN + OFF_COEF_HAVE] = 0.0;",
        "}", ""])


def positive_definite_source(n: int) -> str:
    """The test of positive definiteness of a symmetric n x n matrix (lower triangle read),
    written out for this n: the pivots of its LDL' factorisation, ``d_j = P_jj - sum_k W_jk
    L_jk`` with ``W_ij = L_ij d_j``, must all be positive.  The same pivots as a Cholesky
    factor's squared diagonal, without its square roots; one division per pivot."""
    lines = ["/* Positive definiteness of a symmetric NX x NX matrix: every pivot of its LDL'",
             " * factorisation positive (a NaN fails); written out, no loops, no square roots. */",
             "static int positive_definite(const double *P) {"]
    for j in range(n):
        acc = " - ".join([f"P[{j * n + j}]"] + [f"w{j}_{k} * l{j}_{k}" for k in range(j)])
        lines.append(f"  const double d{j} = {acc};")
        lines.append(f"  if (!(d{j} > 0.0)) return 0;")
        if j == n - 1:
            break
        lines.append(f"  const double i{j} = 1.0 / d{j};")
        for i in range(j + 1, n):
            acc = " - ".join([f"P[{i * n + j}]"] + [f"w{i}_{k} * l{j}_{k}" for k in range(j)])
            lines.append(f"  const double w{i}_{j} = {acc};")
            lines.append(f"  const double l{i}_{j} = w{i}_{j} * i{j};")
    lines += ["  return 1;", "}", ""]
    return "\n".join(lines)


def _header(spec: ModelSpec, lay: dict) -> str:
    m = spec.name
    M = m.upper()
    names = ", ".join(f"{q.name} [{q.unit}] / {q.scale:g}" for q in spec.estimator_states)
    return f"""/* {m}.h -- generated by ehafdd: C API of the {m} EKF bank.
 * Do not edit: change the model and run `ehafdd generate`.
 *
 * Estimator state z (scaled, O(1)): {names}
 * Measurements y (SI): {", ".join(f"{q.name} [{q.unit}]" for q in spec.measurements)}
 * Inputs u (SI): {", ".join(f"{q.name} [{q.unit}]" for q in spec.inputs)}
 * Bank: {"; ".join(f"{e.name} = ({', '.join(e.measurements)})" for e in spec.bank)}
 */
#ifndef {M}_H
#define {M}_H

#define {M}_NX {spec.n_x}
#define {M}_NY {len(spec.measurements)}
#define {M}_NU {len(spec.inputs)}
#define {M}_NW {len(spec.input_states)}
#define {M}_NP {len(spec.constants)}
#define {M}_NEST {len(spec.bank)}
#define {M}_STATE_LEN {lay["length"]}

/* Run the bank over n samples (sample period {spec.T:g} s).
 *   u        (n, NU)   inputs at each sample, SI; a non-finite input sample is replaced by
 *                      the previous one (and counted)
 *   y        (n, NY)   measurements at each sample, SI; NaN = missing (that channel's update is
 *                      skipped, the prediction continues, and the sample is counted; the very
 *                      first sample only initialises and is neither used nor counted)
 *   p        (NP)      constants, SI, in manifest order
 *   q        (NEST, NX) per-step process-noise variances, scaled units
 *   r        (NEST, NY) measurement-noise variances, scaled units (only an estimator's own used)
 *   lo, hi   (NX)      bounds of the scaled state (parameters are clipped to them)
 *   active   bit mask of the estimators to run (bit e: estimator e)
 *   state    (NEST, STATE_LEN) carried state, in/out; see manifest "state_layout".  A fresh
 *            buffer holds z0, P0 and w0 with started = 0 (and zeros elsewhere).  Sample k >= 1
 *            predicts from sample k-1 with its input and updates with y[k]; the first sample
 *            only initialises.  The buffer also caches the steps' coefficients (what depends
 *            only on p, q, r, lo, hi), recomputed when those change.
 *            Recovery: a diverged estimator (status != 0) whose buffer holds recover_n > 0
 *            counts its clean samples (every input and its own measurements finite; others
 *            are not counted); at the recover_n-th it restarts with the physical states of a
 *            live estimator with no flag up (else the z0 the buffer holds), the parameters of
 *            z0 and the P0 it holds (that sample only initialises), counts recoveries, records recovered_k, and raises no
 *            flag before warm_until = recovered_k + rejoin_warmup_n.  recover_n = 0 (a zero
 *            buffer): a diverged estimator stays diverged.
 *   decim    store the estimate at every global sample index divisible by decim (0: none)
 *   z_hist   (n_out, NEST, NX), P_hist (n_out, NEST, NX, NX), nu_hist (n_out, NEST, NY),
 *   nis_hist (n_out, NEST): histories, each may be NULL; NaN after an estimator diverged.
 * Returns the number of stored samples n_out. */
int {m}_bank_run(int n, const double *u, const double *y, const double *p,
    const double *q, const double *r, const double *lo, const double *hi, int active,
    double *state, int decim, double *z_hist, double *P_hist, double *nu_hist,
    double *nis_hist);

/* The same loop, also evaluating the parameter flags in C at every sample:
 *   fl_ref   (NPAR)   scale / nominal of each augmented parameter (residual r = z fl_ref - 1)
 *   fl_thr   (NEST, NPAR) threshold on |r| of each estimator's parameter (row-major; INFINITY:
 *                     that flag never rises)
 *   n_on, n_off       samples above (below) threshold for a flag to rise (fall)
 *   warmup            global sample index before which no flag rises (nor before an
 *                     estimator's warm_until after a recovery)
 *   flag_hist (n_out, NEST, NPAR) uint8 flags at the stored samples, or NULL
 * The flag state is carried in the state buffer (manifest "state_layout": flag_run, flag_raw,
 * flag), so chunks continue exactly. */
int {m}_bank_run_flags(int n, const double *u, const double *y, const double *p,
    const double *q, const double *r, const double *lo, const double *hi, int active,
    double *state, int decim, double *z_hist, double *P_hist, double *nu_hist,
    double *nis_hist, const double *fl_ref, const double *fl_thr, int n_on, int n_off,
    double warmup, unsigned char *flag_hist);

#endif
"""


def bank_function_signature(spec: ModelSpec) -> dict:
    """The manifest's signature of the bank's C run loop ``<model>_bank_run`` (argument names and C
    types)."""
    return {
        "symbol": f"{spec.name}_bank_run",
        "returns": "int",
        "args": [["n", "int"], ["u", "const double*"], ["y", "const double*"],
                 ["p", "const double*"], ["q", "const double*"], ["r", "const double*"],
                 ["lo", "const double*"], ["hi", "const double*"], ["active", "int"],
                 ["state", "double*"], ["decim", "int"], ["z_hist", "double*"],
                 ["P_hist", "double*"], ["nu_hist", "double*"], ["nis_hist", "double*"]],
    }


def bank_flags_function_signature(spec: ModelSpec) -> dict:
    """The manifest's signature of ``<model>_bank_run_flags``: the run loop's arguments plus the
    flag thresholds, persistence and flag history."""
    sig = bank_function_signature(spec)
    return {"symbol": f"{spec.name}_bank_run_flags", "returns": "int",
            "args": sig["args"] + [["fl_ref", "const double*"], ["fl_thr", "const double*"],
                                   ["n_on", "int"], ["n_off", "int"], ["warmup", "double"],
                                   ["flag_hist", "uint8*"]]}


def casadi_function_signatures(spec: ModelSpec) -> dict:
    """Per CasADi function of the scaled discrete model: its C symbol, input and output names and
    shapes, and work sizes (for the manifest)."""
    fns = model_functions(discrete_model(spec, scaled=True))
    out = {}
    for key, f in sorted(fns.items()):
        out[key] = {"symbol": f.name(),
                    "inputs": [[f.name_in(i), f.size1_in(i), f.size2_in(i)] for i in range(f.n_in())],
                    "outputs": [[f.name_out(i), f.size1_out(i), f.size2_out(i)]
                                for i in range(f.n_out())],
                    "work": [f.sz_arg(), f.sz_res(), f.sz_iw(), f.sz_w()]}
    return out


def emit(spec: ModelSpec, precision: str = "double") -> dict[str, str]:
    """Generate every file of ``spec``; keys are paths relative to ``generated/``.

    ``precision`` ``"float"`` emits the single-precision build ``<name>_f32`` (see the module
    docstring); the double build is not affected.
    """
    if precision not in PRECISIONS:
        raise ModelSpecError(f"expected one of {', '.join(PRECISIONS)}; "
                             f"got {precision!r}", field="precision")
    if precision == "float":
        return _emit_float(spec)
    steps = step_functions(spec)
    emitted = emitted_steps(spec, steps)
    lay = state_layout(spec, coef_length(emitted))
    files = {
        f"{spec.name}/{spec.name}_casadi.c": _casadi_source(spec, steps, "double"),
        f"{spec.name}/{spec.name}_bank.c": _bank_source(spec, emitted),
        f"{spec.name}/{spec.name}.h": _header(spec, lay),
    }
    manifest = build_manifest(spec, files, lay, STATUS_BITS,
                              {"bank_run": bank_function_signature(spec),
                               "bank_run_flags": bank_flags_function_signature(spec),
                               **casadi_function_signatures(spec)},
                              sources=[f"{spec.name}_bank.c"],
                              extra={"positive_definite_test_every_samples":
                                     PD_STRIDE * len(spec.bank),
                                     "positive_definite_stride_samples": PD_STRIDE})
    files[f"{spec.name}/manifest.json"] = dumps(manifest)
    return dict(sorted(files.items()))


def _emit_float(base: ModelSpec) -> dict[str, str]:
    spec = float_variant(base)
    m = spec.name
    steps = step_functions(spec)
    emitted = emitted_steps(spec, steps)
    lay = state_layout(spec, coef_length(emitted))
    bank = single_precision(_bank_source(spec, emitted))
    bank = bank.replace("#include <string.h>\n", "")
    bank = bank.replace(f'#include "{m}.h"\n', f'#include "{m}.h"\n\n{_COPY_REAL}', 1)
    files = {
        f"{m}/{m}_casadi.c": single_precision(_casadi_source(spec, steps, "float")),
        f"{m}/{m}_bank.c": bank,
        f"{m}/{m}.h": single_precision(_header(spec, lay)).replace(
            " * Do not edit: change the model and run `ehafdd generate`.\n",
            " * Do not edit: change the model and run `ehafdd generate`.\n"
            f" * Single precision (float32) build of the model {base.name!r}: every real is a float,\n"
            " * C99 with <math.h> only, no allocation.  The sample counter in the state buffer is\n"
            " * exact up to 2^24 samples; reset state[OFF_K] on target if it only runs the filter.\n", 1),
    }
    signatures = json.loads(json.dumps({"bank_run": bank_function_signature(spec),
                                        "bank_run_flags": bank_flags_function_signature(spec),
                                        **casadi_function_signatures(spec)})
                            .replace("double*", "float*").replace('"double"', '"float"'))
    manifest = build_manifest(spec, files, lay, STATUS_BITS, signatures,
                              sources=[f"{m}_bank.c"],
                              extra={"precision": "float32", "variant_of": base.name,
                                     "counter_exact_to": 2 ** 24,
                                     "positive_definite_test_every_samples":
                                     PD_STRIDE * len(base.bank),
                                     "positive_definite_stride_samples": PD_STRIDE})
    files[f"{m}/manifest.json"] = dumps(manifest)
    return dict(sorted(files.items()))
