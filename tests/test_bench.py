"""The bench command runs and writes every key (it never asserts a speed)."""

import argparse
import json
import math

import numpy as np
import pytest

from balance_harness.cli.main import main
from balance_harness.measure import bench, startup

KEYS = (
    "classic_step_us",
    "robust_step_us",
    "robust_plus_step_us",
    "robust_chance_step_us",
    "robust_exact_bound_us",
    "robust_bound_us",
    "qp_solve_us",
    "robust_build_us",
    "classic_step_eq_reduction_us",
    "robust_step_eq_reduction_us",
    "qp_solve_eq_reduction_us",
    "classic_step_screened_us",
    "robust_step_screened_us",
    "classic_step_diagonal_us",
    "robust_step_diagonal_us",
    "qp_solve_diagonal_us",
    "mj_substep_us",
    "reference_us",
)


def stood_of(cost):
    """Which trials of a ``fall_cost`` or ``hold_cost`` stood: neither fell, held nor relaxed a step."""
    return [
        not f and not h and not rl
        for f, h, rl in zip(cost["fell"], cost["held"], cost["relaxed"], strict=True)
    ]


def test_bench_writes_every_key(tmp_path, capsys):
    out = tmp_path / "bench.json"
    args = ["bench", "--ticks", "50", "--trial-duration", "0.2", "--log-duration", "0.2"]
    args += ["--fall-trials", "2", "--fall-repeats", "2", "--one-time-repeats", "0", "--json", str(out)]
    assert main(args) == 0
    r = json.loads(out.read_text())
    assert "one_time" not in r  # 0 repeats: not measured (test_bench_json_holds_the_loop_and_one_time_costs)
    assert set(r["loop_cost"]) == {"duration_s", *bench.LOOP_CONTROLLERS}
    for k in KEYS:
        for stat in ("median", "p90"):
            x = r[k][stat]
            assert isinstance(x, float) and math.isfinite(x) and x > 0.0, (k, stat, x)
        assert r[k]["n"] >= 50
    # tick by tick the build is the step minus its solve, so each order statistic is below the step's
    assert r["robust_build_us"]["median"] < r["robust_step_us"]["median"]
    assert r["robust_build_us"]["p90"] < r["robust_step_us"]["p90"]
    for k in (
        "trial_realtime_factor",
        "trial_realtime_factor_logged",
        "log_size_mb",
        "logged_wall_ratio",
        "replay_s",
        "robust_chance_step_ratio",
    ):
        assert isinstance(r[k], float) and math.isfinite(r[k]) and r[k] > 0.0, (k, r[k])
    runs = r["trial_realtime_factor_runs"]  # the factors are the medians of the runs
    assert [len(runs[k]) for k in ("unlogged", "logged")] == [bench.TRIAL_REPEATS] * 2
    assert r["trial_realtime_factor"] == float(np.median(runs["unlogged"]))
    assert r["trial_realtime_factor_logged"] == float(np.median(runs["logged"]))
    assert set(r["step_to_reference_interleaved"]) == {"classic", "robust", "robust_plus"}
    # a step runs computeAllTerms and more (a QP solve): it costs more than the reference alone
    assert all(math.isfinite(x) and x > 1.0 for x in r["step_to_reference_interleaved"].values())
    assert set(r["screened_step_ratio"]) == {"classic", "robust"}
    assert all(math.isfinite(x) and x > 0.0 for x in r["screened_step_ratio"].values())
    for variant in ("eq_reduction", "diagonal"):
        assert set(r[f"{variant}_step_ratio"]) == {"classic", "robust"}
        assert all(math.isfinite(x) and x > 0.0 for x in r[f"{variant}_step_ratio"].values())
    assert r["set"] == []
    assert "tsid_ratio" not in r and "tsid_ratio" not in r["targets"]  # measured with --tsid only
    fc = r["fall_cost"]
    assert fc["controller"] == "classic" and len(fc["fell"]) == len(fc["steps"]) == len(fc["wall_s"]) == 2
    assert fc["repeats"] == 2  # and the two runs of each real trial agreed (fall_bench raises otherwise)
    assert all(n > 0 for n in fc["steps"]) and all(w > 0.0 for w in fc["wall_s"])
    # the controller's steps are a part of the trial's wall time
    assert all(0.0 < c < w for c, w in zip(fc["control_s"], fc["wall_s"], strict=True))
    # the ratio exists exactly when one trial fell and the other stood without a held or relaxed step
    stood = stood_of(fc)
    assert (
        ("falling_step_cost_ratio" in r) == (any(fc["fell"]) and any(stood)) == (fc["step_ratio"] is not None)
    )
    hc = r["hold_cost"]
    assert hc["controller"] == bench.HOLD_CONTROLLER and hc["set"] == list(bench.HOLD_SETTINGS)
    assert len(hc["held"]) == len(hc["steps"]) == 2 and all(h >= 0 for h in hc["held"])
    assert ("holding_step_cost_ratio" in r) == (hc["step_ratio"] is not None)
    # the breakdown by QP status of the standing trials' steps: every step but each trial's first, each
    # with the status the TSID controllers report; a step's QP is a part of it, so is each median
    for c in (fc, hc):
        standing = [n for n, ok in zip(c["steps"], stood_of(c), strict=True) if ok]
        costs = c["by_status"]["standing"]
        assert sum(x["steps"] for x in costs.values()) == sum(n - 1 for n in standing)
        assert set(costs) <= {"solved", "relaxed", "held"}
        for x in costs.values():
            assert 0.0 < x["qp_us"] < x["step_us"] and 0.0 < x["outside_qp_us"] < x["step_us"]
    for key, bound, target in bench.TARGETS:
        if key == "tsid_ratio" or (key.endswith("_step_cost_ratio") and key not in r):
            continue
        t = r["targets"][key]
        value = r[key]["median"] if isinstance(r[key], dict) else r[key]
        assert t["value"] == value and t["target"] == target and t["bound"] == bound
        assert t["met"] == (value <= target if bound == "max" else value >= target)
    m = r["machine"]
    assert m["cpu_count"] >= 1 and m["platform"] and m["packages"]["numpy"]
    assert "robust_step_us" in capsys.readouterr().out


def test_bench_set_overrides_reach_the_timed_controllers(monkeypatch):
    """``--set`` reaches the scenario the steps are timed on (recorded in the report)."""
    seen = []
    real = bench._time_controller

    def spy(nom, scenario, controller, rec, ticks):
        seen.append(scenario.params_of(controller)["solver"]["diagonal_hessian"])
        return real(nom, scenario, controller, rec, ticks)

    monkeypatch.setattr(bench, "_time_controller", spy)
    monkeypatch.setattr(bench, "log_bench", lambda *a, **k: {})  # not this test's subject
    monkeypatch.setattr(bench, "_trial_rtf", lambda *a, **k: 1.0)
    monkeypatch.setattr(bench, "check_targets", lambda r: {})
    sets = [f"controllers.{c}.solver.diagonal_hessian=true" for c in ("classic", "robust", "robust_plus")]
    r = bench.run_bench(
        bench.DEFAULT_SCENARIO, 5, 0.02, overrides=sets, one_time_repeats=0, fall_trials=0, controllers=()
    )
    assert r["set"] == sets and seen and all(x is True for x in seen)


def _positive(x):
    return isinstance(x, float) and math.isfinite(x) and x > 0.0


def test_bench_json_holds_the_loop_and_one_time_costs(monkeypatch):
    """The loop's own cost per tick next to MuJoCo's, from the same trials, and the one-time costs of fresh
    processes: in the report, positive, adding up (a short bench: 20 ms trials, one probe of each kind)."""
    monkeypatch.setattr(bench, "log_bench", lambda *a, **k: {})  # not this test's subject
    monkeypatch.setattr(bench, "_trial_rtf", lambda *a, **k: 1.0)
    monkeypatch.setattr(bench, "one_time_costs", _one_time_of_classic := _only_classic(bench.one_time_costs))
    r = json.loads(
        json.dumps(
            bench.run_bench(
                bench.DEFAULT_SCENARIO,
                5,
                0.02,
                fall_trials=0,
                one_time_repeats=1,
                controllers=("classic", "robust"),
            )
        )
    )
    assert _one_time_of_classic.calls == [1]
    lc = r["loop_cost"]
    assert lc["duration_s"] == 0.02 and set(lc) == {"duration_s", "classic", "robust"}
    for name in ("classic", "robust"):
        c = lc[name]
        assert c["steps"] == 10
        for part in ("tick_us", "controller_us", "mujoco_us", "loop_own_us"):
            assert c[part]["n"] == 10 and all(_positive(c[part][k]) for k in ("median", "p90", "mean")), part
        # tick by tick the parts add up to the tick: so do their means
        parts = sum(c[p]["mean"] for p in ("controller_us", "mujoco_us", "loop_own_us"))
        assert parts == pytest.approx(c["tick_us"]["mean"], rel=1e-9)
        assert c["tick_us"]["median"] > max(
            c[p]["median"] for p in ("controller_us", "mujoco_us", "loop_own_us")
        )
        assert c["own_to_mujoco"] == pytest.approx(c["loop_own_us"]["median"] / c["mujoco_us"]["median"])
        # the trial's wall time: its ticks, and its set-up outside them
        assert 0.0 < c["outside_ticks_s"] < c["wall_s"]
    assert r["loop_own_to_mujoco_ratio"] == max(lc[c]["own_to_mujoco"] for c in ("classic", "robust"))
    t = r["targets"]["loop_own_to_mujoco_ratio"]
    assert t["bound"] == "max" and t["target"] == 0.5 and t["value"] == r["loop_own_to_mujoco_ratio"]
    ot = r["one_time"]
    assert ot["repeats"] == 1 and set(ot["probe"]) == {"classic"} and len(ot["probe"]["classic"]) == 1
    for k in ("python_startup_s", "import_loop_s", "first_kernel_s", "run_command_s"):
        assert _positive(ot[k]), k
    assert ot["scipy_linalg_import_s"] is None or _positive(ot["scipy_linalg_import_s"])
    (probe,) = ot["probe"]["classic"]
    phases = ("import_loop_s", "first_kernel_s", "scenario_s", "nominal_s", "true_robot_s")
    assert all(_positive(probe[k]) for k in (*phases, "controller_build_s", "first_compute_s"))
    assert ot["first_controller_s"]["classic"] == probe["controller_build_s"] + probe["first_compute_s"]
    # a warm compute pays no kernel load; the whole command pays at least the import and the first kernel
    assert probe["second_compute_s"] < probe["first_compute_s"]
    assert ot["run_command_s"] > ot["import_loop_s"] + ot["first_kernel_s"]
    assert ot["run_command"]["argv"] == ["balance-harness", *startup.RUN_COMMAND]
    table = "\n".join(bench._loop_cost_lines(lc, "reach_fast") + [bench._one_time_line(ot)])
    assert "own / MuJoCo" in table and "robust" in table and "import balance_harness.trial.loop" in table


def test_a_command_imports_its_own_module_alone():
    """A one-time cost of every command: ``run`` builds its parser without the batch, replay, log or bench
    modules; the whole parser (``--help``) checks that COMMAND_MODULES names each module's commands."""
    import subprocess
    import sys

    from balance_harness.cli.main import COMMAND_MODULES, build_parser

    code = (
        "import sys; from balance_harness.cli.main import build_parser; build_parser('run'); "
        "print(' '.join(m for m in sys.modules if m.startswith('balance_harness')))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    mods = done.stdout.split()
    assert "balance_harness.cli.commands" in mods
    heavy = ("balance_harness.batches", "balance_harness.pictures", "balance_harness.logs.")
    assert not [m for m in mods if m.startswith(heavy) or m.startswith("balance_harness.measure")]
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert set(sub.choices) == {"export-mjcf", *(c for names in COMMAND_MODULES.values() for c in names)}


def _only_classic(one_time_costs):
    """``one_time_costs`` probing the classic controller alone (each probe is a fresh process)."""

    def probe(scenario_path, controllers, repeats, overrides=None):
        probe.calls.append(repeats)
        return one_time_costs(scenario_path, ("classic",), repeats, overrides)

    probe.calls = []
    return probe


def test_bench_rejects_bad_ticks(capsys):
    assert main(["bench", "--ticks", "0"]) == 2
    assert "--ticks 0" in capsys.readouterr().err
    for flag, value in (("--fall-trials", "-1"), ("--fall-repeats", "0")):
        assert main(["bench", flag, value]) == 2
        assert f"{flag} {value}: must be" in capsys.readouterr().err


def test_bench_refuses_a_json_path_it_cannot_write_before_timing(tmp_path, capsys):
    file = tmp_path / "a_file"
    file.write_text("")
    assert main(["bench", "--json", str(file / "b.json")]) == 2
    assert f"--json '{file / 'b.json'}': '{file}' is a file, not a directory" in capsys.readouterr().err
    assert main(["bench", "--json", str(tmp_path)]) == 2
    assert f"--json '{tmp_path}' is a directory: give a file path" in capsys.readouterr().err


# proxsuite's SSE build, as the harness loads it (its AVX2/AVX-512 builds give results that depend on the
# alignment of proxsuite's own heap buffers; docs/performance.md) and runs seed 5, then seed 6, then seed 5
# again.
_BACK_TO_BACK = r"""
import json, sys
from balance_harness.controllers import qp_backend  # first: it loads proxsuite's SSE build
import proxsuite
from balance_harness.trial.loop import run_trial
from balance_harness.trial.scenario import load
from balance_harness.trial.spec import TIMING_FIELDS, TrialSpec
sc = load("scenarios/reach_fast.toml", ["duration=0.05"])
rows = [run_trial(TrialSpec(sc, c, 10.0, 20.0, seed=s)) for c, s in
        (("robust", 5), ("classic", 6), ("robust", 5), ("robust", 6), ("classic", 5), ("robust", 5))]
drop = TIMING_FIELDS
print(json.dumps({"module": proxsuite._submodule.__name__,
                  "rows": [{k: v for k, v in r.items() if k not in drop} for r in rows]}))
"""


def test_identical_trials_back_to_back_are_bit_identical_with_proxsuite_sse():
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run(
        [sys.executable, "-c", _BACK_TO_BACK], cwd=root, capture_output=True, text=True, check=True
    ).stdout
    r = json.loads(out.splitlines()[-1])
    assert r["module"] == "proxsuite.proxsuite_pywrap"
    rows = r["rows"]
    assert rows[0] == rows[2] == rows[5]  # robust seed 5, with other trials in between: same bits
    assert rows[1]["seed"] == 6 and rows[1] != rows[0]


_CHAOTIC_BACK_TO_BACK = r"""
import json, sys
from balance_harness.trial.loop import run_trial
from balance_harness.trial.scenario import load
from balance_harness.trial.spec import TIMING_FIELDS, TrialSpec
from balance_harness.models.inertial import InertialErrors, LinkError
sc = load("scenarios/reach_fast.toml", ["duration=0.5", "balance.qp_solver=" + sys.argv[1]])
gross = InertialErrors({"torso_2_link": LinkError(1.9, (0.25, 0.0, 0.0))})
specs = [TrialSpec(sc, "classic", 0.0, 0.0, errors=gross), TrialSpec(sc, "robust", 10.0, 20.0, seed=6),
         TrialSpec(sc, "classic", 0.0, 0.0, errors=gross), TrialSpec(sc, "robust_plus", 20.0, 40.0, seed=7),
         TrialSpec(sc, "classic", 0.0, 0.0, errors=gross)]
rows = [run_trial(s) for s in specs]
drop = TIMING_FIELDS
print(json.dumps([{k: v for k, v in r.items() if k not in drop} for r in rows]))
"""


@pytest.mark.parametrize("solver", ["proxsuite", "daqp"])
def test_a_chaotic_trial_is_bit_identical_back_to_back(solver):
    """A trial in failure mode from its first steps (relaxed QPs every step), run three times in one process
    with other trials in between: every metric identical, with either solver."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run(
        [sys.executable, "-c", _CHAOTIC_BACK_TO_BACK, solver],
        cwd=root,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    rows = json.loads(out.splitlines()[-1])
    assert rows[0]["qp_relaxed"] > 50
    assert rows[0] == rows[2] == rows[4]
