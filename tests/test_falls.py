"""The falling- and holding-trial bench: per-step costs of the trials that fell against those that stood."""

from types import SimpleNamespace

import numpy as np
import pytest

from balance_harness.controllers.base import ControlOutput, Diagnostics, QPStatus
from balance_harness.measure import bench, falls


def test_fall_bench_compares_the_trials_that_fell_with_those_that_stood(monkeypatch):
    """Trials 0.. of the largest-error cell with the batch's seeds; medians per step and per trial."""
    from balance_harness.trial import loop
    from balance_harness.trial.scenario import load
    from balance_harness.trial.spec import trial_seed

    sc = load(bench.DEFAULT_SCENARIO, [])
    # (fell, steps, wall [s], controller [s]) of four trials: per step 0.5, 0.4 ms falling (the controller
    # 0.2, 0.1 ms of it) and 0.3, 0.32 ms standing (the controller 0.1, 0.08 ms)
    rows = [
        (True, 1000, 0.5, 0.2), (False, 2500, 0.75, 0.25), (True, 1500, 0.6, 0.15), (False, 2500, 0.8, 0.2)
    ]  # fmt: skip
    held = [0, 0, 0, 0]
    relaxed = [0, 0, 0, 0]
    seen = []
    # the recorded run's steps: a falling trial solves its first 400 QPs, relaxes 50, holds the rest; a
    # step's wall time [µs], its QP's [µs] and iterations by status (solved, relaxed, held)
    cost = {QPStatus.SOLVED: (300, 100, 1), QPStatus.RELAXED: (900, 600, 20), QPStatus.HELD: (1200, 800, 40)}
    clock = [0.0]
    monkeypatch.setattr(falls, "time", SimpleNamespace(perf_counter=lambda: clock[0]))

    def fake_trial(s, recorder=None):
        seen.append((s.controller, s.mass_error_pct, s.com_error_mm, s.cell, s.trial, s.seed))
        fell, steps, wall, control = rows[s.trial]
        slow = 2.0 if len(seen) <= 4 else 1.0  # the first round in a slow spell of the machine
        for k in range(steps if recorder is not None else 0):
            st = QPStatus.SOLVED if not fell or k < 400 else QPStatus.RELAXED if k < 450 else QPStatus.HELD
            step_us, qp_us, iters = cost[st]
            clock[0] += step_us * 1e-6
            diag = Diagnostics(qp_status=st, qp_solve_time=qp_us * 1e-6, qp_iterations=iters)
            recorder.record(k * 0.002, None, None, ControlOutput(np.zeros(1), diag))
        return {
            "fell": fell, "steps": steps, "wall_time_s": slow * wall, "control_time_s": slow * control,
            "qp_failures": held[s.trial], "qp_relaxed": relaxed[s.trial],
        }  # fmt: skip

    monkeypatch.setattr(loop, "run_trial", fake_trial)
    fc = falls.fall_bench(sc, trials=4, repeats=3)
    ci = len(sc.cells) - 1  # mass-major grid: the last cell has the largest errors of both kinds
    mass, com = sc.cells[ci]
    assert (mass, com) == (max(sc.uncertainty.mass_error_pct), max(sc.uncertainty.com_error_mm))
    # three rounds over the four trials; each trial's least wall time is kept (not the slow first round's);
    # then a fourth, recorded, for the breakdown by QP status
    once = [("classic", mass, com, ci, k, trial_seed(sc.uncertainty.seed, ci, k)) for k in range(4)]
    assert seen == once * 4 and fc["repeats"] == 3
    falling, standing = fc["by_status"]["falling"], fc["by_status"]["standing"]
    assert list(falling) == ["solved", "relaxed", "held"] and list(standing) == ["solved"]
    # each trial's first step has no step before it: left out
    assert [falling[k]["steps"] for k in falling] == [2 * 399, 2 * 50, (1000 - 450) + (1500 - 450)]
    assert standing["solved"]["steps"] == 2 * 2499
    for name, st in (("solved", QPStatus.SOLVED), ("relaxed", QPStatus.RELAXED), ("held", QPStatus.HELD)):
        step_us, qp_us, iters = cost[st]
        c = falling[name]
        assert c["step_us"] == pytest.approx(step_us) and c["qp_us"] == pytest.approx(qp_us)
        assert c["outside_qp_us"] == pytest.approx(step_us - qp_us) and c["iterations"] == iters
    assert standing["solved"]["step_us"] == pytest.approx(300)
    assert fc["wall_s"] == [w for _, _, w, _ in rows] and fc["control_s"] == [c for *_, c in rows]
    assert fc["fell"] == [True, False, True, False] and fc["cell"] == [mass, com]
    assert fc["falling_step_ms"] == pytest.approx(0.45) and fc["standing_step_ms"] == pytest.approx(0.31)
    assert fc["step_ratio"] == pytest.approx(0.45 / 0.31)
    assert fc["trial_ratio"] == pytest.approx(0.55 / 0.775)
    # the step split: the controller's time per step, and the rest (0.3, 0.3 ms against 0.2, 0.24 ms)
    assert fc["controller_step_ratio"] == pytest.approx(0.15 / 0.09)
    assert fc["rest_step_ratio"] == pytest.approx(0.3 / 0.22)
    # holding trials: those that held a step (fallen or not) against those that neither fell nor held
    held[:] = [30, 0, 0, 5]
    hc = falls.fall_bench(sc, trials=4, controller="robust", holding=True)
    assert seen[-1][0] == "robust" and hc["held"] == held and "falling_step_ms" not in hc
    assert hc["holding_step_ms"] == pytest.approx(0.41) and hc["standing_step_ms"] == pytest.approx(0.3)
    assert hc["step_ratio"] == pytest.approx(0.41 / 0.3) and hc["trial_ratio"] == pytest.approx(0.65 / 0.75)
    # a trial that stood but held a step is not a standing one
    assert falls.fall_bench(sc, trials=4)["standing_step_ms"] == pytest.approx(0.3)
    # nor one that stood but relaxed steps
    held[:] = [0, 0, 0, 0]
    relaxed[:] = [0, 0, 0, 400]
    fc = falls.fall_bench(sc, trials=4)
    assert fc["relaxed"] == relaxed and fc["standing_step_ms"] == pytest.approx(0.3)
    rows[:] = [(False, 2500, 0.75, 0.25)] * 4  # nothing fell: no ratio
    fc = falls.fall_bench(sc, trials=4)
    assert fc["step_ratio"] is None and fc["controller_step_ratio"] is None and fc["rest_step_ratio"] is None

    # a trial whose runs disagree is an error, not a number
    def flaky(s, recorder=None):
        r = fake_trial(s, recorder)
        if len(seen) % 2:
            r["qp_relaxed"] += 1
        return r

    monkeypatch.setattr(loop, "run_trial", flaky)
    with pytest.raises(falls.NondeterministicTrialError, match=r"trial 0 of cell .*\(classic\)"):
        falls.fall_bench(sc, trials=1, repeats=2)

    def flaky_when_recorded(s, recorder=None):
        r = fake_trial(s, recorder)
        r["fell"] = recorder is not None
        return r

    monkeypatch.setattr(loop, "run_trial", flaky_when_recorded)
    with pytest.raises(falls.NondeterministicTrialError, match="in its recorded run"):
        falls.fall_bench(sc, trials=1, repeats=1)
    with pytest.raises(ValueError, match="repeats = 0"):
        falls.fall_bench(sc, trials=1, repeats=0)
