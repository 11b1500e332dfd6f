"""Run an experiment through the daemon's own loop: lock-step against the emulator, or in real
time on a live bus. Either way the loop's safety (limits, stale feedback, e-stop) applies,
every frame goes to a candump-style capture through python-can, and the source's samples come
back as the standard table.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from firmware_py.control import ControlLoop, FrameRecorder, JointLimits, RobotConfig, make_config
from firmware_py.data import Samples
from firmware_py.identification.source import ExperimentSource

Progress = Callable[[float, float], None]  # (seconds done, seconds planned)


@dataclass
class RunOutcome:
    samples: Samples
    aborted: str | None
    seconds: float  # experiment time covered
    planned: float
    capture: Path | None
    trips: list[str]
    loop_report: str = ""


def experiment_limits(
    source: ExperimentSource, *, velocity: float, current: float, slew_A_per_s: float = 1000.0
) -> JointLimits:
    """The loop's hard limits for an experiment: the range a little outside the source's own
    guard (so the source stops first), and velocity and current as given."""
    r = source.range
    return JointLimits(
        q_min=r.q_min - math.radians(1.0),
        q_max=r.q_max + math.radians(1.0),
        velocity=velocity,
        current=current,
        slew_A_per_s=slew_A_per_s,
    )


def _trips(loop: ControlLoop) -> list[str]:
    trip = loop.safety.latched
    return [f"{trip.reason.name}: {trip.detail}"] if trip else []


def stop_on_trip(loop: ControlLoop, source: ExperimentSource) -> bool:
    """An e-stop latched in the loop ends the experiment (it is not resumed after a clear)."""
    trip = loop.safety.latched
    if trip is not None:
        source.abort(f"e-stop latched ({trip.reason.name}: {trip.detail})")
        return True
    return False


def run_sim(
    scenario: object,
    source: ExperimentSource,
    config: RobotConfig,
    *,
    q_start_guess: float,
    record: Path | None = None,
    progress: Progress | None = None,
    seed: int = 0,
) -> RunOutcome:
    """Lock-step: the emulator and the loop alternate in simulated time."""
    from firmware_py.sim.lockstep import run_lockstep  # the emulator only when simulating

    planned = source.planned_seconds(q_start_guess)
    every = max(1, round(config.rate_hz / 10))

    def on_cycle(k: int, t: float, loop: ControlLoop, emu: object) -> bool:
        if progress is not None and k % every == 0:
            progress(source.elapsed, planned)
        return stop_on_trip(loop, source)

    run_lockstep(
        scenario,  # type: ignore[arg-type]
        source,
        nodes=config.nodes,
        rate_hz=config.rate_hz,
        seconds=planned * 1.5 + 10.0,
        config=config,
        record=record,
        on_cycle=on_cycle,
        seed=seed,
    )
    aborted = source.aborted or (None if source.finished(0.0) else "ran out of time")
    return RunOutcome(source.samples(), aborted, source.elapsed, planned, record, [])


def run_live(
    source: ExperimentSource,
    config: RobotConfig,
    *,
    q_start_guess: float,
    record: Path | None = None,
    progress: Progress | None = None,
    rt: bool = False,
) -> RunOutcome:
    """Real time on the configured bus; ramps the current down when the experiment ends.
    ``rt`` asks for SCHED_FIFO, mlockall and no GC in the loop, as ``firmware-py run --rt``."""
    from firmware_py.control.bus import open_bus
    from firmware_py.control.runner import Runner, RunOptions

    planned = source.planned_seconds(q_start_guess)
    bus = open_bus(config.interface, config.channel, config.bitrate)
    recorder = FrameRecorder(record, channel=config.channel) if record else None
    loop = ControlLoop(bus, config, source, recorder=recorder)
    runner = Runner(
        loop,
        RunOptions(rate_hz=config.rate_hz, duration_s=planned * 1.5 + 10.0, rt=rt),
        say=print,
    )
    state = {"k": 0, "ramping": False}

    def after_cycle() -> None:
        state["k"] += 1
        stop_on_trip(loop, source)
        if progress is not None and state["k"] % max(1, round(config.rate_hz / 10)) == 0:
            progress(source.elapsed, planned)
        if source.finished(0.0) and not state["ramping"]:
            state["ramping"] = True
            loop.ramp_down()

    runner.between_cycles.append(after_cycle)
    try:
        runner.run()
    finally:
        if recorder is not None:
            recorder.close()
        bus.shutdown()
    aborted = source.aborted or (None if source.finished(0.0) else "stopped before the end")
    return RunOutcome(
        source.samples(), aborted, source.elapsed, planned, record, _trips(loop), loop.report()
    )


def default_config(
    node: int,
    rate_hz: float,
    limits: JointLimits,
    interface: str = "virtual",
    channel: str = "",
    stale_cycles: int | None = None,
) -> RobotConfig:
    kw: dict[str, object] = {"rate_hz": rate_hz, "limits": limits, "interface": interface}
    if channel:
        kw["channel"] = channel
    if stale_cycles is not None:
        kw["stale_cycles"] = stale_cycles
    return make_config((node,), **kw)
