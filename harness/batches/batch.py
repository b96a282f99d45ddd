"""Batches: every (cell, trial, controller) of a scenario on a process pool, resumable.

Trial ``k`` of grid cell ``c`` has the seed ``trial_seed(scenario.uncertainty.seed, c, k)`` and every
controller of the scenario runs that same seed, hence the same true robot (paired trials). Each
finished trial is appended at once as one JSON line to ``DIR/results.jsonl`` (flushed and fsynced), so a
batch killed at any point loses at most the trials in flight; re-running the same command skips every
``(cell, trial, controller)`` already recorded and runs the rest. See docs/batches.md.

Sub-commands (registered by :func:`register`): ``batch``, ``report`` (:mod:`balance_harness.analysis.report`)
and ``reproduce`` (the paper's Tests 1 and 2 with their Tables 2 and 3 beside ours).
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import importlib
import json
import multiprocessing
import os
import sys
import threading
import time
import traceback
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from balance_harness.analysis import report, results, tables
from balance_harness.analysis.paper_tables import TABLE_2, TABLE_3, PaperTable
from balance_harness.batches.jobs import (
    WRITE_FAULT,
    BatchError,
    Executor,
    InflightWindow,
    Job,
    TrialFn,
    _base_row,
    _finish_row,
    run_job,
)
from balance_harness.errors import OutputError, UsageError, check_out_dir, is_write_fault
from balance_harness.trial.scenario import (
    Scenario,
    ScenarioError,
    load,
    loads,
    read_text,
    select_controllers,
)
from balance_harness.trial.spec import (
    SINGLE_THREAD_ENV,
    TrialSpec,
    cell_label,
    trial_log_path,
    trial_seed,
)

__all__ = [
    "BatchError",
    "BatchResult",
    "Executor",
    "InflightWindow",
    "Job",
    "TrialFn",
    "cell_label",
    "parse_cells",
    "plan_jobs",
    "prepare_dir",
    "run_batch",
    "run_job",
    "serial_executor",
]

#: test-only: ``module:function`` of a fake trial function used instead of the real loop
FAKE_TRIAL_ENV = "BALANCE_HARNESS_FAKE_TRIAL"
RESULTS_FILE = results.RESULTS_FILE
SCENARIO_FILE = report.SCENARIO_FILE
LOCK_FILE = ".batch.lock"
#: the batch's numerical stack (:func:`numerics_versions`), stored beside its rows
VERSIONS_FILE = "versions.json"
#: distributions a trial's numbers depend on bit for bit (``constraints.txt`` pins them): MuJoCo 4.1.0 instead
#: of 4.0.1, for one, moves a fall from 2.688 s to 3.17 s
NUMERICS_PACKAGES = ("mujoco", "pin", "proxsuite", "daqp", "numba", "numpy", "example-robot-data")
#: fields a batch adds to the trial function's row
BATCH_FIELDS = ("cell", "trial", "cell_label", "errors_hash", "log_path", "status", "error")
#: scenario fields that do not change any trial's result (may differ on a resumed run)
_RESUMABLE_FIELDS = {("uncertainty", "trials")}
#: what follows the message of a write refused while trials run
STOPPED_NOTE = (
    "the batch stopped; the rows written so far are kept and nothing false was recorded: free space (or "
    "make the directory writable) and re-run the same command to resume"
)
#: what follows the message of a write refused before any trial ran
_SETUP_NOTE = "the batch directory must be writable; nothing was run"


# ---------------------------------------------------------------------------------------------------------
# planning


def parse_cells(text: str, scenario: Scenario) -> list[int]:
    """Cell indices from ``--cells``: comma-separated indices (``0,3``) or labels (``m10_c20``).

    Raises:
        UsageError: an unknown label or an index out of range (the message lists the cells).
    """
    labels = [cell_label(m, c) for m, c in scenario.cells]
    allowed = ", ".join(f"{i}={lab}" for i, lab in enumerate(labels))
    out: set[int] = set()
    for tok in (t.strip() for t in text.split(",")):
        if not tok:
            continue
        if tok.lstrip("-").isdigit():
            i = int(tok)
            if not 0 <= i < len(labels):
                raise UsageError(f"--cells {tok}: no such cell; allowed: {allowed}")
            out.add(i)
        elif tok in labels:
            out.add(labels.index(tok))
        else:
            raise UsageError(f"--cells {tok!r}: no such cell; allowed: {allowed}")
    if not out:
        raise UsageError(f"--cells {text!r}: no cell given; allowed: {allowed}")
    return sorted(out)


def plan_jobs(
    scenario: Scenario, out_dir: Path, cells: Sequence[int] | None = None, log: bool = True
) -> list[Job]:
    """Every job of a batch, ordered (cell, trial, controller): the two controllers of a trial are adjacent.

    Trial ``k`` of cell ``c`` has seed ``trial_seed(scenario.uncertainty.seed, c, k)`` for every
    controller; its log is ``out_dir/<cell_label>/<controller>-<k>.mcap`` (none if ``log`` is False), the
    controller's name without a colon (:func:`balance_harness.trial.spec.log_file_name`).

    Raises:
        UsageError: a cell index out of range, or two cells with the same label.
    """
    from balance_harness.models.inertial import InertialErrors
    from balance_harness.models.nominal import nominal

    grid = scenario.cells
    labels = [cell_label(m, c) for m, c in grid]
    dup = sorted({lab for lab in labels if labels.count(lab) > 1})
    if dup:
        raise UsageError(
            f"the grid has duplicate cells {', '.join(dup)}: uncertainty.mass_error_pct = "
            f"{scenario.uncertainty.mass_error_pct} and uncertainty.com_error_mm = "
            f"{scenario.uncertainty.com_error_mm} must each list distinct values"
        )
    idx = list(range(len(grid))) if cells is None else list(cells)
    for i in idx:
        if not 0 <= i < len(grid):
            raise UsageError(f"cell {i} is out of range: the grid has cells 0..{len(grid) - 1}")
    from balance_harness.trial.loop import exact_com_links

    nom = nominal(scenario.robot)
    links, exact = nom.links, exact_com_links(scenario, nom)
    jobs = []
    for ci in idx:
        m, c = grid[ci]
        for k in range(scenario.uncertainty.trials):
            seed = trial_seed(scenario.uncertainty.seed, ci, k)
            digest = InertialErrors.sample(links, m, c, seed, exact).digest()
            for ctrl in scenario.controllers:
                log_path = trial_log_path(out_dir / labels[ci], ctrl, k) if log else None
                spec = TrialSpec(scenario, ctrl, m, c, seed, cell=ci, trial=k, log_path=log_path)
                jobs.append(Job(spec, labels[ci], digest))
    return jobs


# ---------------------------------------------------------------------------------------------------------
# executors


def serial_executor(jobs: Sequence[Job], trial_fn: TrialFn, workers: int = 1) -> Iterator[dict[str, Any]]:
    """Run the jobs one by one in this process (debugging, tests)."""
    for job in jobs:
        yield run_job(trial_fn, job)


def _watch_parent(parent_pid: int) -> None:
    """Exit the worker if the batch process died (e.g. SIGKILL), instead of lingering as an orphan."""
    while True:
        time.sleep(1.0)
        if os.getppid() != parent_pid:
            os._exit(3)


def _worker_init(parent_pid: int, warm_robot: str | None) -> None:
    """Worker start-up: the orphan watchdog, and the nominal model built once per worker process."""
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True).start()
    if warm_robot is not None:
        from balance_harness.models.nominal import nominal

        nominal(warm_robot)  # functools.cache: every trial of this worker reuses it


def local_executor(jobs: Sequence[Job], trial_fn: TrialFn, workers: int) -> Iterator[dict[str, Any]]:
    """Run the jobs on a local ``ProcessPoolExecutor`` ('spawn' context), at most ``2 × workers`` queued.

    Worker processes live for the whole batch, so per-process caches (the nominal model, built by the
    initializer) are built once per worker. Jobs are submitted in order, so the controllers of a trial
    run close together.

    Raises:
        BatchError: a worker process died (crash, out of memory); the trials in flight are named.
    """
    if not jobs:
        return
    from balance_harness.trial.loop import run_trial

    warm = jobs[0].spec.scenario.robot if trial_fn is run_trial else None
    # the spawned workers inherit this environment (this process runs no trial)
    for k, val in SINGLE_THREAD_ENV.items():
        os.environ.setdefault(k, val)
    pool = cf.ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_worker_init,
        initargs=(os.getpid(), warm),
    )
    window = InflightWindow(jobs, lambda job: pool.submit(run_job, trial_fn, job), 2 * workers)

    def first_completed(futures: list[Any]) -> Iterable[Any]:
        return cf.wait(futures, return_when=cf.FIRST_COMPLETED)[0]

    clean = False
    try:
        for fut, job in window.completed(first_completed):
            try:
                row = fut.result()
            except cf.process.BrokenProcessPool as exc:
                names = ", ".join(
                    f"{j.cell_label} trial {j.spec.trial} {j.spec.controller}"
                    for j in [job, *window.inflight.values()]
                )
                raise BatchError(
                    f"a worker process died ({exc}); trials not recorded: {names}. "
                    "The rows written so far are kept: re-run the same command to resume."
                ) from exc
            except Exception:  # e.g. the result could not be sent back
                row = _finish_row(job, _base_row(job), "error", traceback.format_exc())
            yield row
        clean = True
    finally:
        pool.shutdown(wait=clean, cancel_futures=not clean)


def _ray_executor(jobs: Sequence[Job], trial_fn: TrialFn, workers: int) -> Iterator[dict[str, Any]]:
    """The Ray executor with its defaults (``ray`` is imported here only)."""
    from balance_harness.batches.ray_executor import ray_executor

    return ray_executor(jobs, trial_fn, workers)


#: executors by ``--executor`` name
EXECUTORS: dict[str, Executor] = {"local": local_executor, "ray": _ray_executor}


# ---------------------------------------------------------------------------------------------------------
# the batch directory


def _flatten(d: Mapping[str, Any], prefix: tuple[str, ...] = ()) -> dict[tuple[str, ...], Any]:
    out: dict[tuple[str, ...], Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out.update(_flatten(v, (*prefix, k)))
        else:
            out[(*prefix, k)] = v
    return out


def scenario_differences(stored: Scenario, current: Scenario) -> list[str]:
    """Fields that differ between two scenarios, except those changing no trial (``uncertainty.trials``)."""
    a, b = _flatten(stored.to_dict()), _flatten(current.to_dict())
    return [
        f"{'.'.join(k)}: stored {a.get(k)!r}, now {b.get(k)!r}"
        for k in sorted(set(a) | set(b))
        if k not in _RESUMABLE_FIELDS and a.get(k) != b.get(k)
    ]


def controllers_difference(out_dir: Path, stored: Scenario, current: Scenario) -> str | None:
    """The message refusing to resume a batch with other controllers (None: the same set, any order).

    Short, whatever the controllers' tables hold: which controllers differ and how to proceed.
    """
    if set(stored.controllers) == set(current.controllers):
        return None
    added = [c for c in current.controllers if c not in stored.controllers]
    left = [c for c in stored.controllers if c not in current.controllers]
    what = "; ".join(
        part
        for part in (
            f"not in it: {', '.join(added)}" if added else "",
            f"left out: {', '.join(left)}" if left else "",
        )
        if part
    )
    same = " ".join(f"--controller {c}" for c in stored.controllers)
    return (
        f"'{out_dir}' holds a batch of the controllers {', '.join(stored.controllers)}; this run asks for "
        f"{', '.join(current.controllers)} ({what}). To resume it, give the same list ({same}); to run "
        "these controllers, use another --out directory (`balance-harness compare --paired` pairs the two "
        "batches' trials)"
    )


def _listed(diffs: Sequence[str], most: int = 5) -> str:
    """The first ``most`` differences, joined, and how many more there are."""
    more = f"; and {len(diffs) - most} more" if len(diffs) > most else ""
    return "; ".join(diffs[:most]) + more


def _write_text_atomic(path: Path, text: str) -> None:
    """Write ``path`` by a temporary file and a rename.

    Raises:
        OutputError: the file system refused it (the temporary file is removed).
    """
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise OutputError(path, exc, _SETUP_NOTE) from exc


def numerics_versions() -> dict[str, str]:
    """Versions of :data:`NUMERICS_PACKAGES` and the proxsuite build in use (SSE unless overridden)."""
    from balance_harness.controllers.qp_backend import build_name
    from balance_harness.logs.metadata import distribution_version

    out = {name: distribution_version(name) for name in NUMERICS_PACKAGES}
    out["proxsuite build"] = build_name()
    return out


def _check_versions(out_dir: Path) -> None:
    """Store the numerical stack of a new batch; refuse to resume one computed with another.

    A directory with rows but no ``versions.json`` (a batch older than the check) is resumed unchecked.

    Raises:
        UsageError: the stored versions differ from this environment's (each difference is named).
    """
    vp = out_dir / VERSIONS_FILE
    now = numerics_versions()
    if not vp.exists():
        rp = out_dir / RESULTS_FILE
        if not rp.exists() or rp.stat().st_size == 0:
            _write_text_atomic(vp, json.dumps(now, indent=1) + "\n")
        return
    try:
        stored = json.loads(vp.read_text())
    except ValueError as exc:
        raise UsageError(f"'{vp}' is not valid JSON ({exc}); use another --out directory") from exc
    diffs = [
        f"{k}: stored {stored.get(k)!r}, now {now.get(k)!r}"
        for k in sorted(set(stored) | set(now))
        if stored.get(k) != now.get(k)
    ]
    if diffs:
        raise UsageError(
            f"'{out_dir}' holds rows computed with another numerical stack ({'; '.join(diffs)}); new rows "
            "would not be comparable with them. Install the stored versions (constraints.txt pins them: "
            "`pip install -c constraints.txt -e .`) or use another --out directory"
        )


def prepare_dir(out_dir: Path, scenario: Scenario) -> results.ResultsFile:
    """Create the batch directory, check its rows, store the resolved scenario and the numerical stack.

    Every check comes before ``scenario.toml`` is written, so that a refused run leaves the directory as
    it was. The rows already there are validated against the stored scenario
    (:func:`balance_harness.analysis.results.read_results`).

    Returns:
        The rows already there.

    Raises:
        UsageError: ``out_dir`` holds results of another scenario (the differing fields are named), or
            fewer trials per cell than it stores (both counts are named), or results without a stored
            scenario, or results of another numerical stack (:func:`_check_versions`), or a complete line
            of ``results.jsonl`` that is not a valid row (the line and the field are named).
        OutputError: the directory, ``scenario.toml`` or ``versions.json`` cannot be written.
    """
    _mkdir(out_dir)
    sp = out_dir / SCENARIO_FILE
    stored: Scenario | None = None
    if sp.exists():
        try:
            stored = loads(read_text(sp))
        except ScenarioError as exc:
            raise UsageError(f"'{sp}' is not a valid scenario ({exc}); use another --out directory") from exc
        other = controllers_difference(out_dir, stored, scenario)
        if other is not None:
            raise UsageError(other)
        diffs = scenario_differences(stored, scenario)
        if diffs:
            raise UsageError(
                f"'{out_dir}' holds a batch of a different scenario; differing fields: {_listed(diffs)}. "
                "Use another --out directory (or remove this one) to run this scenario"
            )
        have, want = stored.uncertainty.trials, scenario.uncertainty.trials
        if want < have:
            raise UsageError(
                f"--trials {want} (uncertainty.trials) is below the {have} trials per cell of the batch in "
                f"'{out_dir}' ({SCENARIO_FILE}): a batch directory can grow, not shrink; use --trials {have} "
                "or more, or another --out directory"
            )
    elif (out_dir / RESULTS_FILE).exists():
        raise UsageError(
            f"'{out_dir}' has {RESULTS_FILE} but no {SCENARIO_FILE}: its scenario is unknown, so it cannot "
            "be resumed; use another --out directory"
        )
    _check_versions(out_dir)
    context = results.RowContext.of(stored if stored is not None else scenario)
    try:
        existing = results.read_results(out_dir / RESULTS_FILE, context)
    except results.ResultsError as exc:
        raise UsageError(str(exc)) from exc
    _write_text_atomic(sp, scenario.to_toml())
    return existing


def _mkdir(path: Path, note: str = _SETUP_NOTE) -> None:
    """``mkdir -p``.

    Raises:
        OutputError: the file system refused it.
    """
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:  # a file: left to the path checks (their message)
        raise
    except OSError as exc:
        raise OutputError.of(exc, note=note) from exc


@contextlib.contextmanager
def _dir_lock(out_dir: Path) -> Iterator[None]:
    """Exclusive lock of a batch directory (two batches appending to one results.jsonl would clash).

    Raises:
        UsageError: another batch holds it.
        OutputError: the lock file cannot be created (a read-only directory).
    """
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    try:
        lock = open(out_dir / LOCK_FILE, "w")  # noqa: SIM115 (closed below)
    except OSError as exc:
        raise OutputError(out_dir / LOCK_FILE, exc, _SETUP_NOTE) from exc
    with lock as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            raise UsageError(f"another batch is running in '{out_dir}' (lock {out_dir / LOCK_FILE})") from exc
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


class ResultsWriter:
    """Appends rows to ``results.jsonl``, one ``write`` + fsync per row; a refused write leaves no trace."""

    def __init__(self, path: Path, existing: results.ResultsFile | None = None) -> None:
        """Open for appending, after cutting a last line without its newline (an interrupted write).

        Args:
            path: the file.
            existing: its rows as read (:func:`prepare_dir`); None: read them here (the schema only, or
                the stored scenario beside the file).

        Raises:
            UsageError: a complete line is not a valid row.
            OutputError: the file cannot be opened for writing or cut (a read-only directory).
        """
        if existing is None:
            try:
                existing = results.read_results(path)
            except results.ResultsError as exc:
                raise UsageError(str(exc)) from exc
        self.path = path
        self.existing = existing
        try:
            self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        except OSError as exc:
            raise OutputError(path, exc, _SETUP_NOTE) from exc
        try:
            if os.fstat(self._fd).st_size > existing.keep_bytes:
                os.ftruncate(self._fd, existing.keep_bytes)
            os.fsync(self._fd)
        except OSError as exc:
            os.close(self._fd)
            raise OutputError(path, exc, _SETUP_NOTE) from exc

    def append(self, row: Mapping[str, Any]) -> None:
        """Write one row as one JSON line and fsync it.

        Raises:
            OutputError: the file system refused the write or the fsync (a full disk): the file is cut
                back to its previous end, so that it holds no part of the row (should that cut fail
                too, what is left is a last line without its newline, which a resumed batch cuts off).
        """
        data = (json.dumps(row) + "\n").encode()
        view = memoryview(data)
        end = None
        try:
            end = os.fstat(self._fd).st_size
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
            os.fsync(self._fd)
        except OSError as exc:
            if end is not None:
                with contextlib.suppress(OSError):
                    os.ftruncate(self._fd, end)
                    os.fsync(self._fd)
            raise OutputError(self.path, exc, STOPPED_NOTE) from exc

    def close(self) -> None:
        """Close the file."""
        with contextlib.suppress(OSError):  # every row was fsynced
            os.close(self._fd)


# ---------------------------------------------------------------------------------------------------------
# the batch


@dataclass
class BatchResult:
    """Outcome of :func:`run_batch`.

    Attributes:
        out_dir: the batch directory.
        total: jobs of the selection.
        skipped: of those, already in ``results.jsonl`` before this run.
        ran: run by this call.
        errors: rows of the selection with status "error" (old and new).
        falls: per controller, falls among the selection's "ok" rows.
        dropped_line: the line number of a last line without its newline (an interrupted write), cut and
            its trial re-run; None: none.
    """

    out_dir: Path
    total: int = 0
    skipped: int = 0
    ran: int = 0
    errors: int = 0
    falls: dict[str, int] = field(default_factory=dict)
    dropped_line: int | None = None

    @property
    def dropped_tail(self) -> bool:
        """A last line without its newline was cut."""
        return self.dropped_line is not None


def run_batch(
    scenario: Scenario,
    out_dir: str | Path,
    *,
    cells: Sequence[int] | None = None,
    workers: int | None = None,
    log: bool = True,
    trial_fn: TrialFn | None = None,
    executor: str | Executor = "local",
    progress: bool = True,
) -> BatchResult:
    """Run (or resume) a batch: ``scenario.uncertainty.trials`` trials per selected cell, every controller.

    Args:
        scenario: the resolved scenario.
        out_dir: batch directory (``results.jsonl``, ``scenario.toml``, logs).
        cells: cell indices to run (None: the whole grid).
        workers: parallel workers (None: ``os.cpu_count()``); capped at the number of pending jobs.
        log: write each trial's MCAP log to ``out_dir/<cell_label>/<controller>-<trial>.mcap``.
        trial_fn: the trial function (None: :func:`balance_harness.trial.loop.run_trial`); must be picklable
            (a module-level function) for a process pool.
        executor: a name in :data:`EXECUTORS` or an :class:`Executor`.
        progress: show a tqdm progress bar on stderr.

    Raises:
        UsageError: bad workers, cells or executor; a directory of another scenario, or locked.
        BatchError: the executor broke (the rows written so far are kept).
        OutputError: a write was refused (a read-only directory, a full disk): the journal, a log, the
            directory. The batch stops at once; the rows written so far are kept, nothing false is recorded
            (the trial whose log could not be written has no row: it runs again when resumed).
    """
    from balance_harness.trial.loop import run_trial

    out = Path(out_dir)
    fn: TrialFn = trial_fn if trial_fn is not None else run_trial
    if isinstance(executor, str):
        if executor not in EXECUTORS:
            raise UsageError(f"--executor {executor!r}: allowed: {', '.join(EXECUTORS)}")
        execute = EXECUTORS[executor]
    else:
        execute = executor
    n_workers = (os.cpu_count() or 1) if workers is None else workers
    if n_workers < 1:
        raise UsageError(f"--workers {n_workers} is not allowed: must be >= 1")
    jobs = plan_jobs(scenario, out, cells, log)
    if fn is run_trial and jobs:  # every controller is built once here, before any trial runs
        from balance_harness.controllers.base import ControllerError
        from balance_harness.trial.loop import check_controllers

        try:
            check_controllers(scenario)
        except ControllerError as exc:
            raise UsageError(str(exc)) from exc
    _mkdir(out)
    with _dir_lock(out):
        existing = prepare_dir(out, scenario)
        writer = ResultsWriter(out / RESULTS_FILE, existing)
        try:
            return _run(scenario, out, jobs, writer, fn, execute, n_workers, progress)
        finally:
            writer.close()


def _run(
    scenario: Scenario,
    out: Path,
    jobs: list[Job],
    writer: ResultsWriter,
    fn: TrialFn,
    execute: Executor,
    n_workers: int,
    progress: bool,
) -> BatchResult:
    from tqdm import tqdm

    keys = {j.key for j in jobs}
    done = {results.row_key(r): r for r in writer.existing.rows if results.row_key(r) in keys}
    pending = [j for j in jobs if j.key not in done]
    res = BatchResult(out, total=len(jobs), skipped=len(done), dropped_line=writer.existing.dropped_line)
    res.falls = dict.fromkeys(scenario.controllers, 0)
    n_ok = dict.fromkeys(scenario.controllers, 0)

    def count(row: Mapping[str, Any]) -> None:
        if row["status"] == "error":
            res.errors += 1
            return
        c = row["controller"]
        n_ok[c] = n_ok.get(c, 0) + 1
        res.falls[c] = res.falls.get(c, 0) + (row.get("fell") is True)

    for r in done.values():
        count(r)
    for lab in {j.cell_label for j in pending if j.spec.log_path is not None}:
        _mkdir(out / lab)
    bar = tqdm(
        total=len(jobs),
        initial=len(done),
        desc=scenario.name,
        unit="trial",
        file=sys.stderr,
        disable=not progress,
        mininterval=0.5,
        dynamic_ncols=True,
    )

    def postfix() -> None:
        falls = " ".join(f"{c}={res.falls[c]}/{n_ok[c]}" for c in res.falls)
        bar.set_postfix_str(f"falls {falls} errors={res.errors}", refresh=False)

    postfix()
    rows = execute(pending, fn, min(n_workers, max(1, len(pending))))
    try:
        for row in rows:
            fault = row.get(WRITE_FAULT)
            if fault is not None:  # its log could not be written: no result, it runs again on resume
                _remove_log(row)
                raise OutputError(fault["path"], fault["reason"], STOPPED_NOTE)
            writer.append(row)
            res.ran += 1
            count(row)
            postfix()
            bar.update(1)
    except OSError as exc:  # the executor's own write (e.g. a gathered Ray log)
        if not is_write_fault(exc):
            raise
        raise OutputError.of(exc, note=STOPPED_NOTE) from exc
    finally:
        close = getattr(rows, "close", None)
        if close is not None:  # stop the executor now (its pool, its trials in flight)
            close()
        bar.close()
    return res


def _remove_log(row: Mapping[str, Any]) -> None:
    """Remove the partial log of a trial that is not recorded (it is rewritten when the trial runs again)."""
    path = row.get("log_path")
    if isinstance(path, str) and path:
        with contextlib.suppress(OSError):
            os.unlink(path)


# ---------------------------------------------------------------------------------------------------------
# command line


def resolve_trial_fn() -> TrialFn:
    """The trial function: the test-only fake named by ``$BALANCE_HARNESS_FAKE_TRIAL``, else the real loop.

    Raises:
        UsageError: the fake cannot be imported, or the real loop (``balance_harness.trial.loop``) is not
            available.
    """
    spec = os.environ.get(FAKE_TRIAL_ENV)
    if spec:
        mod_name, _, fn_name = spec.partition(":")
        try:
            fn = getattr(importlib.import_module(mod_name), fn_name)
        except (ImportError, AttributeError) as exc:
            raise UsageError(
                f"{FAKE_TRIAL_ENV}={spec!r}: cannot load it ({exc}); expected module:function"
            ) from exc
        if not callable(fn):
            raise UsageError(f"{FAKE_TRIAL_ENV}={spec!r}: not a function")
        return fn  # type: ignore[no-any-return]
    try:
        importlib.import_module("balance_harness.trial.loop")
    except ImportError as exc:
        raise UsageError(
            f"the trial loop is not available (cannot import balance_harness.trial.loop: {exc})"
        ) from exc
    from balance_harness.trial.loop import run_trial

    return run_trial


def _load_scenario(path: str, sets: list[str], trials: int | None) -> Scenario:
    if trials is not None and trials < 1:
        raise UsageError(f"--trials {trials} is not allowed: must be >= 1 (trials per cell)")
    overrides = list(sets)
    if trials is not None:
        overrides.append(f"uncertainty.trials={trials}")
    return load(path, overrides)


def _print_done(res: BatchResult, scenario: Scenario) -> None:
    falls = ", ".join(f"{c} {n}" for c, n in res.falls.items())
    print(
        f"{scenario.name}: {res.total} trials ({res.skipped} already done, {res.ran} run, "
        f"{res.errors} errors); "
        f"falls: {falls}; results in {res.out_dir / RESULTS_FILE}"
    )
    if res.dropped_line is not None:
        print(
            f"note: {res.out_dir / RESULTS_FILE}:{res.dropped_line}: the last line had no newline (a write "
            "that was interrupted): removed, and its trial, if it held one, run again"
        )


def _batch_or_exit(scenario: Scenario, out: Path, **kw: Any) -> BatchResult | int:
    try:
        return run_batch(scenario, out, **kw)
    except BatchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(
            f"\ninterrupted: the finished trials are in {out / RESULTS_FILE}; "
            "re-run the same command to resume",
            file=sys.stderr,
        )
        return 130


def cmd_batch(args: argparse.Namespace) -> int:
    """``balance-harness batch SCENARIO.toml ...``."""
    trials = args.trials if args.trials is not None else (3 if args.demo else None)
    scenario = _load_scenario(args.scenario, select_controllers(args.controller, args.set or []), trials)
    cells = parse_cells(args.cells, scenario) if args.cells is not None else ([0] if args.demo else None)
    default_out = Path("logs") / (f"{scenario.name}-demo" if args.demo else scenario.name)
    out = check_out_dir(args.out if args.out is not None else str(default_out))
    fn = resolve_trial_fn()
    executor: str | Executor = args.executor
    if args.executor == "ray":
        from balance_harness.batches.ray_executor import RayExecutor

        executor = RayExecutor(
            address=args.address,
            logs=args.ray_logs or "gather",
            cluster_workers=args.address is not None and args.workers is None,
        )
    elif args.address is not None or args.ray_logs is not None:
        raise UsageError("--address and --ray-logs need --executor ray")
    res = _batch_or_exit(
        scenario,
        out,
        cells=cells,
        workers=args.workers,
        log=not args.no_log,
        trial_fn=fn,
        executor=executor,
    )
    if isinstance(res, int):
        return res
    _print_done(res, scenario)
    if args.demo:
        rep = report.write_report(out)
        print()
        print(tables.tables_markdown(rep.summaries))
        print(f"report: {out / 'summary.md'}")
    return 1 if res.errors else 0


#: the paper's tests: (scenario file stem, table)
REPRODUCE_TESTS: tuple[PaperTable, ...] = (TABLE_2, TABLE_3)


def reproduce_markdown(out: Path, parts: Sequence[tuple[PaperTable, Scenario, report.Report]]) -> str:
    """``DIR/summary.md`` of ``reproduce``: each test's tables with the paper's numbers beside ours."""
    md = [
        "# Reproduction of Giftsun, Del Prete, Lamiraux (ICINCO 2017), Tables 2 and 3\n",
        "Each value is ours, followed in parentheses by the paper's (HRP-2 in the authors' simulator; "
        "ours: the scenario's robot in MuJoCo).\n",
        "Numerical stack (each test's `versions.json`; the rows are reproduced bit for bit only with it): "
        + ", ".join(f"{k} {v}" for k, v in numerics_versions().items())
        + ".\n",
    ]
    for table, scenario, rep in parts:
        md.append(f"\n## {table.test}: {table.caption} — `{table.scenario}` vs paper Table {table.number}\n")
        md.append(f"{rep.n_rows} trial rows in `{rep.directory}`; scenario `{scenario.name}`.\n")
        md.append(tables.tables_markdown(rep.summaries, table))
        if rep.shift_markdown:
            md.append(rep.shift_markdown)
        md.append(
            f"\nPlots: `{table.scenario}/fall_rates.png`, `{table.scenario}/task_error.png`"
            + (f", `{table.scenario}/falls_vs_com_shift.png`" if rep.shift_bins else "")
            + ".\n"
        )
    md.append("\n" + tables.DEFINITIONS)
    return "\n".join(md)


def cmd_reproduce(args: argparse.Namespace) -> int:
    """``balance-harness reproduce``: Tests 1 and 2 over their full grids, compared with the paper."""
    from balance_harness.trial.scenario import shipped_scenarios

    shipped = shipped_scenarios()
    missing = [t.scenario for t in REPRODUCE_TESTS if t.scenario not in shipped]
    if missing:
        raise UsageError(
            f"reproduce needs the shipped scenario(s) {', '.join(missing)}, which this installation lacks "
            f"(it has: {', '.join(shipped) or 'none'})"
        )
    paths = [shipped[t.scenario] for t in REPRODUCE_TESTS]
    out = check_out_dir(args.out)
    scenarios = [_load_scenario(str(p), args.set or [], args.trials) for p in paths]
    fn = resolve_trial_fn()
    parts = []
    n_errors = 0
    for table, scenario in zip(REPRODUCE_TESTS, scenarios, strict=True):
        d = out / table.scenario
        res = _batch_or_exit(scenario, d, workers=args.workers, log=not args.no_log, trial_fn=fn)
        if isinstance(res, int):
            return res
        _print_done(res, scenario)
        n_errors += res.errors
        parts.append((table, scenario, report.write_report(d, table)))
    text = reproduce_markdown(out, parts)
    (out / "summary.md").write_text(text)
    print()
    print(text)
    print(f"wrote {out / 'summary.md'}")
    return 1 if n_errors else 0


def register(sub: argparse._SubParsersAction) -> None:
    """Register ``batch``, ``report`` and ``reproduce``."""
    p = sub.add_parser(
        "batch",
        help="run every (cell, trial, controller) of a scenario on a process pool (resumable)",
        description="Run a scenario's grid: trial k of cell c has the same seed (true robot) for every "
        "controller. Rows go to DIR/results.jsonl as trials finish; re-running resumes.",
    )
    p.add_argument("scenario", help="scenario TOML file, or the name of a shipped scenario (list scenarios)")
    p.add_argument("--trials", type=int, help="trials per cell (default: the scenario's uncertainty.trials)")
    p.add_argument("--cells", help="cells to run: indices (0,3) or labels (m10_c20), comma-separated")
    p.add_argument("--workers", type=int, help="parallel worker processes (default: os.cpu_count())")
    p.add_argument("--out", help="batch directory (default: logs/<scenario name>)")
    p.add_argument("--no-log", action="store_true", help="do not write per-trial MCAP logs")
    p.add_argument(
        "--controller",
        action="append",
        metavar="NAME",
        help="run this controller (repeatable: selects and orders them, as --set controllers=[...]): a "
        "built-in, an entry point or package.module:factory (balance-harness list controllers)",
    )
    p.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override a scenario field (repeatable)"
    )
    p.add_argument(
        "--executor",
        choices=sorted(EXECUTORS),
        default="local",
        help="where trials run: local process pool (default) or Ray tasks (docs/ray.md)",
    )
    p.add_argument(
        "--address",
        metavar="ADDR",
        help="with --executor ray: address of the Ray cluster to run on (default: start a local Ray "
        "instance of --workers CPUs)",
    )
    p.add_argument(
        "--ray-logs",
        choices=("gather", "shared"),
        help="with --executor ray: MCAP logs returned to this process and written here (gather, default) or "
        "written by the workers into --out, which every node mounts at the same path (shared)",
    )
    p.add_argument(
        "--demo",
        action="store_true",
        help="small batch: the first cell, 3 trials (unless --cells/--trials), out logs/<name>-demo; "
        "then print the report",
    )
    p.set_defaults(func=cmd_batch)

    report.register(sub)

    p = sub.add_parser(
        "reproduce",
        help="run the paper's Tests 1 and 2 (the shipped scenarios reach_far and reach_fast) and compare "
        "with its Tables 2 and 3",
    )
    p.add_argument("--trials", type=int, default=100, help="trials per cell (default: 100, as the paper)")
    p.add_argument("--out", default="logs/reproduce", help="output directory (default: logs/reproduce)")
    p.add_argument("--workers", type=int, help="parallel worker processes (default: os.cpu_count())")
    p.add_argument("--no-log", action="store_true", help="do not write per-trial MCAP logs")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a field of both scenarios")
    p.set_defaults(func=cmd_reproduce)
