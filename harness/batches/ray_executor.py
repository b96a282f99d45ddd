"""The Ray executor: the trials of a batch as Ray tasks, on a local Ray instance or on a Ray cluster.

``balance-harness batch SCENARIO.toml --executor ray [--address ADDR] [--ray-logs {gather,shared}]``.
See docs/ray.md.

Design:

- **One task per job.** Each job of the batch (:class:`balance_harness.batches.jobs.Job`) is one Ray task
  running :func:`balance_harness.batches.jobs.run_job` (the same function the local pool runs), with
  ``num_cpus=1`` and ``max_retries`` (default 3): a worker process killed mid-trial (crash, OOM killer, node
  lost) is retried by Ray. A job whose retries are exhausted gets no row; the others go on, and at the end a
  :class:`~balance_harness.batches.batch.BatchError` names the lost trials, which the next run of the same
  command (the resume) runs again.
- **Rows are written by the driver**, in completion order (``ray.wait``), by the caller
  (:func:`balance_harness.batches.batch.run_batch`) exactly as for the local pool: same ``results.jsonl``,
  same resume. At most ``2 × workers`` tasks are in flight.
- **Logs.** ``gather`` (default): the task writes the MCAP log to a worker-local temporary directory and
  returns its bytes; the driver writes them (atomically: temporary file + rename) to
  ``DIR/<cell_label>/<controller>-<trial>.mcap`` before appending the row. Works on any cluster.
  ``shared``: the batch directory is on a filesystem every node mounts at the same path; the task writes
  the log there itself (absolute path), nothing travels through Ray.
- **Same rows as the local pool.** The task runs the same :class:`~balance_harness.trial.spec.TrialSpec`; the
  row's ``log_path`` is the driver's path, as the local pool writes it. Ray reuses its worker processes
  across tasks, so per-process caches (``balance_harness.models.nominal.nominal``) are built once per worker.
- **A local instance ends with its driver** (:mod:`balance_harness.batches.ray_reaper`): it is started
  with ``address="local"`` (never an instance found through ``$RAY_ADDRESS``), in a temporary folder of its
  own (Ray's ``session_*`` and the workers' temporary log folders), watched by a small process that, when
  the driver ends in any way (``kill -9`` included), kills what is left of the instance and removes the
  folder. The folders of dead drivers are removed at the next start. docs/ray.md says what stays and for
  how long.
- ``ray`` is imported only when this executor runs: the base install works without it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from balance_harness.batches import ray_reaper
from balance_harness.batches.jobs import (
    BatchError,
    InflightWindow,
    Job,
    TrialFn,
    _base_row,
    _finish_row,
    run_job,
)
from balance_harness.errors import UsageError

#: the message of a missing ``ray`` package
RAY_MISSING = "the Ray executor needs `pip install 'balance-harness[ray]'`"
#: where an MCAP log goes in a ``--ray-logs`` mode
LOG_MODES = ("gather", "shared")
#: Ray retries of a task whose worker process died
DEFAULT_MAX_RETRIES = 3
#: seconds to wait for a TCP connection to ``--address HOST:PORT`` before giving up
CONNECT_TIMEOUT_S = 5.0
#: the variable naming, in a worker's environment, where its temporary log folders go (a local instance:
#: inside the instance's folder); unset (a cluster), they go to the worker's ``tempfile.gettempdir()``
LOG_TMP_ENV = "BALANCE_HARNESS_RAY_LOG_TMPDIR"
#: a worker's temporary log folder is named ``balance-harness-log-<worker pid>-XXXXXXXX``
LOG_TMP_PREFIX = "balance-harness-log-"
#: seconds the driver waits for the watchdog to clean up after a batch
WATCHDOG_WAIT_S = 10.0

_stale_logs_removed = False  # this worker process has removed the log folders of dead workers


def import_ray() -> Any:
    """Import ``ray``.

    Raises:
        UsageError: ``ray`` is not installed (:data:`RAY_MISSING`).
    """
    try:
        import ray
    except ImportError as exc:
        raise UsageError(RAY_MISSING) from exc
    return ray


def check_address(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """Fail fast on a ``HOST:PORT`` address nothing listens on (``ray.init`` would retry for minutes).

    Other forms (``auto``, ``ray://...``, ``local``) are left to ``ray.init``.

    Raises:
        UsageError: no TCP connection to ``HOST:PORT`` within ``timeout`` seconds.
    """
    host, sep, port = address.rpartition(":")
    if not sep or not host or "/" in address or not port.isdigit():
        return
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as exc:
        raise UsageError(
            f"--address {address}: cannot reach a Ray cluster there ({exc}); start one with "
            "`ray start --head --port=PORT` (docs/ray.md)"
        ) from exc


def ray_task(trial_fn: TrialFn, job: Job, gather: bool) -> tuple[dict[str, Any], bytes | None]:
    """Body of one Ray task: run the job; with ``gather``, write its log locally and return the bytes.

    Args:
        trial_fn: the trial function.
        job: the job; in ``shared`` mode its log path is absolute (the same on every node).
        gather: write the log to a worker-local temporary directory and return its content.

    Returns:
        (the job's row, the log's bytes or None: no log, or not gathered).
    """
    path = job.spec.log_path
    if not gather or path is None:
        return run_job(trial_fn, job), None
    tmp = _log_tmpdir()
    try:
        local = Path(tmp) / path.name
        row = run_job(trial_fn, dataclasses.replace(job, spec=dataclasses.replace(job.spec, log_path=local)))
        data = local.read_bytes() if local.exists() else None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return row, data


def _log_tmpdir() -> str:
    """A new temporary folder for one task's log, in ``$BALANCE_HARNESS_RAY_LOG_TMPDIR`` if set.

    Without it (a cluster's worker), the first call of each worker process first removes the folders
    left in ``tempfile.gettempdir()`` by workers of this node that died mid-trial (their pid is gone).
    """
    global _stale_logs_removed
    parent = os.environ.get(LOG_TMP_ENV) or None
    if parent is not None:
        os.makedirs(parent, exist_ok=True)
    elif not _stale_logs_removed:
        _stale_logs_removed = True
        remove_dead_workers_log_dirs(Path(tempfile.gettempdir()))
    return tempfile.mkdtemp(prefix=f"{LOG_TMP_PREFIX}{os.getpid()}-", dir=parent)


def remove_dead_workers_log_dirs(parent: Path) -> list[Path]:
    """Remove this user's ``balance-harness-log-<pid>-*`` folders in ``parent`` whose process is gone.

    Returns:
        The folders removed.
    """
    pattern = re.compile(re.escape(LOG_TMP_PREFIX) + r"(\d+)-")
    uid = os.getuid() if hasattr(os, "getuid") else None
    removed = []
    try:
        entries = list(parent.iterdir())
    except OSError:
        return []
    for d in entries:
        m = pattern.match(d.name)
        if m is None or int(m[1]) == os.getpid() or ray_reaper.start_time(int(m[1])) is not None:
            continue
        try:
            st = d.lstat()
        except OSError:
            continue
        if d.is_dir() and not d.is_symlink() and (uid is None or st.st_uid == uid):
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
    return removed


def _start_watchdog(root: Path) -> tuple[subprocess.Popen[bytes], int] | None:
    """Start the watchdog of ``root`` (:func:`balance_harness.batches.ray_reaper.watch`).

    Returns:
        (the process, the pipe's write end: closing it, or this process ending, sets the watchdog off);
        None if it cannot be started (the instance is still removed at the end of a batch that returns or
        raises, not after a ``kill -9``).
    """
    read_end, write_end = os.pipe()  # not inheritable: no Ray process holds it open
    try:
        proc = subprocess.Popen(
            [sys.executable, "-I", "-S", ray_reaper.__file__, "watch", str(root)],
            stdin=read_end,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # no Ctrl-C, closed terminal or process-group kill of the driver's
        )
    except OSError:
        os.close(write_end)
        return None
    finally:
        os.close(read_end)
    with open(root / ray_reaper.OWNER_FILE, "a") as fh:
        fh.write(ray_reaper.owner_line(proc.pid))
    return proc, write_end


def _stop_watchdog(watchdog: tuple[subprocess.Popen[bytes], int] | None) -> None:
    if watchdog is None:
        return
    proc, write_end = watchdog
    os.close(write_end)
    try:
        proc.wait(timeout=WATCHDOG_WAIT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@contextlib.contextmanager
def local_instance_folder() -> Iterator[Path]:
    """The folder of a local Ray instance, watched; removed (with what is left of the instance) at the end.

    First removes the folders of local instances whose driver and watchdog are gone
    (:func:`balance_harness.batches.ray_reaper.remove_stale`).
    """
    ray_reaper.remove_stale()
    base = ray_reaper.base_dir()
    base.mkdir(parents=True, exist_ok=True)
    root = Path(tempfile.mkdtemp(prefix=ray_reaper.ROOT_PREFIX, dir=base))
    try:
        (root / ray_reaper.OWNER_FILE).write_text(ray_reaper.owner_line(os.getpid()))
        watchdog = _start_watchdog(root)
    except BaseException:
        shutil.rmtree(root, ignore_errors=True)
        raise
    try:
        yield root
    finally:
        _stop_watchdog(watchdog)
        ray_reaper.remove(root)  # already done by the watchdog, unless it could not run


@contextlib.contextmanager
def _session_env(root: Path) -> Iterator[None]:
    """``$BALANCE_HARNESS_RAY_SESSION=root`` while the instance's processes are started (they inherit it)."""
    old = os.environ.get(ray_reaper.SESSION_ENV)
    os.environ[ray_reaper.SESSION_ENV] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(ray_reaper.SESSION_ENV, None)
        else:
            os.environ[ray_reaper.SESSION_ENV] = old


def _write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _describe(job: Job) -> str:
    return f"{job.cell_label} trial {job.spec.trial} {job.spec.controller}"


@dataclass(frozen=True)
class RayExecutor:
    """An :class:`balance_harness.batches.jobs.Executor` running each job as a Ray task.

    Attributes:
        address: Ray cluster address (``ray.init(address=...)``); None: start a local Ray instance with
            ``num_cpus=workers`` in a folder of its own (:func:`local_instance_folder`), shut down and
            removed at the end. If Ray is already initialized in this process it is used as it is (and
            left running).
        logs: ``"gather"`` (workers return the MCAP bytes, the driver writes them) or ``"shared"``
            (workers write into the batch directory, which every node mounts at the same path).
        max_retries: Ray retries of a task whose worker died.
        cluster_workers: with ``address``, run as many tasks at once as the cluster has CPUs instead of
            ``workers`` (the CLI sets it when ``--workers`` is not given).
    """

    address: str | None = None
    logs: str = "gather"
    max_retries: int = DEFAULT_MAX_RETRIES
    cluster_workers: bool = False

    def __post_init__(self) -> None:
        """Check the options.

        Raises:
            UsageError: an unknown ``logs`` mode, a negative ``max_retries``, ``ray`` not installed, or
                nothing listening at a ``HOST:PORT`` address.
        """
        if self.logs not in LOG_MODES:
            raise UsageError(f"--ray-logs {self.logs!r}: allowed: {', '.join(LOG_MODES)}")
        if self.max_retries < 0:
            raise UsageError(f"max_retries = {self.max_retries} is not allowed: must be >= 0")
        import_ray()  # fail early, before the batch directory is touched
        if self.address is not None:
            check_address(self.address)

    @contextlib.contextmanager
    def _ray(self, ray: Any, workers: int) -> Iterator[None]:
        """Ray initialized for the batch (and shut down after it, if this call started it)."""
        if ray.is_initialized():
            yield
            return
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage reports sent anywhere
        from balance_harness.trial.spec import SINGLE_THREAD_ENV

        env_vars = dict(SINGLE_THREAD_ENV)  # one thread per library in every worker
        if self.address is not None:
            try:
                ray.init(address=self.address, logging_level="WARNING", runtime_env={"env_vars": env_vars})
            except ConnectionError as exc:
                msg = f"--address {self.address}: cannot connect to a Ray cluster ({exc})"
                raise UsageError(msg) from exc
            try:
                yield
            finally:
                ray.shutdown()
            return
        with local_instance_folder() as root:
            env_vars[LOG_TMP_ENV] = str(root / "logs")
            with _session_env(root):
                ray.init(
                    address="local",  # a new instance, even with $RAY_ADDRESS set or another one running
                    num_cpus=workers,
                    include_dashboard=False,
                    logging_level="WARNING",
                    _node_ip_address="127.0.0.1",  # a private instance: loopback only
                    _temp_dir=str(root),
                    runtime_env={"env_vars": env_vars},
                )
            try:
                yield
            finally:
                ray.shutdown()

    def __call__(self, jobs: Sequence[Job], trial_fn: TrialFn, workers: int) -> Iterator[dict[str, Any]]:
        """Run ``jobs`` as Ray tasks, yielding each row as its task finishes.

        Raises:
            UsageError: ``ray`` is not installed, or the cluster cannot be reached.
            BatchError: at the end, if some jobs exhausted their retries (they have no row).
        """
        ray = import_ray()
        return self._batch(ray, jobs, trial_fn, workers)

    def _batch(
        self, ray: Any, jobs: Sequence[Job], trial_fn: TrialFn, workers: int
    ) -> Iterator[dict[str, Any]]:
        if not jobs:
            return
        with self._ray(ray, workers):
            yield from self._run(ray, jobs, trial_fn, workers)

    def _run(
        self, ray: Any, jobs: Sequence[Job], trial_fn: TrialFn, workers: int
    ) -> Iterator[dict[str, Any]]:
        if self.cluster_workers:
            workers = max(1, min(len(jobs), int(ray.cluster_resources().get("CPU", workers))))
        gather = self.logs == "gather"
        task = ray.remote(num_cpus=1, max_retries=self.max_retries, retry_exceptions=False)(ray_task)
        fn_ref = ray.put(trial_fn)
        lost: list[tuple[Job, BaseException]] = []

        def submit(job: Job) -> Any:
            sent = job
            if not gather and job.spec.log_path is not None:  # the same path on every node
                sent = dataclasses.replace(
                    job, spec=dataclasses.replace(job.spec, log_path=job.spec.log_path.absolute())
                )
            return task.remote(fn_ref, sent, gather)

        def one_done(refs: list[Any]) -> list[Any]:
            return list(ray.wait(refs, num_returns=1)[0])

        window = InflightWindow(jobs, submit, 2 * workers)
        clean = False
        try:
            for ref, job in window.completed(one_done):
                try:
                    row, data = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:  # the task's code raised (not the trial)
                    row, data = _finish_row(job, _base_row(job), "error", str(exc)), None
                except ray.exceptions.RayError as exc:  # worker or node died, retries exhausted
                    lost.append((job, exc))
                    continue
                if job.spec.log_path is not None:
                    if data is not None:
                        _write_atomic(job.spec.log_path, data)
                    row["log_path"] = str(job.spec.log_path)
                yield row
            clean = True
        finally:
            if not clean:
                for ref in window.inflight:
                    with contextlib.suppress(Exception):
                        ray.cancel(ref, force=True)
        if lost:
            names = "; ".join(f"{_describe(j)} ({type(e).__name__})" for j, e in lost)
            raise BatchError(
                f"{len(lost)} trial(s) lost after {self.max_retries} Ray retries: {names}. "
                "The rows written so far are kept: re-run the same command to resume."
            )


def ray_executor(jobs: Sequence[Job], trial_fn: TrialFn, workers: int) -> Iterator[dict[str, Any]]:
    """:class:`RayExecutor` with its defaults (local Ray instance, logs gathered on the driver).

    Raises:
        UsageError: ``ray`` is not installed.
    """
    return RayExecutor()(jobs, trial_fn, workers)
