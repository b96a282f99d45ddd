"""The Ray executor on a local Ray instance: same results.jsonl as the local pool, retries, resume, CLI.

``ray`` is a dev dependency: these tests run (never skip) in CI. Each ``run_batch`` with the Ray executor
starts and stops its own local Ray instance (a few seconds each).
"""

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import ray

from balance_harness.batches import batch, ray_executor, ray_reaper
from balance_harness.batches.batch import BatchError, run_batch
from balance_harness.batches.ray_executor import LOG_TMP_PREFIX, RAY_MISSING, RayExecutor
from balance_harness.cli.main import UsageError, main
from balance_harness.models.inertial import InertialErrors
from balance_harness.models.nominal import nominal
from balance_harness.trial.scenario import loads
from balance_harness.trial.spec import TIMING_FIELDS, trial_seed
from tests.fake_trial import fake_trial

REPO = Path(__file__).resolve().parents[1]
# Every field of a row but balance_harness.trial.spec.TIMING_FIELDS (they measure the wall clock) must be
# bit-identical across executors and worker counts: proxsuite is pinned to its deterministic SSE build
# (controllers/qp_backend.py), which removed the 1e-8..1e-6 differences once seen.

from tests.test_batch import SCENARIO_TOML  # noqa: E402  (the same fake scenario)

KILL_ENV = "RAY_TEST_KILL"  # comma-separated cell:trial:controller keys whose first attempt dies
KILL_DIR_ENV = "RAY_TEST_KILL_DIR"  # marker files: one per key that has already died once
LOG_DIRS_ENV = "RAY_TEST_LOG_DIRS"  # a file to which log_writing_trial appends the folder of each log


def killer_trial(spec):
    """``fake_trial``, but the first attempt of each key in ``$RAY_TEST_KILL`` kills its worker process."""
    key = f"{spec.cell}:{spec.trial}:{spec.controller}"
    if key in os.environ.get(KILL_ENV, "").split(","):
        marker = Path(os.environ[KILL_DIR_ENV]) / key.replace(":", "-")
        if not marker.exists():
            marker.touch()
            os._exit(17)  # the worker dies mid-trial, as if killed: no row, no exception
    return fake_trial(spec)


def log_writing_trial(spec):
    """``fake_trial`` that writes a small log where the spec says and records the folder it wrote in."""
    if spec.log_path is not None:
        spec.log_path.write_bytes(f"log {spec.cell} {spec.trial} {spec.controller}".encode())
        with open(os.environ[LOG_DIRS_ENV], "a") as fh:
            fh.write(f"{spec.log_path.parent}\n")
    return fake_trial(spec)


def scen(*overrides):
    return loads(SCENARIO_TOML, list(overrides))


def rows_of(d):
    return [json.loads(line) for line in (Path(d) / "results.jsonl").read_text().splitlines() if line.strip()]


def key(r):
    return r["cell"], r["trial"], r["controller"]


def by_key(rows):
    out = {}
    for r in rows:
        assert key(r) not in out, f"{key(r)} recorded twice"
        out[key(r)] = r
    return out


def all_keys(s):
    return {
        (c, k, ctrl)
        for c in range(len(s.cells))
        for k in range(s.uncertainty.trials)
        for ctrl in s.controllers
    }


def deterministic(row):
    return {k: v for k, v in row.items() if k not in TIMING_FIELDS}


def calls_of(path):
    return [
        tuple(int(x) if x.isdigit() else x for x in ln.split()) for ln in Path(path).read_text().splitlines()
    ]


@pytest.fixture(autouse=True)
def clean_env(monkeypatch):
    for k in (
        "FAKE_TRIAL_SLEEP",
        "FAKE_TRIAL_CALLS",
        "FAKE_TRIAL_FAIL",
        KILL_ENV,
        KILL_DIR_ENV,
        LOG_DIRS_ENV,
    ):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.delenv(batch.FAKE_TRIAL_ENV, raising=False)
    yield monkeypatch
    if ray.is_initialized():  # a failed test must not hand its Ray instance to the next one
        ray.shutdown()


# --- same rows as the local pool -----------------------------------------------------------------------


def test_fake_batch_same_results_as_local_pool_at_1_and_2_workers(tmp_path, monkeypatch):
    monkeypatch.setenv("FAKE_TRIAL_SLEEP", "0.01")  # trials overlap: completion order is not job order
    s = scen()
    kw = dict(trial_fn=fake_trial, log=False, progress=False)
    run_batch(s, tmp_path / "local", workers=2, executor="local", **kw)
    local = rows_of(tmp_path / "local")
    assert set(by_key(local)) == all_keys(s)
    for w in (1, 2):
        res = run_batch(s, tmp_path / f"ray{w}", workers=w, executor="ray", **kw)
        assert (res.total, res.ran, res.errors) == (24, 24, 0)
        rows = rows_of(tmp_path / f"ray{w}")
        # the fake's wall_time_s is a constant: the whole rows are identical, as lines too
        assert sorted(json.dumps(r, sort_keys=True) for r in rows) == sorted(
            json.dumps(r, sort_keys=True) for r in local
        )
        assert (tmp_path / f"ray{w}" / "scenario.toml").read_text() == s.to_toml()


def test_real_trial_batch_same_results_as_local_pool(tmp_path, capsys):
    """A small real batch (two cells' worth of paired trials, 25 control steps, logs on) on the local pool,
    on Ray with 1 worker (logs gathered on the driver) and on Ray with 2 workers (shared filesystem): the
    rows are identical but for the wall-clock fields, and every log is a readable MCAP file."""
    from balance_harness.logs.reader import read_trial

    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    base = ["batch", str(sp), "--trials", "2", "--cells", "0,3", "--set", "duration=0.05"]
    runs = {
        "local": ["--workers", "2"],
        "ray1": ["--workers", "1", "--executor", "ray"],
        "ray2": ["--workers", "2", "--executor", "ray", "--ray-logs", "shared"],
    }
    rows = {}
    for name, extra in runs.items():
        rc = main([*base, "--out", str(tmp_path / name), *extra])
        assert rc == 0, capsys.readouterr().err
        rows[name] = by_key(rows_of(tmp_path / name))
    s = scen("uncertainty.trials=2")
    expect = {(c, k, ctrl) for c in (0, 3) for k in range(2) for ctrl in s.controllers}
    links = nominal("talos").links
    for name, rs in rows.items():
        assert set(rs) == expect, name
        for (c, k, ctrl), r in rs.items():
            assert r["status"] == "ok", r["error"]
            assert r["steps"] == 25
            assert r["seed"] == trial_seed(7, c, k)
            assert r["errors_hash"] == InertialErrors.sample(links, *s.cells[c], r["seed"]).digest()
            log = tmp_path / name / r["cell_label"] / f"{ctrl}-{k}.mcap"
            assert r["log_path"] == str(log)
            assert log.is_file() and not log.with_name(log.name + ".part").exists()
            tl = read_trial(log)
            assert not tl.truncated and len(next(iter(tl.steps.values()))) == 25
    for name in ("ray1", "ray2"):
        for k, r in rows[name].items():
            want, got = rows["local"][k], r
            assert set(want) == set(got)
            assert Path(want["log_path"]).relative_to(tmp_path / "local") == Path(
                got["log_path"]
            ).relative_to(tmp_path / name)
            exact = set(want) - set(TIMING_FIELDS) - {"log_path"}
            diff = {f: (want[f], got[f]) for f in exact if want[f] != got[f]}
            assert not diff, f"{name} {k}: fields differing from the local pool: {diff}"


# --- killed workers: Ray's retries, then the resume ------------------------------------------------------


def test_worker_killed_mid_batch_is_retried_by_ray(tmp_path, monkeypatch):
    monkeypatch.setenv("FAKE_TRIAL_SLEEP", "0.02")
    monkeypatch.setenv("FAKE_TRIAL_CALLS", str(tmp_path / "calls"))
    monkeypatch.setenv(KILL_ENV, "1:0:robust,2:2:classic")
    monkeypatch.setenv(KILL_DIR_ENV, str(tmp_path))
    s = scen()
    res = run_batch(
        s, tmp_path / "b", workers=2, log=False, trial_fn=killer_trial, executor="ray", progress=False
    )
    assert (res.total, res.ran, res.errors) == (24, 24, 0)
    assert (tmp_path / "1-0-robust").exists() and (tmp_path / "2-2-classic").exists()  # they did die
    rows = by_key(rows_of(tmp_path / "b"))  # exactly one row per key
    assert set(rows) == all_keys(s)
    assert all(r["status"] == "ok" for r in rows.values())
    # every key ran to completion exactly once (the killed attempts died before the fake's call log)
    assert sorted(calls_of(tmp_path / "calls")) == sorted(all_keys(s))
    # the same rows as a batch where nothing died
    run_batch(
        s, tmp_path / "ref", workers=2, log=False, trial_fn=fake_trial, executor="local", progress=False
    )
    assert rows == by_key(rows_of(tmp_path / "ref"))


def test_trial_lost_after_retries_is_run_by_the_resume(tmp_path, monkeypatch):
    monkeypatch.setenv("FAKE_TRIAL_CALLS", str(tmp_path / "calls1"))
    monkeypatch.setenv(KILL_ENV, "0:1:classic")
    monkeypatch.setenv(KILL_DIR_ENV, str(tmp_path))
    s = scen()
    out = tmp_path / "b"
    ex = RayExecutor(max_retries=0)  # no retry: the killed trial is lost
    kw = dict(workers=2, log=False, trial_fn=killer_trial, progress=False)
    with pytest.raises(BatchError, match=r"1 trial\(s\) lost after 0 Ray retries: m10_c10 trial 1 classic"):
        run_batch(s, out, executor=ex, **kw)
    before = rows_of(out)
    assert set(by_key(before)) == all_keys(s) - {(0, 1, "classic")}  # every other trial went on
    # the resume (CLI, Ray again) runs exactly the lost trial
    monkeypatch.setenv("FAKE_TRIAL_CALLS", str(tmp_path / "calls2"))
    monkeypatch.setenv(batch.FAKE_TRIAL_ENV, "tests.test_ray_executor:killer_trial")
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    rc = main(["batch", str(sp), "--out", str(out), "--executor", "ray", "--workers", "2", "--no-log"])
    assert rc == 0
    after = rows_of(out)
    assert after[: len(before)] == before
    assert set(by_key(after)) == all_keys(s)  # exactly one row per key
    assert calls_of(tmp_path / "calls2") == [(0, 1, "classic")]


# --- command line --------------------------------------------------------------------------------------


def test_cli_without_ray_installed_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(batch.FAKE_TRIAL_ENV, "tests.fake_trial:fake_trial")
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    out = tmp_path / "b"
    assert main(["batch", str(sp), "--out", str(out), "--executor", "ray"]) == 2
    assert capsys.readouterr().err.strip() == f"error: {RAY_MISSING}"
    assert RAY_MISSING == "the Ray executor needs `pip install 'balance-harness[ray]'`"
    assert not out.exists()  # refused before anything was written
    with pytest.raises(UsageError, match="balance-harness\\[ray\\]"):
        run_batch(scen(), out, trial_fn=fake_trial, executor="ray", progress=False)


@pytest.mark.parametrize(
    "args,msg",
    [
        (["--address", "127.0.0.1:6379"], "--address and --ray-logs need --executor ray"),
        (["--ray-logs", "shared"], "--address and --ray-logs need --executor ray"),
    ],
)
def test_cli_ray_options_need_the_ray_executor(tmp_path, monkeypatch, capsys, args, msg):
    monkeypatch.setenv(batch.FAKE_TRIAL_ENV, "tests.fake_trial:fake_trial")
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    assert main(["batch", str(sp), "--out", str(tmp_path / "b"), *args]) == 2
    assert msg in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_ray_executor_options_are_checked():
    with pytest.raises(UsageError, match="--ray-logs 'nfs': allowed: gather, shared"):
        RayExecutor(logs="nfs")
    with pytest.raises(UsageError, match="max_retries = -1 is not allowed"):
        RayExecutor(max_retries=-1)


# --- a cluster given by --address ----------------------------------------------------------------------


def test_cli_on_a_cluster_by_address_with_shared_logs(tmp_path, capsys, request):
    """A Ray 'cluster' started here (loopback); the batch runs in another process with --address, its
    workers writing the logs into the batch directory (--ray-logs shared), as many at once as the
    cluster has CPUs (no --workers). Same rows as the local pool."""
    import subprocess

    ray_tmp = tempfile.mkdtemp(prefix="bh-test-ray-", dir=ray_reaper.base_dir())  # short: Ray's sockets
    request.addfinalizer(lambda: (ray.shutdown(), shutil.rmtree(ray_tmp, ignore_errors=True)))
    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        _node_ip_address="127.0.0.1",
        logging_level="WARNING",
        _temp_dir=ray_tmp,  # not /tmp/ray: removed at the end
    )
    address = ray.get_runtime_context().gcs_address
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    base = ["batch", str(sp), "--trials", "1", "--cells", "3", "--set", "duration=0.05"]
    env = {k: v for k, v in os.environ.items() if k != batch.FAKE_TRIAL_ENV}
    env["PYTHONPATH"] = str(REPO)
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    cmd = [sys.executable, "-m", "balance_harness", *base, "--out", str(tmp_path / "c"), "--executor", "ray"]
    r = subprocess.run(
        [*cmd, "--address", address, "--ray-logs", "shared"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "2 trials (0 already done, 2 run, 0 errors)" in r.stdout
    assert main([*base, "--out", str(tmp_path / "l"), "--workers", "2"]) == 0, capsys.readouterr().err
    cluster, local = by_key(rows_of(tmp_path / "c")), by_key(rows_of(tmp_path / "l"))
    assert set(cluster) == set(local) == {(3, 0, "classic"), (3, 0, "robust")}
    for k, r in cluster.items():
        assert r["status"] == "ok", r["error"]
        assert Path(r["log_path"]).is_file()  # written by the worker (absolute path of the same directory)
        assert Path(r["log_path"]).relative_to(tmp_path / "c") == Path(local[k]["log_path"]).relative_to(
            tmp_path / "l"
        )
        exact = set(r) - set(TIMING_FIELDS) - {"log_path"}
        assert {f: r[f] for f in exact} == {f: local[k][f] for f in exact}
    # resuming on the cluster runs nothing
    r = subprocess.run([*cmd, "--address", address], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "2 already done, 0 run" in r.stdout


def test_cli_unreachable_address_is_a_clear_error(tmp_path, monkeypatch, capsys):
    import socket

    monkeypatch.setenv(batch.FAKE_TRIAL_ENV, "tests.fake_trial:fake_trial")
    with socket.socket() as s:  # a loopback port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    out = tmp_path / "b"
    assert (
        main(["batch", str(sp), "--out", str(out), "--executor", "ray", "--address", f"127.0.0.1:{port}"])
        == 2
    )
    assert f"error: --address 127.0.0.1:{port}: cannot reach a Ray cluster there" in capsys.readouterr().err
    assert not out.exists()


# --- a local instance ends with its driver ---------------------------------------------------------------


def descendants(root_pid):
    """{pid: (start time, command)} of every process below ``root_pid`` (Linux ``/proc``)."""
    parent, info = {}, {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            stat = Path(f"/proc/{name}/stat").read_text()
            cmd = Path(f"/proc/{name}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        head, _, rest = stat.rpartition(")")
        fields = rest.split()
        parent[int(name)] = int(fields[1])
        info[int(name)] = (fields[19], cmd.strip() or head.partition("(")[2])
    out, todo = {}, [root_pid]
    while todo:
        p = todo.pop()
        for c, pp in parent.items():
            if pp == p and c not in out:
                out[c] = info[c]
                todo.append(c)
    return out


def still_running(procs):
    return {p: cmd for p, (st, cmd) in procs.items() if ray_reaper.start_time(p) == st}


def ray_kinds(procs):
    """The kinds of Ray process among ``procs``."""
    kinds = {
        "gcs_server": "gcs",
        "raylet/raylet": "raylet",
        "DashboardAgent": "agent",
        "RuntimeEnvAgent": "agent",
    }
    found = {kind for _, cmd in procs.values() for k, kind in kinds.items() if k in cmd}
    if any(cmd.startswith("ray::") or "default_worker.py" in cmd for _, cmd in procs.values()):
        found.add("worker")
    return found


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="processes found through /proc")
@pytest.mark.parametrize("driver", ["returns", "raises"])
def test_local_instance_leaves_nothing_after_the_batch(tmp_path, monkeypatch, driver):
    """After a batch that returns, or one whose driver raises mid-batch (trials in flight), no process of
    its Ray instance is left (GCS, raylet, agents, workers: by pid and start time), nor its watchdog, nor
    its folder (Ray's session, the workers' temporary log folders)."""
    monkeypatch.setenv("FAKE_TRIAL_SLEEP", "0.2")
    monkeypatch.setenv(LOG_DIRS_ENV, str(tmp_path / "log_dirs"))
    roots, snapshots = [], []
    real_folder = ray_executor.local_instance_folder

    @contextlib.contextmanager
    def recorded_folder():
        with real_folder() as root:
            roots.append(root)
            yield root

    monkeypatch.setattr(ray_executor, "local_instance_folder", recorded_folder)

    def snooping(fail_after):
        def execute(jobs, trial_fn, workers):
            for n, row in enumerate(RayExecutor()(jobs, trial_fn, workers)):
                if n == 0:
                    snapshots.append(descendants(os.getpid()))
                    assert roots and roots[-1].is_dir()
                if n == fail_after:
                    raise RuntimeError("the driver failed")
                yield row

        return execute

    s = scen("uncertainty.trials=2")
    kw = dict(workers=2, log=True, trial_fn=log_writing_trial, progress=False)
    before = descendants(os.getpid())  # e.g. multiprocessing's resource tracker, from earlier tests
    if driver == "returns":
        res = run_batch(s, tmp_path / "b", executor=snooping(None), **kw)
        assert (res.ran, res.errors) == (res.total, 0)
        assert len(list((tmp_path / "b").rglob("*.mcap"))) == res.total  # the logs are in place
    else:
        with pytest.raises(RuntimeError, match="the driver failed"):
            run_batch(s, tmp_path / "b", executor=snooping(1), **kw)
    assert len(roots) == len(snapshots) == 1
    root = roots[0]
    procs = {p: v for p, v in snapshots[0].items() if before.get(p) != v}
    assert ray_kinds(procs) == {"gcs", "raylet", "agent", "worker"}, procs
    assert [cmd for _, cmd in procs.values() if "ray_reaper.py" in cmd], "no watchdog"
    assert not still_running(procs)
    assert not root.exists()
    assert root.parent == ray_reaper.base_dir()
    # the workers wrote their logs inside the instance's folder
    log_dirs = {Path(d) for d in (tmp_path / "log_dirs").read_text().split()}
    assert log_dirs and all(d.name.startswith(LOG_TMP_PREFIX) and d.is_relative_to(root) for d in log_dirs)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="processes found through /proc")
def test_driver_killed_with_sigkill_leaves_nothing(tmp_path):
    """``kill -9`` of a batch's driver mid-batch: within a few seconds every process of its local Ray
    instance is gone and its folder removed (without the watchdog, Ray's agents stay about 60 s)."""
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    env = dict(os.environ, PYTHONPATH=str(REPO), RAY_USAGE_STATS_ENABLED="0", FAKE_TRIAL_SLEEP="1")
    env[batch.FAKE_TRIAL_ENV] = "tests.fake_trial:fake_trial"
    out = tmp_path / "b"
    cmd = [sys.executable, "-m", "balance_harness", "batch", str(sp), "--out", str(out), "--executor", "ray"]
    driver = subprocess.Popen(
        [*cmd, "--workers", "2", "--no-log"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    try:
        deadline = time.monotonic() + 90
        while not (out / "results.jsonl").exists() or not (out / "results.jsonl").read_text():
            assert driver.poll() is None, driver.stderr.read().decode() if driver.stderr else ""
            assert time.monotonic() < deadline, "no row within 90 s"
            time.sleep(0.2)
        procs = descendants(driver.pid)
        roots = [
            r
            for r in ray_reaper.base_dir().glob(ray_reaper.ROOT_PREFIX + "*")
            if (r / ray_reaper.OWNER_FILE).is_file()
            and (r / ray_reaper.OWNER_FILE).read_text().split()[0] == str(driver.pid)
        ]
        assert ray_kinds(procs) == {"gcs", "raylet", "agent", "worker"}, procs
        assert len(roots) == 1
        os.kill(driver.pid, signal.SIGKILL)
        driver.wait()
        t0 = time.monotonic()
        while (still_running(procs) or roots[0].exists()) and time.monotonic() - t0 < 10:
            time.sleep(0.1)
        assert not still_running(procs)
        assert not roots[0].exists()
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()


def _dead_pid():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_stale_instance_folders_and_processes_are_removed(tmp_path):
    """At the next start, a folder whose driver and watchdog are gone is removed and the processes of its
    instance still running are killed; a folder whose driver runs, or being created, is left alone."""
    dead, live, young = (tmp_path / f"{ray_reaper.ROOT_PREFIX}{n}" for n in ("dead", "live", "young"))
    other = tmp_path / "something-else"
    for d in (dead, live, young, other):
        (d / "session_x").mkdir(parents=True)
    (dead / ray_reaper.OWNER_FILE).write_text(f"{_dead_pid()} 1\n{_dead_pid()} 1\n")
    (live / ray_reaper.OWNER_FILE).write_text(f"{_dead_pid()} 1\n" + ray_reaper.owner_line(os.getpid()))
    log = dead / "session_x" / "raylet.out"
    log.write_text("")
    hold = "import sys, time; f = open(sys.argv[1]); print(flush=True); time.sleep(60)"
    # processes of the dead driver's instance: one by its environment, one a Ray process by an open log;
    # and a process reading that log that is not Ray's
    env = dict(os.environ, **{ray_reaper.SESSION_ENV: str(dead)})
    by_env = subprocess.Popen([sys.executable, "-c", hold, str(log)], env=env, stdout=subprocess.PIPE)
    by_fd = subprocess.Popen(
        [sys.executable, "-c", hold, str(log), "/site-packages/ray/x"], stdout=subprocess.PIPE
    )
    reader = subprocess.Popen([sys.executable, "-c", hold, str(log)], stdout=subprocess.PIPE)
    procs = (by_env, by_fd, reader)
    try:
        for p in procs:
            assert p.stdout is not None and p.stdout.readline() == b"\n"  # the log is open
        if sys.platform.startswith("linux"):
            assert sorted(ray_reaper.session_pids(dead)) == sorted([by_env.pid, by_fd.pid])
        assert ray_reaper.remove_stale(tmp_path) == [dead]
        assert not dead.exists() and live.is_dir() and young.is_dir() and other.is_dir()
        if sys.platform.startswith("linux"):
            assert by_env.wait(timeout=5) == by_fd.wait(timeout=5) == -signal.SIGKILL
            assert reader.poll() is None
        # an unowned folder older than the grace period is stale
        os.utime(young, (time.time() - 2 * ray_reaper.UNOWNED_GRACE_S,) * 2)
        assert ray_reaper.remove_stale(tmp_path) == [young]
    finally:
        for p in procs:
            p.kill()
            p.wait()


def test_log_folders_of_dead_workers_are_removed(tmp_path):
    """On a cluster's node, a worker's first task removes the temporary log folders of workers that died
    mid-trial (their pid is gone), and no other folder."""
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        names = {
            "dead": f"{LOG_TMP_PREFIX}{_dead_pid()}-abc",
            "live": f"{LOG_TMP_PREFIX}{sleeper.pid}-abc",
            "mine": f"{LOG_TMP_PREFIX}{os.getpid()}-abc",
            "old_name": f"{LOG_TMP_PREFIX}k2j4h5",
            "other": "something-else",
        }
        for n in names.values():
            (tmp_path / n).mkdir()
            (tmp_path / n / "x.mcap").write_bytes(b"x")
        assert ray_executor.remove_dead_workers_log_dirs(tmp_path) == [tmp_path / names["dead"]]
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted(set(names.values()) - {names["dead"]})
    finally:
        sleeper.kill()
        sleeper.wait()
