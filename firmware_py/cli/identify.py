"""Run an identification experiment on one joint through the daemon's own loop.

Procedures (seed 000 = JITRI5 link, seed 001 = TEO shoulder):
  oscillate     slow constant-speed swings about each pose: Ig = (I_ccw + I_cw)/2, If = (I_ccw −
                I_cw)/2, then Ic and q0 of Ig = Ic·cos(q − q0)           (seed 000, eqs. 12–17)
  speed-sweep   the swing at 1…41 r/min: friction current against speed, cubic of eq. 18
  angle-sweep   poses 0°…90° every 4.5°: Table 1 (angle, ccw, cw, average, Coulomb), eq. 19
  torque-steps  14 constant currents −1…+1 A: steady velocity (or the velocity reached before the
                joint limit), eq. 20 per direction, eq. 22 + τ_fg of eq. 23  (seed 001)
  excite        a band-limited multi-sine over the range: general-purpose data for fit/diagnose
  arm-gravity   (an arm) excite (or --with PROC...) on every gravity-loaded joint in turn, the
                others held, at each --hold pose; fit the gravity base parameters from all
                joints' data; write the identified URDF (docs/arm-identification.md). With
                --data CSV... (runs of any procedure): fit only.

On an arm (--arm, and --config naming its [arm]): the procedure runs on --joint while every
other joint is held at the --hold pose (PI loops + the arm model's gravity fed forward); the CSV
holds every joint's rows (phase "hold" for the held ones). With --sim in lock-step against the
emulated arm --arm; otherwise in real time on the config's bus or -i/-c (the arm is the
config's; the moving joint may use its whole configured range on the way to the held pose).

The joint is driven in current mode with position and velocity PI loops in the controller; the
loop's limits and e-stop apply, and the experiment stops itself (current to zero) on an e-stop,
a drive fault, lost feedback or the joint leaving its range. Output in --out DIR (default
runs/identify-<procedure>-<time>/): the raw bus capture <procedure>.log (candump format,
python-can), the decoded <procedure>.csv (t, joint, q, qd, i, i_cmd, temp, phase) and, with
--plot, <procedure>_<fit>.png (data, fit, residual). --json alone prints the fitted parameters
to stdout (the tables then go to stderr). --joint defaults to the only joint (1 with --sim) and
takes the config's joint name.

Examples:
  firmware-py identify speed-sweep --sim --scenario jitri_link      # files under runs/
  firmware-py identify oscillate --joint 1 --sim --scenario teo_shoulder --json osc.json
  firmware-py identify speed-sweep --joint 1 --sim --scenario jitri_link --plot --out runs/
  firmware-py identify torque-steps --joint 1 --sim --scenario teo_shoulder --model osc.toml
  firmware-py identify angle-sweep --joint 1 -i socketcan -c can0 --range -5 95
  firmware-py identify excite --joint 1 --sim --scenario teo_shoulder --effect stribeck=on
  firmware-py identify excite --sim --arm jitri5 --config jitri5 --joint 3 --hold 0 30 30 20 30 0
  firmware-py identify arm-gravity --sim --arm jitri5 --config jitri5 --seconds 10 --out runs/g
  firmware-py identify excite --arm jitri5 --config jitri5 -i socketcan -c can0 --joint 2
  firmware-py identify arm-gravity --config jitri5 --data runs/g/excite-*.csv --out runs/g2
  firmware-py identify arm-gravity --sim --arm jitri5 --config jitri5 --with oscillate
  firmware-py identify arm-gravity --config jitri5 --data runs/p/excite-*.csv --fit-payload
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from firmware_py.cli.conventions import (
    add_bus_arguments,
    add_json_argument,
    add_out_argument,
    add_plot_argument,
    fill_from_python_can,
    out_dir,
    progress_enabled,
    quantity,
    resolve_joint,
    write_json,
)
from firmware_py.data import write_csv
from firmware_py.identification.pi import Gains
from firmware_py.identification.plans import RPM, Swing
from firmware_py.identification.procedures import PROCEDURES, Options, build
from firmware_py.identification.source import ExperimentSource, Feedforward, Range
from firmware_py.model import JointModel, Mode, ModelFile, ModelFileError

DEG = math.pi / 180
# joint ranges [deg] for the shipped scenarios (the emulated links have no end stops of their own)
SIM_RANGES = {"teo_shoulder": (-10.0, 120.0), "basic": (-10.0, 120.0), "jitri_link": (-95.0, 95.0)}
SIM_START = {"teo_shoulder": 0.0, "basic": 0.0, "jitri_link": -90.0}  # where each link hangs


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("procedure", choices=(*PROCEDURES, "arm-gravity"))
    p.add_argument(
        "--joint",
        help="node number or the config's joint name (default: the only joint; 1 with --sim)",
    )
    src = p.add_argument_group("where")
    src.add_argument(
        "--sim",
        "--lockstep",
        dest="sim",
        action="store_true",
        help="lock-step against the emulator (--lockstep as for demo)",
    )
    src.add_argument("--scenario", default="teo_shoulder", help="emulator scenario (--sim)")
    arm = p.add_argument_group("an arm")
    arm.add_argument(
        "--arm",
        help="run on an arm: with --sim the emulated arm (jitri5 or its TOML); live, the "
        "config's arm",
    )
    arm.add_argument(
        "--hold",
        type=float,
        nargs="+",
        metavar="DEG",
        help="held pose(s) [°], n angles each (arm-gravity: several poses; default two)",
    )
    arm.add_argument("--data", nargs="+", type=Path, metavar="CSV", help="arm-gravity: fit these")
    arm.add_argument(
        "--with",
        dest="with_procedures",
        nargs="+",
        choices=PROCEDURES,
        metavar="PROC",
        help="arm-gravity: the procedure(s) each joint runs for the fit (excite)",
    )
    arm.add_argument("--urdf-out", type=Path, help="arm-gravity: the identified URDF's path")
    arm.add_argument(
        "--fit-payload",
        action="store_true",
        help="arm-gravity: the links are as the URDF says (identified before); fit the payload",
    )
    src.add_argument("--effect", action="append", default=[], metavar="NAME=on|off")
    src.add_argument("--set", action="append", default=[], metavar="EFFECT.PARAM=VALUE")
    add_bus_arguments(src, what="of a live bus", config_first=True)
    src.add_argument("--config", help="robot config TOML for a live bus (limits, rate)")
    p.add_argument(
        "--rate", type=quantity("frequency"), default=None, help="loop rate [Hz] (1000; config)"
    )
    p.add_argument(
        "--stale-cycles", type=int, default=None, help="feedback age that trips the e-stop (3)"
    )
    p.add_argument(
        "--range",
        nargs=2,
        type=quantity("angle", to="deg"),
        metavar=("LO", "HI"),
        help="joint range [°, or 1.2rad]",
    )
    p.add_argument("--model", type=Path, help="model file whose gravity is fed forward")
    add_out_argument(p, "identify-<procedure>", "the capture, the CSV and the plots")
    add_json_argument(p, "the fitted parameters")
    p.add_argument(
        "--model-out", type=Path, help="put the identified terms into this model file (TOML)"
    )
    add_plot_argument(p, "a plot per fit (data, fit, residual)", default=False)
    p.add_argument("--quiet", action="store_true", help="no progress bar (none unless a tty)")
    p.add_argument("--rt", action="store_true", help="live: SCHED_FIFO, mlockall, no GC in loop")
    p.add_argument(
        "--velocity-limit",
        type=quantity("angular_velocity"),
        help="|q̇| that trips the e-stop [rad/s, or 60deg/s] (plan's top + 1)",
    )
    g = p.add_argument_group("procedure settings")
    g.add_argument(
        "--poses", type=quantity("angle", to="deg"), nargs="+", help="oscillate poses [°]"
    )
    g.add_argument(
        "--amplitude",
        type=quantity("angle", to="deg"),
        default=3.0,
        help="swing half-angle [°] (3)",
    )
    g.add_argument(
        "--swing-speed",
        type=quantity("angular_velocity"),
        default=0.1,
        help="swing speed [rad/s] (0.1)",
    )
    g.add_argument("--cycles", type=int, default=2, help="swing cycles per pose (2)")
    g.add_argument(
        "--angles",
        type=quantity("angle", to="deg"),
        nargs=3,
        metavar=("FROM", "TO", "STEP"),
        default=(0.0, 90.0, 4.5),
        help="angle-sweep poses [°] (0 90 4.5)",
    )
    rpm = quantity("angular_velocity", to="rpm")
    g.add_argument("--speeds", type=rpm, nargs="+", help="speed-sweep speeds [r/min]")
    g.add_argument(
        "--speed-unit", type=rpm, default=20.0, help="eq. 18's x = v / SPEED_UNIT [r/min] (20)"
    )
    g.add_argument(
        "--accel",
        type=quantity("angular_acceleration"),
        default=20.0,
        help="speed-sweep acceleration [rad/s²] (20)",
    )
    g.add_argument("--currents", type=quantity("current"), nargs="+", help="torque-steps [A]")
    g.add_argument("--push-seconds", type=quantity("time"), default=3.0, help="longest push [s]")
    g.add_argument("--seconds", type=quantity("time"), default=30.0, help="excite length [s]")
    g.add_argument("--seed", type=int, default=0, help="excite phases and emulator noise (0)")


def _options(a: argparse.Namespace) -> Options:
    o = Options(
        swing=Swing(amplitude=a.amplitude * DEG, speed=a.swing_speed, cycles=a.cycles),
        angle_from=a.angles[0] * DEG,
        angle_to=a.angles[1] * DEG,
        angle_step=a.angles[2] * DEG,
        speed_unit=a.speed_unit * RPM,
        sweep_accel=a.accel,
        push_seconds=a.push_seconds,
        excite_seconds=a.seconds,
        seed=a.seed,
    )
    if a.poses:
        o.poses = [x * DEG for x in a.poses]
    if a.speeds:
        o.speeds = [x * RPM for x in a.speeds]
    if a.currents:
        o.currents = list(a.currents)
    return o


class _Bar:
    """tqdm over experiment seconds, with the time left."""

    def __init__(self, quiet: bool, label: str) -> None:
        self.bar: Any = None
        if progress_enabled(quiet):
            from tqdm import tqdm

            self.bar = tqdm(
                total=1.0,
                desc=label,
                unit="s",
                bar_format=(
                    "{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s [{remaining} left]"
                ),
                file=sys.stderr,
            )

    def __call__(self, done: float, planned: float) -> None:
        if self.bar is not None:
            self.bar.total = max(planned, done)  # never below n: tqdm warns and clamps
            self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _gravity(path: Path | None, joint: int) -> JointModel | None:
    if path is None:
        return None
    m = ModelFile.load(path).joint(joint)
    return JointModel([t.copy() for t in m.terms if t.group.value == "gravity"])


def run(args: argparse.Namespace) -> int:
    from firmware_py.control import load_config
    from firmware_py.identification.runner import (
        default_config,
        experiment_limits,
        run_live,
        run_sim,
    )

    if args.arm or args.procedure == "arm-gravity":
        from firmware_py.cli.identify_arm import run_arm

        try:
            opts = _options(args)
        except ValueError as e:
            print(f"firmware-py identify: {e}", file=sys.stderr)
            return 2
        return run_arm(args, opts)
    if not args.sim and args.config and not (args.interface and args.channel):
        try:  # a live bus named by the config, as `firmware-py run --config` reads it
            live = load_config(args.config)
        except ValueError as e:
            print(f"firmware-py identify: {e}", file=sys.stderr)
            return 2
        args.interface = args.interface or live.interface
        args.channel = args.channel or live.channel
    if not args.sim:
        fill_from_python_can(args)  # after --config: the robot's file names its own bus
    if not args.sim and not (args.interface and args.channel):
        print(
            "firmware-py identify: give --sim, or --interface and --channel (or set python-can's"
            " CAN_INTERFACE and CAN_CHANNEL)",
            file=sys.stderr,
        )
        return 2
    try:
        sc = None
        if args.sim:
            from firmware_py.cli.emulate import build_scenario

            sc = build_scenario(args.scenario, args.effect, args.set)
        cfg0 = None if args.sim or not args.config else load_config(args.config)
        if cfg0 is not None:
            joints = {j.node: j.name for j in cfg0.joints}
            args.joint = resolve_joint(args.joint, joints, f"config {args.config}")
        elif args.sim:
            args.joint = resolve_joint(args.joint or 1, {}, f"scenario {args.scenario}")
        elif args.joint is None or not str(args.joint).isdigit():
            raise ValueError("give the joint's node with --joint N (or a --config naming it)")
        else:
            args.joint = int(args.joint)
        gravity = _gravity(args.model, args.joint)
        if args.range:
            lo, hi = args.range
        elif args.sim and args.scenario in SIM_RANGES:
            lo, hi = SIM_RANGES[args.scenario]
        elif cfg0 is not None:
            lim = cfg0.limits(args.joint)
            lo, hi = lim.q_min / DEG, lim.q_max / DEG
        elif args.sim:
            raise ValueError(
                f"scenario {args.scenario}: give the joint's range with --range LO HI [°]"
            )
        else:
            raise ValueError("give the joint's range with --range LO HI [°] or --config FILE")
        rate = args.rate or (cfg0.rate_hz if cfg0 else 1000.0)
        r = Range(lo * DEG, hi * DEG)
        proc = build(args.procedure, r, _options(args), gravity)
        ff = gravity_feedforward(gravity) if gravity is not None else None
        if args.procedure == "torque-steps" and gravity is None:
            print(
                "warning: torque-steps without --model: no gravity feed-forward, so on a "
                "gravity-loaded joint the velocity cannot settle (run oscillate first)",
                file=sys.stderr,
            )
        source = ExperimentSource(
            args.joint,
            proc.segments,
            r,
            gains=Gains.for_rate(rate),
            feedforward=ff,
            current_limit=5.0,
            rate_hz=rate,
            name=args.procedure,
        )
        vmax = args.velocity_limit or max(proc.max_speed, 1.0) + 1.0
        limits = experiment_limits(source, velocity=vmax, current=5.0)
        out_dir(args, f"identify-{args.procedure}")
        capture = args.out / f"{args.procedure}.log"
        bar = _Bar(args.quiet, args.procedure)
        try:
            if sc is not None:
                lim = sc.joint.current_limit_A
                source.current_limit = min(source.current_limit, lim)
                cfg = default_config(args.joint, rate, limits, stale_cycles=args.stale_cycles)
                start = SIM_START.get(args.scenario, 0.5 * (lo + hi)) * DEG
                out = run_sim(
                    sc,
                    source,
                    cfg,
                    q_start_guess=start,
                    record=capture,
                    progress=bar,
                    seed=args.seed,
                )
            else:
                cfg = default_config(
                    args.joint, rate, limits, args.interface, args.channel, args.stale_cycles
                )
                out = run_live(
                    source,
                    cfg,
                    q_start_guess=0.5 * (lo + hi) * DEG,
                    record=capture,
                    progress=bar,
                    rt=args.rt,
                )
        finally:
            bar.close()
    except (ValueError, OSError, ModelFileError) as e:
        print(f"firmware-py identify: {e}", file=sys.stderr)
        return 2
    csv_path = args.out / f"{args.procedure}.csv"
    write_csv(csv_path, out.samples)
    print(f"capture: {capture}\nsamples: {csv_path} ({len(out.samples)} rows)")
    if out.aborted:
        print(f"ABORTED after {out.seconds:.1f} s: {out.aborted}", file=sys.stderr)
        if out.loop_report:
            print(out.loop_report, file=sys.stderr)
        return 1
    try:
        res = proc.analyse(out.samples)
    except ValueError as e:
        print(f"firmware-py identify: analysis failed: {e}", file=sys.stderr)
        return 1
    print(res.report())
    if args.plot:
        from firmware_py.identification.plot import plot_fit

        for cf in res.fits:
            print(f"plot: {plot_fit(cf, args.out / f'{args.procedure}_{cf.key}.png')}")
    if args.model_out:
        from firmware_py.identification.identified import update_model_file

        try:
            v = update_model_file(args.model_out, args.joint, res, [str(csv_path)])
        except (ValueError, OSError) as e:
            print(f"firmware-py identify: {e}", file=sys.stderr)
            return 1
        print(f"model: {args.model_out} (version {v})")
    if args.json:
        doc = {**res.as_json(), "joint": args.joint, "csv": str(csv_path), "capture": str(capture)}
        if (written := write_json(args.json, doc)) is not None:
            print(f"json: {written}")
    return 0


def gravity_feedforward(model: JointModel) -> Feedforward:
    """The model's gravity current at q, fed forward under the PI loops."""

    def ff(q: float, qd: float) -> float:
        return model.command(q, qd, 25.0, Mode.GRAVITY)

    return ff
