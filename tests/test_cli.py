import json
import subprocess
import sys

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
    ],
)
def test_export_mjcf_bad_input(tmp_path, capsys, args, msg):
    rc = main(["export-mjcf", *args, "--out", str(tmp_path / "x.xml")])
    assert rc == 2
    assert msg in capsys.readouterr().err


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
    assert names == ["push_recovery", "reach_far", "reach_fast", "romeo_reach"]
    assert main(["list", "controllers", "mpc"]) == 2
    assert "unknown controller 'mpc'" in capsys.readouterr().err


@pytest.mark.parametrize(
    "args,msg",
    [
        (["run", "reach_fart"], "no shipped scenario of that name (shipped: push_recovery, reach_far"),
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
