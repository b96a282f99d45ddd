import json
import subprocess
import sys
from pathlib import Path

import mujoco
import pytest

from balance_harness.cli.main import main
from balance_harness.models.inertial import InertialErrors
from balance_harness.models.nominal import build_nominal
from tests.conftest import random_states
from tests.parity import TOL, parity_errors


def test_export_mjcf_loads_alone_and_passes_parity(nom, tmp_path):
    out, eout = tmp_path / "t.xml", tmp_path / "e.json"
    rc = main(
        [
            "export-mjcf",
            "--mass-error",
            "20",
            "--com-error",
            "40",
            "--seed",
            "3",
            "--out",
            str(out),
            "--errors-out",
            str(eout),
        ]
    )
    assert rc == 0
    loaded = mujoco.MjModel.from_xml_path(str(out))
    errors = InertialErrors.read(eout)
    assert errors.links and max(errors.max_abs()) > 0
    nom_e = build_nominal(nom.robot, errors)
    for q, v in random_states(nom, 20, seed=8):
        errs = parity_errors(loaded, nom_e, q, v)
        assert max(errs.values()) < TOL, errs
    # re-export from the errors file: same bytes
    out2 = tmp_path / "t2.xml"
    assert main(["export-mjcf", "--errors-file", str(eout), "--out", str(out2)]) == 0
    assert out2.read_bytes() == out.read_bytes()


@pytest.mark.parametrize(
    "args,msg",
    [
        (["--mass-error", "-5"], "mass error -5.0 %"),
        (["--mass-error", "100"], "must be in [0, 100)"),
        (["--com-error", "-1"], "CoM error -1.0 mm"),
        (["--robot", "hrp2"], "unknown robot 'hrp2'"),
        (["--errors-file", "/nonexistent/e.json"], "cannot read errors file"),
        (["--seed", "-1"], f"--seed -1 is not allowed: a seed is an integer in [0, 2**63 - 1 = {2**63 - 1}]"),
        (["--seed", str(2**63)], f"--seed {2**63} is not allowed: a seed is an integer in [0, 2**63 - 1"),
        (["--timestep", "nan"], "--timestep nan is not allowed: must be > 0 and finite [s]"),
    ],
)
def test_export_mjcf_bad_input(tmp_path, capsys, args, msg):
    rc = main(["export-mjcf", *args, "--out", str(tmp_path / "x.xml")])
    assert rc == 2
    err = capsys.readouterr().err
    assert msg in err and len(err.strip().splitlines()) == 1, err


def test_export_mjcf_refuses_outputs_it_cannot_write_and_bad_files(tmp_path, capsys):
    file = tmp_path / "a_file"
    file.write_text("")
    latin1 = tmp_path / "e.json"
    latin1.write_bytes(b'{"links": {"caf\xe9": {}}}')
    for args, msg in (
        (["--out", str(file / "x.xml")], f"--out '{file / 'x.xml'}': '{file}' is a file, not a directory"),
        (["--out", str(tmp_path)], f"--out '{tmp_path}' is a directory: give a file path"),
        (["--out", ""], "--out '': an empty path is not allowed: give a file"),
        (
            ["--out", str(tmp_path / "x.xml"), "--errors-out", str(file / "e.json")],
            f"--errors-out '{file / 'e.json'}': '{file}' is a file",
        ),
        (
            ["--out", str(tmp_path / "x.xml"), "--errors-file", str(latin1)],
            f"errors file '{latin1}' is not UTF-8 text: byte 0xe9 at offset 15: invalid continuation byte",
        ),
    ):
        assert main(["export-mjcf", *args]) == 2, args
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "e.json"]  # nothing written


def test_errors_file_naming_unknown_link(tmp_path, capsys):
    p = tmp_path / "e.json"
    p.write_text(json.dumps({"links": {"tail_link": {"mass_scale": 1.1}}}))
    assert main(["export-mjcf", "--errors-file", str(p), "--out", str(tmp_path / "x.xml")]) == 2
    assert "tail_link" in capsys.readouterr().err


def test_python_dash_m_harness(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "balance_harness", "export-mjcf", "--out", str(tmp_path / "a.xml")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "a.xml").read_text().startswith("<mujoco")


def test_list_controllers_robots_scenarios(capsys):
    assert main(["list", "controllers"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in out[:3]] == ["classic", "robust", "robust_plus"]
    assert all("[built-in]" in ln for ln in out[:3]) and "package.module:factory" in out[-1]
    assert main(["list", "controllers", "robust"]) == 0
    out = capsys.readouterr().out
    assert "controllers.robust.bound = 'exact'  (exact, paper)" in out
    assert "controllers.robust.cp_margin = 0.0  ([0.0, 0.1])" in out
    assert main(["list", "scenarios"]) == 0
    names = [ln.split()[0] for ln in capsys.readouterr().out.splitlines()]
    assert names == ["g1_push", "g1_reach", "push_recovery", "reach_far", "reach_fast", "romeo_reach"]
    assert main(["list", "controllers", "mpc"]) == 2
    assert "unknown controller 'mpc'" in capsys.readouterr().err


def test_list_controllers_shows_a_scenarios_values_beside_the_defaults(tmp_path, capsys):
    assert main(["list", "controllers", "classic", "reach_far"]) == 0
    out = capsys.readouterr().out
    assert "values of scenario 'reach_far' beside the schema's defaults" in out
    assert "  controllers.classic.cp_margin = 0.005  (default 0.0; [0.0, 0.1])  the capture-point rows" in out
    assert "  controllers.classic.mu = 0.3  (the default; (0.0, 2.0])" in out
    assert "  controllers.classic.solver.name = 'daqp'  (the default; proxsuite, daqp)" in out
    p = tmp_path / "s.toml"
    p.write_text('name = "mine"\n[controllers.robust]\ncp_margin = 0.002\n')
    assert main(["list", "controllers", "classic", str(p)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(
        "scenario 'mine' does not list 'classic' (it lists robust): it runs with the defaults below, or with "
        "--set 'controllers.\"classic\".KEY=VALUE' (which adds it)\n"
    )
    assert "  controllers.classic.cp_margin = 0.0  ([0.0, 0.1])" in out
    assert main(["list", "controllers", "robust", str(p)]) == 0
    assert "controllers.robust.cp_margin = 0.002  (default 0.0;" in capsys.readouterr().out
    assert main(["list", "robots", "talos", "reach_far"]) == 2
    assert "list robots takes no SCENARIO" in capsys.readouterr().err
    assert main(["list", "controllers", "classic", "reach_fart"]) == 2
    assert "no shipped scenario of that name" in capsys.readouterr().err


@pytest.fixture
def fake_trials(monkeypatch, tmp_path):
    """The test-only fake trial function (spawned workers import it), and a lab's module on sys.path."""
    from balance_harness.batches.batch import FAKE_TRIAL_ENV

    monkeypatch.setenv(FAKE_TRIAL_ENV, "tests.fake_trial:fake_trial")
    lab = tmp_path / "lab"
    lab.mkdir()
    (lab / "lab_ctrl.py").write_text("def make(nominal, ctx):\n    raise NotImplementedError\n")
    monkeypatch.syspath_prepend(str(lab))
    return monkeypatch


def _rows(d):
    return [json.loads(ln) for ln in (d / "results.jsonl").read_text().splitlines() if ln.strip()]


def test_batch_controller_option_selects_and_orders(tmp_path, fake_trials, capsys):
    from balance_harness.trial.scenario import load

    out = tmp_path / "b"
    args = ["batch", "reach_fast", "--cells", "0", "--trials", "2", "--workers", "1", "--out", str(out)]
    assert main([*args, "--controller", "lab_ctrl:make", "--controller", "classic"]) == 0, (
        capsys.readouterr().err
    )
    rows = _rows(out)
    assert sorted((r["trial"], r["controller"]) for r in rows) == [
        (0, "classic"), (0, "lab_ctrl:make"), (1, "classic"), (1, "lab_ctrl:make")
    ]  # fmt: skip
    stored = load(out / "scenario.toml", resolve_controllers=False)
    assert stored.controllers == ["lab_ctrl:make", "classic"]
    assert stored.params_of("classic")["cp_margin"] == 0.005  # the scenario's table is kept
    # the log names have no colon, one to one with the controller's name
    paths = sorted(Path(r["log_path"]).name for r in rows)
    assert paths == ["classic-0.mcap", "classic-1.mcap", "lab_ctrl+make-0.mcap", "lab_ctrl+make-1.mcap"]
    # the same command resumes
    assert main([*args, "--controller", "lab_ctrl:make", "--controller", "classic"]) == 0
    assert "4 trials (4 already done, 0 run" in capsys.readouterr().out
    for bad, msg in (
        (["--controller", "classic", "--set", 'controllers=["robust"]'], "both choose the controllers"),
        (["--controller", "classic", "--controller", "classic"], "--controller classic: given twice"),
        (["--controller", "mpc"], "controllers[0] = 'mpc': unknown controller 'mpc'"),
        (["--controller", "os:getcwd", "--set", "controllers.classic.cp_margin=0.5"], "cp_margin = 0.5"),
    ):
        assert main([*args[:-1], str(tmp_path / "other"), *bad]) == 2, bad
        assert msg in capsys.readouterr().err, bad


def test_a_table_of_an_unlisted_controller_adds_it_to_a_batch(tmp_path, fake_trials, capsys):
    out = tmp_path / "b"
    args = ["batch", "reach_fast", *"--cells 0 --trials 1 --workers 1 --no-log --out".split(), str(out)]
    rc = main([*args, "--set", 'controllers."lab_ctrl:make".x=1'])
    # lab_ctrl:make declares no parameters: the table is refused, after the note that it was added
    assert rc == 2
    err = capsys.readouterr().err
    assert "note: --set controllers.\"lab_ctrl:make\".x: controller 'lab_ctrl:make' is not among the " \
        "scenario's controllers (classic, robust, robust_plus); added it" in err  # fmt: skip
    assert "declares no parameters" in err
    rc = main([*args, "--controller", "robust", "--set", "controllers.classic.cp_margin=0.01"])
    assert rc == 0
    assert sorted(r["controller"] for r in _rows(out)) == ["classic", "robust"]
    assert 'added it: controllers = ["robust", "classic"]' in capsys.readouterr().err


def test_bench_controller_option_times_those_controllers(monkeypatch, capsys):
    from balance_harness.measure import bench

    seen = {}

    def fake_bench(*args):
        seen["args"] = args
        return {}

    monkeypatch.setattr(bench, "run_bench", fake_bench)
    monkeypatch.setattr(bench, "format_table", lambda report: "table")
    assert main(["bench", "--one-time-repeats", "0"]) == 0
    assert seen.pop("args")[-1] == bench.LOOP_CONTROLLERS
    assert main(["bench", "--controller", "robust_plus", "--controller", "classic"]) == 0
    args = seen.pop("args")
    assert args[-1] == ("robust_plus", "classic") and args[6] == []  # the --set list: unchanged
    # checked before anything is timed
    assert main(["bench", "--controller", "mpc"]) == 2
    assert "unknown controller 'mpc'" in capsys.readouterr().err and not seen


@pytest.mark.parametrize(
    "args,msg",
    [
        (["run", "reach_fart"], "no shipped scenario of that name (shipped: g1_push, g1_reach"),
        (["run", "reach_far", "--controller", "mpc"], "controllers[0] = 'mpc': unknown controller 'mpc'"),
        (
            ["run", "reach_far", "--set", "controllers.classic.cp_margin=0.5"],
            "controllers.classic.cp_margin = 0.5",
        ),
        (
            ["run", "reach_far", "--set", "task.hand=foot"],
            "task.hand = 'foot': robot 'talos' has no hand or link",
        ),
    ],
)
def test_run_reports_bad_controllers_and_fields(capsys, args, msg):
    assert main(args) == 2
    assert msg in capsys.readouterr().err


def test_run_a_shipped_scenario_by_name_from_elsewhere(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "reach_fast", "--controller", "robust_plus", "--set", "duration=0.02", "--json"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row["controller"] == "robust_plus" and row["steps"] == 10
