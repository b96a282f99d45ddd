import json
import subprocess
import sys

import mujoco
import pytest

from harness.cli import main
from models.inertial import InertialErrors
from models.nominal import build_nominal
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
        [sys.executable, "-m", "harness", "export-mjcf", "--out", str(tmp_path / "a.xml")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "a.xml").read_text().startswith("<mujoco")
