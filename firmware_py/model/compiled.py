"""Every joint's model in one straight-line function, generated from the terms (issue 11).

``JointModel.command`` walks term objects: a method call, a coefficient lookup in a numpy
array and a ``float()`` per term and joint. Here the terms' coefficients and hyper-parameters
become float literals in Python source written once at start-up, for all joints together, as
the codec compiles its decoders from the DBC. Each term kind has a *code template* (an
expression in ``q``, ``qd``, ``temp``, ``ig``); a term without one, or whose template does not
reproduce its own ``value`` on probe states, is called through its bound ``value`` method
instead (the generic path), so the compiled model can never disagree with the terms.

``NumpyModels`` is the other way to evaluate many joints: each term's vectorised
``regressors`` over the joints at once, dotted row by row with the stacked coefficients. The
benchmark (``firmware-py bench --only model``) measures both per joint count; below a few
dozen joints the straight-line code wins on CPython, so the controller uses it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from firmware_py.model.model import JointModel, Mode, friction_scale
from firmware_py.model.terms import Group, Term

Template = Callable[[Term, "_Ctx"], str | None]
# (q, qd, temp, w) per joint, flattened: [q1, qd1, t1, w1, q2, ...], w the controller's
# friction weight (anti-chatter shaping, 0..1); returns the current per joint
CompiledFn = Callable[[Sequence[float], float], list[float]]

PROBE_Q = (-2.9, -1.2, -0.3, 0.0, 0.4, 1.57, 2.6)
PROBE_QD = (-3.0, -0.5, -0.02, -0.004, -1e-9, 0.0, 1e-9, 0.003, 0.011, 0.3, 2.5)
PROBE_T = (-10.0, 25.0, 61.5)
PROBE_RTOL = 1e-12


def lit(x: float) -> str:
    """A float as a Python literal that reads back bit for bit."""
    x = float(x)
    if math.isnan(x):
        return "_nan"
    if math.isinf(x):
        return "_inf" if x > 0 else "(-_inf)"
    return repr(x)


@dataclass
class _Ctx:
    """Shared sub-expressions of one joint (sign(qd) once) and generated lines."""

    joint: int
    lines: list[str] = field(default_factory=list)
    subs: dict[str, str] = field(default_factory=dict)

    def sub(self, expr: str) -> str:
        name = self.subs.get(expr)
        if name is None:
            name = self.subs[expr] = f"s{self.joint}_{len(self.subs)}"
            self.lines.append(f"    {name} = {expr}")
        return name

    def sign(self) -> str:
        return self.sub("_copysign(1.0, qd) if qd else 0.0")


# --- code templates, one per term kind: the same arithmetic as the term's ``value`` ----------
def _c(t: Term, k: int) -> str:
    return lit(t.coefs[k])


def _offset(t: Term, x: _Ctx) -> str:
    return _c(t, 0)


def _gravity(t: Term, x: _Ctx) -> str:
    # a zero coefficient's product is ±0.0 and leaves the other one unchanged (the ``0.0 +``
    # that starts ``ig`` makes any zero +0.0): it is left out when the other is not zero
    a, b = float(t.coefs[0]), float(t.coefs[1])
    if a == 0.0 and b != 0.0:
        return f"({_c(t, 1)} * _sin(q))"
    if b == 0.0 and a != 0.0:
        return f"({_c(t, 0)} * _cos(q))"
    return f"({_c(t, 0)} * _cos(q) + {_c(t, 1)} * _sin(q))"


def _coulomb(t: Term, x: _Ctx) -> str:
    sg = x.sign()
    if getattr(t, "directional", False):
        if not (math.isfinite(t.coefs[0]) and math.isfinite(t.coefs[1])):  # inf·0 is NaN
            return f"({_c(t, 0)} * _max({sg}, 0.0) + {_c(t, 1)} * _min({sg}, 0.0))"
        # c+·max(s, 0) + c−·min(s, 0) for s in {−1, 0, 1} (never −0.0 or NaN: ``x.sign``) is
        # the one product a branch picks, up to a zero's sign that the group's ``0.0 +`` drops
        return f"({_c(t, 0)} * {sg} if {sg} > 0.0 else {_c(t, 1)} * {sg})"
    return f"({_c(t, 0)} * {sg})"


def _speed_poly(t: Term, x: _Ctx) -> str:
    powers: tuple[int, ...] = t.powers  # type: ignore[attr-defined]
    ax = x.sub(f"abs(qd) / {lit(t.v_scale)}")  # type: ignore[attr-defined]
    parts = []
    for k, p in enumerate(powers):
        parts.append(f"{_c(t, k)} * ({ax} ** {p} * {x.sign()})")
    return "(0.0 + " + " + ".join(parts) + ")"


def _viscous_nonlinear(t: Term, x: _Ctx) -> str:
    powers: tuple[int, ...] = t.powers  # type: ignore[attr-defined]
    knee, vs = lit(t.hyper["knee_rad_s"]), lit(t.v_scale)  # type: ignore[attr-defined]
    ax = x.sub(f"_max(abs(qd) - {knee}, 0.0) / {vs}")
    sg = x.sign()
    parts = [f"{_c(t, k)} * {ax} ** {p} * {sg}" for k, p in enumerate(powers)]
    return "(0 + " + " + ".join(parts) + ")"


def _viscous_sublinear(t: Term, x: _Ctx) -> str:
    return f"({_c(t, 0)} * abs(qd) ** {lit(t.hyper['power'])} * {x.sign()})"


def _stribeck(t: Term, x: _Ctx) -> str:
    h = t.hyper
    sg = x.sign()
    return f"({_c(t, 0)} * _exp(-(abs(qd / {lit(h['vs_rad_s'])}) ** {lit(h['alpha'])})) * {sg})"


def _load_friction(t: Term, x: _Ctx) -> str:
    return f"({_c(t, 0)} * abs(ig) * {x.sign()})"


def _coulomb_gravity_poly(t: Term, x: _Ctx) -> str:
    sg = x.sign()
    g = x.sub("abs(ig)")
    return f"(0.5 * ({_c(t, 0)} * {g} * {g} + {_c(t, 1)} * {g} + {_c(t, 2)}) * {sg})"


def _against_gravity(t: Term, x: _Ctx) -> str:
    sg = x.sign()
    if not t.position:  # type: ignore[attr-defined]
        return f"(0.0 if qd * ig <= 0 else {_c(t, 0)} * qd + {_c(t, 1)} * {sg})"
    return f"(0.0 if qd * ig <= 0 else {_c(t, 0)} * qd + {_c(t, 1)} * q + {_c(t, 2)} * {sg})"


def _cogging(t: Term, x: _Ctx) -> str:
    c = lit(t.hyper["cycles_per_rev"])
    parts = []
    for k in range(1, t.harmonics + 1):  # type: ignore[attr-defined]
        a = x.sub(f"{k} * {c} * q")
        parts.append(f"{_c(t, 2 * k - 2)} * _sin({a}) + {_c(t, 2 * k - 1)} * _cos({a})")
    return "(0.0 + " + " + ".join(f"({p})" for p in parts) + ")"


def _temperature(t: Term, x: _Ctx) -> str:
    dt = x.sub(f"temp - {lit(t.hyper['t0_C'])}")
    sg = x.sign()
    return f"({dt} * ({_c(t, 0)} * qd + {_c(t, 1)} * {sg}))"


def _table(t: Term, x: _Ctx) -> str | None:
    """Linear interpolation as a chain of comparisons (tables of up to 16 breakpoints)."""
    bp: tuple[float, ...] = t.breakpoints  # type: ignore[attr-defined]
    if len(bp) > 16:
        return None
    v = "q" if t.axis == "q" else "qd"  # type: ignore[attr-defined]
    segs = []
    for k in range(len(bp) - 1):
        # x - 0.0 is x bit for bit (also -0.0, NaN, ±inf); a zero coefficient's product is ±0.0,
        # which adding to the other leaves unchanged up to a zero's sign (dropped by ``0.0 +``)
        off = f"{v} - {lit(bp[k])}" if bp[k] != 0.0 else v
        w = f"(({off}) / {lit(bp[k + 1] - bp[k])})"
        lo, hi = float(t.coefs[k]), float(t.coefs[k + 1])
        seg = f"(1.0 - {w}) * {_c(t, k)} + {w} * {_c(t, k + 1)}"
        if lo == 0.0 and hi != 0.0:
            seg = f"{w} * {_c(t, k + 1)}"
        elif hi == 0.0 and lo != 0.0:
            seg = f"(1.0 - {w}) * {_c(t, k)}"
        segs.append(seg if k == len(bp) - 2 else f"{seg} if {v} < {lit(bp[k + 1])} else")
    return (
        f"({_c(t, 0)} if {v} <= {lit(bp[0])} else {_c(t, len(bp) - 1)} if {v} >= "
        f"{lit(bp[-1])} else " + " ".join(segs) + ")"
    )


def _backemf(t: Term, x: _Ctx) -> str:
    return f"({_c(t, 0)} * qd)"


TEMPLATES: dict[str, Template] = {
    "offset": _offset,
    "gravity": _gravity,
    "coulomb": _coulomb,
    "viscous": _speed_poly,
    "speed_poly": _speed_poly,
    "viscous_nonlinear": _viscous_nonlinear,
    "viscous_sublinear": _viscous_sublinear,
    "stribeck": _stribeck,
    "load_friction": _load_friction,
    "coulomb_gravity_poly": _coulomb_gravity_poly,
    "against_gravity": _against_gravity,
    "cogging": _cogging,
    "temperature": _temperature,
    "table": _table,
    "backemf": _backemf,
}

_NS_BASE: dict[str, object] = {
    "_cos": math.cos,
    "_sin": math.sin,
    "_tanh": math.tanh,
    "_exp": math.exp,
    "_copysign": math.copysign,
    "_max": max,
    "_min": min,
    "_nan": math.nan,
    "_inf": math.inf,
}


def template_for(term: Term) -> Template | None:
    """The term's own ``scalar_template`` if it has one, else the table above."""
    own = getattr(term, "scalar_template", None)
    if callable(own):
        return lambda t, x: own(x)
    return TEMPLATES.get(term.effect)


def _expr_fn(expr: str, pre: list[str]) -> Callable[[float, float, float, float], float]:
    src = "def f(q, qd, temp, ig):\n" + "\n".join(pre) + f"\n    return {expr}\n"
    ns = dict(_NS_BASE)
    exec(src, ns)  # noqa: S102 - generated from the term's coefficients above
    return ns["f"]  # type: ignore[return-value]


def _agrees(term: Term, fn: Callable[[float, float, float, float], float]) -> bool:
    """Does the template reproduce the term's ``value`` on the probe states?"""
    for q in PROBE_Q:
        for qd in PROBE_QD:
            for temp in PROBE_T:
                for ig in (-1.3, 0.0, 0.7):
                    want = term.value(q, qd, temp, ig)
                    try:
                        got = fn(q, qd, temp, ig)
                    except (ArithmeticError, ValueError):
                        return False
                    if not math.isclose(got, want, rel_tol=PROBE_RTOL, abs_tol=1e-15):
                        return False
    return True


def term_code(term: Term, ctx: _Ctx) -> tuple[str, bool]:
    """The expression for one term, and whether it is straight-line (False: a bound call)."""
    tpl = template_for(term)
    if tpl is None:
        return "", False
    probe = _Ctx(ctx.joint)
    try:  # a template written for an older form of the term may not even apply
        expr = tpl(term, probe)
        ok = expr is not None and _agrees(term, _expr_fn(expr, probe.lines))
    except (KeyError, AttributeError, TypeError, ValueError, IndexError, SyntaxError):
        ok = False
    if not ok:
        return "", False
    expr = tpl(term, ctx)  # again, into the joint's shared sub-expressions
    return (expr, True) if expr is not None else ("", False)


@dataclass
class CompiledModels:
    """The generated function for joints ``nodes`` (in this order) and what it is made of."""

    nodes: tuple[int, ...]
    fn: CompiledFn
    source: str
    generic_terms: list[str]  # "node:effect" of terms called through their bound method

    def __call__(self, x: Sequence[float], scale: float) -> list[float]:
        return self.fn(x, scale)

    def command(
        self,
        q: Sequence[float],
        qd: Sequence[float],
        temp: Sequence[float],
        mode: Mode,
        xi: float,
        shaping: Sequence[float] | None = None,
    ) -> list[float]:
        """Currents for every joint (like ``JointModel.command`` per joint)."""
        if mode is Mode.OFF:
            return [0.0] * len(self.nodes)
        w = shaping if shaping is not None else [1.0] * len(self.nodes)
        x = [v for k in range(len(self.nodes)) for v in (q[k], qd[k], temp[k], w[k])]
        return self.fn(x, friction_scale(mode, xi))


@dataclass(frozen=True)
class Inputs:
    """Where a generated model function reads its inputs, when not from ``x``: its
    parameters (``scale`` among them), lines before the first joint (they may return early),
    and per joint k the lines that set ``q``, ``qd``, ``temp`` and ``w{k}`` (the friction
    weight), with the names those lines use. The controller reads its feedback table so."""

    args: str
    prologue: tuple[str, ...]
    joint_lines: Callable[[int], list[str]]
    names: Mapping[str, object]
    as_dict: bool = False  # return {node: current}, not a list in the joints' order


def compile_models(
    models: Mapping[int, JointModel], inputs: Inputs | None = None
) -> CompiledModels:
    """One function ``f(x, scale)`` for all joints: x = [q, qd, temp, w] per joint in
    ``models``' order (w: the friction weight of the controller's shaping), ``scale`` = ξ of
    the mode (0 in gravity mode: no friction or back-EMF terms). The arithmetic follows
    ``JointModel.command`` term by term, in the same order. With ``inputs`` the function
    reads its inputs as those say (the same arithmetic after the reads)."""
    nodes = tuple(models)
    ns = dict(_NS_BASE)
    if inputs is not None:
        ns.update(inputs.names)
    body: list[str] = list(inputs.prologue) if inputs is not None else []
    outs: list[str] = []
    generic: list[str] = []
    for k, node in enumerate(nodes):
        model = models[node]
        ctx = _Ctx(k)
        if inputs is None:
            ctx.lines.append(f"    q = x[{4 * k}]")
            ctx.lines.append(f"    qd = x[{4 * k + 1}]")
            ctx.lines.append(f"    temp = x[{4 * k + 2}]")
            weight = f"x[{4 * k + 3}]"
        else:
            ctx.lines += inputs.joint_lines(k)
            weight = f"w{k}"
        groups: dict[Group, list[str]] = {g: [] for g in Group}
        # gravity first (every other term may read ig), then the rest in the model's order
        order = sorted(
            (i for i, t in enumerate(model.terms) if t.group is not Group.INERTIA),
            key=lambda i: model.terms[i].group is not Group.GRAVITY,
        )
        ig_at = None
        for i in order:
            t = model.terms[i]
            if ig_at is None and t.group is not Group.GRAVITY:
                ig_at = len(ctx.lines)
            expr, straight = term_code(t, ctx)
            if not straight:
                name = f"_v{k}_{i}"
                ns[name] = t.value
                expr = f"{name}(q, qd, temp, {'0.0' if t.group is Group.GRAVITY else 'ig'})"
                generic.append(f"{node}:{t.effect}")
            groups[t.group].append(expr)
        grav = groups[Group.GRAVITY]
        lines = ctx.lines
        ig_at = len(lines) if ig_at is None else ig_at
        body += lines[:ig_at]
        body.append("    ig = " + " + ".join(["0.0", *grav]))
        body += lines[ig_at:]
        static = " + ".join(["ig", *groups[Group.STATIC]])
        body.append(f"    o{k} = {static}")
        fric, elec = groups[Group.FRICTION], groups[Group.ELECTRICAL]
        if fric or elec:
            # as JointModel.command: ξ·w scales friction, and w = 0 (at rest) drops back-EMF too
            body.append(f"    w = scale * {weight}")
            body.append("    if w:")
            if fric:
                body.append(f"        o{k} = o{k} + w * ({' + '.join(['0.0', *fric])})")
            for e in elec:
                body.append(f"        o{k} = o{k} + {e}")
        outs.append(f"o{k}")
    args = "x, scale" if inputs is None else inputs.args
    if inputs is not None and inputs.as_dict:
        result = "{" + ", ".join(f"{n}: {o}" for n, o in zip(nodes, outs, strict=True)) + "}"
    else:
        result = f"[{', '.join(outs)}]"
    src = f"def commands({args}):\n" + "\n".join(body) + f"\n    return {result}\n"
    exec(src, ns)  # noqa: S102 - generated from the models' terms above
    return CompiledModels(nodes, ns["commands"], src, generic)  # type: ignore[arg-type]


class NumpyModels:
    """All joints through numpy: per term position, the term's vectorised regressors over the
    joints (one row each) times that joint's coefficients. Needs joints whose term lists have
    the same kinds and hyper-parameters (coefficients may differ), e.g. the six copies of a
    shoulder; raises ValueError otherwise."""

    def __init__(self, models: Mapping[int, JointModel]) -> None:
        self.nodes = tuple(models)
        ms = [models[n] for n in self.nodes]
        first = ms[0]
        for m in ms[1:]:
            if [(type(t), t.options(), t.hyper) for t in m.terms] != [
                (type(t), t.options(), t.hyper) for t in first.terms
            ]:
                raise ValueError("numpy evaluation needs the same terms on every joint")
        self._terms = [t for t in first.terms if t.group is not Group.INERTIA]
        idx = [i for i, t in enumerate(first.terms) if t.group is not Group.INERTIA]
        self._coefs = [np.array([m.terms[i].coefs for m in ms]) for i in idx]
        self._grav = [k for k, t in enumerate(self._terms) if t.group is Group.GRAVITY]

    def command(
        self, q: np.ndarray, qd: np.ndarray, temp: np.ndarray, mode: Mode, xi: float
    ) -> np.ndarray:
        n = len(self.nodes)
        if mode is Mode.OFF:
            return np.zeros(n)
        scale = friction_scale(mode, xi)
        s: dict[str, np.ndarray] = {"q": q, "qd": qd, "temp": temp}
        ig = np.zeros(n)
        for k in self._grav:
            ig = ig + np.einsum("ij,ij->i", self._terms[k].regressors(s), self._coefs[k])
        s["ig"] = ig
        out = ig.copy()
        fric = np.zeros(n)
        for k, t in enumerate(self._terms):
            if t.group is Group.GRAVITY:
                continue
            if t.group is not Group.STATIC and not scale:
                continue
            v = np.einsum("ij,ij->i", t.regressors(s), self._coefs[k])
            if t.group is Group.FRICTION:
                fric += v
            else:
                out += v
        return out + scale * fric
