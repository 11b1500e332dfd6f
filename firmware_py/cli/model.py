"""Edit a model file: add or remove a term, or show the model and its version history.

Every edit appends a version to the file's history, so ``compare`` can show the error falling.
After ``add``, run ``firmware-py fit`` to fit the new term. With ``--data``, ``add`` first finds
the new term's shape from the data (a Stribeck velocity, a cogging period) as ``diagnose`` does,
so that the fit starts from the right place; ``--set`` fixes a shape parameter by hand.
A file that does not exist yet is created by ``add``.

examples:
  firmware-py model add offset,gravity,coulomb,viscous --model model.toml --joint 1
  firmware-py model add stribeck --model model.toml --data excite.csv
  firmware-py model add cogging --model model.toml --set cycles_per_rev=2400
  firmware-py model remove cogging --model model.toml
  firmware-py model show --model model.toml
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from firmware_py.diagnosis.candidates import VOCABULARY
from firmware_py.model.file import ModelFile, ModelFileError
from firmware_py.model.model import JointModel
from firmware_py.model.terms import Term, make_term


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=("add", "remove", "show"))
    p.add_argument("effect", nargs="?", help="effect name(s), comma-separated (add, remove)")
    p.add_argument("--model", required=True, help="the model file (TOML)")
    p.add_argument("--joint", type=int, help="joint (node); needed if the file has several")
    p.add_argument("--data", help="add: find the new term's shape from this data first")
    p.add_argument(
        "--urdf",
        help="add --data: the arm's description when the data holds every joint (as "
        "diagnose --urdf); a model fitted for an arm already names it",
    )
    p.add_argument(
        "--set", action="append", default=[], metavar="NAME=VALUE", help="add: a shape parameter"
    )


def _fail(msg: str) -> int:
    print(f"firmware-py model: {msg}", file=sys.stderr)
    return 1


def _show(mf: ModelFile) -> None:
    for node, m in sorted(mf.joints.items()):
        print(f"joint {node}:")
        for t in m.terms:
            coefs = ", ".join(f"{n}={c:.6g}" for n, c in zip(t.coef_names, t.coefs, strict=True))
            hyper = ", ".join(f"{k}={v:.6g}" for k, v in t.hyper.items())
            print(f"  {t.effect:<18} {coefs}" + (f"  [{hyper}]" if hyper else ""))
    if mf.history:
        print("history:")
    for v in mf.history:
        ho = f"{v.heldout_rms_A:.4g} A" if v.heldout_rms_A is not None else "not scored"
        print(f"  v{v.version} joint {v.joint} {v.created}: {', '.join(v.model.effects)}")
        print(f"      held-out RMS {ho}; {v.note}")


def run(args: argparse.Namespace) -> int:
    path = Path(args.model)
    try:
        mf = ModelFile.load(path) if path.exists() or args.action != "add" else ModelFile()
    except ModelFileError as e:
        return _fail(str(e))
    if args.action == "show":
        _show(mf)
        return 0
    if not args.effect:
        return _fail(f"{args.action} needs an effect name")
    effects = [e.strip() for e in args.effect.split(",") if e.strip()]
    unknown = [e for e in effects if e not in VOCABULARY]
    if unknown:
        return _fail(f"unknown effect(s) {', '.join(unknown)}; known: {', '.join(VOCABULARY)}")
    node = args.joint
    if node is None:
        if len(mf.joints) > 1:
            return _fail(f"the file has joints {sorted(mf.joints)}: say which with --joint")
        node = next(iter(mf.joints), 1)
    model = mf.joints.setdefault(node, JointModel())
    if args.action == "remove":
        missing = [e for e in effects if e not in model.effects]
        if missing:
            return _fail(f"joint {node} has no {', '.join(missing)} (has {model.effects})")
        model.terms = [t for t in model.terms if t.effect not in effects]
        note = f"removed {', '.join(effects)}"
    else:
        present = [e for e in effects if e in model.effects]
        if present:
            return _fail(f"joint {node} already has {', '.join(present)}")
        try:
            hyper = {k: float(v) for k, v in (s.split("=", 1) for s in args.set)}
        except ValueError:
            return _fail("--set takes NAME=VALUE with a number")
        for e in effects:
            term = make_term(e)
            if args.data:
                term = _shape_from_data(args.data, model, e, node, args.urdf)
            unknown_h = [k for k in hyper if k not in term.hyper]
            if unknown_h:
                return _fail(f"{e} has no parameter {unknown_h}; it has {sorted(term.hyper)}")
            term.hyper.update(hyper)
            model.terms.append(term)
            print(f"joint {node}: added {e} {term.hyper or ''}")
        note = f"added {', '.join(effects)} (not fitted yet: run firmware-py fit)"
    v = mf.record(node, note, data=[args.data] if args.data else [])
    mf.save(path)
    print(f"{path}: version {v.version}: {', '.join(model.effects)}")
    return 0


def _shape_from_data(
    data: str, model: JointModel, effect: str, node: int, urdf: str | None = None
) -> Term:
    """The candidate term as diagnose shapes it on ``data`` (shape parameters, first coefs)."""
    from firmware_py.data.capture import read_samples
    from firmware_py.diagnosis.diagnose import diagnose

    samples = read_samples(data)
    joint = node if node in samples.joints else None
    base = model if model.terms else JointModel()
    try:
        result = diagnose(samples, base, joint, candidates=(effect,), urdf=urdf)
    except (ValueError, OSError, RuntimeError) as e:  # DataError is a ValueError
        raise SystemExit(f"firmware-py model: cannot shape {effect} from {data}: {e}") from e
    found = [c for c in result.candidates if c.effect == effect]
    if not found:
        why = result.skipped.get(effect, "not applicable")
        raise SystemExit(f"firmware-py model: cannot shape {effect} from {data}: {why}")
    return found[0].term.copy()
