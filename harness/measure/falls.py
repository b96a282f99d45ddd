"""A falling or holding trial's step cost against a standing one's (the bench's ``fall_cost``, ``hold_cost``).

:func:`fall_bench` runs the first trials of a cell round-robin, each several times without a log, keeps each
trial's least wall time, checks that the runs agree, and breaks the steps' cost down by QP status.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from balance_harness.controllers.base import QPStatus

#: trials of the falling-trial bench (:func:`fall_bench`): the first of its cell, classic controller
FALL_TRIALS = 8
#: runs of each of those trials, round-robin over the trials; the run with the least wall time is kept
FALL_REPEATS = 3


class NondeterministicTrialError(RuntimeError):
    """Two runs of the same trial in the bench had different outcomes (a trial must be deterministic)."""


#: names of the QP statuses in :func:`fall_bench`'s breakdown
# (:class:`balance_harness.controllers.base.QPStatus`'s, in
#: lower case); steps whose controller reports no status are ``"unreported"``
_STATUS_NAMES = {**{int(s): s.name.lower() for s in QPStatus}, -1: "unreported"}


class _StepCosts:
    """A step recorder that keeps each step's time stamp and QP diagnostics (:func:`fall_bench`).

    A :class:`balance_harness.logs.recorder.StepRecorder`: for each step, the time it was recorded at and the
    controller's QP status, solve time and iterations. Its arrays are allocated once; nothing is formatted
    or written during the trial.

    Args:
        n_steps: the trial's control steps (at most).
    """

    flush_every = 1 << 30  # never: there is nothing to make durable

    def __init__(self, n_steps: int) -> None:
        self.stamp = np.zeros(n_steps)  # perf_counter at each record [s]
        self.status = np.full(n_steps, -1, dtype=np.int64)  # QPStatus, -1: not reported
        self.solve = np.zeros(n_steps)  # the QP's wall time [s] (0 when not reported)
        self.iterations = np.zeros(n_steps)  # the QP's iterations (0 when not reported)
        self.k = 0

    def record(self, t: float, q: np.ndarray, v: np.ndarray, out: Any, *rest: Any) -> None:
        """Keep this step's time stamp and QP diagnostics (the other arguments are not used)."""
        k = self.k
        self.stamp[k] = time.perf_counter()
        d = out.diagnostics
        if d is not None and d.qp_status is not None:
            self.status[k] = int(d.qp_status)
            self.solve[k] = d.qp_solve_time or 0.0
            self.iterations[k] = d.qp_iterations or 0
        self.k = k + 1

    def flush(self) -> None:
        """Nothing to flush."""

    def close(self, summary: Any = None) -> None:
        """Nothing to close."""


def _status_costs(recs: list[_StepCosts]) -> dict[str, dict[str, float]]:
    """Medians per QP status over the steps of some trials (:func:`fall_bench`'s ``by_status``).

    A step's wall time is the time between its record and the previous one (so each trial's first step
    is left out): MuJoCo's step of the step before, then this step's sensing and controller.

    Returns:
        Per status name: ``steps``, and the medians ``step_us`` (a step's wall time), ``qp_us`` (its QP
        solves, as the controller reports them), ``outside_qp_us`` (the step's wall time but its QP
        solves: model terms, the QP's assembly, MuJoCo, the harness) and ``iterations`` (of its QPs).
    """
    parts = [
        (np.diff(r.stamp[: r.k]), r.status[1 : r.k], r.solve[1 : r.k], r.iterations[1 : r.k]) for r in recs
    ]
    if not parts:
        return {}
    wall, status, solve, iters = (np.concatenate(x) for x in zip(*parts, strict=True))
    out: dict[str, dict[str, float]] = {}
    for code, name in _STATUS_NAMES.items():
        sel = status == code
        if sel.any():
            out[name] = {
                "steps": int(sel.sum()),
                "step_us": float(np.median(wall[sel])) * 1e6,
                "qp_us": float(np.median(solve[sel])) * 1e6,
                "outside_qp_us": float(np.median(wall[sel] - solve[sel])) * 1e6,
                "iterations": float(np.median(iters[sel])),
            }
    return out


def fall_bench(
    scenario: Any,
    trials: int = FALL_TRIALS,
    controller: str = "classic",
    holding: bool = False,
    repeats: int = FALL_REPEATS,
) -> dict[str, Any]:
    """Cost of the trials that fall, or that hold steps, against the trials that stand (module docstring).

    Args:
        scenario: the scenario (its grid's cell with the largest mass, then CoM, errors is run).
        trials: trials ``0 … trials − 1`` of that cell, no log.
        controller: the controller run.
        holding: compare the trials that held at least one step (``qp_failures > 0``) with those that
            stood; False: the trials that fell. A standing trial neither fell, held a step nor relaxed one
            (a trial that relaxed its QP for thousands of steps and stood is not the cheap case).
        repeats: runs of each trial, ``≥ 1``, round-robin; the run with the least wall time is kept (and
            one run more for ``by_status``).

    Returns:
        ``cell`` ``[%, mm]``, ``controller``, per trial ``fell``, ``held`` (held steps), ``relaxed``
        (relaxed steps), ``steps``, ``wall_s`` [s] and ``control_s`` (its controller's steps [s]), the
        medians ``falling_step_ms`` (or ``holding_step_ms``) and ``standing_step_ms`` (wall time per
        control step [ms]), ``step_ratio`` and ``trial_ratio`` (over standing), and the step's ratio split
        into ``controller_step_ratio`` and ``rest_step_ratio`` (the wall time but the controller's); the
        ratios are None unless both kinds occurred. ``by_status``: for the falling (or holding) trials and
        for the standing ones, the medians of their steps per QP status (:func:`_status_costs`), from one
        more run of each trial with a recorder of its steps.

    Raises:
        NondeterministicTrialError: two runs of a trial differ in their steps, fall, held or relaxed steps.
        ValueError: ``repeats < 1``.
    """
    from balance_harness.trial.loop import run_trial
    from balance_harness.trial.spec import TrialSpec, trial_seed

    if repeats < 1:
        raise ValueError(f"repeats = {repeats}: must be ≥ 1")
    cells = scenario.cells
    ci = max(range(len(cells)), key=lambda i: cells[i])
    mass, com = cells[ci]
    specs = [
        TrialSpec(
            scenario, controller, mass, com, trial_seed(scenario.uncertainty.seed, ci, k), cell=ci, trial=k
        )
        for k in range(trials)
    ]
    outcome: list[tuple[bool, int, int, int]] = []  # each trial's (fell, held, relaxed, steps)
    best: list[tuple[float, float]] = []  # each trial's least wall time [s], with its controller time [s]
    recs: list[_StepCosts] = []  # each trial's recorded run
    n_steps = scenario.control_steps
    # ``repeats`` timed runs, then one more of each trial recording its steps for the breakdown by QP
    # status (apart from the timed runs: the recorder's calls are the harness's, not the trial's)
    for rep in range(repeats + 1):
        for k, spec in enumerate(specs):
            rec = _StepCosts(n_steps) if rep == repeats else None
            r = run_trial(spec, recorder=rec)
            o = (
                bool(r["fell"]),
                int(r.get("qp_failures") or 0),
                int(r.get("qp_relaxed") or 0),
                int(r["steps"]),
            )
            w = (float(r["wall_time_s"]), float(r["control_time_s"]))
            if rep == 0:
                outcome.append(o)
                best.append(w)
                continue
            if o != outcome[k]:
                which = "its recorded run" if rec is not None else f"run {rep + 1}"
                raise NondeterministicTrialError(
                    f"trial {k} of cell {mass:g} %/{com:g} mm ({controller}): (fell, held, relaxed, steps) "
                    f"{outcome[k]} in its first run, {o} in {which}"
                )
            if rec is None:
                best[k] = min(best[k], w)
            else:
                recs.append(rec)
    fell, held, relaxed, steps = ([o[i] for o in outcome] for i in range(4))
    walls = [w for w, _ in best]
    controls = [c for _, c in best]

    kind = "holding" if holding else "falling"
    out: dict[str, Any] = {
        "cell": [mass, com],
        "controller": controller,
        "repeats": repeats,
        "fell": fell,
        "held": held,
        "relaxed": relaxed,
        "steps": steps,
        "wall_s": walls,
        "control_s": controls,
        f"{kind}_step_ms": None,
        "standing_step_ms": None,
        "step_ratio": None,
        "trial_ratio": None,
        "controller_step_ratio": None,
        "rest_step_ratio": None,
    }
    # the trials compared: those that fell (or held a step), and those that neither fell, held nor relaxed
    picked = [k for k, (f, h, _, n) in enumerate(outcome) if (h > 0 if holding else f) and n > 0]
    standing = [k for k, (f, h, rl, n) in enumerate(outcome) if not (f or h or rl) and n > 0]
    out["by_status"] = {
        kind: _status_costs([recs[k] for k in picked]),
        "standing": _status_costs([recs[k] for k in standing]),
    }
    if picked and standing:
        p, s = (_cost_medians([(steps[k], *best[k]) for k in ks]) for ks in (picked, standing))
        out.update(
            {
                f"{kind}_step_ms": p["step"] * 1e3,
                "standing_step_ms": s["step"] * 1e3,
                "step_ratio": p["step"] / s["step"],
                "trial_ratio": p["trial"] / s["trial"],
                "controller_step_ratio": p["controller"] / s["controller"],
                "rest_step_ratio": p["rest"] / s["rest"],
            }
        )
    return out


def _cost_medians(trials: list[tuple[int, float, float]]) -> dict[str, float]:
    """Medians of the wall time a step, its controller's and its rest's, and of the wall time a trial [s].

    Args:
        trials: each trial's ``(steps, wall time [s], controller's time [s])``.
    """
    n, w, c = np.array(trials, dtype=float).T  # (trials,) each
    return {
        "step": float(np.median(w / n)),
        "controller": float(np.median(c / n)),
        "rest": float(np.median((w - c) / n)),
        "trial": float(np.median(w)),
    }
