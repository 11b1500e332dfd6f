"""``firmware-py identify`` on a whole arm (``--arm``): procedures joint by joint with the other
joints held, and ``arm-gravity``: the gravity base parameters from every joint's excitation,
written as an identified URDF the daemon reads through ``[arm] urdf``. Lock-step against the
emulated arm with ``--sim``; otherwise in real time on the config's bus (or -i/-c).

Kept apart from the single-link command (``identify.py``), which calls in here when ``--arm``
or ``arm-gravity`` is given.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from firmware_py.cli.conventions import default_out_dir, resolve_joint, write_json

DEG = math.pi / 180


def _holds(values: list[float] | None, n: int) -> list[tuple[float, ...]]:
    from firmware_py.identification.arm import DEFAULT_HOLDS

    if not values:
        return [tuple(h) for h in DEFAULT_HOLDS]
    if len(values) % n:
        raise ValueError(f"--hold takes {n} angles per pose [°]; got {len(values)} values")
    return [tuple(v * DEG for v in values[i : i + n]) for i in range(0, len(values), n)]


def run_arm(args: argparse.Namespace, options: object) -> int:
    """The arm path of ``identify`` (``--arm`` with a procedure, or ``arm-gravity``)."""
    from firmware_py.control import ConfigError, load_config
    from firmware_py.data import DataError, read_csv
    from firmware_py.model.urdf import URDFError

    try:
        if not args.config:
            raise ValueError("an arm needs its robot config: --config FILE (e.g. jitri5)")
        cfg = load_config(args.config)
        if cfg.arm is None:
            raise ValueError(f"config {args.config} has no [arm] table")
        cfg = cfg.with_overrides(rate_hz=args.rate, stale_cycles=args.stale_cycles)
        if args.procedure == "arm-gravity" and args.data:
            samples = [read_csv(p) for p in args.data]
            return _fit_and_write(args, cfg, samples)
        arm = None
        if args.sim:
            from firmware_py.emulator.arm import load_arm

            arm = load_arm(args.arm or "jitri5")
            if arm.n != len(cfg.nodes):
                raise ValueError(f"arm {arm.name} has {arm.n} joints, config {len(cfg.nodes)}")
        else:  # the arm on a live bus: the config describes it (its [arm], joints, limits)
            if len(cfg.bus_list) > 1:
                raise ValueError(f"config {args.config}: an arm identification runs on one bus")
            b = cfg.bus_list[0]
            cfg = replace(
                cfg,
                buses=(),
                interface=args.interface or b.interface,
                channel=args.channel or b.channel,
                bitrate=args.bitrate or b.bitrate,
            )
            print(f"live bus {cfg.interface}:{cfg.channel}: the arm of config {args.config}")
        holds = _holds(args.hold, len(cfg.nodes))
        if args.out is None:
            args.out = default_out_dir(f"identify-{args.procedure}")
        args.out.mkdir(parents=True, exist_ok=True)
        if args.procedure == "arm-gravity":
            return _session(args, cfg, arm, holds, options)
        names = {j.node: j.name for j in cfg.joints}
        node = resolve_joint(args.joint, names, f"config {args.config}")
        return _one(args, cfg, arm, cfg.nodes.index(node), holds[0], options, args.procedure)
    except (ValueError, OSError, ConfigError, DataError, URDFError) as e:
        print(f"firmware-py identify: {e}", file=sys.stderr)
        return 2


def _one(args, cfg, arm, k: int, hold, options, procedure: str) -> int:  # noqa: ANN001
    from firmware_py.identification.arm import run_arm_joint

    r = run_arm_joint(arm, cfg, k, hold, procedure, options, args.out, seed=args.seed, rt=args.rt)
    held = math.degrees(r.max_hold_error_rad)
    print(f"capture: {r.capture}\nsamples: {r.csv} ({len(r.samples)} rows, every joint)")
    print(f"joint {r.node} ran {procedure}; the others held within {held:.3f}°")
    if r.aborted:
        print(f"ABORTED: {r.aborted}", file=sys.stderr)
        if r.loop_report:
            print(r.loop_report, file=sys.stderr)
        return 1
    if procedure == "arm-gravity":
        return 0
    from firmware_py.identification.procedures import build
    from firmware_py.identification.source import Range

    lo, hi = (
        float(np.min(r.samples.joint(r.node)["q"])),
        float(np.max(r.samples.joint(r.node)["q"])),
    )
    proc = build(procedure, Range(lo - 0.1, hi + 0.1), options)
    try:
        res = proc.analyse(r.samples.joint(r.node))
    except ValueError as e:
        print(f"firmware-py identify: analysis failed: {e}", file=sys.stderr)
        return 1
    print(res.report())
    if args.json:
        doc = {**res.as_json(), "joint": r.node, "csv": str(r.csv), "capture": str(r.capture)}
        doc["held_within_deg"] = held
        if (written := write_json(args.json, doc)) is not None:
            print(f"json: {written}")
    return 0


def _session(args, cfg, arm, holds, options) -> int:  # noqa: ANN001
    from firmware_py.identification.arm import carries_gravity, run_arm_joint
    from firmware_py.model.arm import make_dynamics

    dyn = make_dynamics(cfg.arm.urdf, cfg.arm.dynamics)
    samples = []
    for h in holds:
        for k, node in enumerate(cfg.nodes):
            if not carries_gravity(dyn, k):
                print(f"joint {node}: its axis is along gravity: no gravity to identify, skipped")
                continue
            for proc in args.with_procedures or ["excite"]:
                r = run_arm_joint(
                    arm, cfg, k, h, proc, options, args.out, seed=args.seed, rt=args.rt
                )
                pose = " ".join(f"{math.degrees(x):.0f}" for x in h)
                print(
                    f"joint {node} {proc} at [{pose}]°: {r.csv.name}; others held within "
                    f"{math.degrees(r.max_hold_error_rad):.3f}°"
                )
                if r.aborted:
                    print(f"ABORTED: {r.aborted}", file=sys.stderr)
                    if r.loop_report:
                        print(r.loop_report, file=sys.stderr)
                    return 1
                samples.append(r.samples)
    return _fit_and_write(args, cfg, samples)


def _payload(args, a, fit, base) -> int:  # noqa: ANN001
    """--fit-payload: the links as the URDF says, the payload from β."""
    from firmware_py.identification.arm_gravity import fit_payload

    p = fit_payload(fit.beta, base)
    com = " ".join(f"{x:.4f}" for x in p.com_m)
    print(
        f"payload: {p.mass_kg:.4f} kg at [{com}] m in the tool frame (the links as {a.urdf} "
        f"says; {p.residual:.2g} kg·m of β unexplained)\nannounce it: firmware-py payload "
        f"{p.mass_kg:.4f} --com {com}"
    )
    doc = {
        **fit.as_json(),
        "payload_fit": {"mass_kg": p.mass_kg, "com_m": list(p.com_m), "residual": p.residual},
        "source_urdf": str(a.urdf),
    }
    (args.out / "arm_gravity.json").write_text(json.dumps(doc, indent=2) + "\n")
    if args.json and (written := write_json(args.json, doc)) is not None:
        print(f"json: {written}")
    return 0


def _fit_and_write(args, cfg, samples) -> int:  # noqa: ANN001
    from firmware_py.identification.arm_gravity import (
        fit_gravity,
        format_fit,
        link_parameters,
        run_data,
        write_urdf,
    )
    from firmware_py.model.arm_gravity import BaseGravity
    from firmware_py.model.urdf import load_chain

    a = cfg.arm
    chain = load_chain(a.urdf)
    base = BaseGravity.of(chain)
    # every phase of the moving joint's procedure (excite, oscillate's swings, a sweep's
    # speeds, ...): the fit's friction and inertia terms cover any motion; rows at rest are not
    # fitted (their static friction is indeterminate)
    runs = [run_data(s, cfg.nodes) for s in samples]
    fit = fit_gravity(runs, base, [j.kt_link for j in cfg.joints])
    prior = base.of_standard(base.regressor.standard(a.payload_kg, a.payload_com_m))
    print(format_fit(fit, prior))
    if args.out is None:
        args.out = default_out_dir("identify-arm-gravity")
    args.out.mkdir(parents=True, exist_ok=True)
    if args.fit_payload:
        return _payload(args, a, fit, base)
    pi = link_parameters(fit.beta, base, a.payload_kg, a.payload_com_m)
    out = args.urdf_out or args.out / f"{Path(str(a.urdf)).stem}_identified.urdf"
    note = (
        f"firmware-py identify arm-gravity: first moments identified from {len(runs)} runs "
        f"with the payload {a.payload_kg} kg at {list(a.payload_com_m)} m announced; "
        "masses and inertias as in the source URDF"
    )
    write_urdf(a.urdf, chain, pi, out, note)
    doc = {
        **fit.as_json(),
        "urdf": str(out),
        "source_urdf": str(a.urdf),
        "payload_kg": a.payload_kg,
        "payload_com_m": list(a.payload_com_m),
        "prior_base_parameters": prior.tolist(),
    }
    (args.out / "arm_gravity.json").write_text(json.dumps(doc, indent=2) + "\n")
    print(f"urdf: {out}\nresult: {args.out / 'arm_gravity.json'}")
    print(f'use it: [arm] urdf = "{out}" in the robot config')
    if args.json and (written := write_json(args.json, doc)) is not None:
        print(f"json: {written}")
    return 0
