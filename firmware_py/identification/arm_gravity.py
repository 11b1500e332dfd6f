"""The arm's gravity base parameters from the data of every joint, and a URDF that carries them.

Each run is one joint's procedure with the others held (``firmware_py.identification.arm``);
its moving joint's rows in the procedure's phases, moving (|q̇| above the rest speed, as every
fit here), give one equation each:

    i_k = Y_b,k(q)·β / (Kt·N)_k + offset_k + c+_k·[q̇>0] + c−_k·[q̇<0] + v_k·q̇_k + J_k,r·q̈_k

with q the angles of *every* joint at that instant (the held ones included), Y_b the base
regressor of ``firmware_py.model.arm_gravity``, friction and offset per joint, and one inertia
per run (M(q)_kk does not change while joint k alone moves). One least-squares solve over all
runs gives β (the held poses and the joints together excite every base parameter; a set that
does not is refused, naming the parameters it leaves free).

The result is written as a URDF: the controller's URDF with the first moments of the links
changed so that its base parameters are β (the dependent ones, the masses among them, keep the
URDF's values: gravity cannot tell them apart). The payload the controller was told during the
identification is taken out first, so ``[arm] payload_kg`` keeps its meaning: the daemon reads
the identified URDF through ``[arm] urdf`` as any other (docs/arm-identification.md).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from firmware_py.data import Samples
from firmware_py.estimation.selection import REST_SPEED, select
from firmware_py.fileio import atomic_path
from firmware_py.model.arm_gravity import BaseGravity
from firmware_py.model.urdf import Chain, load_chain

ARM_PHASES = ("hold", "arm-approach")  # the phases that are not the moving joint's procedure
CONDITION_LIMIT = 1e-4  # smallest/largest singular value of the scaled gravity columns


@dataclass
class ArmRunData:
    """One run's rows of its moving joint: angles of every joint, the measured current."""

    joint: int  # index in chain order
    q: np.ndarray  # (N, n) every joint's angle at the rows
    qd: np.ndarray
    qdd: np.ndarray
    i: np.ndarray
    source: str = ""


def moving_joint(samples: Samples, nodes: Sequence[int]) -> int:
    """The chain index of the joint that ran the procedure (its rows are not held)."""
    ph = samples["phase"] if samples.has("phase") else None
    if ph is None:
        raise ValueError(f"{samples.source}: no phase column: cannot tell the moving joint")
    own = ~np.isin(ph.astype(str), ARM_PHASES)
    movers = sorted({int(j) for j in samples["joint"][own]})
    if len(movers) != 1:
        raise ValueError(
            f"{samples.source}: expected one joint running a procedure, found {movers or 'none'}"
        )
    if movers[0] not in nodes:
        raise ValueError(f"{samples.source}: joint {movers[0]} is not one of the arm's {nodes}")
    return list(nodes).index(movers[0])


def run_data(
    samples: Samples,
    nodes: Sequence[int],
    phases: Sequence[str] | None = None,
    velocity_source: str = "measured",
    rest_speed: float = REST_SPEED,
) -> ArmRunData:
    """The moving joint's rows in ``phases`` (default: every phase of its procedure), with the
    angle of each other joint at the same instant."""
    k = moving_joint(samples, nodes)
    node = nodes[k]
    if phases is None:
        own = samples["phase"][samples["joint"] == node].astype(str)
        phases = sorted({p for p in own.tolist() if p not in ARM_PHASES})
    sel = select(
        samples, node, rest_speed=rest_speed, phases=phases, velocity_source=velocity_source
    )
    t = sel.state["t"][sel.rows]
    q = np.empty((len(t), len(nodes)))
    for j, n in enumerate(nodes):
        s = samples.joint(n)
        idx = np.searchsorted(s["t"], t)
        ok = (idx < len(s)) & (np.abs(s["t"][np.minimum(idx, len(s) - 1)] - t) < 1e-9)
        if not ok.all():
            raise ValueError(f"{samples.source}: joint {n} has no sample at some of {node}'s times")
        q[:, j] = s["q"][idx]
    return ArmRunData(
        k,
        q,
        sel.state["qd"][sel.rows],
        sel.state["qdd"][sel.rows],
        sel.y[sel.rows],
        samples.source,
    )


@dataclass
class GravityFit:
    """β (``base``: the names, ``expressions``: what each stands for), its standard errors, the
    per-joint nuisance terms, and how well the equations are met."""

    base: BaseGravity
    beta: np.ndarray  # base parameters, payload included [kg·m]
    stderr: np.ndarray
    rms_A: dict[int, float]  # residual RMS per moving joint (chain index)
    samples: int
    condition: float  # smallest/largest singular value of the scaled gravity columns
    nuisance: dict[str, float] = field(default_factory=dict)
    sources: list[str] = field(default_factory=list)

    def as_json(self) -> dict[str, Any]:
        return {
            "base_parameters": [
                {"name": n, "value": float(v), "stderr": float(e), "is": x}
                for n, v, e, x in zip(
                    self.base.names, self.beta, self.stderr, self.base.expressions(), strict=True
                )
            ],
            "residual_rms_A": {str(k + 1): v for k, v in self.rms_A.items()},
            "samples": self.samples,
            "condition": self.condition,
            "nuisance": self.nuisance,
            "data": self.sources,
        }


def fit_gravity(runs: Sequence[ArmRunData], base: BaseGravity, ktn: Sequence[float]) -> GravityFit:
    """One least-squares solve of every run's equations (see the module docstring)."""
    if not runs:
        raise ValueError("no runs to fit")
    ktn_a = np.asarray(ktn, float)
    p = len(base.base)
    joints = sorted({r.joint for r in runs})
    names = [f"{w}.joint{k + 1}" for k in joints for w in ("offset_A", "pos_A", "neg_A", "visc")]
    names += [f"inertia_A_s2.run{r}" for r in range(len(runs))]
    cols = p + 4 * len(joints) + len(runs)
    blocks, ys, owner = [], [], []
    for r, run in enumerate(runs):
        x = np.zeros((len(run.i), cols))
        x[:, :p] = base.matrix(run.q)[:, run.joint, :] / ktn_a[run.joint]
        c = p + 4 * joints.index(run.joint)
        sg = np.sign(run.qd)
        x[:, c] = 1.0
        x[:, c + 1] = np.maximum(sg, 0.0)
        x[:, c + 2] = np.minimum(sg, 0.0)
        x[:, c + 3] = run.qd
        x[:, p + 4 * len(joints) + r] = run.qdd
        blocks.append(x)
        ys.append(run.i)
        owner.append(np.full(len(run.i), run.joint))
    X, y, who = np.vstack(blocks), np.concatenate(ys), np.concatenate(owner)
    scale = np.sqrt(np.mean(X * X, axis=0))
    scale = np.where(scale > 0, scale, 1.0)
    Xs = X / scale
    sv = np.linalg.svd(Xs[:, :p], compute_uv=False)
    cond = float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0
    if cond < CONDITION_LIMIT:
        _, _, vt = np.linalg.svd(Xs[:, :p])
        free = [base.names[j] for j in np.argsort(-np.abs(vt[-1]))[:3]]
        raise ValueError(
            f"the runs do not excite every gravity base parameter (condition {cond:.2g}); "
            f"least determined: {', '.join(free)}: add runs of other joints or other held poses"
        )
    theta_s, *_ = np.linalg.lstsq(Xs, y, rcond=None)
    theta = theta_s / scale
    resid = y - X @ theta
    dof = max(len(y) - cols, 1)
    sigma2 = float(resid @ resid) / dof
    cov = sigma2 * np.linalg.pinv(Xs.T @ Xs)
    stderr = np.sqrt(np.clip(np.diag(cov), 0, None)) / scale
    rms = {k: float(np.sqrt(np.mean(resid[who == k] ** 2))) for k in joints}
    return GravityFit(
        base,
        theta[:p],
        stderr[:p],
        rms,
        len(y),
        cond,
        {n: float(v) for n, v in zip(names, theta[p:], strict=True)},
        [r.source for r in runs],
    )


def link_parameters(
    fit_beta: np.ndarray,
    base: BaseGravity,
    payload_kg: float,
    payload_com_m: Sequence[float],
) -> np.ndarray:
    """The links' standard parameters π (payload taken out) whose base parameters, with the
    announced payload put back on, are ``fit_beta``; dependent parameters from the URDF."""
    reg = base.regressor
    prior = reg.standard()
    payload_pi = reg.standard(payload_kg, payload_com_m) - prior
    return base.standard_from(np.asarray(fit_beta) - base.of_standard(payload_pi), prior)


def write_urdf(
    source: str | Path, chain: Chain, pi: np.ndarray, out: str | Path, note: str
) -> Path:
    """``source`` with each moving link's inertial origin moved so that its body's first
    moment is the one of ``pi`` (mass, rotational inertia about the centre of mass and every
    other element as they were; comments kept). ``note`` goes into a comment at the top."""
    src = Path(source)
    if not src.exists():
        from firmware_py.model.urdf import ROBOT_DIR

        src = ROBOT_DIR / f"{source}.urdf"
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    root = ET.fromstring(src.read_text(), parser=parser)
    links = {el.get("name"): el for el in root.findall("link")}
    for i, (joint, body) in enumerate(zip(chain.joints, chain.bodies, strict=True)):
        want = np.asarray(pi[4 * i : 4 * i + 3], float)
        delta = want - body.mass * body.com
        if not np.any(np.abs(delta) > 1e-12):
            continue
        el = links[joint.child]
        inertial = el.find("inertial")
        mass_el = inertial.find("mass") if inertial is not None else None
        m = float(mass_el.get("value", "0")) if mass_el is not None else 0.0
        if inertial is None or m <= 0:
            raise ValueError(
                f"{src}: link {joint.child} has no mass to carry the identified first moment "
                f"{want.tolist()} kg·m"
            )
        org = inertial.find("origin")
        if org is None:
            org = ET.SubElement(inertial, "origin")
        xyz = np.array([float(v) for v in org.get("xyz", "0 0 0").split()])
        new = xyz + delta / m
        org.set("xyz", " ".join(repr(float(v)) for v in new))  # round-trips exactly
    comment = ET.Comment(f" {note} ")
    comment.tail = "\n  "
    root.insert(0, comment)
    text = '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
    out_p = Path(out)
    with atomic_path(out_p) as tmp:
        Path(tmp).write_text(text)
    return out_p


def true_base(urdf: str | Path, payload_kg: float, payload_com_m: Sequence[float]) -> np.ndarray:
    """β of a URDF and payload (for a check against a known arm, as the emulator's)."""
    chain = load_chain(urdf)
    b = BaseGravity.of(chain)
    return b.of_standard(b.regressor.standard(payload_kg, payload_com_m))


def format_fit(fit: GravityFit, reference: np.ndarray | None = None) -> str:
    """The table of β (and, with ``reference``, the URDF's values beside them)."""
    head = f"{'base parameter':<18} {'identified':>12} {'± 1σ':>10}"
    if reference is not None:
        head += f" {'URDF':>12}"
    lines = [head]
    for j, n in enumerate(fit.base.names):
        line = f"{n:<18} {fit.beta[j]:>12.5f} {fit.stderr[j]:>10.2g}"
        if reference is not None:
            line += f" {reference[j]:>12.5f}"
        lines.append(line)
    rms = ", ".join(f"joint {k + 1} {v * 1e3:.1f} mA" for k, v in fit.rms_A.items())
    lines.append(f"residual RMS: {rms}; {fit.samples} samples; condition {fit.condition:.2g}")
    return "\n".join(lines)


@dataclass
class PayloadFit:
    """A payload seen by the gravity fit, the links taken as the URDF says."""

    mass_kg: float
    com_m: tuple[float, float, float]  # in the tool frame, as `firmware-py payload --com`
    residual: float  # |β − β(links + payload)| left [kg·m]: large when the links are wrong


def fit_payload(beta: np.ndarray, base: BaseGravity) -> PayloadFit:
    """The point payload (mass, centre of mass) whose base parameters, added to the URDF's
    links, come closest to ``beta``. Why it is identifiable when the links are known: the
    payload's mass enters β through the masses folded into the first moments of the links
    before the tool (mz.link2 + 0.42·m.link6 + …), its first moment through the tip's own."""
    reg = base.regressor
    n = reg.n
    cols = range(4 * (n - 1), 4 * n)  # mx, my, mz, m of the last body
    A = np.column_stack([base.of_standard(np.eye(4 * n)[c]) for c in cols])
    target = np.asarray(beta, float) - base.of_standard(reg.standard())
    if np.linalg.matrix_rank(A, tol=1e-9 * np.abs(A).max()) < 4:
        raise ValueError(
            "this arm's gravity cannot tell the payload's mass from its centre of mass"
        )
    x, *_ = np.linalg.lstsq(A, target, rcond=None)
    m = float(x[3])
    if not m > 1e-6:
        raise ValueError(f"the data shows no payload (fitted mass {m:.3g} kg)")
    chain = reg.chain
    c_body = x[:3] / m  # in the last body's frame
    com = chain.tip_R.T @ (c_body - chain.tip_p)
    resid = float(np.linalg.norm(A @ x - target))
    return PayloadFit(m, (float(com[0]), float(com[1]), float(com[2])), resid)
