"""``balance-harness gate``: is a code change a refactor? The same states through two versions of the code.

Bit identity is not the gate for changing code (trials are chaotic: a refactor may move the last bits
and flip a fall); physics tolerances are. This command compares what two checkouts compute on the same
states, each in its own process:

1. ``gate record STATES.npz``: run closed-loop trials of a scenario (its cells and seeds, as a batch
   does, through the trial loop itself) and keep the measured state at every control tick;
2. ``gate dump STATES.npz OUT.npz`` (once per checkout): rebuild each trial's true robot, set the
   recorded states one after the other and run every controller on them, tick by tick (so warm starts
   and fallbacks see the trial's history), keeping the QP's data (for controllers built on
   :class:`balance_harness.controllers.qp.BlockQP`; its inequality rows block by block, in the blocks' order,
   so that a change of their layout compares), the torques, the QP status, the diagnostics' arrays and the
   harness's true quantities;
3. ``gate compare A.npz B.npz``: the largest relative difference of each quantity, the torques split by
   QP status; exit status 1 when the QP data or the true quantities differ by more than ``--rtol``
   (default 1e-12) or a step's QP status differs.

The torques of relaxed steps are reported, not gated: the relaxed QP is warm started from the previous
relaxed solution, so its solution carries its history to the solver's tolerance.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from balance_harness.errors import UsageError, check_out_file

QP_FIELDS = ("H", "g", "A", "b", "C", "lo", "up")
TRUE_FIELDS = ("com", "com_vel", "cp", "hand", "points")
#: diagnostics whose first axis is the polygon's rows (padded to this many rows in the dump)
POLYGON_ROWS = 8
_PADDED = ("polygon_B", "polygon_b", "cp_rows_A", "cp_rows_u", "robust_offset")


def _trial_sim(meta: dict[str, Any]) -> tuple[Any, Any, Any]:
    """The scenario, nominal model and true robot (``TrueRobot``) of a recorded trial."""
    from balance_harness.models.mjcf import SimOptions, build_true_model
    from balance_harness.models.nominal import nominal
    from balance_harness.trial.loop import TrueRobot, resolve_errors
    from balance_harness.trial.scenario import loads
    from balance_harness.trial.spec import TrialSpec

    sc = loads(meta["scenario"])
    nom = nominal(sc.robot, sc.rotor_inertia)
    spec = TrialSpec(sc, meta["controller"], meta["mass_error_pct"], meta["com_error_mm"], seed=meta["seed"])
    errors = resolve_errors(spec, nom)
    true = build_true_model(nom.robot, errors, SimOptions(timestep=sc.sim.timestep, friction=sc.sim.friction))
    return sc, nom, TrueRobot(true, nom, nom.robot.hand(sc.task.hand))


class _States:
    """A ``run_trial`` recorder keeping the measured state of every step (Pinocchio ``q``, ``v``)."""

    flush_every = 10**9

    def __init__(self) -> None:
        self.q: list[np.ndarray] = []
        self.v: list[np.ndarray] = []

    def record(self, t: float, q: np.ndarray, v: np.ndarray, out: Any, /, *args: Any) -> None:
        self.q.append(q.copy())
        self.v.append(v.copy())

    def flush(self) -> None:
        pass

    def close(self, summary: Any = None, /) -> None:
        pass


def record(scenario_path: str, cells: list[int], trials: int, ticks: int, controller: str, out: Path) -> int:
    """Run the trials and write their states; returns the number of trials recorded.

    Raises:
        UsageError: a bad scenario, cell or controller.
    """
    from dataclasses import replace

    from balance_harness.controllers.base import ControllerError
    from balance_harness.trial.loop import run_trial
    from balance_harness.trial.scenario import load
    from balance_harness.trial.scenario import scenario_path as resolve
    from balance_harness.trial.spec import TrialSpec, trial_seed

    sc = load(scenario_path, [])
    # the scenario's own text, not ``to_toml`` (which writes every parameter, new ones included, so that
    # an older checkout would refuse it)
    text = resolve(scenario_path).read_text()
    if controller not in sc.controllers:
        raise UsageError(f"--controller {controller!r}: not a controller of {scenario_path} {sc.controllers}")
    sc = replace(sc, duration=ticks * sc.control_period)
    arrays: dict[str, Any] = {}  # (savez's keyword arguments)
    metas: list[dict[str, Any]] = []
    for c in cells:
        if not 0 <= c < len(sc.cells):
            raise UsageError(f"--cells {c}: the scenario has cells 0..{len(sc.cells) - 1}")
        mass, com = sc.cells[c]
        for k in range(trials):
            seed = trial_seed(sc.uncertainty.seed, c, k)
            rec = _States()
            try:  # the trial loop itself (a trial that falls is recorded up to its fall)
                run_trial(TrialSpec(sc, controller, mass, com, seed=seed), recorder=rec)
            except ControllerError as exc:
                raise UsageError(str(exc)) from exc
            i = len(metas)
            arrays[f"{i}/q"], arrays[f"{i}/v"] = np.array(rec.q), np.array(rec.v)
            metas.append(
                {
                    "scenario": text,
                    "controller": controller,
                    "mass_error_pct": mass,
                    "com_error_mm": com,
                    "seed": seed,
                }
            )
    out.parent.mkdir(parents=True, exist_ok=True)
    arrays["meta"] = np.array(json.dumps(metas))
    np.savez_compressed(out, **arrays)
    return len(metas)


@dataclass(frozen=True)
class ReplayedStep:
    """One recorded state run through a controller (:func:`replay`).

    Attributes:
        trial: the trial's index in the states file.
        tick: the control tick.
        meta: the trial's scenario text, controller, cell and seed.
        controller: the controller, after its ``compute`` at this state.
        state: the state given to it.
        out: its output.
        true: the harness's true quantities at the state (``TrueRobot.update_true_quantities``).
        nominal: the nominal model.
        scenario: the trial's scenario.
        task: the reach task the controller was reset with.
        q0: the state the controller was reset at (Pinocchio ``q``).  # (nq,)
    """

    trial: int
    tick: int
    meta: dict[str, Any]
    controller: Any
    state: Any
    out: Any
    true: Any
    nominal: Any
    scenario: Any
    task: Any
    q0: np.ndarray


def replay(states: Path, controllers: list[str]) -> Iterator[ReplayedStep]:
    """The recorded states through ``controllers``, tick by tick, one controller after the other.

    Each controller is reset at the trial's first state, as the trial loop does, and sees the trial's
    states in order, so that its warm starts and fallbacks see the trial's history.
    """
    from balance_harness.controllers.base import ControlOutput, RobotState
    from balance_harness.trial.loop import make_controller, reach_task

    rec = np.load(states)
    metas = json.loads(str(rec["meta"]))
    for i, meta in enumerate(metas):
        sc, nom, sim = _trial_sim(meta)
        qs, vs = rec[f"{i}/q"], rec[f"{i}/v"]
        for name in controllers:
            sim.set_state(qs[0], vs[0])
            s0 = sim.read_state()
            task = reach_task(sc, nom, s0.q.copy())
            ctrl = make_controller(name, nom, sc, meta["mass_error_pct"], meta["com_error_mm"], task)
            ctrl.reset(RobotState(s0.q.copy(), s0.v.copy()), task)
            for tick in range(len(qs)):
                sim.set_state(qs[tick], vs[tick])
                state = sim.read_state()
                tq = sim.update_true_quantities()
                out = ctrl.compute(tick * sc.control_period, state)
                out = out if isinstance(out, ControlOutput) else ControlOutput(np.asarray(out))
                yield ReplayedStep(
                    trial=i,
                    tick=tick,
                    meta={**meta, "controller": name},
                    controller=ctrl,
                    state=state,
                    out=out,
                    true=tq,
                    nominal=nom,
                    scenario=sc,
                    task=task,
                    q0=s0.q.copy(),
                )


def dump(states: Path, controllers: list[str], out: Path) -> int:
    """Replay the recorded states through ``controllers`` and write what they and the harness computed.

    Returns:
        The number of steps replayed (trials × controllers × ticks).
    """
    res: dict[str, Any] = {}  # (savez's keyword arguments)
    acc: dict[str, list[np.ndarray]] = {}
    key_of: tuple[int, str] | None = None
    steps = 0

    def flush() -> None:
        if key_of is not None:
            for key, xs in acc.items():
                res[f"{key_of[0]}/{key_of[1]}/{key}"] = np.array(xs)
        acc.clear()

    for step in replay(states, controllers):
        if key_of != (step.trial, step.meta["controller"]):
            flush()
            key_of = (step.trial, step.meta["controller"])
        ctrl, out_, tq = step.controller, step.out, step.true
        row: dict[str, Any] = {"tau": out_.tau}
        for f in TRUE_FIELDS:
            row[f"true_{f}"] = getattr(tq, f)
        B, b = tq.B.copy(), tq.b.copy()  # the polygon's rows in use only
        B[tq.ns :], b[tq.ns :] = 0.0, 0.0
        row["true_B"], row["true_b"] = B, b
        row["true_scalars"] = [tq.ns, tq.base_tilt, tq.sole_tilt, tq.sole_lift]
        blocks = getattr(ctrl, "blocks", None)
        if blocks is not None:
            order = _inequality_rows_by_block(blocks)
            for f in QP_FIELDS:
                x = getattr(blocks.qp, f)
                row[f"qp_{f}"] = x[order] if f in ("C", "lo", "up") else x
        d = out_.diagnostics
        if d is not None:
            row["status"] = -1 if d.qp_status is None else int(d.qp_status)
            for fld in dataclasses.fields(d):
                x = getattr(d, fld.name)
                if isinstance(x, np.ndarray):
                    if fld.name in _PADDED:
                        x = np.concatenate([x, np.zeros((POLYGON_ROWS - len(x), *x.shape[1:]))])
                    row[f"diag_{fld.name}"] = x
        for key, x in row.items():
            acc.setdefault(key, []).append(np.array(x, dtype=float, copy=True))
        steps += 1
    flush()
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **res)
    return steps


def _inequality_rows_by_block(blocks: Any) -> np.ndarray:
    """The indices of the QP's inequality rows, block after block in the blocks' order.

    A :class:`balance_harness.controllers.qp.BlockQP` may lay the rows out in another order (the lazy blocks'
    last): the dump compares the rows of each block, wherever they are.
    """
    rows = [blocks.rows(b.name) for b in blocks.blocks if b.kind == "ineq"]
    return np.concatenate([np.arange(r.start, r.stop) for r in rows] or [np.zeros(0, dtype=np.int64)])


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    """``max |a − b| / max |a|`` over the finite entries below 1e19 (unbounded rows are ±1e20 or inf)."""
    fin = np.isfinite(a) & (np.abs(a) < 1e19)
    if ((~fin) != ~(np.isfinite(b) & (np.abs(b) < 1e19))).any():
        return float("inf")  # a bound became (un)bounded
    if not fin.any():
        return 0.0
    scale = float(np.abs(a[fin]).max())
    return float(np.abs(a[fin] - b[fin]).max() / scale) if scale > 0 else float(np.abs(b[fin]).max())


def compare(a_path: Path, b_path: Path, rtol: float) -> tuple[bool, str]:
    """Compare two dumps (:func:`dump`); returns (the gate passed, the report).

    Raises:
        UsageError: the dumps are not of the same states and controllers.
    """
    A, B = np.load(a_path), np.load(b_path)
    if set(A.files) != set(B.files):
        raise UsageError(
            f"{a_path} and {b_path} hold different quantities: dumps of other states or controllers"
        )
    worst: dict[str, float] = {}
    tau = {"solved": 0.0, "relaxed or held": 0.0}
    status_mismatch = 0
    for key in A.files:
        a, b = A[key], B[key]
        if a.shape != b.shape:
            raise UsageError(f"{key}: shapes {a.shape} and {b.shape} differ")
        kind = key.split("/", 2)[2]
        if kind == "status":
            status_mismatch += int((a != b).sum())
            continue
        worst[kind] = max(worst.get(kind, 0.0), _relative(a, b))
        if kind == "tau":
            status = A[key.replace("/tau", "/status")] if key.replace("/tau", "/status") in A.files else None
            scale = max(float(np.abs(a).max()), 1e-300)
            per_step = np.abs(a - b).max(axis=1) / scale
            solved = status == 0 if status is not None else np.ones(len(a), dtype=bool)
            if solved.any():
                tau["solved"] = max(tau["solved"], float(per_step[solved].max()))
            if (~solved).any():
                tau["relaxed or held"] = max(tau["relaxed or held"], float(per_step[~solved].max()))
    gated = {k: v for k, v in worst.items() if k.startswith(("qp_", "true_"))}
    ok = status_mismatch == 0 and all(v <= rtol for v in gated.values())
    lines = [f"{'quantity':<28}{'max relative difference':>26}"]
    for k, v in sorted(worst.items()):
        mark = "  (gated)" if k in gated else ""
        lines.append(f"{k:<28}{v:>26.3e}{mark}")
    lines.append(
        f"torques of solved steps: {tau['solved']:.3e}; "
        f"of relaxed or held steps: {tau['relaxed or held']:.3e}"
    )
    lines.append(f"steps whose QP status differs: {status_mismatch}")
    lines.append(
        f"gate (QP data and true quantities ≤ {rtol:g}, the same statuses): {'passed' if ok else 'FAILED'}"
    )
    return ok, "\n".join(lines)


def _cells(arg: str) -> list[int]:
    try:
        cells = [int(x) for x in arg.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"--cells {arg!r}: comma-separated cell indices, e.g. 0,3") from None
    if not cells:
        raise UsageError(f"--cells {arg!r}: no cell given; comma-separated cell indices, e.g. 0,3")
    return cells


def cmd_gate(args: argparse.Namespace) -> int:
    """Run ``gate record``, ``gate dump`` or ``gate compare``."""
    if args.gate_command == "record":
        if args.ticks < 1 or args.trials < 1:
            raise UsageError(f"--ticks {args.ticks}, --trials {args.trials}: both must be ≥ 1")
        cells, out = _cells(args.cells), check_out_file(args.out, "OUT")
        n = record(args.scenario, cells, args.trials, args.ticks, args.controller, out)
        print(f"recorded {n} trials × {args.ticks} ticks -> {args.out}")
        return 0
    if args.gate_command == "dump":
        names = [x for x in args.controllers.split(",") if x.strip()]
        if not names:
            raise UsageError(
                f"--controllers {args.controllers!r}: no controller given; comma-separated names"
            )
        steps = dump(Path(args.states), names, check_out_file(args.out, "OUT"))
        print(f"replayed {steps} steps -> {args.out}")
        return 0
    if not args.rtol > 0:
        raise UsageError(f"--rtol {args.rtol}: must be > 0")
    ok, report = compare(Path(args.a), Path(args.b), args.rtol)
    print(report)
    return 0 if ok else 1


def register(sub: argparse._SubParsersAction) -> None:
    """Register ``gate`` and its three steps."""
    p = sub.add_parser("gate", help="the same states through two checkouts: is a change a refactor?")
    steps = p.add_subparsers(dest="gate_command", required=True)
    r = steps.add_parser("record", help="run closed-loop trials, keep the measured state at every tick")
    r.add_argument("out", help="states file (.npz)")
    r.add_argument("--scenario", default="scenarios/reach_far.toml", help="scenario TOML file")
    r.add_argument("--cells", default="0", help="cell indices, comma-separated")
    r.add_argument("--trials", type=int, default=1, help="trials per cell (the batch's seeds)")
    r.add_argument("--ticks", type=int, default=1200, help="control ticks per trial")
    r.add_argument("--controller", default="robust", help="the controller that drives the recorded trials")
    d = steps.add_parser("dump", help="replay recorded states through controllers, keep what they compute")
    d.add_argument("states", help="states file of `gate record`")
    d.add_argument("out", help="dump file (.npz)")
    d.add_argument("--controllers", default="classic,robust,robust_plus", help="comma-separated")
    c = steps.add_parser("compare", help="two dumps of the same states: largest differences, the gate")
    c.add_argument("a", help="dump of the reference code")
    c.add_argument("b", help="dump of the changed code")
    c.add_argument("--rtol", type=float, default=1e-12, help="the gate's relative tolerance")
    p.set_defaults(func=cmd_gate)
