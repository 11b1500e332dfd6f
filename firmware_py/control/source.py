"""Where the loop's currents come from. The loop owns timing and safety; a command source only
maps feedback to a current per joint, so the compensation controller and the identification
experiments (PI loops, constant-torque steps) plug into the same daemon."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Protocol, runtime_checkable

from firmware_py.control.feedback import NEVER, JointFeedback
from firmware_py.control.shaping import FrictionShaping, ShapingState
from firmware_py.model import JointModel, Mode, friction_scale
from firmware_py.model.compiled import Inputs, compile_models

_OFF = Mode.OFF


@runtime_checkable
class CommandSource(Protocol):
    """``commands`` returns the motor current [A] per node for time ``t`` [s] (the loop's
    clock: simulated time in lock-step, monotonic time in real time). Nodes left out get 0.
    ``finished`` tells the runner an experiment is over."""

    def commands(self, t: float, fb: Mapping[int, JointFeedback]) -> dict[int, float]: ...

    def finished(self, t: float) -> bool: ...


class CompensationController:
    """I_cmd = I_g(q) + ξ·w(q̇)·I_f(q, q̇, T) + I_bemf(q̇) per joint (seed 000 eq. 21, seed 001
    eq. 16). The model is the physical law (sign(q̇)); w(q̇) is the anti-chatter shaping of the
    robot config (``firmware_py.control.shaping``), applied here and nowhere else."""

    def __init__(
        self,
        models: Mapping[int, JointModel],
        mode: Mode | str = Mode.GRAVITY,
        xi: float = 0.5,
        *,
        shaping: FrictionShaping | None = None,
        rate_hz: float = 1000.0,
    ) -> None:
        self.models = dict(models)
        self.shaping = shaping or FrictionShaping()
        self.shaping.validate()
        self._shape = {n: ShapingState(self.shaping, rate_hz) for n in self.models}
        self.refresh()
        self.mode = Mode.OFF
        self.xi = 1.0
        self._scale_for: tuple[Mode, float, float] = (Mode.OFF, 1.0, 0.0)
        self.set_mode(mode, xi)

    def set_mode(self, mode: Mode | str, xi: float | None = None) -> None:
        """Switch mode at run time; raises ValueError for an lfzg ξ outside (0, 1)."""
        mode = Mode(mode)
        xi = self.xi if xi is None else float(xi)
        friction_scale(mode, xi)  # validates ξ for lfzg
        self.mode, self.xi = mode, xi

    def refresh(self) -> None:
        """Compile every joint's model into one function (issue 11); call it again after
        changing a model's terms or coefficients in place."""
        self._compiled = compile_models(self.models)
        self._nodes = self._compiled.nodes
        self._shapers = [self._shape[n] for n in self._nodes]
        # per joint: (node, shaper, its tanh width when the shaping is only w = tanh(|q̇|/width)
        # (no filter, no deadband: computed inline, the same expression), else None)
        self._plan = [
            (n, sh, sh.width if sh.alpha == 1.0 and sh.deadband <= 0.0 and sh.width > 0.0 else None)
            for n, sh in zip(self._nodes, self._shapers, strict=True)
        ]
        self._x = [0.0] * (4 * len(self._nodes))
        # every joint seen: one function reads the table and evaluates the models; it
        # returns None, with no filter advanced, when a joint has not been seen
        self._fused = compile_models(self.models, _gather_inputs(self._plan)).fn

    def _friction_scale(self) -> float:
        """ξ of the mode, recomputed only when ``mode`` or ``xi`` changed (it runs every cycle)."""
        mode, xi, scale = self._scale_for
        if mode is not self.mode or xi != self.xi:
            scale = friction_scale(self.mode, self.xi)
            self._scale_for = (self.mode, self.xi, scale)
        return scale

    def commands(self, t: float, fb: Mapping[int, JointFeedback]) -> dict[int, float]:
        if self.mode is _OFF:
            return dict.fromkeys(self._nodes, 0.0)
        out: dict[int, float] | None = self._fused(fb, self._friction_scale())  # type: ignore[arg-type,assignment]
        if out is not None:
            return out
        x = self._x
        unseen = None
        k = 0
        get, isfinite, tanh = fb.get, math.isfinite, math.tanh
        for node, shaper, width in self._plan:
            j = get(node)
            if j is None or j.encoder_cycle == NEVER or j.current_cycle == NEVER:  # not seen
                unseen = [*(unseen or ()), node]
                x[k], x[k + 1], x[k + 2], x[k + 3] = 0.0, 0.0, 25.0, 0.0
            else:
                temp = j.temp
                x[k] = j.q
                if width is not None:
                    qd = x[k + 1] = j.qd
                    x[k + 3] = tanh(abs(qd) / width)  # ShapingState.apply without filter
                else:
                    x[k + 1], x[k + 3] = shaper.apply(j.qd)
                x[k + 2] = temp if isfinite(temp) else 25.0
            k += 4
        cur = self._compiled.fn(x, self._friction_scale())
        out = dict(zip(self._nodes, cur, strict=True))
        if unseen:
            for node in unseen:
                out[node] = 0.0
        return out

    def finished(self, t: float) -> bool:
        return False


def _gather_inputs(plan: list[tuple[int, ShapingState, float | None]]) -> Inputs:
    """The model's inputs (q, shaped q̇, T, friction weight per joint) read straight from
    the feedback table, as the general loop in ``commands`` reads them: all joints checked
    seen first (else None: nothing read, no filter advanced), then joint by joint."""
    prologue = ["    get = fb.get"]
    ns: dict[str, object] = {"NEVER": NEVER, "isfinite": math.isfinite, "tanh": math.tanh}
    for k, (node, shaper, width) in enumerate(plan):
        prologue += [
            f"    j{k} = get({node})",
            f"    if j{k} is None or j{k}.encoder_cycle == NEVER or j{k}.current_cycle == NEVER:",
            "        return None",
        ]
        if width is not None:
            ns[f"W{k}"] = width
        else:
            ns[f"S{k}"] = shaper

    def joint_lines(k: int) -> list[str]:
        width = plan[k][2]
        lines = [f"    q = j{k}.q"]
        if width is not None:  # ShapingState.apply without filter or deadband, inline
            lines += [f"    qd = j{k}.qd", f"    w{k} = tanh(abs(qd) / W{k})"]
        else:
            lines.append(f"    qd, w{k} = S{k}.apply(j{k}.qd)")
        lines += [f"    t = j{k}.temp", "    temp = t if isfinite(t) else 25.0"]
        return lines

    return Inputs("fb, scale", tuple(prologue), joint_lines, ns, as_dict=True)
