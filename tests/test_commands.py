import json
from pathlib import Path

import pytest

from balance_harness.cli.main import main
from balance_harness.trial.spec import RESULT_FIELDS, TIMING_FIELDS
from tests.test_reader import attachment_data_offset, chunk_offsets, flipped, without_data_crc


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


# ---------------------------------------------------------------------------------------------------------
# integrity: a corrupt log is refused by every command reading one; a truncated one as far as it must be

LOG_COMMANDS = {
    "replay": lambda log, tmp: ["replay", str(log), "--save", str(tmp / "x.rrd")],
    "run --from-log": lambda log, tmp: ["run", "--from-log", str(log), "--json"],
    "plot-cp": lambda log, tmp: ["plot-cp", str(log), "--out", str(tmp / "x.png")],
    "export-foxglove": lambda log, tmp: ["export-foxglove", str(log), "--out", str(tmp / "x.foxglove.mcap")],
}


@pytest.fixture(scope="module")
def small_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real trial's log, 10 control steps (one chunk) of reach_far."""
    out = tmp_path_factory.mktemp("small")
    assert main(["run", "reach_far", "--set", "duration=0.02", "--out", str(out)]) == 0
    (log,) = out.glob("*.mcap")
    return log


def _refused(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, (argv, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize("data_crc", [True, False], ids=["log", "earlier-log"])
@pytest.mark.parametrize("name", ["true_robot.xml", "errors.json"])
def test_a_flipped_byte_in_an_attachment_is_refused_by_every_command(
    small_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, data_crc: bool
) -> None:
    data = small_log.read_bytes() if data_crc else without_data_crc(small_log.read_bytes())
    at, size = attachment_data_offset(data, name)
    if name == "true_robot.xml":  # an inertia's digit: the robot it would rebuild is another one
        at = data.index(b'diaginertia="', at) + len(b'diaginertia="') + 2
        assert at < attachment_data_offset(data, name)[0] + size
    else:
        at += size // 2
    bad = tmp_path / "classic-0.mcap"
    bad.write_bytes(flipped(data, at))
    for command, argv in LOG_COMMANDS.items():
        line = _refused(capsys, argv(bad, tmp_path))
        assert f"'{bad}' is corrupt" in line and f"attachment '{name}' fails its CRC" in line, command
    assert not (tmp_path / "x.rrd").exists() and not (tmp_path / "x.png").exists()
    assert not (tmp_path / "x.foxglove.mcap").exists()


def test_a_flipped_byte_in_a_chunk_is_refused_by_every_command(
    small_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = small_log.read_bytes()
    (chunk,) = chunk_offsets(data)
    bad = tmp_path / "classic-0.mcap"
    bad.write_bytes(flipped(data, chunk + 200, bit=5))
    for command, argv in LOG_COMMANDS.items():
        line = _refused(capsys, argv(bad, tmp_path))
        assert f"'{bad}' is corrupt" in line and "chunk of the messages from t = 0.000 s" in line, command


def test_a_log_cut_inside_its_first_chunk_re_runs_and_says_why_it_does_not_replay(
    small_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Its steps are gone, its trial (metadata, attachments) is whole: run --from-log re-runs it, with a
    note; replay, plot-cp and export-foxglove need steps and say so, pointing at run --from-log."""
    data = small_log.read_bytes()
    (chunk,) = chunk_offsets(data)
    cut = tmp_path / "classic-0.mcap"
    cut.write_bytes(data[: chunk + (len(data) - chunk) // 3])
    for command in ("replay", "plot-cp", "export-foxglove"):
        line = _refused(capsys, LOG_COMMANDS[command](cut, tmp_path))
        assert f"holds no control step, which {command} needs" in line
        assert "cut before its first chunk" in line and f"run --from-log {cut}` re-runs it" in line
    assert main(["run", "--from-log", str(cut), "--json"]) == 0
    out = capsys.readouterr()
    assert "is cut short" in out.err and "re-running the trial" in out.err
    again = json.loads(out.out)
    assert main(["run", "--from-log", str(small_log), "--json"]) == 0
    full = json.loads(capsys.readouterr().out)
    assert {k: v for k, v in again.items() if k not in TIMING_FIELDS} == {
        k: v for k, v in full.items() if k not in TIMING_FIELDS
    }
    # cut before its attachments: nothing to re-run from, and every command says so
    head = tmp_path / "head.mcap"
    head.write_bytes(data[:3000])
    assert "cannot be re-run" in _refused(capsys, LOG_COMMANDS["run --from-log"](head, tmp_path))
    assert "run --from-log" not in _refused(capsys, LOG_COMMANDS["replay"](head, tmp_path))


def test_run_from_log_refuses_metadata_errors_that_are_not_the_attachments(
    small_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """In a log without the data section's CRC, the errors of the trial metadata are checked against the
    CRC-checked errors.json attachment."""
    data = without_data_crc(small_log.read_bytes())
    at = data.index(b'"mass_scale": ') + len(b'"mass_scale": ')  # the first, in the trial metadata
    assert at < attachment_data_offset(data, "errors.json")[0]
    bad = tmp_path / "classic-0.mcap"
    bad.write_bytes(data[:at] + (b"2" if data[at : at + 1] != b"2" else b"3") + data[at + 1 :])
    line = _refused(capsys, LOG_COMMANDS["run --from-log"](bad, tmp_path))
    assert "errors differ from its errors.json attachment" in line


# ---------------------------------------------------------------------------------------------------------
# bad input: exit 2 and one line naming the path or the flag, the value and what is allowed

SEED_RANGE = f"a seed is an integer in [0, 2**63 - 1 = {2**63 - 1}]"
FACTORY_IS = "a factory is a callable factory(nominal, context) -> controller"


@pytest.mark.parametrize(
    "argv,msg",
    [
        (["--seed", "-1"], f"--seed -1 is not allowed: {SEED_RANGE}"),
        (["--seed", str(2**63)], f"--seed {2**63} is not allowed: {SEED_RANGE}"),
        (["--out", "{file}"], "--out '{file}' is a file, not a directory: give a new or existing directory"),
        (
            ["--out", "{file}/sub"],
            "--out '{file}/sub': '{file}' is a file, so no directory can be made under it",
        ),
        (["--out", ""], "--out '': an empty path is not allowed: give a directory"),
        (
            ["--controller", "os:getcwd"],
            "controller 'os:getcwd' is not a controller factory: getcwd() cannot take (nominal, context); "
            + FACTORY_IS,
        ),
        (["--controller", "os:getenv"], "controller 'os:getenv': factory(nominal, context) raised TypeError"),
        (
            ["--controller", "builtins:slice"],
            "controller 'builtins:slice': its factory returned a slice without reset, compute(), so it is "
            "not a controller factory; " + FACTORY_IS,
        ),
    ],
)
def test_run_refuses_bad_input_in_one_line(tmp_path, capsys, argv, msg):
    file = tmp_path / "a_file"
    file.write_text("")
    argv = [a.format(file=file) for a in argv]
    line = _refused(capsys, ["run", "reach_fast", "--set", "duration=0.02", *argv])
    assert msg.format(file=file) in line
    assert not list(tmp_path.glob("*.json"))


def test_run_refuses_a_scenario_that_is_not_utf8_and_takes_the_largest_seed(tmp_path, capsys):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b'name = "x"\n# caf\xe9\n')
    assert _refused(capsys, ["run", str(bad)]) == (
        f"error: scenario '{bad}' is not UTF-8 text: byte 0xe9 at offset 16 (line 2): invalid continuation "
        "byte; a TOML file must be UTF-8 (save it as UTF-8)"
    )
    # the largest seed runs; --out without a log is a new directory with the result alone
    out = tmp_path / "new" / "dir"
    argv = ["run", "reach_fast", "--seed", str(2**63 - 1), "--set", "duration=0.02", "--no-log"]
    assert main([*argv, "--out", str(out)]) == 0
    assert [p.name for p in out.iterdir()] == [f"classic-{2**63 - 1}.json"]


def test_plot_cp_refuses_an_output_it_cannot_write(tmp_path, capsys):
    file = tmp_path / "a_file"
    file.write_text("")
    log = tmp_path / "t.mcap"
    for out, msg in (
        (
            file / "cp.png",
            f"--out '{file / 'cp.png'}': '{file}' is a file, not a directory, so it cannot hold",
        ),
        (tmp_path, f"--out '{tmp_path}' is a directory: give a file path"),
        ("", "--out '': an empty path is not allowed: give a file"),
        (log, f"--out {log}: would overwrite the log"),
    ):
        assert msg in _refused(capsys, ["plot-cp", str(log), "--out", str(out)])
