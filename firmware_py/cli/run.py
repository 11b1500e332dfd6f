"""The compensation daemon: a fixed-rate loop on any python-can bus.

Every cycle it drains the encoder and current feedback, checks freshness and limits, computes
I = I_g(q) + xi*I_f(q, qd, T) + I_bemf(qd) per joint and sends one setpoint per joint. Stale
feedback (over stale_cycles), a velocity runaway or a drive fault trips a latched e-stop that
is broadcast at once; only `firmware-py estop --clear` opens it. SIGTERM or Ctrl-C ramps the
current down and disables the drives; SIGUSR1 prints the timing report. `firmware-py mode`
switches the mode while it runs.

Defaults come from the config (--config, default: the shipped teo_shoulder config); options
given here override it; the bus is the flags', then a --config's, then python-can's own
configuration (CAN_INTERFACE, CAN_CHANNEL, CAN_BITRATE, ~/.canrc), then the shipped config's;
every limit the config leaves to its default is printed. Start-up refuses a model whose command
leaves the current limit anywhere in the configured position range and velocity limit, prints
the bus load the configuration implies and refuses one over 100% of a configured bitrate. No
current flows until every joint has answered; a joint silent for startup_timeout_s (1 s) is a
fault. A bus fault (interface down, bus-off, error-passive, a full send buffer, or a receive
overload: each cycle drains at most what the configured bitrate can carry in a cycle × 1.5,
and a drain at that budget for stale_cycles + 1 cycles in a row is a fault) latches like an
e-stop: one line on stderr, and the daemon keeps sending disable and e-stop frames until the
bus is back and the operator clears (`firmware-py estop --clear`, through this daemon's control
socket; clear frames on the bus never release it).

Exit status: 0 ran and ramped down (SIGTERM, Ctrl-C, --duration); 1 the bus could not be
opened or the recording failed; 2 bad arguments, config, model or control-socket directory;
4 ended with the e-stop latched (a trip, an e-stop heard and not cleared, no joint answering):
a supervisor restarting the daemon should treat 4 as "an operator must look"; 5 ended on a
bus fault (a receive overload too). The control socket is removed on every exit but SIGKILL
(the next daemon replaces a dead one's).

Examples:
  firmware-py run                                   # virtual bus, shipped config and model
  CAN_INTERFACE=socketcan CAN_CHANNEL=can0 firmware-py run   # python-can's configuration
                                                # (also ~/.canrc [default]) names the bus
  firmware-py run --interface socketcan --channel can0 --config robot.toml --model model.toml
  firmware-py run --mode lfzg --xi 0.5 --rt --record session.log --duration 60
  firmware-py run --config jitri5 --mode zfzg   # a whole arm: g(q) from its URDF, payload,
                                                # collision stop; `firmware-py payload 1.937`
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from firmware_py.cli.conventions import (
    DEFAULT_INTERFACE,
    channel_help,
    interface_help,
    python_can_config,
    quantity,
)
from firmware_py.control import (
    CompensationController,
    ConfigError,
    ControlLoop,
    FrameRecorder,
    RobotConfig,
    load_config,
)
from firmware_py.control.arm import ArmController
from firmware_py.control.bus import BusOpenError, open_buses
from firmware_py.control.ctlsock import ControlSocket, socket_path
from firmware_py.control.runner import Runner, RunOptions
from firmware_py.control.validate import check_models
from firmware_py.model import JointModel, Mode, ModelFile, ModelFileError
from firmware_py.model.arm import make_dynamics
from firmware_py.model.urdf import URDFError
from firmware_py.protocol import BusOverloadError, EStopReason

DEFAULT_CONFIG = "teo_shoulder"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        help="robot config TOML; its bus comes before python-can's (default: the shipped "
        f"{DEFAULT_CONFIG}, whose bus python-can's configuration replaces)",
    )
    p.add_argument(
        "-i",
        "--interface",
        help=interface_help(DEFAULT_INTERFACE).replace(" (", " (--config's, then ", 1),
    )
    p.add_argument(
        "-c", "--channel", help=channel_help("firmware_py").replace(" (", " (--config's, then ", 1)
    )
    p.add_argument(
        "-b",
        "--bitrate",
        type=int,
        help="bus bitrate for the load check (--config's, then CAN_BITRATE or ~/.canrc)",
    )
    p.add_argument("--model", type=Path, help="model file from `firmware-py fit` (config)")
    p.add_argument(
        "--rate", type=quantity("frequency"), dest="rate_hz", help="loop rate [Hz] (config: 1000)"
    )
    p.add_argument("--mode", choices=[m.value for m in Mode], help="start mode (config)")
    p.add_argument("--xi", type=float, help="friction share in lfzg, 0 < xi < 1 (config)")
    p.add_argument("--rt", action="store_true", help="SCHED_FIFO, mlockall, no GC in the loop")
    p.add_argument("--spin", action="store_true", help="wake 100 µs early and spin (a core)")
    p.add_argument("--record", type=Path, help="write every frame (.log candump, .asc, .blf)")
    p.add_argument("--duration", type=float, help="run this many seconds, then ramp down")
    p.add_argument("--quiet", action="store_true", help="print only errors and the exit report")
    lim = p.add_argument_group("limits (override the config's, for every joint; units optional)")
    lim.add_argument(
        "--stale-cycles", type=int, help="feedback older than this many cycles trips (config: 3)"
    )
    lim.add_argument(
        "--feedback-hz", type=quantity("frequency"), help="drives' feedback rate [Hz] (config)"
    )
    lim.add_argument(
        "--velocity-limit",
        type=quantity("angular_velocity"),
        help="|q̇| that trips the e-stop [rad/s, or 90deg/s] (config)",
    )
    lim.add_argument(
        "--current-limit", type=quantity("current"), help="setpoint clamp [A] (config)"
    )
    lim.add_argument(
        "--slew-limit", type=quantity("current_rate"), help="setpoint slew [A/s] (config)"
    )
    lim.add_argument(
        "--range",
        nargs=2,
        type=quantity("angle", bare="deg"),
        metavar=("LO", "HI"),
        help="joint range [°, or 1.2rad] (config)",
    )
    lim.add_argument("--ramp-down", type=quantity("time"), help="SIGTERM ramp [s] (config: 0.2)")
    lim.add_argument(
        "--startup-timeout",
        type=quantity("time"),
        help="a joint silent this long at start is a fault [s, or 500ms] (config: 1)",
    )


def arm_controller(cfg: RobotConfig, models: dict[int, JointModel]) -> ArmController:
    """The arm's controller: g(q) of the URDF chain (joints in [[joints]] order) plus each
    joint's friction terms from the model file, and the collision monitor."""
    a = cfg.arm
    assert a is not None
    dyn = make_dynamics(a.urdf, a.dynamics)
    return ArmController(
        dyn,
        cfg.nodes,
        models,
        [j.kt_link for j in cfg.joints],
        [j.rotor_link for j in cfg.joints],
        cfg.mode,
        cfg.xi,
        rate_hz=cfg.rate_hz,
        shaping=cfg.shaping,
        collision=a.collision,
        payload_kg=a.payload_kg,
        payload_com_m=a.payload_com_m,
    )


def load_models(cfg: RobotConfig, path: Path | None) -> dict[int, JointModel]:
    if path is None:
        raise ConfigError(
            "no model: give --model FILE or set model = FILE in the config "
            "(`firmware-py fit` writes one)"
        )
    mf = ModelFile.load(path)
    return {n: mf.joint(n) for n in cfg.nodes}


def run(args: argparse.Namespace) -> int:
    def say(text: str) -> None:
        if not args.quiet:
            print(text, flush=True)

    # flags, then a config given with --config, then python-can's own configuration, then the
    # shipped config's bus (python-can's CLI reads the same CAN_INTERFACE/CAN_CHANNEL/~/.canrc)
    pc = python_can_config() if args.config is None else {}
    try:
        cfg = (
            load_config(args.config or DEFAULT_CONFIG)
            .with_overrides(
                interface=args.interface or pc.get("interface"),
                channel=args.channel or pc.get("channel"),
                bitrate=args.bitrate or pc.get("bitrate"),
                rate_hz=args.rate_hz,
                mode=args.mode,
                xi=args.xi,
                model=args.model,
                stale_cycles=args.stale_cycles,
                feedback_hz=args.feedback_hz,
                ramp_down_s=args.ramp_down,
                startup_timeout_s=args.startup_timeout,
            )
            .with_limits(
                velocity=args.velocity_limit,
                current=args.current_limit,
                slew_A_per_s=args.slew_limit,
                q_min=args.range[0] if args.range else None,
                q_max=args.range[1] if args.range else None,
            )
        )
        for bus_cfg, report, warnings in cfg.bus_loads():  # every bus (issue 10 §4)
            if len(cfg.bus_list) > 1:
                say(f"== bus {bus_cfg.interface}:{bus_cfg.channel}: joints {list(bus_cfg.nodes)}")
            say(report.table())
            for w in warnings:
                if bus_cfg.bitrate is not None:  # without a bitrate the table said it all
                    print(f"warning: {w}", file=sys.stderr)
        for line in cfg.defaulted:
            say(f"default: {line}")
        blind = [j.node for j in cfg.joints if not j.has_motor_data]
        if blind:
            say(
                f"note: joint {', '.join(map(str, blind))}: no resistance_ohm, kb_Vs_rad and "
                "gear_ratio: a stuck encoder is seen only while the bridge saturates (fast)"
            )
        models = load_models(cfg, cfg.model)
        check_models(cfg, models, cfg.model)
        controller = (
            arm_controller(cfg, models)
            if cfg.arm is not None
            else CompensationController(
                models, cfg.mode, cfg.xi, shaping=cfg.shaping, rate_hz=cfg.rate_hz
            )
        )
    except (ConfigError, ModelFileError, BusOverloadError, ValueError, URDFError) as e:
        print(f"firmware-py run: {e}", file=sys.stderr)
        return 2
    try:
        bus = open_buses(cfg)
    except BusOpenError as e:
        print(f"firmware-py run: {e}", file=sys.stderr)
        return 1

    def err(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    recorder = FrameRecorder(args.record, channel=cfg.channel) if args.record else None
    loop = ControlLoop(
        bus, cfg, controller, recorder=recorder, log=say, log_error=err, raw=cfg.raw_socketcan
    )
    ctl: ControlSocket | None = None
    try:  # the operator's clear comes through it: no daemon on a real bus without one
        ctl = ControlSocket(loop, socket_path(cfg.interface, cfg.channel))
    except (OSError, RuntimeError) as e:
        if cfg.interface == "virtual" and not isinstance(e, OSError):
            # another process's virtual bus of the same name is another bus: run on, unreachable
            err(f"warning: no control socket ({e}); this daemon cannot be cleared or switched")
        else:
            err(f"firmware-py run: control socket: {e}")
            if recorder is not None:
                recorder.close()
            bus.shutdown()
            return 2
    runner = Runner(loop, RunOptions(cfg.rate_hz, args.duration, args.rt, args.spin, 10), say)
    runner.install_signals()
    if ctl is not None:
        runner.between_cycles.append(ctl.poll)
    say(
        f"running {len(cfg.nodes)} joint(s) {list(cfg.nodes)} at {cfg.rate_hz:g} Hz on "
        f"{cfg.interface}:{cfg.channel}, mode {cfg.mode.value}"
        + (f" xi={cfg.xi}" if cfg.mode is Mode.LFZG else "")
        + (f", control socket {ctl.path}" if ctl else "")
    )
    t0 = time.monotonic()
    rc = 0
    try:
        runner.run()
    finally:
        if ctl is not None:
            ctl.close()
        if recorder is not None:
            loop.drain_rest()  # what the socket still holds goes to the file too
            loop.check_drops()  # the socket's last word on dropped frames, before it closes
            try:
                recorder.close()
                say(f"recorded {recorder.written} frames to {recorder.path}")
            except RuntimeError as e:
                err(f"firmware-py run: {e}")
                rc = 1
        bus.shutdown()
    print(f"ran {time.monotonic() - t0:.1f} s")
    print(loop.report())
    latched = loop.safety.latched
    if latched is not None and (loop.bus_down or latched.reason is EStopReason.BUS_FAULT):
        return 5
    if latched is not None:
        return 4
    return rc
