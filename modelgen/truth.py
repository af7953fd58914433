"""Reference (truth) simulation models: declaration and C generation.

A truth model is a closed loop sampled at ``T``: a discrete controller reads a feedback sensor and
computes the actuator input (held over the sample), and the continuous plant is integrated over
each sample with fixed-step RK4 (``n_sub`` substeps).  Sensors add white noise (seeded,
reproducible xoshiro256** + Box-Muller in C) and may carry faults; selected plant parameters follow
piecewise-linear schedules (process faults).  It is declared like an estimator model, with its own
equations, and generated to ``generated/<name>/``:

``<name>_casadi.c``  the RK4 step of the plant and the controller (CasADi)
``<name>_sim.c``     the sample loop: schedules, sensors, faults, controller, plant (template)
``manifest.json``    names, units, sensors, fault codes, layouts, signatures, sha256

The plant's constants ``p`` are a run-time argument of the loop, so a scenario can simulate a plant
that is not the estimator's model without regenerating: ``p`` holds the declared constants, then
the declared unmodelled effects (:class:`Effect`, e.g. a second-order servo valve or Coulomb
friction; each has the value that switches it off or sets its default when a scenario does not
name it), then one ``<target>_bits`` entry per sensor with a declared ``range`` (0: no
quantisation).  The manifest lists all three with their index in ``p``.

Sensor quantisation models the acquisition's ADC: the reading after noise and faults (a faulted
transducer signal is still digitised) becomes ``lo + step * clamp(floor((m - lo) / step + 0.5),
0, 2^bits - 1)`` with ``step = (hi - lo) / 2^bits`` over the sensor's range ``(lo, hi)``; the
controller's feedback reading passes through the same ADC.  A missing sample (NaN) stays missing.

Sensor fault modes (applied while ``start <= t < end`` to the noisy reading ``m``)::

    zero: m = 0     stuck: m = m(start-)     bias: m + value     gain: m * value
    drift: m + value (t - start)             noise: m + value * N(0, 1)
    dropout: m = NaN (no sample; the controller holds its last feedback reading)
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Callable

import casadi as ca

from .errors import GenerateError, ModelSpecError
from .emit.manifest import FORMAT_VERSION, GENERATOR_VERSION, dumps, sha256_text
from .spec import Constant, Quantity, Symbols

SENSOR_FAULT_MODES = ("zero", "stuck", "bias", "gain", "drift", "noise", "dropout")
FAULT_RECORD = ("channel", "mode", "start", "end", "value", "feedback")
SCHEDULE_RECORD = ("parameter", "t0", "t1", "v0", "v1")
SCHEDULE_MODES = ("step", "ramp")       # how a scheduled parameter may change (t1 == t0: step)
TRUTH_OUTPUTS_EXTRA = ("u_true", "command")


EFFECT_CHECKS = ("positive", "nonneg", "bits")
BITS_RANGE = (4, 32)


@dataclass(frozen=True)
class Sensor:
    """A sensor channel: recorded column name, fault target name, measured expression, noise.

    ``range`` is the sensor's measuring range ``(lo, hi)`` in its unit (the span its acquisition
    digitises); a sensor with a range can be quantised at run time (``<target>_bits``).
    """

    column: str
    target: str
    unit: str
    noise_std: float
    description: str = ""
    range: tuple[float, float] | None = None


@dataclass(frozen=True)
class Effect:
    """An unmodelled effect of the plant, set at run time: one entry of ``p`` after the constants.

    ``absent`` is its value when a scenario does not name it (the value that switches the effect
    off, or its default where another effect switches it on: ``requires``).  ``check`` is how a
    given value is validated: ``positive`` (> 0), ``nonneg`` (>= 0) or ``bits`` (an integer in
    4..32); ``maximum`` (optional) is the largest value the truth resolves (e.g. what RK4 at
    ``T`` integrates accurately).  The plant and controller read it by ``name`` like a constant.
    """

    name: str
    unit: str
    absent: float
    check: str
    why: str
    requires: str | None = None
    maximum: float | None = None


@dataclass(frozen=True)
class TruthSpec:
    """A closed-loop truth model.

    ``plant(s) -> {state: d/dt}`` uses the states, ``s.<input>`` (the held actuator input), the
    scheduled parameters and the constants.  ``sensors_fn(s) -> {column: expression}`` gives the
    noise-free readings.  ``controller(s) -> (u, integ_next)`` uses ``s.y_fb`` (the feedback
    reading), ``s.r`` (the reference), ``s.integ`` (its integrator) and the constants; the reference
    is ``reference_gain * (offset + amplitude * sin(omega t))`` of the command.  ``reference``
    names that reference signal (SI): it is known at every sample, so an estimator model may take
    it as an input of that name (the controller then lives inside the estimator model).
    """

    name: str
    description: str
    states: tuple[Quantity, ...]
    initial: Callable[[dict], list[float]]
    input: Quantity
    scheduled: tuple[Quantity, ...]
    constants: tuple[Constant, ...]
    plant: Callable
    sensors: tuple[Sensor, ...]
    sensors_fn: Callable
    feedback: str
    controller: Callable
    reference_gain: Callable[[dict], float]
    command_unit: str
    T: float
    n_sub: int = 1
    reference: Quantity = Quantity("x_d", "m", description="position reference r = "
                                   "reference_gain * command, known at every sample")
    effects: tuple[Effect, ...] = ()

    def __post_init__(self):
        cols = [s.column for s in self.sensors]
        if self.feedback not in cols:
            raise ModelSpecError(f"{self.name}.feedback: {self.feedback!r} is not a sensor column")
        if len(set(cols)) != len(cols) or len({s.target for s in self.sensors}) != len(cols):
            raise ModelSpecError(f"{self.name}.sensors: duplicate column or target names")
        if self.n_sub < 1:
            raise ModelSpecError(f"{self.name}.n_sub: expected >= 1, got {self.n_sub}")
        names = [c.name for c in self.constants] + [e.name for e in run_time_effects(self)]
        if len(set(names)) != len(names):
            raise ModelSpecError(f"{self.name}.effects: an effect (or a <sensor>_bits entry) "
                                 "has the name of a constant or of another effect")
        for e in self.effects:
            if e.check not in EFFECT_CHECKS:
                raise ModelSpecError(f"{self.name}.effects.{e.name}.check: expected one of "
                                     f"{', '.join(EFFECT_CHECKS)}; got {e.check!r}")
            if e.requires is not None and e.requires not in {x.name for x in self.effects}:
                raise ModelSpecError(f"{self.name}.effects.{e.name}.requires: "
                                     f"{e.requires!r} is not an effect")
        for sn in self.sensors:
            if sn.range is not None and not (len(sn.range) == 2 and sn.range[0] < sn.range[1]):
                raise ModelSpecError(f"{self.name}.sensors.{sn.column}.range: expected "
                                     f"(lo, hi) with lo < hi, got {sn.range!r}")


def run_time_effects(spec: TruthSpec) -> tuple[Effect, ...]:
    """The declared effects, then one quantisation entry per sensor with a range (``p`` order)."""
    bits = tuple(Effect(f"{s.target}_bits", "bit", 0.0, "bits",
                        f"ADC resolution of the {s.description or s.target} over "
                        f"{s.range[0]!r} .. {s.range[1]!r} {s.unit} (0: not quantised)")
                 for s in spec.sensors if s.range is not None)
    return tuple(spec.effects) + bits


def n_p(spec: TruthSpec) -> int:
    """Length of the run-time vector ``p``: constants, effects, quantisation bits."""
    return len(spec.constants) + len(run_time_effects(spec))


def nominal_p(spec: TruthSpec) -> list[float]:
    """The run-time vector ``p`` of the nominal plant: the constants, every effect off."""
    return [c.value for c in spec.constants] + [e.absent for e in run_time_effects(spec)]


def _symbols(spec: TruthSpec, xs, u, theta, p, extra=None) -> Symbols:
    sym = {q.name: xs[i] for i, q in enumerate(spec.states)}
    sym[spec.input.name] = u
    sym.update({q.name: theta[i] for i, q in enumerate(spec.scheduled)})
    sym.update({c.name: p[i] for i, c in enumerate(spec.constants)})
    n_c = len(spec.constants)
    sym.update({e.name: p[n_c + i] for i, e in enumerate(run_time_effects(spec))})
    sym.update(extra or {})
    return Symbols(sym)


def truth_functions(spec: TruthSpec) -> dict[str, ca.Function]:
    """RK4 plant step over one sample, sensor readings and controller, as CasADi functions."""
    n = len(spec.states)
    xs = ca.SX.sym("xs", n)
    u = ca.SX.sym("u")
    theta = ca.SX.sym("theta", len(spec.scheduled))
    p = ca.SX.sym("p", n_p(spec))

    def f(xv):
        d = spec.plant(_symbols(spec, xv, u, theta, p))
        return ca.vertcat(*[d[q.name] for q in spec.states])

    h = spec.T / spec.n_sub
    xk = xs
    for _ in range(spec.n_sub):
        k1 = f(xk)
        k2 = f(xk + h / 2 * k1)
        k3 = f(xk + h / 2 * k2)
        k4 = f(xk + h * k3)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    pre = spec.name
    rk4 = ca.Function(f"{pre}_rk4", [xs, u, theta, p], [xk], ["xs", "u", "theta", "p"], ["xs_next"])
    readings = spec.sensors_fn(_symbols(spec, xs, u, theta, p))
    sens = ca.Function(f"{pre}_sensors", [xs, u, theta, p],
                       [ca.vertcat(*[readings[s.column] for s in spec.sensors])],
                       ["xs", "u", "theta", "p"], ["y"])
    # the input channel's reading alone (the same expression): the loop reads it again once the
    # controller has set this sample's input, without recomputing the other channels
    sens_in = ca.Function(f"{pre}_sensor_input", [xs, u, theta, p],
                          [readings[spec.sensors[_input_channel(spec)].column]],
                          ["xs", "u", "theta", "p"], ["y_input"])
    y_fb, r, integ = ca.SX.sym("y_fb"), ca.SX.sym("r"), ca.SX.sym("integ")
    u_c, integ_next = spec.controller(_symbols(spec, xs, u, theta, p,
                                               {"y_fb": y_fb, "r": r, "integ": integ}))
    ctrl = ca.Function(f"{pre}_controller", [y_fb, r, integ, p], [u_c, integ_next],
                       ["y_fb", "r", "integ", "p"], ["u", "integ_next"])
    values = dict(vars(_symbols(spec, xs, u, theta, p)))
    init = ca.Function(f"{pre}_initial", [p], [ca.vertcat(*[ca.SX(v) for v in spec.initial(values)])],
                       ["p"], ["xs0"])
    return {"rk4": rk4, "sensors": sens, "sensor_input": sens_in, "controller": ctrl,
            "initial": init}


def state_layout(spec: TruthSpec) -> dict[str, int]:
    """Offsets into the truth's carried state: the states, the integrator, the sample counter, the
    held input and feedback, and its length."""
    n = len(spec.states)
    return {"xs": 0, "integ": n, "k": n + 1, "u_hold": n + 2, "fb_hold": n + 3, "length": n + 4}


def truth_outputs(spec: TruthSpec) -> list[str]:
    """Names of the truth's output columns: its states, the scheduled parameters, then ``u_true``
    and ``command``."""
    return [q.name for q in spec.states] + [q.name for q in spec.scheduled] + list(TRUTH_OUTPUTS_EXTRA)


_SIM_TEMPLATE = r"""/* {m}_sim.c -- generated by ehafdd: sample loop of the truth model {m}.
 * Do not edit: change the model and run `ehafdd generate`. */
#include <math.h>
#include <stdint.h>
#include <string.h>
#include "{m}_casadi.c"

#define NS {n_s}
#define NP {n_p}
#define NTH {n_th}
#define NCH {n_ch}
#define NOUT {n_out}
#define FB_CHANNEL {fb}
#define INPUT_CH {input_channel}
#define OFF_INTEG {off_integ}
#define OFF_K {off_k}
#define OFF_UHOLD {off_u}
#define OFF_FBHOLD {off_fb}

/* xoshiro256** (Blackman and Vigna), 4 x 64-bit state carried by the caller. */
static uint64_t rotl(uint64_t x, int k) {{ return (x << k) | (x >> (64 - k)); }}
static uint64_t next_u64(uint64_t *s) {{
  uint64_t result = rotl(s[1] * 5, 7) * 9, t = s[1] << 17;
  s[2] ^= s[0]; s[3] ^= s[1]; s[1] ^= s[2]; s[0] ^= s[3]; s[2] ^= t; s[3] = rotl(s[3], 45);
  return result;
}}
static double uniform01(uint64_t *s) {{  /* in (0, 1] */
  return ((next_u64(s) >> 11) + 1) * (1.0 / 9007199254740992.0);
}}
/* Standard normal by Box-Muller, both variates used (one cached in rng[4..5]). */
static double std_normal(uint64_t *s) {{
  if (s[4]) {{ double z; memcpy(&z, &s[5], sizeof z); s[4] = 0; return z; }}
  double a = sqrt(-2.0 * log(uniform01(s))), b = 6.283185307179586 * uniform01(s);
  double z2 = a * sin(b);
  memcpy(&s[5], &z2, sizeof z2); s[4] = 1;
  return a * cos(b);
}}

static double schedule_value(const double *rec, double t) {{
  /* rec = parameter, t0, t1, v0, v1 */
  if (t < rec[1]) return rec[3];
  if (t >= rec[2] || rec[2] <= rec[1]) return rec[4];
  return rec[3] + (rec[4] - rec[3]) * (t - rec[1]) / (rec[2] - rec[1]);
}}

/* Apply the fault records of one channel to its noisy reading m. mem[i] is record i's memory
 * (the stuck value, NaN until the fault starts). */
static double apply_faults(int ch, double m, double t, const double *faults, int n_f, double *mem,
                           uint64_t *rng) {{
  int i;
  for (i = 0; i < n_f; ++i) {{
    const double *f = faults + 6 * i;
    if ((int)f[0] != ch || t < f[2] || t >= f[3]) continue;
    switch ((int)f[1]) {{
      case 0: m = 0.0; break;                                  /* zero */
      case 1: if (isnan(mem[i])) mem[i] = mem[n_f + ch]; m = mem[i]; break;  /* stuck */
      case 2: m += f[4]; break;                                /* bias */
      case 3: m *= f[4]; break;                                /* gain */
      case 4: m += f[4] * (t - f[2]); break;                   /* drift */
      case 5: m += f[4] * std_normal(rng); break;              /* noise */
      case 6: m = NAN; break;                                  /* dropout */
      default: break;
    }}
  }}
  return m;
}}

/* The acquisition's ADC on channel ch (see the module notes of modelgen/truth.py): p[BITS_IDX[ch]]
 * bits over RANGE_LO[ch] .. RANGE_HI[ch]; 0 bits (or no range) leaves the reading as it is.
 * adc_tables computes each channel's levels (0: not quantised) and step once per call of the loop,
 * from p (which the loop does not change); quantise applies them to a reading. */
static const int BITS_IDX[NCH] = {bits_idx};
static const double RANGE_LO[NCH] = {range_lo};
static const double RANGE_HI[NCH] = {range_hi};
static void adc_tables(const double *p, double *levels, double *step) {{
  int ch;
  for (ch = 0; ch < NCH; ++ch) {{
    levels[ch] = 0.0;
    step[ch] = 0.0;
    if (BITS_IDX[ch] < 0 || !(p[BITS_IDX[ch]] > 0.0)) continue;
    levels[ch] = ldexp(1.0, (int)p[BITS_IDX[ch]]);
    step[ch] = (RANGE_HI[ch] - RANGE_LO[ch]) / levels[ch];
  }}
}}
static double quantise(int ch, double m, const double *levels, const double *step) {{
  double code;
  if (levels[ch] == 0.0 || isnan(m)) return m;
  code = floor((m - RANGE_LO[ch]) / step[ch] + 0.5);
  if (code < 0.0) code = 0.0;
  if (code > levels[ch] - 1.0) code = levels[ch] - 1.0;
  return RANGE_LO[ch] + code * step[ch];
}}

static int feedback_faulted(const double *faults, int n_f) {{
  int i;
  for (i = 0; i < n_f; ++i) if ((int)faults[6 * i] == FB_CHANNEL && faults[6 * i + 5] != 0.0) return 1;
  return 0;
}}

/* The plant's initial state for the run-time vector p (a plant that is not the model starts at
 * its own equilibrium, e.g. both chambers at its Ps / 2). */
int {m}_initial_state(const double *p, double *xs) {{
  const double *arg[1] = {{p}};
  double *res[1] = {{xs}};
  int iw[1]; double w[{sz_w_init}];
  return {m}_initial(arg, res, iw, w, 0);
}}

/* Simulate n samples.  See {m}.h / manifest.json for the argument layouts.
 * The CasADi functions are static in this translation unit (modelgen/truth.py: _inlinable), so
 * the compiler inlines them into the loop; p is copied to a local array, which no store through
 * the other pointers can alias. */
int {m}_run(int n, const double *p_run, const double *command, const double *schedules,
    int n_sched, const double *faults, int n_f, const double *noise_std, double *state,
    uint64_t *rng, double *mem, double *rec, int decim, double *truth) {{
  int k, c, i, stored = 0;
  int fb_faulted = feedback_faulted(faults, n_f);
  double p[NP], theta[NTH], y[NCH], meas[NCH], faulted[NCH], u_new, integ_new, xs_new[NS];
  double adc_levels[NCH], adc_step[NCH];
  memcpy(p, p_run, sizeof p);
  adc_tables(p, adc_levels, adc_step);
  for (k = 0; k < n; ++k) {{
    long kg = (long)state[OFF_K];
    double t = kg * {T!r};
    double r = command[0] * (command[1] + command[2] * sin(command[3] * t));
    for (i = 0; i < NTH; ++i) theta[i] = p[{theta_idx}[i]];
    for (i = 0; i < n_sched; ++i) {{
      const double *s = schedules + 5 * i;
      theta[(int)s[0]] = schedule_value(s, t);
    }}
    {{
      const double *arg[4] = {{state, state + OFF_UHOLD, theta, p}};
      double *res[1] = {{y}};
      int iw[1]; double w[{sz_w_sens}];
      {m}_sensors(arg, res, iw, w, 0);
    }}
    /* noisy readings of every channel but the input, then their faults */
    for (c = 0; c < NCH; ++c) {{
      if (c == INPUT_CH) continue;
      meas[c] = y[c] + noise_std[c] * std_normal(rng);
      faulted[c] = apply_faults(c, meas[c], t, faults, n_f, mem, rng);
    }}
    /* controller on the feedback reading (faulted only when the scenario says so); its output
     * is the plant input held over this sample */
    double fb = quantise(FB_CHANNEL, fb_faulted ? faulted[FB_CHANNEL] : meas[FB_CHANNEL],
                         adc_levels, adc_step);
    if (isfinite(fb)) state[OFF_FBHOLD] = fb;
    else fb = state[OFF_FBHOLD];                    /* no sample: hold the last reading */
    {{
      const double *arg[4] = {{&fb, &r, state + OFF_INTEG, p}};
      double *res[2] = {{&u_new, &integ_new}};
      int iw[1]; double w[{sz_w_ctrl}];
      {m}_controller(arg, res, iw, w, 0);
    }}
    state[OFF_UHOLD] = u_new;
    state[OFF_INTEG] = integ_new;
    /* the input channel measures the actuator input of this sample (its reading alone: the
     * state, theta and p are those of the first call) */
    {{
      const double *arg[4] = {{state, state + OFF_UHOLD, theta, p}};
      double *res[1] = {{y + INPUT_CH}};
      int iw[1]; double w[{sz_w_sin}];
      {m}_sensor_input(arg, res, iw, w, 0);
      meas[INPUT_CH] = y[INPUT_CH] + noise_std[INPUT_CH] * std_normal(rng);
      faulted[INPUT_CH] = apply_faults(INPUT_CH, meas[INPUT_CH], t, faults, n_f, mem, rng);
    }}
    for (c = 0; c < NCH; ++c) {{
      mem[n_f + c] = meas[c];
      rec[(long)k * NCH + c] = quantise(c, faulted[c], adc_levels, adc_step);
    }}
    if (truth && decim > 0 && kg % decim == 0) {{
      double *o = truth + (long)stored * NOUT;
      for (i = 0; i < NS; ++i) o[i] = state[i];
      for (i = 0; i < NTH; ++i) o[NS + i] = theta[i];
      o[NS + NTH] = u_new;
      o[NS + NTH + 1] = r;
      ++stored;
    }}
    {{
      const double *arg[4] = {{state, state + OFF_UHOLD, theta, p}};
      double *res[1] = {{xs_new}};
      int iw[1]; double w[{sz_w_rk4}];
      {m}_rk4(arg, res, iw, w, 0);
      for (i = 0; i < NS; ++i) state[i] = xs_new[i];
    }}
    state[OFF_K] = kg + 1;
    if (!isfinite(state[0])) return -1 - k;
  }}
  return stored;
}}
"""


def emit_truth(spec: TruthSpec) -> dict[str, str]:
    """Generate the files of a truth model; keys relative to ``generated/``."""
    fns = truth_functions(spec)
    cg = ca.CodeGenerator(f"{spec.name}_casadi.c",
                          {"with_header": False, "with_export": False, "verbose": False,
                           "casadi_real": "double", "casadi_int": "int"})
    for key in LOOP_FUNCTIONS:
        cg.add(fns[key])
    banner = (f"/* {spec.name}_casadi.c -- generated by ehafdd from the truth model {spec.name!r}.\n"
              f" * Do not edit: change the model and run `ehafdd generate`. */\n")
    from .emit.codegen import without_null_checks
    casadi_c = banner + _inlinable(without_null_checks(cg.dump()), spec.name)
    const_names = [c.name for c in spec.constants]
    theta_nominal = []
    for q in spec.scheduled:
        nominal = f"{q.name}_nom"
        if nominal not in const_names:
            raise ModelSpecError(f"{spec.name}.scheduled.{q.name}: needs a constant {nominal!r}")
        theta_nominal.append(const_names.index(nominal))
    cols = [s.column for s in spec.sensors]
    lay = state_layout(spec)
    sim_c = _SIM_TEMPLATE.format(
        m=spec.name, n_s=len(spec.states), n_p=n_p(spec), n_th=len(spec.scheduled),
        n_ch=len(spec.sensors),
        n_out=len(truth_outputs(spec)), fb=cols.index(spec.feedback),
        off_integ=lay["integ"], off_k=lay["k"], off_u=lay["u_hold"], off_fb=lay["fb_hold"],
        T=float(spec.T),
        theta_idx="(const int[]){" + ", ".join(map(str, theta_nominal)) + "}",
        sz_w_sens=max(1, fns["sensors"].sz_w()), sz_w_ctrl=max(1, fns["controller"].sz_w()),
        sz_w_sin=max(1, fns["sensor_input"].sz_w()),
        sz_w_rk4=max(1, fns["rk4"].sz_w()), sz_w_init=max(1, fns["initial"].sz_w()),
        input_channel=_input_channel(spec),
        **_quantisation_tables(spec))
    files = {f"{spec.name}/{spec.name}_casadi.c": casadi_c, f"{spec.name}/{spec.name}_sim.c": sim_c}
    values = {c.name: c.value for c in spec.constants}
    manifest = {
        "format_version": FORMAT_VERSION,
        "kind": "truth",
        "model": spec.name,
        "description": spec.description,
        "T": spec.T,
        "integrator": f"rk4 x {spec.n_sub} per sample",
        "states": [{"name": q.name, "unit": q.unit, "description": q.description}
                   for q in spec.states],
        "initial_state": spec.initial(values),
        "input": {"name": spec.input.name, "unit": spec.input.unit},
        "scheduled": [{"name": q.name, "unit": q.unit, "index": i, "nominal_constant": f"{q.name}_nom"}
                      for i, q in enumerate(spec.scheduled)],
        "constants": [{"name": c.name, "value": c.value, "unit": c.unit, "why": c.why}
                      for c in spec.constants],
        "effects": [{"name": e.name, "unit": e.unit, "absent": e.absent, "check": e.check,
                     "requires": e.requires, "maximum": e.maximum, "why": e.why,
                     "index": len(spec.constants) + i}
                    for i, e in enumerate(run_time_effects(spec))],
        "p_length": n_p(spec),
        "sensors": [{"column": s.column, "target": s.target, "unit": s.unit,
                     "noise_std": s.noise_std, "description": s.description,
                     "range": None if s.range is None else [float(s.range[0]), float(s.range[1])],
                     "bits_effect": None if s.range is None else f"{s.target}_bits"}
                    for s in spec.sensors],
        "feedback": spec.feedback,
        "command": {"unit": spec.command_unit, "reference_gain": spec.reference_gain(values),
                    "layout": ["reference_gain", "offset", "amplitude", "omega_rad_s"]},
        "reference": {"name": spec.reference.name, "unit": spec.reference.unit,
                      "description": spec.reference.description,
                      "formula": "reference_gain * (offset + amplitude * sin(omega_rad_s * k * T))"},
        "fault_modes": list(SENSOR_FAULT_MODES),
        "schedule_modes": list(SCHEDULE_MODES),
        "fault_record": list(FAULT_RECORD),
        "schedule_record": list(SCHEDULE_RECORD),
        "state_layout": lay,
        "rng_words": 6,
        "truth_outputs": truth_outputs(spec),
        "functions": {"run": {
            "symbol": f"{spec.name}_run", "returns": "int",
            "args": [["n", "int"], ["p", "const double*"], ["command", "const double*"],
                     ["schedules", "const double*"], ["n_sched", "int"],
                     ["faults", "const double*"], ["n_f", "int"],
                     ["noise_std", "const double*"], ["state", "double*"], ["rng", "uint64*"],
                     ["mem", "double*"], ["rec", "double*"], ["decim", "int"],
                     ["truth", "double*"]]},
            "initial_state": {"symbol": f"{spec.name}_initial_state", "returns": "int",
                              "args": [["p", "const double*"], ["xs", "double*"]]}},
        "library": {"sources": [f"{spec.name}_sim.c"], "language": "c99", "libm": True},
        "tools": {"casadi": ca.__version__, "generator": f"ehafdd {GENERATOR_VERSION}"},
    }
    manifest["files"] = {path.split("/", 1)[1]: sha256_text(text)
                         for path, text in sorted(files.items())}
    files[f"{spec.name}/manifest.json"] = dumps(manifest)
    return dict(sorted(files.items()))


LOOP_FUNCTIONS = ("rk4", "sensors", "sensor_input", "controller", "initial")

# CasADi's C99 fmax/fmin helpers call the library (not inlined at -O2: a call per use, and every
# live floating-point register spilled around it).  The replacements return the same value for
# every input, NaNs and signed zeros included (a NaN argument yields the other, two NaNs the first,
# equal arguments such as fmax(+0, -0) the second, as glibc's x86-64 fmax/fmin, which are maxsd/
# minsd with a NaN fix-up); the one exception, a signalling NaN, no arithmetic produces.
# tests/codegen/test_truth_c.py compares them with the library on every pair of special values.
_CASADI_MINMAX = {
    name: ("/* Pre-c99 compatibility */\n"
           f"#if __STDC_VERSION__ < 199901L\n  return x{op}y ? x : y;\n"
           f"#else\n  return {name}(x, y);\n#endif\n",
           f"/* C99 {name}, inline (ehafdd: modelgen/truth.py) */\n"
           f"  return (x {op} y || y != y) ? x : y;\n")
    for name, op in (("fmax", ">"), ("fmin", "<"))}
_CASADI_AUX = re.compile(r"^casadi_real (casadi_\w+)\(", re.M)


def _inlinable(code: str, prefix: str) -> str:
    """CasADi's C of the truth functions, rewritten so the compiler can inline it into the loop.

    Under ``-fPIC`` a function with external linkage may be interposed at load time, so GCC calls
    it through the PLT and inlines none of it; CasADi's helpers (``casadi_sq``, ``casadi_fmax``,
    ...) and the entry points the loop calls become ``static`` (the loop's ``#include`` puts them in
    its translation unit; the library's interface is ``<name>_run`` and ``<name>_initial_state``,
    as the manifest says), and fmax/fmin are compared inline (``_CASADI_MINMAX``).  Every
    arithmetic operation and its order are CasADi's: the results do not change by one bit (no
    floating-point contraction in ISO C mode).
    """
    code = _CASADI_AUX.sub(r"static casadi_real \1(", code)
    for name, (old, new) in _CASADI_MINMAX.items():
        code = code.replace(old, new)
        if re.search(rf"[^_]{name}\(", code):
            raise GenerateError(f"{prefix}: CasADi's {name} helper is not the one this emitter "
                                f"knows (casadi {ca.__version__}); update _CASADI_MINMAX in "
                                "modelgen/truth.py")
    for key in LOOP_FUNCTIONS:
        code, n = re.subn(rf"^int {prefix}_{key}\(", f"static int {prefix}_{key}(", code,
                          flags=re.M)
        if n != 1:
            raise GenerateError(f"{prefix}: expected one definition of {prefix}_{key} in CasADi's "
                                f"C, found {n} (casadi {ca.__version__})")
    return code


def _quantisation_tables(spec: TruthSpec) -> dict[str, str]:
    """C initialisers: index in ``p`` of each channel's bits (-1: no range) and its range."""
    n_c = len(spec.constants)
    index = {e.name: n_c + i for i, e in enumerate(run_time_effects(spec))}
    idx, lo, hi = [], [], []
    for s in spec.sensors:
        idx.append(str(index[f"{s.target}_bits"]) if s.range is not None else "-1")
        lo.append(repr(float(s.range[0])) if s.range is not None else "0.0")
        hi.append(repr(float(s.range[1])) if s.range is not None else "0.0")
    return {"bits_idx": "{" + ", ".join(idx) + "}", "range_lo": "{" + ", ".join(lo) + "}",
            "range_hi": "{" + ", ".join(hi) + "}"}


def _input_channel(spec: TruthSpec) -> int:
    """The sensor that measures the actuator input (its expression reads the held input)."""
    xs = ca.SX.sym("xs", len(spec.states))
    u = ca.SX.sym("u")
    theta = ca.SX.sym("theta", len(spec.scheduled))
    p = ca.SX.sym("p", n_p(spec))
    readings = spec.sensors_fn(_symbols(spec, xs, u, theta, p))
    for i, s in enumerate(spec.sensors):
        if ca.depends_on(ca.SX(readings[s.column]), u):
            return i
    raise ModelSpecError(f"{spec.name}.sensors: no sensor measures the input {spec.input.name!r}")
