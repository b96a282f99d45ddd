import json

from balance_harness.cli.main import main
from balance_harness.trial.spec import RESULT_FIELDS, TIMING_FIELDS


def test_run_json_fields(capsys):
    rc = main(
        [
            "run",
            "scenarios/reach_fast.toml",
            "--controller",
            "robust",
            "--mass-error",
            "10",
            "--com-error",
            "20",
            "--seed",
            "3",
            "--set",
            "duration=0.1",
            "--json",
        ]
    )
    assert rc == 0
    row = json.loads(capsys.readouterr().out)
    assert set(RESULT_FIELDS) <= set(row)
    assert row["controller"] == "robust" and row["steps"] == 50 and row["seed"] == 3


def test_run_bad_input_is_named(capsys):
    assert main(["run", "scenarios/reach_fast.toml", "--set", "task.kp_reach=-1"]) == 2
    assert "task.kp_reach = -1.0 is out of range" in capsys.readouterr().err
    assert main(["run", "scenarios/reach_fast.toml", "--set", "durationn=1"]) == 2
    assert "unknown key 'durationn'" in capsys.readouterr().err
    assert main(["run", "scenarios/reach_fast.toml", "--mass-error", "150"]) == 2
    assert "must be in [0, 100)" in capsys.readouterr().err
    assert main(["run", "nope.toml"]) == 2
    assert "cannot read scenario" in capsys.readouterr().err


def test_run_from_log_reproduces_the_result_line(tmp_path, capsys):
    out = tmp_path / "t"
    # a grossly wrong model (torso 90 % heavier, CoM 25 cm forward): QP fallbacks from the first steps make
    # the trial chaotic, so any numerical non-determinism would show
    errors = tmp_path / "e.json"
    errors.write_text(
        json.dumps({"links": {"torso_2_link": {"mass_scale": 1.9, "com_offset": [0.25, 0, 0]}}})
    )
    args = [
        "run",
        "scenarios/reach_fast.toml",
        "--controller",
        "classic",
        "--errors-file",
        str(errors),
        "--mass-error",
        "90",
        "--com-error",
        "250",
        "--seed",
        "7",
        "--set",
        "duration=0.3",
        "--out",
        str(out),
        "--json",
    ]
    assert main(args) == 0
    first = json.loads(capsys.readouterr().out)
    log = out / "classic-7.mcap"
    assert log.is_file()
    assert main(["run", "--from-log", str(log), "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert first["qp_relaxed"] + first["qp_failures"] > 0
    skip = TIMING_FIELDS
    assert {k: v for k, v in first.items() if k not in skip} == {
        k: v for k, v in again.items() if k not in skip
    }


def test_errors_file_beyond_bounds_warns(tmp_path, capsys, recwarn):
    e = tmp_path / "e.json"
    e.write_text(json.dumps({"links": {"torso_2_link": {"mass_scale": 1.3, "com_offset": [0.05, 0, 0]}}}))
    rc = main(
        [
            "run",
            "scenarios/reach_fast.toml",
            "--controller",
            "robust",
            "--errors-file",
            str(e),
            "--mass-error",
            "10",
            "--com-error",
            "20",
            "--set",
            "duration=0.05",
            "--json",
        ]
    )
    assert rc == 0
    assert any("mis-specified" in str(w.message) for w in recwarn.list)


def test_plot_cp_from_a_trial_log(tmp_path, capsys):
    out = tmp_path / "t"
    assert main(["run", "scenarios/reach_far.toml", "--controller", "robust", "--mass-error", "10",
                 "--com-error", "10", "--set", "duration=0.2", "--out", str(out)]) == 0  # fmt: skip
    png = tmp_path / "cp.png"
    assert main(["plot-cp", str(out / "robust-0.mcap"), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert main(["plot-cp", str(tmp_path / "missing.mcap")]) == 2
