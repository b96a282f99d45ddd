"""What runs a batch's trials, shared by the executors: jobs, the row of a job, the in-flight window.

:mod:`balance_harness.batches.batch` (the local pool) and :mod:`balance_harness.batches.ray_executor` (Ray)
both build on this module; it imports neither of them.
"""

from __future__ import annotations

import contextlib
import errno
import os
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from balance_harness.errors import OutputError, describe_os_error
from balance_harness.trial.schema import row_problems
from balance_harness.trial.spec import RESULT_FIELDS, TrialSpec

#: a function running one trial (``balance_harness.trial.loop.run_trial`` or a test fake)
TrialFn = Callable[[TrialSpec], Mapping[str, Any]]


class BatchError(RuntimeError):
    """The batch could not go on (e.g. a worker process died); the rows written so far are kept."""


#: the key of a row that is not a result: its trial stopped because a write was refused (its log could not
#: be written, or the disk was full), ``{"path": ..., "reason": ...}``; the batch stops without recording
#: it and re-runs the trial when resumed (:func:`write_fault`)
WRITE_FAULT = "_write_fault"
#: errno values that make any ``OSError`` of a trial a write fault: the disk, not the trial, is at fault
_DISK_FULL = frozenset({errno.ENOSPC, errno.EDQUOT})


@dataclass(frozen=True)
class Job:
    """One trial of a batch: the spec plus what the batch knows about it beforehand.

    Attributes:
        spec: the trial.
        cell_label: label of its cell.
        errors_hash: ``InertialErrors.digest()`` of the true robot's errors sampled from the spec's seed.
    """

    spec: TrialSpec
    cell_label: str
    errors_hash: str

    @property
    def key(self) -> tuple[int, int, str]:
        """``(cell, trial, controller)``."""
        return self.spec.cell, self.spec.trial, self.spec.controller


# ---------------------------------------------------------------------------------------------------------
# running one job (in a worker)


def _jsonable(v: Any) -> Any:
    """Numpy scalars and arrays, paths and tuples to JSON types (recursively)."""
    if v is None or isinstance(v, bool | int | float | str):
        return v
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, os.PathLike):
        return os.fspath(v)
    if hasattr(v, "tolist"):  # numpy scalar or array
        return _jsonable(v.tolist())
    return repr(v)


def _base_row(job: Job) -> dict[str, Any]:
    s = job.spec
    row: dict[str, Any] = dict.fromkeys(RESULT_FIELDS)
    row.update(
        controller=s.controller,
        seed=s.seed,
        mass_error_pct=s.mass_error_pct,
        com_error_mm=s.com_error_mm,
        errors_hash=job.errors_hash,
    )
    return row


def _identity(job: Job) -> dict[str, Any]:
    """The spec's controller, seed and bounds (an error row keeps them, whatever the trial returned)."""
    s = job.spec
    return {
        "controller": s.controller,
        "seed": s.seed,
        "mass_error_pct": s.mass_error_pct,
        "com_error_mm": s.com_error_mm,
    }


def _finish_row(job: Job, row: dict[str, Any], status: str, error: str | None) -> dict[str, Any]:
    s = job.spec
    row.update(
        cell=s.cell,
        trial=s.trial,
        cell_label=job.cell_label,
        errors_hash=job.errors_hash,
        log_path=None if s.log_path is None else str(s.log_path),
        status=status,
        error=error,
    )
    return row


def _identity_problems(job: Job, res: Mapping[str, Any]) -> list[str]:
    """Fields of a trial's row that contradict its spec (a broken pairing must not go unnoticed)."""
    s = job.spec
    expect = {
        "controller": s.controller,
        "seed": s.seed,
        "mass_error_pct": s.mass_error_pct,
        "com_error_mm": s.com_error_mm,
        "cell": s.cell,
        "trial": s.trial,
        "errors_hash": job.errors_hash,
    }
    return [
        f"{k} = {res[k]!r} but the batch expected {v!r}"
        for k, v in expect.items()
        if res.get(k) is not None and res[k] != v
    ]


def write_fault(exc: BaseException) -> dict[str, str] | None:
    """``{"path", "reason"}`` of a refused write behind a trial's exception; None: the trial's own error.

    A refused write is an :class:`~balance_harness.errors.OutputError` (a log the file system would not
    take: :class:`~balance_harness.logs.metadata.LogWriteError`) or an ``OSError`` of a full disk (ENOSPC,
    EDQUOT), the exception itself or one it was raised from or while handling.
    """
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OutputError):
            return {"path": str(e.path), "reason": e.reason}
        if isinstance(e, OSError) and e.errno in _DISK_FULL:
            path = os.fsdecode(e.filename) if e.filename is not None else "?"
            return {"path": path, "reason": describe_os_error(e)}
        e = e.__cause__ or e.__context__
    return None


def run_job(trial_fn: TrialFn, job: Job) -> dict[str, Any]:
    """Run one job and return its ``results.jsonl`` row; never raises for an error inside the trial.

    A trial stopped by a refused write (:func:`write_fault`: its log could not be written, a full disk)
    is no result: its row holds :data:`WRITE_FAULT`, which the batch does not record, and its partial log
    is removed. A trial that raises otherwise is a row with ``status`` "error" and the traceback in
    ``error``. A trial whose row lacks a :data:`~balance_harness.trial.spec.RESULT_FIELDS` field, or
    contradicts its spec (controller, seed, bounds, cell, trial, errors hash), or breaks the result schema
    (:func:`balance_harness.trial.schema.row_problems`), is also an "error" row, keeping the metrics it
    returned and the spec's identity.
    """
    t0 = time.perf_counter()
    try:
        res = trial_fn(job.spec)
        if not isinstance(res, Mapping):
            raise TypeError(f"the trial function returned {type(res).__name__}, expected a dict")
        res = _jsonable(res)
        missing = [f for f in RESULT_FIELDS if f not in res and f != "errors_hash"]
        if missing:
            raise ValueError(f"the trial function's row lacks field(s) {', '.join(missing)}")
    except Exception as exc:
        row = _base_row(job)
        row["wall_time_s"] = time.perf_counter() - t0
        row = _finish_row(job, row, "error", traceback.format_exc())
        fault = write_fault(exc)
        if fault is not None:
            row[WRITE_FAULT] = fault
            if job.spec.log_path is not None:  # the trial runs again; its log is rewritten then
                with contextlib.suppress(OSError):
                    os.unlink(job.spec.log_path)
        return row
    problems = _identity_problems(job, res)
    row = _base_row(job)
    row.update(res)
    if problems:
        row.update(_identity(job))
        return _finish_row(job, row, "error", "trial row contradicts its spec: " + "; ".join(problems))
    row = _finish_row(job, row, "ok", None)
    problems = row_problems(row)
    if problems:  # never write a row the journal's readers refuse
        row.update(_identity(job))
        return _finish_row(job, row, "error", "trial row fails the result schema: " + "; ".join(problems))
    return row


# ---------------------------------------------------------------------------------------------------------
# executors


class Executor(Protocol):
    """Maps jobs to their rows, yielding each row as soon as its trial finishes (any order).

    Raises:
        BatchError: the executor itself broke (rows already yielded are kept by the caller).
    """

    def __call__(self, jobs: Sequence[Job], trial_fn: TrialFn, workers: int) -> Iterator[dict[str, Any]]:
        """Run ``jobs`` with ``trial_fn`` on ``workers`` workers."""
        ...


class InflightWindow:
    """At most ``size`` jobs in flight, submitted in order, topped up as each one finishes.

    The bounded submit/wait loop shared by the executors: ``submit(job)`` returns a handle (a future, a Ray
    object reference); :meth:`completed` yields ``(handle, job)`` in completion order, submitting the next
    job after the caller has handled each finished one.

    Args:
        jobs: the jobs, in submission order.
        submit: starts one job and returns its handle.
        size: the most jobs in flight.
    """

    def __init__(self, jobs: Sequence[Job], submit: Callable[[Job], Any], size: int) -> None:
        self._todo = iter(jobs)
        self._submit = submit
        self._size = max(1, size)
        #: handle → job of the jobs in flight
        self.inflight: dict[Any, Job] = {}

    def _top_up(self) -> None:
        while len(self.inflight) < self._size:
            job = next(self._todo, None)
            if job is None:
                return
            self.inflight[self._submit(job)] = job

    def completed(self, wait: Callable[[list[Any]], Iterable[Any]]) -> Iterator[tuple[Any, Job]]:
        """Yield ``(handle, job)`` as jobs finish; ``wait(handles)`` blocks until some are done."""
        self._top_up()
        while self.inflight:
            for handle in wait(list(self.inflight)):
                job = self.inflight.pop(handle)
                yield handle, job
                self._top_up()
