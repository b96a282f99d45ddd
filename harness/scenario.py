"""Scenarios: TOML data validated into frozen dataclasses.

A scenario file has top-level keys and four tables (``[sim]``, ``[task]``, ``[balance]``,
``[uncertainty]``, ``[fall]``). Every field below is optional in the file and has a documented default;
an unknown key, a wrong type or a value out of range is a :class:`ScenarioError` naming the key, the
value and what is allowed. ``--set key=value`` (``duration=1.0``, ``task.kp_reach=200``) overrides any
field after loading, with the same checks.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints


class ScenarioError(ValueError):
    """A scenario field is unknown, of the wrong type, or out of range."""


def _f(default: Any, doc: str, lo: float | None = None, hi: float | None = None, **kw: Any) -> Any:
    """A dataclass field with its documentation and allowed range (inclusive unless ``lo_open``)."""
    meta = {"doc": doc, "lo": lo, "hi": hi, **kw}
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class SimConfig:
    """The simulated (true) world."""

    timestep: float = _f(0.001, "MuJoCo step [s]", 1e-5, 0.01, lo_open=True)
    friction: float = _f(1.0, "floor/sole friction coefficient of the simulator [-]", 0.0, 10.0, lo_open=True)


@dataclass(frozen=True)
class TaskConfig:
    """The reaching task and the posture and force tasks (paper §4.2, Table 1)."""

    target_offset: list[float] = _f(
        [0.3, 0.0, 0.0], "hand target minus initial hand position, world frame [m] (3 numbers)", -3.0, 3.0
    )
    kp_reach: float = _f(10.0, "reaching proportional gain [1/s²]", 0.0, 1e5)
    kd_reach: float = _f(-1.0, "reaching derivative gain [1/s]; < 0 means 2·sqrt(kp_reach)", -1.0, 1e4)
    kp_posture: float = _f(100.0, "posture proportional gain [1/s²]", 0.0, 1e5)
    kd_posture: float = _f(-1.0, "posture derivative gain [1/s]; < 0 means 2·sqrt(kp_posture)", -1.0, 1e4)
    w_reach: float = _f(1.0, "reaching weight [-]", 0.0, 1e6)
    w_posture: float = _f(1e-2, "posture weight [-]", 0.0, 1e6)
    w_force: float = _f(1e-5, "contact moment and tangential force minimization weight [-]", 0.0, 1e6)
    settle_tol: float = _f(
        0.01, "task time: first time the hand is within this distance of the target [m]", 0.0, 1.0
    )


@dataclass(frozen=True)
class BalanceConfig:
    """Contact model and balance constraints of the controllers."""

    mu: float = _f(
        0.3, "friction coefficient of the controller's linearized cones [-]", 0.0, 2.0, lo_open=True
    )
    max_joint_acc: float = _f(10.0, "joint acceleration bound [rad/s²]", 0.0, 1e4, lo_open=True)
    max_joint_vel: float = _f(9.14, "joint velocity bound [rad/s] (also the URDF limit applies)", 0.0, 100.0)
    cp_discretization: str = _f(
        "paper",
        "capture-point prediction: 'paper' (ξ + Δt ξ̇, eq. 2) or 'exact' (Δt²/2 + Δt/ω on c̈, TSID library)",
        choices=("paper", "exact"),
    )
    cp_horizon: float = _f(-1.0, "Δt of eq. (2) [s]; < 0 means the control period", -1.0, 1.0)
    cp_margin: float = _f(
        0.0,
        "the capture-point rows use the support polygon shrunk by this distance [m] (both controllers)",
        0.0,
        0.1,
    )
    slack_weight: float = _f(
        1e4, "weight of the capture-point slack in the relaxed fallback QP [-]", 0.0, 1e12
    )
    robust_bound: str = _f(
        "exact",
        "robust controllers' bound: 'exact' (worst case of the true mass-weighted CoM ratio) or 'paper' "
        "(eqs. 4–6 as written, total mass taken as known)",
        choices=("exact", "paper"),
    )
    qp_solver: str = _f(
        "daqp",
        "QP solver of the TSID controllers: 'daqp' (exact active set; docs/performance.md) or 'proxsuite'",
        choices=("daqp", "proxsuite"),
    )
    wrench_regularization: float = _f(
        1e-8,
        "weight of ‖w‖² on every contact wrench component [1/N²]: keeps the QP's Hessian positive definite",
        0.0,
        1e-2,
    )
    eps_abs: float = _f(1e-6, "QP solver absolute tolerance [-]", 1e-12, 1e-2, lo_open=True)
    max_iter: int = _f(100, "QP solver iteration limit per solve attempt [-]", 1, 100000)


@dataclass(frozen=True)
class UncertaintyConfig:
    """The uncertainty grid (paper Tables 2-3) and the trial count."""

    mass_error_pct: list[float] = _f([10.0, 20.0], "max mass errors of the grid [%]", 0.0, 99.999)
    com_error_mm: list[float] = _f([10.0, 20.0, 40.0], "max CoM errors of the grid [mm]", 0.0, 1000.0)
    trials: int = _f(100, "trials per grid cell [-]", 1, 100000)
    seed: int = _f(0, "base seed: trial k of a cell draws its errors from (seed, cell, k)", 0, 2**63 - 1)
    exact_com_links: list[str] = _f(
        [],
        'links whose CoM the errors leave exact (glob patterns, e.g. ["arm_*", "head_*"]; an ablation): '
        "the robust controllers are told so",
        may_be_empty=True,
    )


@dataclass(frozen=True)
class FallConfig:
    """The fall criterion (physical, fixed before any fall rate was seen; see docs/fall-criterion.md)."""

    com_height_ratio: float = _f(
        0.75, "fell: true CoM height below this fraction of its initial height [-]", 0.0, 1.0
    )
    tip_tilt_deg: float = _f(
        2.0, "tipping starts: a sole tilted from flat by more than this [deg]", 0.0, 90.0
    )
    tip_lift: float = _f(
        0.005, "tipping starts: a sole corner lifted above the floor by more than this [m]", 0.0, 1.0
    )


@dataclass(frozen=True)
class Scenario:
    """A whole experiment."""

    name: str = _f("unnamed", "scenario name")
    description: str = _f("", "free text")
    robot: str = _f("talos", "robot registry key")
    rotor_inertia: bool = _f(
        True, "both models carry the motors' reflected inertia (the robot as built); false: an ablation"
    )
    duration: float = _f(5.0, "trial duration [s]", 0.0, 600.0, lo_open=True)
    control_period: float = _f(0.002, "controller period [s] (paper Table 1: 0.002)", 1e-4, 0.1)
    controllers: list[str] = _f(
        ["classic", "robust", "robust_plus"],
        "controllers compared",
        choices=("classic", "robust", "robust_plus"),
    )
    sim: SimConfig = field(default_factory=SimConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    balance: BalanceConfig = field(default_factory=BalanceConfig)
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)
    fall: FallConfig = field(default_factory=FallConfig)

    @property
    def substeps(self) -> int:
        """Simulator steps per control period."""
        return round(self.control_period / self.sim.timestep)

    @property
    def cells(self) -> list[tuple[float, float]]:
        """Grid cells ``(mass_error_pct, com_error_mm)``, mass-major as in the paper's tables."""
        return [(m, c) for m in self.uncertainty.mass_error_pct for c in self.uncertainty.com_error_mm]

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (TOML-serializable)."""
        return dataclasses.asdict(self)

    def to_toml(self) -> str:
        """The resolved scenario as TOML text (every field, defaults included)."""
        return dump_toml(self.to_dict())


_SECTIONS = {
    "sim": SimConfig,
    "task": TaskConfig,
    "balance": BalanceConfig,
    "uncertainty": UncertaintyConfig,
    "fall": FallConfig,
}


def _check_value(key: str, value: Any, typ: Any, meta: dict[str, Any]) -> Any:
    """Check one value against its field type and metadata; return it normalized (int → float)."""
    origin = get_origin(typ)
    if origin is list:
        (inner,) = get_args(typ)
        if not isinstance(value, list):
            raise ScenarioError(f"{key} = {value!r}: expected a list of {inner.__name__}")
        if key.endswith("target_offset") and len(value) != 3:
            raise ScenarioError(f"{key} = {value!r}: expected exactly 3 numbers [m]")
        if not value and not meta.get("may_be_empty"):
            raise ScenarioError(f"{key} = {value!r}: expected a non-empty list")
        return [_check_value(f"{key}[{i}]", v, inner, meta) for i, v in enumerate(value)]
    if typ is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{key} = {value!r}: expected true or false")
        return value
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"{key} = {value!r}: expected a number")
        value = float(value)
        if not math.isfinite(value):
            raise ScenarioError(f"{key} = {value!r}: expected a finite number")
    elif typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{key} = {value!r}: expected an integer")
    elif typ is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{key} = {value!r}: expected a string")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and hi is not None:
        lo_open = meta.get("lo_open", False)
        if value < lo or value > hi or (lo_open and value == lo):
            br = "(" if lo_open else "["
            raise ScenarioError(f"{key} = {value!r} is out of range: allowed {br}{lo}, {hi}] ({meta['doc']})")
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ScenarioError(f"{key} = {value!r}: allowed values are {', '.join(map(repr, choices))}")
    return value


def _build(cls: type, data: dict[str, Any], prefix: str) -> Any:
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = f"[{prefix[:-1]}]" if prefix else "top level"
        raise ScenarioError(
            f"unknown key '{prefix}{unknown[0]}' ({where}); allowed keys: {', '.join(sorted(fields))}"
        )
    kwargs: dict[str, Any] = {}
    for name, val in data.items():
        f = fields[name]
        if name in _SECTIONS and cls is Scenario:
            if not isinstance(val, dict):
                raise ScenarioError(f"{name} = {val!r}: expected a table [{name}]")
            kwargs[name] = _build(_SECTIONS[name], val, f"{name}.")
        else:
            kwargs[name] = _check_value(prefix + name, val, hints[name], dict(f.metadata))
    return cls(**kwargs)


def _cross_checks(s: Scenario) -> None:
    ratio = s.control_period / s.sim.timestep
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ScenarioError(
            f"control_period = {s.control_period} is not allowed: must be a whole multiple of "
            f"sim.timestep = {s.sim.timestep}"
        )
    if len(set(s.controllers)) != len(s.controllers):
        raise ScenarioError(f"controllers = {s.controllers!r}: each controller may appear once")
    from models.robot import ROBOTS

    if s.robot not in ROBOTS:
        raise ScenarioError(f"robot = {s.robot!r}: known robots are {', '.join(sorted(ROBOTS))}")
    if s.uncertainty.exact_com_links:
        from models.inertial import InertialErrorsError, match_links
        from models.nominal import nominal

        try:
            match_links(nominal(s.robot).links, s.uncertainty.exact_com_links)
        except InertialErrorsError as exc:
            raise ScenarioError(f"uncertainty.exact_com_links: {exc}") from None


def from_dict(data: dict[str, Any]) -> Scenario:
    """Validate a nested dict into a :class:`Scenario`."""
    s = _build(Scenario, data, "")
    _cross_checks(s)
    return s


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``key=value`` where value is TOML (``1.0``, ``[1, 2]``, ``"exact"``); bare words are strings."""
    if "=" not in text:
        raise ScenarioError(f"--set {text!r}: expected key=value, e.g. --set duration=1.0")
    key, raw = text.split("=", 1)
    key = key.strip()
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``--set`` overrides to a raw scenario dict (validated afterwards with the file's checks)."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    for text in overrides:
        key, value = parse_override(text)
        parts = key.split(".")
        if len(parts) == 1:
            out[parts[0]] = value
        elif len(parts) == 2:
            if parts[0] not in _SECTIONS:
                raise ScenarioError(
                    f"--set {key}: unknown table '{parts[0]}'; tables: {', '.join(_SECTIONS)}"
                )
            out.setdefault(parts[0], {})[parts[1]] = value
        else:
            raise ScenarioError(f"--set {key}: keys are 'field' or 'table.field'")
    return out


def load(path: str | Path, overrides: list[str] | None = None) -> Scenario:
    """Load and validate a scenario file, then apply ``--set`` overrides.

    Raises:
        ScenarioError: unreadable file, bad TOML, or a bad field.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario '{path}': {exc.strerror}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario '{path}' is not valid TOML: {exc}") from exc
    data = apply_overrides(data, overrides or [])
    return from_dict(data)


def loads(text: str, overrides: list[str] | None = None) -> Scenario:
    """Like :func:`load`, from TOML text (e.g. the resolved scenario stored in a log)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario text is not valid TOML: {exc}") from exc
    return from_dict(apply_overrides(data, overrides or []))


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


def dump_toml(d: dict[str, Any]) -> str:
    """Minimal TOML writer for scenario dicts (scalars, lists, one level of tables)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for k, v in d.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            lines.extend(f"{kk} = {_toml_value(vv)}" for kk, vv in v.items())
    return "\n".join(lines) + "\n"


def schema_markdown() -> str:
    """Every field with its default, range and meaning, as a Markdown table (for docs/scenarios.md)."""
    rows = ["| key | default | allowed | meaning |", "|---|---|---|---|"]

    def add(cls: type, prefix: str) -> None:
        for f in dataclasses.fields(cls):
            if f.name in _SECTIONS and cls is Scenario:
                continue
            m = f.metadata
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc,operator]
            if m.get("choices"):
                allowed = ", ".join(map(str, m["choices"]))
            elif m.get("lo") is not None:
                allowed = f"{'(' if m.get('lo_open') else '['}{m['lo']}, {m['hi']}]"
            else:
                allowed = "any"
            rows.append(f"| `{prefix}{f.name}` | `{default}` | {allowed} | {m.get('doc', '')} |")

    add(Scenario, "")
    for name, cls in _SECTIONS.items():
        add(cls, f"{name}.")
    return "\n".join(rows) + "\n"
