"""The fused EKF steps as C, emitted from the CasADi expression graph of each step.

CasADi's own code generator writes every step as a function of argument and result pointer
arrays, every intermediate a reused work variable, and recomputes at every sample whatever depends
only on the constants and the tuning (``p, q, r, lo, hi``: divisions by masses, volumes,
scales).  This module walks the same SX algorithm (``Function.instruction_*``) and writes, per
estimator and measurement subset:

``<m>_<e>_coef_m<mask>(p, q, r, lo, hi, c)``
    every loop-invariant value the step needs (an instruction whose operands are all constants or
    ``p, q, r, lo, hi``), computed at the first use of the mask into ``c``, a cache in the
    carried state that the bank keeps while those inputs stay the same;
``<m>_<e>_step_m<mask>(st, y, c, nu_row, nis)``
    the rest, as single-assignment ``const`` locals read straight from the estimator's carried
    state ``st`` (z, P, w, the previous input), the divergence test (a non-finite state or a
    non-positive variance: the step returns 1 and leaves ``st`` untouched) and the results written
    in place.

The operations and their operands are CasADi's; the rewrites (:class:`_Rewriter`) reassociate
products with constants, so the results agree with CasADi's evaluation of the same function to
rounding (``tests/codegen/test_stepgen.py``).  CasADi's own C of the steps is still generated
beside the bank (``<m>_casadi.c``, for ``casadi.external``).  Deterministic: the text depends only
on the algorithm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca

from ..errors import ModelSpecError

# argument order of derive.symbolic.ekf_step_function
ARG_Z, ARG_P, ARG_W, ARG_U, ARG_Y = 0, 1, 2, 3, 4
INVARIANT_ARGS = {5: "p", 6: "q", 7: "r", 8: "lo", 9: "hi"}
OUT_Z, OUT_P, OUT_W, OUT_NU, OUT_S, OUT_NIS = range(6)
# where the step reads its varying arguments: the estimator's carried state, or the sample
STATE_ARGS = {ARG_Z: "st[OFF_Z + {}]", ARG_P: "st[OFF_P + {}]", ARG_W: "st[OFF_W + {}]",
              ARG_U: "st[OFF_U_PREV + {}]", ARG_Y: "y[{}]"}

_OPS = {getattr(ca, name): name[3:] for name in dir(ca) if name.startswith("OP_")}
OP_TIE = "TIE"           # ours: a / (a + b) of two comparisons
_OPS[OP_TIE] = "TIE"
_COMPARISONS = {ca.OP_LT, ca.OP_LE, ca.OP_EQ, ca.OP_NE}
_UNARY_CALL = {"EXP": "exp", "LOG": "log", "SQRT": "sqrt", "SIN": "sin", "COS": "cos",
               "TAN": "tan", "ASIN": "asin", "ACOS": "acos", "ATAN": "atan", "SINH": "sinh",
               "COSH": "cosh", "TANH": "tanh", "ASINH": "asinh", "ACOSH": "acosh",
               "ATANH": "atanh", "FLOOR": "floor", "CEIL": "ceil", "FABS": "fabs", "ERF": "erf",
               "LOG1P": "log1p", "EXPM1": "expm1"}
_BINARY_CALL = {"POW": "pow", "CONSTPOW": "pow", "FMIN": "fmin", "FMAX": "fmax",
                "ATAN2": "atan2", "FMOD": "fmod", "HYPOT": "hypot", "COPYSIGN": "copysign"}
_BINARY_INFIX = {"ADD": "+", "SUB": "-", "MUL": "*", "DIV": "/"}
_COMPARE = {"LT": "<", "LE": "<=", "EQ": "==", "NE": "!=", "AND": "&&", "OR": "||"}


def literal(v: float) -> str:
    """A C double literal that reads back as exactly ``v`` (shortest round trip)."""
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INFINITY" if v > 0 else "(-INFINITY)"
    text = repr(float(v))
    if "e" not in text and "." not in text:
        text += ".0"
    if "e" in text and "." not in text.split("e")[0]:
        mant, ex = text.split("e")
        text = f"{mant}.0e{ex}"
    return f"({text})" if text.startswith("-") else text


def _is_number(text: str) -> bool:
    try:
        return not math.isnan(float(text.strip("()")))
    except ValueError:
        return False


def c_operation(op: int, a: list[str]) -> str:
    """The C expression of one SX operation on operand texts ``a`` (CasADi's semantics)."""
    name = _OPS.get(op, str(op))
    if name == "ASSIGN":
        return a[0]
    if name in _BINARY_INFIX:
        return f"{a[0]} {_BINARY_INFIX[name]} {a[1]}"
    if name == "NEG":
        return f"-{a[0]}"
    if name in _UNARY_CALL:
        return f"{_UNARY_CALL[name]}({a[0]})"
    if name in ("FMIN", "FMAX") and _is_number(a[1]):
        # C99 fmin/fmax against a number: a NaN first operand yields the number, as the
        # comparison does (one minsd/maxsd instead of the NaN-tests of the general form)
        return f"({a[0]} {'<' if name == 'FMIN' else '>'} {a[1]}) ? {a[0]} : {a[1]}"
    if name in _BINARY_CALL:
        return f"{_BINARY_CALL[name]}({a[0]}, {a[1]})"
    if name == "SQ":
        return f"{a[0]} * {a[0]}"
    if name == "TWICE":
        return f"2.0 * {a[0]}"
    if name == "INV":
        return f"1.0 / {a[0]}"
    if name == "SIGN":
        return f"ehafdd_sign({a[0]})"
    if name in _COMPARE:
        return f"({a[0]} {_COMPARE[name]} {a[1]}) ? 1.0 : 0.0"
    if name == "NOT":
        return f"(!{a[0]}) ? 1.0 : 0.0"
    if name == "TIE":
        # a / (a + b) of two comparisons (CasADi's derivative of fmin/fmax): no division
        return f"({a[0]} != 0.0) ? (({a[1]} != 0.0) ? 0.5 : 1.0) : (({a[1]} != 0.0) ? 0.0 : NAN)"
    if name == "IF_ELSE_ZERO":
        return f"({a[0]}) ? {a[1]} : 0.0"
    raise ModelSpecError(f"the fused-step emitter has no C form for the CasADi operation "
                         f"OP_{name}: write the model with the elementary operations "
                         f"(+ - * /, sqrt, exp, log, pow, trigonometric, fmin, fmax, sign, fabs)")


@dataclass
class Node:
    """One node of a fused step's expression graph: a CasADi operation on operand nodes.

    ``op`` is the CasADi operation code, ``args`` the operand node ids, ``const`` the value of
    a constant, ``arg_ref`` the (argument index, nonzero) of an input; ``invariant`` marks a
    node that does not change from sample to sample (hoisted into the coefficients), ``pos``
    its emission order.
    """

    op: int
    args: tuple = ()           # operand node ids
    const: float = 0.0
    arg_ref: tuple = ()        # (argument index, nonzero) of an input
    invariant: bool = False
    pos: float = 0.0           # emission order (the instruction's, or just after an operand)


@dataclass
class StepCode:
    """The two C functions of one step and what they need."""
    coef: str                   # the coefficient function (empty body if none)
    step: str                   # the in-place step
    n_coef: int
    counts: dict = field(default_factory=dict)   # instructions per sample and per call


def _graph(f: ca.Function) -> tuple[list[Node], list[tuple[int, int, int]]]:
    """SSA form of ``f``'s algorithm: nodes, and outputs as (output, nonzero, node)."""
    nodes: list[Node] = []
    slot: dict[int, int] = {}
    outputs = []
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        o, i = f.instruction_output(k), f.instruction_input(k)
        if op == ca.OP_OUTPUT:
            outputs.append((o[0], o[1], slot[i[0]]))
            continue
        if op == ca.OP_INPUT:
            node = Node(op, arg_ref=(i[0], i[1]), invariant=i[0] in INVARIANT_ARGS)
        elif op == ca.OP_CONST:
            node = Node(op, const=float(f.instruction_constant(k)), invariant=True)
        else:
            args = tuple(slot[s] for s in i)
            node = Node(op, args=args, invariant=all(nodes[a].invariant for a in args))
        node.pos = float(len(nodes))
        slot[o[0]] = len(nodes)
        nodes.append(node)
    return nodes, outputs


class _Rewriter:
    """Rewrites of the SSA graph that save the costly operations (divisions) per sample.

    * a comparison tie ``a / (a + b)`` (CasADi's derivative of fmin/fmax) becomes a selection;
    * a varying value times or divided by an invariant one becomes one product with an
      invariant coefficient, and chains of such scalings fold into one (``(k x) / p`` ->
      ``x * (k / p)``, the coefficient formed once per call): divisions by constants leave the
      sample loop;
    * a varying divisor of several divisions is inverted once.
    The rounding differs from CasADi's code in the last bits, not the arithmetic.
    """

    def __init__(self, nodes: list[Node]):
        self.nodes = nodes
        self.cache: dict = {}

    def _new(self, node: Node) -> int:
        self.nodes.append(node)
        return len(self.nodes) - 1

    def const(self, v: float) -> int:
        key = ("const", v)
        if key not in self.cache:
            self.cache[key] = self._new(Node(ca.OP_CONST, const=v, invariant=True))
        return self.cache[key]

    def mul(self, a: int, b: int) -> int:
        na, nb = self.nodes[a], self.nodes[b]
        if na.op == ca.OP_CONST and nb.op == ca.OP_CONST:
            return self.const(na.const * nb.const)
        if na.op == ca.OP_CONST and na.const == 1.0:
            return b
        if nb.op == ca.OP_CONST and nb.const == 1.0:
            return a
        key = ("mul", min(a, b), max(a, b))
        if key not in self.cache:
            self.cache[key] = self._new(Node(ca.OP_MUL, args=(min(a, b), max(a, b)),
                                             invariant=True))
        return self.cache[key]

    def recip(self, b: int) -> int | None:
        nb = self.nodes[b]
        if nb.op == ca.OP_CONST:
            return None if nb.const == 0.0 else self.const(1.0 / nb.const)
        key = ("inv", b)
        if key not in self.cache:
            self.cache[key] = self._new(Node(ca.OP_INV, args=(b,), invariant=True))
        return self.cache[key]

    def run(self) -> None:
        nodes = self.nodes
        n0 = len(nodes)
        inv = lambda k: nodes[k].invariant          # noqa: E731
        for n in range(n0):
            node = nodes[n]
            if node.op == ca.OP_DIV and not node.invariant:
                a, s = node.args
                ns = nodes[s]
                if (ns.op == ca.OP_ADD and a in ns.args and all(
                        nodes[x].op in _COMPARISONS for x in ns.args)):
                    b = ns.args[1] if ns.args[0] == a else ns.args[0]
                    nodes[n] = Node(OP_TIE, args=(a, b), pos=node.pos)
        scale: dict[int, tuple[int, int]] = {}
        for n in range(n0):
            node = nodes[n]
            if node.invariant or len(node.args) != 2:
                continue
            a, b = node.args
            if node.op == ca.OP_MUL and inv(a) != inv(b):
                s, v = (a, b) if inv(a) else (b, a)
            elif node.op == ca.OP_DIV and not inv(a) and inv(b):
                s, v = self.recip(b), a
                if s is None:
                    continue
            else:
                continue
            if v in scale:
                s2, v = scale[v]
                s = self.mul(s, s2)
            nodes[n] = Node(ca.OP_MUL, args=(s, v), pos=node.pos)
            scale[n] = (s, v)
        divisors: dict[int, list[int]] = {}
        for n in range(n0):
            node = nodes[n]
            if node.op == ca.OP_DIV and not inv(node.args[1]):
                divisors.setdefault(node.args[1], []).append(n)
        for b, users in sorted(divisors.items()):
            if len(users) < 2:
                continue
            r = self._new(Node(ca.OP_INV, args=(b,), pos=nodes[b].pos + 0.5))
            for n in users:
                a = nodes[n].args[0]
                nodes[n] = Node(ca.OP_MUL, args=(a, r),
                                pos=nodes[n].pos)


def _closure(nodes: list[Node], roots) -> set[int]:
    live, stack = set(), list(roots)
    while stack:
        n = stack.pop()
        if n in live:
            continue
        live.add(n)
        stack.extend(nodes[n].args)
    return live


def emit_step(f: ca.Function, prefix: str, members: list[int], idx: list[int], n_x: int,
              n_w: int) -> StepCode:
    """C of one fused step ``f`` (``derive.symbolic.ekf_step_function``) named ``prefix``.

    ``members``: the positions (in the estimator's measurement list) present in this mask;
    ``idx``: the estimator's measurements as indices of the model's measurements.
    """
    nodes, outputs = _graph(f)
    _Rewriter(nodes).run()
    wanted = [(o, nz, n) for o, nz, n in outputs
              if o in (OUT_Z, OUT_P, OUT_W) or (o == OUT_NU and nz in members)
              or (o == OUT_NIS and members)]
    live = _closure(nodes, [n for _, _, n in wanted])
    # the invariant values the varying part reads (constants are written as literals)
    coef: dict[int, int] = {}

    def need(n: int) -> None:
        if nodes[n].invariant and nodes[n].op != ca.OP_CONST and n not in coef:
            coef[n] = len(coef)

    for n in sorted(live):
        if not nodes[n].invariant:
            for a in nodes[n].args:
                need(a)
    for _, _, n in wanted:
        need(n)

    def operand(n: int, inside_coef: bool) -> str:
        node = nodes[n]
        if node.op == ca.OP_CONST:
            return literal(node.const)
        if node.invariant and not inside_coef:
            return f"c[{coef[n]}]"
        return f"v{n}"

    def statement(n: int, inside_coef: bool) -> str:
        node = nodes[n]
        if node.op == ca.OP_INPUT:
            a, nz = node.arg_ref
            rhs = (f"{INVARIANT_ARGS[a]}[{nz}]" if a in INVARIANT_ARGS
                   else STATE_ARGS[a].format(nz))
        else:
            rhs = c_operation(node.op, [operand(x, inside_coef) for x in node.args])
        return f"  const double v{n} = {rhs};"

    # coefficient function: the invariant closure of the coefficients
    clive = _closure(nodes, list(coef))
    cbody = [statement(n, True) for n in sorted(clive)
             if nodes[n].op != ca.OP_CONST]
    cbody += [f"  c[{j}] = v{n};" for n, j in sorted(coef.items(), key=lambda t: t[1])]
    coef_fn = [f"static void {prefix.replace('_step_', '_coef_')}(const double *p, const double *q,"
               " const double *r, const double *lo, const double *hi, double *c) {",
               "  (void)p; (void)q; (void)r; (void)lo; (void)hi; (void)c;", *cbody, "}"]

    body = [statement(n, False) for n in sorted(live, key=lambda k: nodes[k].pos)
            if not nodes[n].invariant]
    res = {(o, nz): operand(n, False) for o, nz, n in wanted}
    z_new = [res[(OUT_Z, i)] for i in range(n_x)]
    diag = [res[(OUT_P, i * n_x + i)] for i in range(n_x)]
    # x - x is 0 for a finite x and NaN otherwise: one comparison for the whole state
    finite = " + ".join(f"({t} - {t})" for t in z_new) + " == 0.0"
    positive = " && ".join(f"{t} > 0.0" for t in diag)
    lines = [f"static inline int {prefix}(double *st, const double *y, const double *c,"
             " double *nu_row, double *nis) {",
             "  (void)y; (void)c; (void)nu_row; (void)nis;", *body,
             "  /* a non-finite entry anywhere reaches z or the diagonal of P within a step or two */",
             f"  if (!({finite}) || !({positive})) return 1;"]
    lines += [f"  st[OFF_Z + {i}] = {t};" for i, t in enumerate(z_new)]
    lines += [f"  st[OFF_P + {k}] = {res[(OUT_P, k)]};" for k in range(n_x * n_x)]
    lines += [f"  st[OFF_W + {k}] = {res[(OUT_W, k)]};" for k in range(n_w)]
    for j in members:
        lines.append(f"  nu_row[{idx[j]}] = {res[(OUT_NU, j)]};")
    lines.append(f"  *nis = {res[(OUT_NIS, 0)] if members else '0.0'};")
    lines += ["  return 0;", "}"]
    counts = {"per_sample": len(body), "per_call": len(cbody) - len(coef),
              "coefficients": len(coef)}
    return StepCode("\n".join(coef_fn), "\n".join(lines), len(coef), counts)
