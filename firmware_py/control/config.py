"""The robot configuration: bus, rate, joints and their limits, mode, model file.

A TOML file (shipped examples in firmware_py/configs/). Every field is checked on load and an
error names the file, the field and what was expected, because a daemon that starts with a
wrong limit is dangerous. The bus load the configuration implies is checked here too.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from firmware_py.control.arm import CollisionConfig
from firmware_py.control.setpoint_pack import LAYOUTS
from firmware_py.control.shaping import FrictionShaping
from firmware_py.model import Mode
from firmware_py.protocol import (
    DEFAULT_STATUS_HZ,
    BusOverloadError,
    Codec,
    FrameKind,
    FrameRate,
    LoadReport,
    check_load,
    default_codec,
    layout_rates,
    plan_load,
)

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


def _packed_ranges(layout: str) -> dict[str, float]:
    """What the packed layouts' frames carry, from the DBC: |q̇|, |I| and |q| at most."""
    c = default_codec()
    fb = {s.name: s for s in c.layout(FrameKind.FEEDBACK, 1).signals}
    kind = FrameKind.SETPOINT_ALL if layout == "fd" else FrameKind.SETPOINT_GROUP
    sp = {s.name: s for s in c.layout(kind, 0 if layout == "fd" else 1).signals}["current_1"]
    return {
        "velocity": min(-fb["velocity"].minimum, fb["velocity"].maximum),
        "current": min(-sp.minimum, sp.maximum),
        "q_abs": min(-fb["position"].minimum, fb["position"].maximum),
    }


class ConfigError(ValueError):
    """A configuration that cannot be used; the message says where and why."""


@dataclass(frozen=True)
class JointLimits:
    q_min: float = -math.pi  # rad
    q_max: float = math.pi  # rad
    velocity: float = 2.0  # rad/s, |q̇| above it is a runaway: e-stop
    current: float = 5.0  # A, commands are clamped to ±current
    slew_A_per_s: float = 200.0  # A/s, the most the command may change per second
    # rad/s², a change of the reported velocity faster than this is no joint's: an encoder or
    # frame fault (a 1 rad/s step in 1 ms is 1000 rad/s²), e-stop
    accel: float = 1000.0


@dataclass(frozen=True)
class BusConfig:
    """One of several buses (``[[bus]]``): its interface, channel, bit rates and joints."""

    nodes: tuple[int, ...]
    interface: str = "virtual"
    channel: str = "firmware_py"
    bitrate: int | None = None
    data_bitrate: int | None = None


@dataclass(frozen=True)
class JointConfig:
    node: int
    limits: JointLimits = field(default_factory=JointLimits)
    name: str = ""
    # the drive, for an arm's g(q) → current and its collision residual (see [arm])
    kt_Nm_A: float | None = None
    gear_ratio: float | None = None
    rotor_inertia_kgm2: float = 0.0
    # the motor's winding resistance (at resistance_ref_C) and back-EMF constant, from its data
    # sheet: the stuck-encoder check's back-EMF speed (V − R·i)/(Kb·N) needs them and
    # gear_ratio; without them a stuck encoder is seen only when the bridge saturates
    resistance_ohm: float | None = None
    kb_Vs_rad: float | None = None
    resistance_ref_C: float = 25.0

    @property
    def has_motor_data(self) -> bool:
        """R, Kb and N are given: the back-EMF stuck-encoder check runs for this joint."""
        return (
            self.resistance_ohm is not None
            and self.kb_Vs_rad is not None
            and self.gear_ratio is not None
        )

    @property
    def kt_link(self) -> float:
        """Kt·N [N·m/A]: link torque per motor ampere."""
        if self.kt_Nm_A is None or self.gear_ratio is None:
            raise ConfigError(f"joint {self.node}: an arm needs kt_Nm_A and gear_ratio")
        return self.kt_Nm_A * self.gear_ratio

    @property
    def rotor_link(self) -> float:
        """N²·Jm [kg·m²]: the rotor inertia seen at the link."""
        return (self.gear_ratio or 0.0) ** 2 * self.rotor_inertia_kgm2


@dataclass(frozen=True)
class ArmConfig:
    """``[arm]``: the URDF of the chain (joints in chain order = the [[joints]] order), the
    rigid-body code for g(q), the payload at start-up, the collision monitor's thresholds."""

    urdf: Path
    dynamics: str = "auto"  # own | pinocchio | auto (Pinocchio when installed: faster)
    payload_kg: float = 0.0
    payload_com_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    collision: CollisionConfig = field(default_factory=CollisionConfig)


@dataclass(frozen=True)
class RobotConfig:
    joints: tuple[JointConfig, ...]
    interface: str = "virtual"
    channel: str = "firmware_py"
    bitrate: int | None = None
    layout: str = "separate"  # frames: separate, packed (classic groups) or fd (issue 11)
    data_bitrate: int | None = None  # CAN FD data phase, bit/s (layout fd); None: 5 Mbit/s
    raw_socketcan: bool = True  # SocketCAN: drain/send raw on python-can's socket (issue 11)
    rate_hz: float = 1000.0
    feedback_hz: float | None = None  # encoder and current frames per joint; None = rate_hz
    status_hz: float = DEFAULT_STATUS_HZ
    stale_cycles: int = 3
    mode: Mode = Mode.GRAVITY
    xi: float = 0.5
    model: Path | None = None
    ramp_down_s: float = 0.2
    startup_timeout_s: float = 1.0  # a joint silent this long after start-up is a fault
    shaping: FrictionShaping = field(default_factory=FrictionShaping)  # [friction_shaping]
    arm: ArmConfig | None = None  # a whole arm: g(q) of the chain instead of per-joint gravity
    source: Path | None = None  # the file it was read from
    defaulted: tuple[str, ...] = ()  # "name = value" of every limit the file left out
    buses: tuple[BusConfig, ...] = ()  # [[bus]]: several buses; empty: the one bus above

    @property
    def nodes(self) -> tuple[int, ...]:
        return tuple(j.node for j in self.joints)

    @property
    def bus_list(self) -> tuple[BusConfig, ...]:
        """Every bus with its joints: the [[bus]] tables, or the top-level bus with all."""
        if self.buses:
            return self.buses
        return (
            BusConfig(self.nodes, self.interface, self.channel, self.bitrate, self.data_bitrate),
        )

    def limits(self, node: int) -> JointLimits:
        return next(j.limits for j in self.joints if j.node == node)

    def with_overrides(self, **kw: Any) -> RobotConfig:
        """A copy with command-line overrides (None values are ignored)."""
        kw = {k: v for k, v in kw.items() if v is not None}
        if "mode" in kw:
            kw["mode"] = Mode(kw["mode"])
        # a setting given here is no default any more (it was printed as "default: k = v")
        defaulted = tuple(ln for ln in self.defaulted if ln.split(" = ")[0] not in kw)
        cfg = replace(self, **kw, defaulted=defaulted)
        cfg.validate()
        return cfg

    def with_limits(self, **kw: float | None) -> RobotConfig:
        """A copy with every joint's limits overridden (``firmware-py run --velocity-limit``
        and friends; None values are ignored)."""
        kw = {k: v for k, v in kw.items() if v is not None}
        if not kw:
            return self
        joints = tuple(replace(j, limits=replace(j.limits, **kw)) for j in self.joints)
        defaulted = []  # a limit given here is no default any more
        for line in self.defaulted:
            if line.startswith("joint ") and ": " in line:
                head, items = line.split(": ", 1)
                left = [x for x in items.split(", ") if x.split(" = ")[0] not in kw]
                if left:
                    defaulted.append(f"{head}: {', '.join(left)}")
            else:
                defaulted.append(line)
        cfg = replace(self, joints=joints, defaulted=tuple(defaulted))
        cfg.validate()
        return cfg

    def validate(self) -> None:
        where = str(self.source or "config")
        if not self.joints:
            raise ConfigError(f"{where}: no [[joints]]")
        nodes = self.nodes
        if len(set(nodes)) != len(nodes):
            raise ConfigError(f"{where}: duplicate joint nodes {sorted(nodes)}")
        for n in nodes:
            if not 1 <= n <= 16:
                raise ConfigError(f"{where}: joint node {n} outside 1..16 (the DBC's nodes)")
        if not 1.0 <= self.rate_hz <= 10_000.0:
            raise ConfigError(f"{where}: rate_hz = {self.rate_hz} outside 1..10000")
        if self.stale_cycles < 1:
            raise ConfigError(f"{where}: stale_cycles must be at least 1")
        fb = self.feedback_hz or self.rate_hz
        if fb <= 0 or self.stale_cycles < math.ceil(self.rate_hz / fb - 1e-9):
            raise ConfigError(
                f"{where}: feedback at {fb:g} Hz arrives every {self.rate_hz / fb:g} cycles, "
                f"more than stale_cycles = {self.stale_cycles}: raise stale_cycles or feedback_hz"
            )
        if self.bitrate is not None and self.bitrate <= 0:
            raise ConfigError(f"{where}: bitrate must be positive")
        if self.layout not in LAYOUTS:
            raise ConfigError(f"{where}: layout = {self.layout!r}; use one of {list(LAYOUTS)}")
        if self.data_bitrate is not None and self.data_bitrate <= 0:
            raise ConfigError(f"{where}: data_bitrate must be positive")
        if self.buses:
            on = [n for b in self.buses for n in b.nodes]
            if sorted(on) != sorted(nodes):
                raise ConfigError(
                    f"{where}: [[bus]] nodes {sorted(on)} must list every joint {sorted(nodes)} "
                    "exactly once"
                )
            for b in self.buses:
                if b.bitrate is not None and b.bitrate <= 0:
                    raise ConfigError(f"{where}: bus {b.channel}: bitrate must be positive")
        fb_lim = _packed_ranges(self.layout) if self.layout != "separate" else None
        try:
            self.shaping.validate(f"{where}: friction_shaping")
        except ValueError as e:
            raise ConfigError(str(e)) from None
        if not 0.0 < self.xi < 1.0:
            raise ConfigError(f"{where}: xi = {self.xi}: the friction share needs 0 < xi < 1")
        for name in ("status_hz", "ramp_down_s", "startup_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{where}: {name} = {v} must be a positive number")
        if self.feedback_hz is not None and not (
            math.isfinite(self.feedback_hz) and self.feedback_hz > 0
        ):
            raise ConfigError(f"{where}: feedback_hz = {self.feedback_hz} must be positive")
        enc = {s.name: s for s in default_codec().layout(FrameKind.ENCODER, 1).signals}
        q_lo, q_hi = enc["position"].minimum, enc["position"].maximum
        v_hi = min(-enc["velocity"].minimum, enc["velocity"].maximum)
        for j in self.joints:
            lim = j.limits
            if not lim.q_min < lim.q_max:
                raise ConfigError(f"{where}: joint {j.node}: q_min must be below q_max")
            for name in ("velocity", "current", "slew_A_per_s", "accel"):
                if not getattr(lim, name) > 0:
                    raise ConfigError(f"{where}: joint {j.node}: limits.{name} must be positive")
            if not q_lo <= lim.q_min < lim.q_max <= q_hi:
                raise ConfigError(
                    f"{where}: joint {j.node}: limits [{lim.q_min}, {lim.q_max}] rad outside the "
                    f"encoder frame's range [{q_lo}, {q_hi}]"
                )
            if lim.velocity >= v_hi:
                raise ConfigError(
                    f"{where}: joint {j.node}: limits.velocity = {lim.velocity} rad/s is not "
                    f"below the encoder frame's range ±{v_hi}"
                )
            if lim.current > 30.0:
                raise ConfigError(f"{where}: joint {j.node}: current limit above the DBC's 30 A")
            for name in ("resistance_ohm", "kb_Vs_rad", "gear_ratio"):
                v = getattr(j, name)
                if v is not None and not (v > 0 and math.isfinite(v)):
                    raise ConfigError(f"{where}: joint {j.node}: {name} = {v} must be > 0")
            if not math.isfinite(j.resistance_ref_C):
                raise ConfigError(f"{where}: joint {j.node}: resistance_ref_C must be finite")
            if self.arm is not None:
                for name in ("kt_Nm_A", "gear_ratio"):
                    v = getattr(j, name)
                    if v is None or not v > 0:
                        raise ConfigError(f"{where}: joint {j.node}: [arm] needs {name} > 0")
                if not j.rotor_inertia_kgm2 >= 0:
                    raise ConfigError(f"{where}: joint {j.node}: rotor_inertia_kgm2 must be >= 0")
            if fb_lim is not None:
                for name in ("velocity", "current"):
                    top = fb_lim[name]
                    if getattr(lim, name) > top:
                        raise ConfigError(
                            f"{where}: joint {j.node}: limits.{name} = {getattr(lim, name)} is "
                            f"beyond what the {self.layout} layout's frames carry ({top}): "
                            'lower it or use layout = "separate"'
                        )
                if max(abs(lim.q_min), abs(lim.q_max)) > fb_lim["q_abs"]:
                    raise ConfigError(
                        f"{where}: joint {j.node}: position limits beyond ±{fb_lim['q_abs']} rad, "
                        f"what the {self.layout} layout's Feedback frame carries"
                    )

    # --- bus load -------------------------------------------------------------------------
    def frame_rates(
        self, codec: Codec | None = None, nodes: tuple[int, ...] | None = None
    ) -> list[FrameRate]:
        """Frames per second of ``nodes`` (default: all) in the configured layout."""
        return layout_rates(
            codec or default_codec(),
            self.nodes if nodes is None else nodes,
            self.layout,
            self.rate_hz,
            self.feedback_hz or self.rate_hz,
            self.status_hz,
        )

    def bus_load(self, codec: Codec | None = None) -> tuple[LoadReport, list[str]]:
        """The load report and its warnings (the busiest bus when there are several); raises
        BusOverloadError when any bus is over 100%."""
        loads = self.bus_loads(codec)
        report = max((r for _, r, _ in loads), key=lambda r: r.load)
        return report, [w for _, _, ws in loads for w in ws]

    def bus_loads(
        self, codec: Codec | None = None
    ) -> list[tuple[BusConfig, LoadReport, list[str]]]:
        """The start-up check over every bus: (bus, report, warnings) each; raises
        BusOverloadError naming the bus when one is over 100%."""
        out = []
        for b in self.bus_list:
            report = plan_load(
                self.frame_rates(codec, b.nodes), b.bitrate, b.data_bitrate or self.data_bitrate
            )
            try:
                warnings = check_load(report)
            except BusOverloadError as e:
                raise BusOverloadError(f"bus {b.interface}:{b.channel}: {e}") from None
            if len(self.bus_list) > 1:
                warnings = [f"bus {b.interface}:{b.channel}: {w}" for w in warnings]
            out.append((b, report, warnings))
        return out


# --- reading --------------------------------------------------------------------------------
_TOP = {
    "interface": str,
    "channel": str,
    "bitrate": int,
    "layout": str,
    "data_bitrate": int,
    "raw_socketcan": bool,
    "rate_hz": float,
    "feedback_hz": float,
    "status_hz": float,
    "stale_cycles": int,
    "mode": str,
    "xi": float,
    "model": str,
    "ramp_down_s": float,
    "startup_timeout_s": float,
}


def _typed(where: str, key: str, value: Any, typ: type) -> Any:
    if typ is float and isinstance(value, int | float) and not isinstance(value, bool):
        if not math.isfinite(value):
            raise ConfigError(f"{where}: {key} = {value!r} is not a finite number")
        return float(value)
    if typ is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if typ is str and isinstance(value, str):
        return value
    if typ is bool and isinstance(value, bool):
        return value
    raise ConfigError(f"{where}: {key} = {value!r} should be a {typ.__name__}")


def config_from_dict(
    d: dict[str, Any], where: str = "config", base: Path | None = None
) -> RobotConfig:
    """Build and validate a RobotConfig; relative model paths are relative to ``base``."""
    known = set(_TOP) | {"joints", "comment", "limits", "friction_shaping", "bus", "arm"}
    extra = sorted(set(d) - known)
    if extra:
        raise ConfigError(f"{where}: unknown keys {extra}; known: {sorted(known)}")
    kw: dict[str, Any] = {k: _typed(where, k, d[k], t) for k, t in _TOP.items() if k in d}
    if "mode" in kw:
        try:
            kw["mode"] = Mode(kw["mode"])
        except ValueError:
            raise ConfigError(
                f"{where}: mode = {kw['mode']!r}; use one of {[m.value for m in Mode]}"
            ) from None
    if "model" in kw:
        p = Path(kw["model"])
        kw["model"] = p if p.is_absolute() or base is None else base / p
    if "friction_shaping" in d:
        kw["shaping"] = _shaping(where, d["friction_shaping"])
    top_limits = d.get("limits", {})
    defaults = _limits(where, "limits", top_limits, JointLimits())
    joints = []
    defaulted: list[str] = []
    raw_joints = d.get("joints", [])
    if not isinstance(raw_joints, list):
        raise ConfigError(f"{where}: joints must be an array of tables ([[joints]])")
    for i, j in enumerate(raw_joints):
        jw = f"{where}: joints[{i}]"
        if not isinstance(j, dict) or "node" not in j:
            raise ConfigError(f"{jw}: needs node = <1..16>")
        drive = {
            "kt_Nm_A",
            "gear_ratio",
            "rotor_inertia_kgm2",
            "resistance_ohm",
            "kb_Vs_rad",
            "resistance_ref_C",
        }
        extra = sorted(set(j) - {"node", "limits", "name"} - drive)
        if extra:
            raise ConfigError(f"{jw}: unknown keys {extra}")
        node = _typed(jw, "node", j["node"], int)
        own = j.get("limits", {})
        lim = _limits(jw, "limits", own, defaults)
        dk = {k: _typed(jw, k, j[k], float) for k in drive if k in j}
        joints.append(JointConfig(node, lim, str(j.get("name", "")), **dk))
        given = set(top_limits) | set(own if isinstance(own, dict) else {})
        missing = [
            f"{k} = {getattr(lim, k):g}" for k in JointLimits.__dataclass_fields__ if k not in given
        ]
        if missing:
            defaulted.append(f"joint {node} limits: " + ", ".join(missing))
    for k in ("stale_cycles", "ramp_down_s", "startup_timeout_s"):
        if k not in d:
            defaulted.append(f"{k} = {RobotConfig.__dataclass_fields__[k].default}")
    buses = []
    raw_buses = d.get("bus", [])
    if not isinstance(raw_buses, list):
        raise ConfigError(f"{where}: bus must be an array of tables ([[bus]])")
    for i, b in enumerate(raw_buses):
        bw = f"{where}: bus[{i}]"
        if not isinstance(b, dict) or not isinstance(b.get("nodes"), list):
            raise ConfigError(f"{bw}: needs nodes = [..]")
        extra = sorted(
            set(b) - {"nodes", "interface", "channel", "bitrate", "data_bitrate", "name"}
        )
        if extra:
            raise ConfigError(f"{bw}: unknown keys {extra}")
        buses.append(
            BusConfig(
                tuple(_typed(bw, "nodes", n, int) for n in b["nodes"]),
                _typed(bw, "interface", b.get("interface", kw.get("interface", "virtual")), str),
                _typed(bw, "channel", b.get("channel", b.get("name", f"can{i}")), str),
                _typed(bw, "bitrate", b["bitrate"], int) if "bitrate" in b else kw.get("bitrate"),
                _typed(bw, "data_bitrate", b["data_bitrate"], int) if "data_bitrate" in b else None,
            )
        )
    if "arm" in d:
        kw["arm"] = _arm(where, d["arm"], base)
    cfg = RobotConfig(joints=tuple(joints), buses=tuple(buses), defaulted=tuple(defaulted), **kw)
    replace(cfg, source=Path(where)).validate()  # errors name the file
    return cfg


def _arm(where: str, d: Any, base: Path | None) -> ArmConfig:
    w = f"{where}: [arm]"
    if not isinstance(d, dict) or "urdf" not in d:
        raise ConfigError(f"{w}: needs urdf = <file or shipped robot name>")
    extra = sorted(set(d) - {"urdf", "dynamics", "payload_kg", "payload_com_m", "collision"})
    if extra:
        raise ConfigError(f"{w}: unknown keys {extra}")
    urdf = Path(_typed(w, "urdf", d["urdf"], str))
    if not urdf.is_absolute() and base is not None and (base / urdf).exists():
        urdf = base / urdf
    dyn = _typed(w, "dynamics", d.get("dynamics", "auto"), str)
    if dyn not in ("auto", "own", "pinocchio"):
        raise ConfigError(f"{w}: dynamics = {dyn!r}; use auto, own or pinocchio")
    m = _typed(w, "payload_kg", d.get("payload_kg", 0.0), float)
    com = d.get("payload_com_m", [0.0, 0.0, 0.0])
    if not (m >= 0 and math.isfinite(m)):
        raise ConfigError(f"{w}: payload_kg must be >= 0")
    if not isinstance(com, list) or len(com) != 3:
        raise ConfigError(f"{w}: payload_com_m must be [x, y, z] in m")
    com_t = tuple(_typed(w, "payload_com_m", x, float) for x in com)
    c = d.get("collision", {})
    if not isinstance(c, dict):
        raise ConfigError(f"{w}: collision must be a table")
    fields = set(CollisionConfig.__dataclass_fields__)
    bad = sorted(set(c) - fields)
    if bad:
        raise ConfigError(f"{w}: collision: unknown keys {bad}; known: {sorted(fields)}")
    ck: dict[str, Any] = {}
    for k, v in c.items():
        if k in ("enabled", "compliant_gears"):
            if not isinstance(v, bool):
                raise ConfigError(f"{w}: collision.{k} must be true or false")
            ck[k] = v
        elif k in ("noise_A", "guide_A"):
            vals = v if isinstance(v, list) else [v]
            ck[k] = tuple(_typed(w, f"collision.{k}", x, float) for x in vals)
        else:
            ck[k] = _typed(w, f"collision.{k}", v, float)
    return ArmConfig(urdf, dyn, m, com_t, CollisionConfig(**ck))  # type: ignore[arg-type]


def _limits(where: str, key: str, d: Any, base: JointLimits) -> JointLimits:
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: {key} must be a table")
    names = set(JointLimits.__dataclass_fields__)
    extra = sorted(set(d) - names)
    if extra:
        raise ConfigError(f"{where}: {key}: unknown keys {extra}; known: {sorted(names)}")
    return replace(base, **{k: _typed(where, f"{key}.{k}", v, float) for k, v in d.items()})


def _shaping(where: str, d: Any) -> FrictionShaping:
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: friction_shaping must be a table")
    names = set(FrictionShaping.__dataclass_fields__)
    extra = sorted(set(d) - names)
    if extra:
        raise ConfigError(
            f"{where}: friction_shaping: unknown keys {extra}; known: {sorted(names)}"
        )
    return FrictionShaping(
        **{k: _typed(where, f"friction_shaping.{k}", v, float) for k, v in d.items()}
    )


def load_config(path: str | Path) -> RobotConfig:
    """Read a config file; a bare name (``teo_shoulder``) is looked up among the shipped ones."""
    p = Path(path)
    if not p.exists() and p.suffix == "" and (CONFIG_DIR / f"{p}.toml").exists():
        p = CONFIG_DIR / f"{p}.toml"
    try:
        d = tomllib.loads(p.read_text())
    except FileNotFoundError:
        shipped = sorted(f.stem for f in CONFIG_DIR.glob("*.toml"))
        raise ConfigError(f"{p}: no such config file (shipped: {shipped})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None
    cfg = config_from_dict(d, str(p), p.parent)
    return replace(cfg, source=p)


def make_config(nodes: tuple[int, ...] = (1,), **kw: Any) -> RobotConfig:
    """A config for tests and the demo: default limits unless given; ``motor`` (a mapping of
    JointConfig's drive fields, e.g. resistance_ohm, kb_Vs_rad, gear_ratio) for every joint."""
    limits = kw.pop("limits", JointLimits())
    motor = dict(kw.pop("motor", None) or {})
    cfg = RobotConfig(joints=tuple(JointConfig(n, limits, **motor) for n in nodes), **kw)
    cfg.validate()
    return cfg
