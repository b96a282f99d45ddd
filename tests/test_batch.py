import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from balance_harness.batches import batch
from balance_harness.batches.batch import cell_label, parse_cells, plan_jobs, run_batch, serial_executor
from balance_harness.cli.main import UsageError, main
from balance_harness.models.inertial import InertialErrors
from balance_harness.models.nominal import nominal
from balance_harness.trial.scenario import loads
from balance_harness.trial.spec import RESULT_FIELDS, TIMING_FIELDS, trial_seed
from tests.fake_trial import SCENARIO_TOML, fake_trial, fake_trial_not_a_dict, fake_trial_wrong_hash, outcome

FAKE = "tests.fake_trial:fake_trial"
REPO = Path(__file__).resolve().parents[1]


def scen(*overrides):
    return loads(SCENARIO_TOML, list(overrides))


def rows_of(d):
    return [json.loads(line) for line in (Path(d) / "results.jsonl").read_text().splitlines() if line.strip()]


def keys_of(rows):
    return [(r["cell"], r["trial"], r["controller"]) for r in rows]


def all_keys(s, cells=None):
    idx = range(len(s.cells)) if cells is None else cells
    return {(c, k, ctrl) for c in idx for k in range(s.uncertainty.trials) for ctrl in s.controllers}


@pytest.fixture
def fake_env(monkeypatch):
    monkeypatch.setenv(batch.FAKE_TRIAL_ENV, FAKE)
    for k in ("FAKE_TRIAL_SLEEP", "FAKE_TRIAL_CALLS", "FAKE_TRIAL_FAIL"):
        monkeypatch.delenv(k, raising=False)
    return monkeypatch


# --- planning and pairing ------------------------------------------------------------------------------


def test_cell_labels_and_cells_option():
    s = scen()
    assert [cell_label(m, c) for m, c in s.cells] == ["m10_c10", "m10_c40", "m20_c10", "m20_c40"]
    assert cell_label(12.5, 7.5) == "m12.5_c7.5"
    assert parse_cells("0,3", s) == [0, 3]
    assert parse_cells("m20_c10, 0, m20_c10", s) == [0, 2]
    with pytest.raises(UsageError, match=r"--cells 4: no such cell; allowed: 0=m10_c10, 1=m10_c40"):
        parse_cells("4", s)
    with pytest.raises(UsageError, match="'m30_c10': no such cell"):
        parse_cells("m30_c10", s)


def test_paired_specs_have_identical_seeds_and_errors(tmp_path):
    s = scen()
    jobs = plan_jobs(s, tmp_path, log=True)
    assert len(jobs) == len(s.cells) * 3 * 2
    links = nominal("talos").links
    by_trial = {}
    for j in jobs:
        by_trial.setdefault((j.spec.cell, j.spec.trial), []).append(j)
    seeds = set()
    for (c, k), pair in by_trial.items():
        assert [j.spec.controller for j in pair] == ["classic", "robust"]
        a, b = (j.spec for j in pair)
        assert a.seed == b.seed == trial_seed(7, c, k)
        assert (a.mass_error_pct, a.com_error_mm) == (b.mass_error_pct, b.com_error_mm) == s.cells[c]
        assert a.scenario is b.scenario and a.errors is None and b.errors is None
        assert a.log_path == tmp_path / cell_label(*s.cells[c]) / f"classic-{k}.mcap"
        assert b.log_path == tmp_path / cell_label(*s.cells[c]) / f"robust-{k}.mcap"
        # the true robot each controller will get: sampled from the spec's own seed and bounds
        da = InertialErrors.sample(links, a.mass_error_pct, a.com_error_mm, a.seed).digest()
        db = InertialErrors.sample(links, b.mass_error_pct, b.com_error_mm, b.seed).digest()
        assert da == db == pair[0].errors_hash == pair[1].errors_hash
        seeds.add(a.seed)
    assert len(seeds) == len(by_trial)  # every trial its own robot
    assert all(j.spec.log_path is None for j in plan_jobs(s, tmp_path, log=False))


def test_pool_batch_pairs_controllers_on_the_same_robot(tmp_path):
    s = scen()
    res = run_batch(s, tmp_path, cells=[1, 2], workers=2, log=False, trial_fn=fake_trial, progress=False)
    assert (res.total, res.skipped, res.ran, res.errors) == (12, 0, 12, 0)
    rows = rows_of(tmp_path)
    assert sorted(keys_of(rows)) == sorted(all_keys(s, [1, 2]))
    links = nominal("talos").links
    for r in rows:
        assert r["status"] == "ok" and r["error"] is None
        assert set(RESULT_FIELDS) | set(batch.BATCH_FIELDS) <= set(r)
        assert r["cell_label"] == cell_label(*s.cells[r["cell"]])
        assert r["seed"] == trial_seed(7, r["cell"], r["trial"])
        assert r["errors_hash"] == InertialErrors.sample(links, *s.cells[r["cell"]], r["seed"]).digest()
        assert isinstance(r["fell"], bool) and isinstance(r["qp_failures"], int)  # numpy types converted
        assert r["fell"] == outcome(r["seed"], r["controller"])[0]
    pairs = {}
    for r in rows:
        pairs.setdefault((r["cell"], r["trial"]), {})[r["controller"]] = r
    for p in pairs.values():
        assert p["classic"]["seed"] == p["robust"]["seed"]
        assert p["classic"]["errors_hash"] == p["robust"]["errors_hash"]
    assert res.falls == {
        c: sum(1 for r in rows if r["controller"] == c and r["fell"]) for c in ("classic", "robust")
    }
    assert (tmp_path / "scenario.toml").read_text() == s.to_toml()


# --- errors --------------------------------------------------------------------------------------------


def test_a_trial_that_raises_is_recorded_and_the_batch_goes_on(tmp_path, monkeypatch):
    calls = tmp_path / "calls"
    monkeypatch.setenv("FAKE_TRIAL_FAIL", "0:1:robust,0:2:classic")
    monkeypatch.setenv("FAKE_TRIAL_CALLS", str(calls))
    s = scen()
    res = run_batch(
        s, tmp_path / "b", cells=[0], trial_fn=fake_trial, executor=serial_executor, progress=False
    )
    assert (res.ran, res.errors) == (6, 2)
    rows = {(r["trial"], r["controller"]): r for r in rows_of(tmp_path / "b")}
    assert len(rows) == 6
    bad = rows[(1, "robust")]
    assert bad["status"] == "error"
    assert "Traceback" in bad["error"] and "RuntimeError: fake failure of 0:1:robust" in bad["error"]
    assert bad["fell"] is None and bad["seed"] == trial_seed(7, 0, 1)
    assert bad["errors_hash"] == rows[(1, "classic")]["errors_hash"]
    assert rows[(2, "classic")]["status"] == "error"
    assert all(r["status"] == "ok" for k, r in rows.items() if k not in {(1, "robust"), (2, "classic")})
    # a re-run skips error rows too: nothing runs again
    calls.unlink()
    res = run_batch(
        s, tmp_path / "b", cells=[0], trial_fn=fake_trial, executor=serial_executor, progress=False
    )
    assert (res.skipped, res.ran, res.errors) == (6, 0, 2)
    assert not calls.exists()


@pytest.mark.parametrize(
    "fn,msg",
    [
        (fake_trial_wrong_hash, "errors_hash = '0000000000000000' but the batch expected"),
        (fake_trial_not_a_dict, "TypeError: the trial function returned int, expected a dict"),
    ],
)
def test_a_row_contradicting_its_spec_is_an_error(tmp_path, fn, msg):
    s = scen("uncertainty.trials=1")
    res = run_batch(s, tmp_path, cells=[0], trial_fn=fn, executor=serial_executor, progress=False)
    assert res.errors == 2
    assert all(r["status"] == "error" and msg in r["error"] for r in rows_of(tmp_path))


# --- resume --------------------------------------------------------------------------------------------


def test_truncated_last_line_is_cut_and_rerun(tmp_path):
    s = scen()
    kw = dict(cells=[0], trial_fn=fake_trial, executor=serial_executor, progress=False, log=False)
    run_batch(s, tmp_path, **kw)
    path = tmp_path / "results.jsonl"
    full = path.read_bytes()
    lines = full.splitlines(keepends=True)
    assert len(lines) == 6
    path.write_bytes(b"".join(lines[:4]) + lines[4][:37])  # killed in the middle of writing row 5
    res = run_batch(s, tmp_path, **kw)
    assert (res.skipped, res.ran, res.dropped_line) == (4, 2, 5)
    assert path.read_bytes() == full  # deterministic fake: same bytes, each key once
    # a last row without its newline is a write that did not finish (its fsync neither): cut and re-run
    path.write_bytes(full.rstrip(b"\n"))
    res = run_batch(s, tmp_path, **kw)
    assert (res.skipped, res.ran, res.dropped_line) == (5, 1, 6)
    assert path.read_bytes() == full
    # a corrupt line that is not the last is refused, not silently dropped
    path.write_bytes(lines[0] + b'{"cell": 0, "tri\n' + b"".join(lines[1:]))
    with pytest.raises(UsageError, match=r"results.jsonl:2: not a JSON object"):
        run_batch(s, tmp_path, **kw)


def _edit_row(line, **kw):
    r = json.loads(line)
    r.update(kw)
    return json.dumps(r).encode() + b"\n"


@pytest.mark.parametrize(
    "make_bad,message",
    [
        # a hand-edited garbage last line: it ends with its newline, so it was written whole
        (lambda lines: b"".join(lines) + b"garbage\n", r"results.jsonl:7: not a JSON object"),
        (
            lambda lines: lines[0] + _edit_row(lines[1], fell="maybe") + b"".join(lines[2:]),
            r"results.jsonl:2: not a valid result row: fell: str 'maybe' is not a bool",
        ),
        (
            lambda lines: b"".join(lines) + _edit_row(lines[0], trial=3),
            r"results.jsonl:7: not a valid result row: trial: 3 is beyond the batch's 3 trials per cell",
        ),
        (
            lambda lines: b"".join(lines) + _edit_row(lines[0], cell_label="m20_c40"),
            r"results.jsonl:7: not a valid result row: cell_label: 'm20_c40' is not cell 0's label 'm10_c10'",
        ),
    ],
)
def test_a_complete_bad_line_is_refused_on_resume_and_kept(tmp_path, monkeypatch, make_bad, message):
    calls = tmp_path / "calls"
    s = scen()
    kw = dict(cells=[0], trial_fn=fake_trial, executor=serial_executor, progress=False, log=False)
    out = tmp_path / "b"
    run_batch(s, out, **kw)
    path = out / "results.jsonl"
    bad = make_bad(path.read_bytes().splitlines(keepends=True))
    path.write_bytes(bad)
    stored = (out / "scenario.toml").read_bytes()
    monkeypatch.setenv("FAKE_TRIAL_CALLS", str(calls))
    with pytest.raises(UsageError, match=message):
        run_batch(scen("uncertainty.trials=5"), out, **kw)
    assert path.read_bytes() == bad and (out / "scenario.toml").read_bytes() == stored  # nothing changed
    assert not calls.exists()  # and nothing ran


def test_cli_resume_names_the_lines_it_drops_and_refuses(tmp_path, fake_env, capsys):
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    out = tmp_path / "b"
    args = ["batch", str(sp), "--out", str(out), "--cells", "0", "--workers", "1", "--no-log"]
    assert main(args) == 0
    path = out / "results.jsonl"
    full = path.read_bytes()
    path.write_bytes(full[:-20])  # the last write interrupted
    capsys.readouterr()
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert f"note: {path}:6: the last line had no newline (a write that was interrupted): removed" in printed
    assert "5 already done, 1 run" in printed and path.read_bytes() == full
    path.write_bytes(full + b"garbage\n")
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}:7: not a JSON object") and "Traceback" not in err
    assert err.count("\n") == 1 and path.read_bytes() == full + b"garbage\n"


def test_fewer_trials_than_the_directory_holds_are_refused(tmp_path, fake_env, capsys):
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    out = tmp_path / "b"
    base = ["batch", str(sp), "--out", str(out), "--cells", "0", "--workers", "1", "--no-log"]
    assert main([*base, "--trials", "4"]) == 0
    stored = (out / "scenario.toml").read_bytes()
    n_rows = len(rows_of(out))
    capsys.readouterr()
    for trials in ("2", "3"):
        assert main([*base, "--trials", trials]) == 2
        err = capsys.readouterr().err
        assert f"--trials {trials} (uncertainty.trials) is below the 4 trials per cell of the batch in" in err
        assert err.count("\n") == 1 and "Traceback" not in err
        assert (out / "scenario.toml").read_bytes() == stored and len(rows_of(out)) == n_rows
    with pytest.raises(UsageError, match=r"--trials 1 .* below the 4 trials per cell"):
        run_batch(
            scen("uncertainty.trials=1"), out, trial_fn=fake_trial, executor=serial_executor, progress=False
        )
    assert main([*base, "--trials", "4"]) == 0  # the same count resumes (nothing left to run)
    assert "8 already done, 0 run" in capsys.readouterr().out


def fake_trial_maybe(spec):
    """A trial function whose row breaks the result schema: the batch records an error, not the row."""
    row = fake_trial(spec)
    row["fell"] = "maybe"
    row["controller"] = None  # and a null identity, which the error row must not keep
    return row


def test_a_trial_row_breaking_the_schema_is_an_error_row(tmp_path):
    s = scen("uncertainty.trials=2")
    res = run_batch(
        s, tmp_path, cells=[0], trial_fn=fake_trial_maybe, executor=serial_executor, progress=False
    )
    assert res.errors == 4
    for r in rows_of(tmp_path):
        assert r["status"] == "error" and r["controller"] in ("classic", "robust")
        assert "trial row fails the result schema: controller: null is not allowed" in r["error"]
    # the journal stays readable: a resume skips the error rows, report counts them
    res = run_batch(
        s, tmp_path, cells=[0], trial_fn=fake_trial_maybe, executor=serial_executor, progress=False
    )
    assert (res.skipped, res.ran) == (4, 0)


def test_rerun_with_another_scenario_is_refused(tmp_path):
    kw = dict(cells=[0], trial_fn=fake_trial, executor=serial_executor, progress=False, log=False)
    run_batch(scen(), tmp_path, **kw)
    with pytest.raises(UsageError, match=r"differing fields: duration: stored 1.0, now 2.0"):
        run_batch(scen("duration=2.0"), tmp_path, **kw)
    with pytest.raises(UsageError, match=r"uncertainty.seed: stored 7, now 8"):
        run_batch(scen("uncertainty.seed=8"), tmp_path, **kw)
    # another controller list: which controllers differ and how to proceed, briefly, whatever their tables
    with pytest.raises(UsageError) as exc:
        run_batch(scen('controllers=["classic", "robust_plus"]'), tmp_path, **kw)
    assert str(exc.value) == (
        f"'{tmp_path}' holds a batch of the controllers classic, robust; this run asks for classic, "
        "robust_plus (not in it: robust_plus; left out: robust). To resume it, give the same list "
        "(--controller classic --controller robust); to run these controllers, use another --out directory "
        "(`balance-harness compare --paired` pairs the two batches' trials)"
    )
    with pytest.raises(UsageError, match=r"^'.*' holds a batch of the controllers classic, robust; .{,300}$"):
        run_batch(scen('controllers=["classic"]'), tmp_path, **kw)
    # many differing fields: the first five, and how many more
    many = [f"controllers.classic.{k}=0.05" for k in ("w_posture", "w_force", "kp_posture", "cp_margin")]
    with pytest.raises(UsageError, match=r"; and 1 more\. Use another --out directory") as exc:
        run_batch(scen("duration=2.0", "uncertainty.seed=8", *many), tmp_path, **kw)
    assert len(str(exc.value)) < 600
    # the same controllers in another order resume
    assert run_batch(scen('controllers=["robust", "classic"]'), tmp_path, **kw).ran == 0
    # more trials only extends the batch (trial seeds do not depend on the trial count)
    res = run_batch(scen("uncertainty.trials=5"), tmp_path, **kw)
    assert (res.skipped, res.ran) == (6, 4)
    assert len(rows_of(tmp_path)) == 10


def test_resume_under_another_numerical_stack_is_refused(tmp_path):
    kw = dict(cells=[0], trial_fn=fake_trial, executor=serial_executor, progress=False, log=False)
    run_batch(scen(), tmp_path, **kw)
    vp = tmp_path / batch.VERSIONS_FILE
    stored = json.loads(vp.read_text())
    assert stored == batch.numerics_versions()
    assert set(batch.NUMERICS_PACKAGES) < set(stored) and stored["proxsuite build"]
    stored["mujoco"] = "0.0.1"
    vp.write_text(json.dumps(stored))
    msg = r"another numerical stack \(mujoco: stored '0.0.1', now '[0-9.]+'\)"
    with pytest.raises(UsageError, match=msg):
        run_batch(scen("uncertainty.trials=5"), tmp_path, **kw)
    assert len(rows_of(tmp_path)) == 6  # nothing was added
    # a batch older than versions.json (rows, no versions) resumes and is not stamped with today's stack
    vp.unlink()
    res = run_batch(scen("uncertainty.trials=4"), tmp_path, **kw)
    assert res.ran == 2 and not vp.exists()


#: committed rows re-run by the next test: a classic fall with held steps (Test 1), a robust fall with held
#: steps (Test 1), a robust standing trial with relaxed steps (Test 2); ``(test, cell label, trial,
#: controller)``
#: committed rows of the study's grid re-run by the test below: trials that stand with a margin (a fall
#: or a QP relaxation is chaotic, so that the last bits of another CPU's arithmetic may flip it)
COMMITTED_ROWS = (
    ("reach_far", "m10_c10", 0, "classic"),
    ("reach_far", "m10_c10", 0, "robust"),
    ("reach_far", "m10_c10", 1, "robust_plus"),
)
#: relative tolerance of the re-run's real-valued metrics against the committed ones [-]
ROW_RTOL = 1e-6


def test_committed_study_rows_are_reproduced():
    """Three rows of docs/results/study/grid re-run: the same outcome, metrics to 1e-6 relative.

    Bit identity across machines is not asked (numba compiles for the host CPU, which may fuse
    multiply-adds differently); the discrete fields must match exactly.
    """
    from balance_harness.trial.loop import run_trial
    from balance_harness.trial.spec import TrialSpec

    base = REPO / "docs" / "results" / "study" / "grid"
    for test, label, k, ctrl in COMMITTED_ROWS:
        d = base / test
        stored_versions = json.loads((d / batch.VERSIONS_FILE).read_text())
        assert stored_versions == batch.numerics_versions(), (
            f"this environment's numerical stack differs from the one of {d}: install constraints.txt"
        )
        s = loads((d / batch.SCENARIO_FILE).read_text())
        rows = [r for r in rows_of(d) if (r["cell_label"], r["trial"], r["controller"]) == (label, k, ctrl)]
        assert len(rows) == 1
        row = rows[0]
        spec = TrialSpec(
            s, ctrl, row["mass_error_pct"], row["com_error_mm"], row["seed"], cell=row["cell"], trial=k
        )
        new = batch.run_job(run_trial, batch.Job(spec, label, row["errors_hash"]))
        assert new["status"] == "ok", new["error"]
        assert not row["fell"] and row["qp_relaxed"] == 0  # a trial away from the chaotic boundary
        # the new row has every field of the old one (and maybe newer ones: the CP margins); the fields both
        # have are compared, but the timings
        assert set(row) - set(TIMING_FIELDS) <= set(new), sorted(set(row) - set(new))
        for f in sorted((set(row) & set(new)) - set(TIMING_FIELDS)):
            where = f"{test} {label} trial {k} {ctrl}: {f}"
            old, got = row[f], new[f]
            if isinstance(old, float) and not isinstance(old, bool):
                assert got == pytest.approx(old, rel=ROW_RTOL, abs=1e-9), f"{where}: {got!r} != {old!r}"
            else:
                assert got == old, f"{where}: {got!r} != {old!r}"


def test_locked_directory_is_refused(tmp_path):
    import fcntl

    s = scen()
    batch.prepare_dir(tmp_path, s)
    with open(tmp_path / batch.LOCK_FILE, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        with pytest.raises(UsageError, match="another batch is running"):
            run_batch(s, tmp_path, trial_fn=fake_trial, executor=serial_executor, progress=False)


def _batch_cmd(scenario_path, out, *extra):
    return [sys.executable, "-m", "balance_harness", "batch", str(scenario_path), "--out", str(out), *extra]


def test_resume_after_sigkill(tmp_path):
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    out = tmp_path / "b"
    s = scen()
    env = {**os.environ, batch.FAKE_TRIAL_ENV: FAKE, "FAKE_TRIAL_SLEEP": "0.15"}
    env["FAKE_TRIAL_CALLS"] = str(tmp_path / "calls1")
    env["PYTHONPATH"] = str(REPO)
    proc = subprocess.Popen(
        _batch_cmd(sp, out, "--workers", "2"),
        cwd=REPO,
        env=env,
        start_new_session=True,  # its own process group: the workers die with it
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    results = out / "results.jsonl"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if results.exists() and results.read_bytes().count(b"\n") >= 5:
            break
        if proc.poll() is not None:
            pytest.fail(f"batch ended before the kill: {proc.communicate()}")
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    proc.stdout.close()
    proc.stderr.close()
    before = [json.loads(line) for line in results.read_text().splitlines()]
    n_total = len(all_keys(s))
    assert 5 <= len(before) < n_total
    # the second run: no sleep, its own calls log
    env.pop("FAKE_TRIAL_SLEEP")
    env["FAKE_TRIAL_CALLS"] = str(tmp_path / "calls2")
    r = subprocess.run(
        _batch_cmd(sp, out, "--workers", "2"), cwd=REPO, env=env, capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    assert f"{len(before)} already done, {n_total - len(before)} run" in r.stdout
    after = rows_of(out)
    assert len(after) == n_total and set(keys_of(after)) == all_keys(s)  # exactly one row per key
    assert after[: len(before)] == before  # nothing recorded was lost or rewritten
    rerun = {
        tuple(int(x) if x.isdigit() else x for x in ln.split())
        for ln in (tmp_path / "calls2").read_text().splitlines()
    }
    assert rerun.isdisjoint(set(keys_of(before)))  # no recorded trial ran again
    assert rerun == all_keys(s) - set(keys_of(before))


# --- command line --------------------------------------------------------------------------------------


def test_cli_batch_cells_by_label_and_demo(tmp_path, fake_env, capsys):
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    out = tmp_path / "b"
    rc = main(["batch", str(sp), "--out", str(out), "--cells", "m20_c40", "--trials", "2", "--workers", "1"])
    assert rc == 0
    assert set(keys_of(rows_of(out))) == {(3, k, c) for k in range(2) for c in ("classic", "robust")}
    assert "trials = 2" in (out / "scenario.toml").read_text()
    assert (out / "m20_c40").is_dir()  # log directory of the cell (the fake writes no log)
    capsys.readouterr()
    demo = tmp_path / "demo"
    rc = main(["batch", str(sp), "--demo", "--out", str(demo), "--no-log", "--workers", "2"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "| Max Mass Error [%] | Max CoM Error [mm] | classic Falls [%]" in text
    assert set(keys_of(rows_of(demo))) == {(0, k, c) for k in range(3) for c in ("classic", "robust")}
    assert (demo / "summary.md").exists() and (demo / "summary.csv").exists()


@pytest.mark.parametrize(
    "args,msg",
    [
        (["--cells", "9"], "--cells 9: no such cell; allowed: 0=m10_c10"),
        (["--workers", "0"], "--workers 0 is not allowed: must be >= 1"),
        (["--workers", "-2"], "--workers -2 is not allowed: must be >= 1"),
        (["--trials", "0"], "--trials 0 is not allowed: must be >= 1 (trials per cell)"),
        (["--trials", "-1"], "--trials -1 is not allowed: must be >= 1 (trials per cell)"),
        (["--trials", "100001"], "uncertainty.trials = 100001 is out of range: allowed [1, 100000]"),
        (["--set", "duration=-1"], "duration = -1.0 is out of range"),
        (
            ["--set", "uncertainty.seed=-1"],
            "uncertainty.seed = -1 is out of range: allowed [0, 9223372036854775807]",
        ),
        (["--cells", ""], "--cells '': no cell given; allowed: 0=m10_c10, 1=m10_c40, 2=m20_c10, 3=m20_c40"),
        (["--cells", " , "], "--cells ' , ': no cell given; allowed: 0=m10_c10"),
        (["--out", ""], "--out '': an empty path is not allowed: give a directory"),
        (["--out", "{file}"], "--out '{file}' is a file, not a directory: give a new or existing directory"),
        (["--out", "{file}/b"], "--out '{file}/b': '{file}' is a file, so no directory can be made under it"),
        (
            ["--controller", "os:getcwd"],
            "controller 'os:getcwd' is not a controller factory: getcwd() cannot take (nominal, context); a "
            "factory is a callable factory(nominal, context) -> controller",
        ),
    ],
)
def test_cli_batch_bad_input(tmp_path, fake_env, capsys, args, msg):
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    file = tmp_path / "a_file"
    file.write_text("")
    args = [a.format(file=file) for a in args]
    if "os:getcwd" in args:  # the real trial loop builds every controller before the first trial
        fake_env.delenv(batch.FAKE_TRIAL_ENV)
    assert main(["batch", str(sp), "--out", str(tmp_path / "b"), *args]) == 2
    err = capsys.readouterr().err
    assert msg.format(file=file) in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "b").exists() and file.read_text() == ""  # nothing written


def test_cli_batch_refuses_a_scenario_that_is_not_utf8(tmp_path, fake_env, capsys):
    sp = tmp_path / "s.toml"
    sp.write_bytes(SCENARIO_TOML.replace('"fake"', '"f\xe9"').encode("latin-1"))
    assert main(["batch", str(sp), "--out", str(tmp_path / "b")]) == 2
    assert capsys.readouterr().err == (
        f"error: scenario '{sp}' is not UTF-8 text: byte 0xe9 at offset 9 (line 1): invalid continuation "
        "byte; a TOML file must be UTF-8 (save it as UTF-8)\n"
    )
    # a stored scenario.toml that is not UTF-8: the directory cannot be resumed, and says why
    sp.write_text(SCENARIO_TOML)
    out = tmp_path / "b"
    assert main(["batch", str(sp), "--out", str(out), "--cells", "0", "--workers", "1", "--no-log"]) == 0
    stored = out / "scenario.toml"
    stored.write_bytes(stored.read_bytes() + b"# \xff\n")
    capsys.readouterr()
    assert main(["batch", str(sp), "--out", str(out), "--cells", "0", "--workers", "1", "--no-log"]) == 2
    err = capsys.readouterr().err
    assert f"'{stored}' is not a valid scenario (scenario '{stored}' is not UTF-8 text: byte 0xff" in err
    assert len(err.strip().splitlines()) == 1


def test_cli_batch_missing_scenario_and_bad_fake(tmp_path, fake_env, capsys):
    assert main(["batch", str(tmp_path / "nope.toml")]) == 2
    assert "cannot read scenario" in capsys.readouterr().err
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    fake_env.setenv(batch.FAKE_TRIAL_ENV, "tests.fake_trial:nope")
    assert main(["batch", str(sp), "--out", str(tmp_path / "b")]) == 2
    assert "BALANCE_HARNESS_FAKE_TRIAL='tests.fake_trial:nope': cannot load it" in capsys.readouterr().err


def test_missing_trial_loop_is_a_clear_error(monkeypatch):
    monkeypatch.delenv(batch.FAKE_TRIAL_ENV, raising=False)
    monkeypatch.setitem(sys.modules, "balance_harness.trial.loop", None)  # import fails
    with pytest.raises(UsageError, match="the trial loop is not available"):
        batch.resolve_trial_fn()


# --- the real trial loop -------------------------------------------------------------------------------


def _missing(*modules):
    import importlib.util

    return ", ".join(m for m in modules if importlib.util.find_spec(m) is None)


_LOOP = ("balance_harness.trial.loop", "balance_harness.logs.writer", "balance_harness.controllers.tsid")


@pytest.mark.parametrize(
    "controllers",
    [
        pytest.param(
            ["classic"],
            marks=pytest.mark.skipif(bool(_missing(*_LOOP)), reason=f"not there yet: {_missing(*_LOOP)}"),
        ),
        pytest.param(
            ["classic", "robust"],
            marks=pytest.mark.skipif(
                bool(_missing(*_LOOP, "balance_harness.controllers.robust")),
                reason=f"not there yet: {_missing(*_LOOP, 'balance_harness.controllers.robust')}",
            ),
        ),
    ],
)
def test_real_trial_loop_tiny_batch(tmp_path, monkeypatch, capsys, controllers):
    monkeypatch.delenv(batch.FAKE_TRIAL_ENV, raising=False)
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    out = tmp_path / "real"
    args = ["batch", str(sp), "--out", str(out), "--trials", "1", "--cells", "m20_c40", "--workers", "2"]
    args += ["--set", "duration=0.05", "--set", f"controllers={json.dumps(controllers)}"]
    rc = main(args)
    assert rc == 0, capsys.readouterr().err
    rows = rows_of(out)
    assert sorted(keys_of(rows)) == [(3, 0, c) for c in controllers]
    links = nominal("talos").links
    digest = InertialErrors.sample(links, 20.0, 40.0, trial_seed(7, 3, 0)).digest()
    for r in rows:
        assert r["status"] == "ok", r["error"]
        assert r["steps"] == 25 and r["errors_hash"] == digest  # the loop sampled the batch's robot
        assert r["seed"] == trial_seed(7, 3, 0)
        assert Path(r["log_path"]).is_file() and Path(r["log_path"]).stat().st_size > 0
    # resuming a finished batch runs nothing
    capsys.readouterr()
    assert main(args) == 0
    assert f"{len(controllers)} already done, 0 run" in capsys.readouterr().out


def test_inflight_window_bounds_the_jobs_in_flight_and_yields_each_once():
    """Shared submit/wait loop: never more than ``size`` in flight, every job yielded once, top-up after."""
    import random

    rng = random.Random(3)
    jobs = list(range(23))
    started: list[int] = []
    window = batch.InflightWindow(jobs, lambda j: (started.append(j), f"h{j}")[1], 4)  # type: ignore[arg-type]
    seen, peak = [], 0

    def wait(handles):
        nonlocal peak
        peak = max(peak, len(handles))
        return rng.sample(handles, rng.randint(1, len(handles)))  # any subset may finish, any order

    for handle, job in window.completed(wait):
        assert handle == f"h{job}"
        assert job not in window.inflight.values()
        seen.append(job)
    assert sorted(seen) == jobs and len(seen) == len(jobs)
    assert started == jobs  # submitted in order
    assert peak == 4 and not window.inflight


def test_ablation_switches_reach_the_trial(tmp_path):
    """rotor_inertia = false and uncertainty.exact_com_links go through a real (short) batch: the rows'
    errors hash is the batch's (the trial sampled the same errors), and the true robot of the log has no
    armature."""
    from balance_harness.logs.reader import read_trial
    from balance_harness.trial.loop import run_trial

    s = scen(
        "duration=0.02",
        "controllers=['robust']",
        "rotor_inertia=false",
        "uncertainty.exact_com_links=['arm_*']",
        "uncertainty.mass_error_pct=[10.0]",
        "uncertainty.com_error_mm=[20.0]",
        "uncertainty.trials=1",
    )
    res = run_batch(s, tmp_path, trial_fn=run_trial, executor=serial_executor, progress=False)
    assert res.errors == 0 and res.ran == 1
    (row,) = rows_of(tmp_path)
    assert row["status"] == "ok", row["error"]
    log = read_trial(row["log_path"])
    assert 'armature="0.0"' in log.attachments["true_robot.xml"].decode()
    errors = json.loads(log.trial["errors"])["links"]
    assert all(e["com_offset"] == [0.0, 0.0, 0.0] for n, e in errors.items() if n.startswith("arm_"))
    assert any(e["com_offset"] != [0.0, 0.0, 0.0] for n, e in errors.items() if not n.startswith("arm_"))
