"""Refused writes: a full disk (ENOSPC) or a read-only directory stops cleanly and loses nothing.

A batch whose journal or log write fails stops (exit 2, one line naming the path and the reason), records
nothing false (no error row for a trial whose only fault was its log, no part of a row), and once the fault
is gone a re-run ends with every row exactly once, no error row, the rows of an uninterrupted batch.

The faults are injected at the OS-write level (``os.write`` of the journal; the logs' file object writes
through ``os.write`` too) everywhere, and made real on a small tmpfs where this process may mount one
(root); a read-only output directory is injected (``EACCES``: as root, ``chmod`` does not stop a write)
and made real with a read-only tmpfs.
"""

from __future__ import annotations

import builtins
import contextlib
import errno
import io
import json
import os
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from balance_harness.batches import batch
from balance_harness.batches.batch import run_batch, serial_executor
from balance_harness.cli.main import main
from balance_harness.errors import OutputError
from balance_harness.logs import writer as writer_mod
from balance_harness.logs.reader import read_trial
from balance_harness.logs.writer import TrialRecorder
from balance_harness.trial.scenario import loads
from balance_harness.trial.spec import TIMING_FIELDS
from tests.fake_trial import SCENARIO_TOML, fake_trial, fake_trial_logged

pytestmark = pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc/self/fd (Linux)")

ENOSPC_TEXT = r"No space left on device \(ENOSPC\)"


def scen(*overrides: str):
    return loads(SCENARIO_TOML, list(overrides))


def rows_of(d: Path) -> list[dict[str, Any]]:
    return [json.loads(x) for x in (d / "results.jsonl").read_text().splitlines() if x.strip()]


def keys_of(rows: list[dict[str, Any]]) -> list[tuple[int, int, str]]:
    return [(r["cell"], r["trial"], r["controller"]) for r in rows]


def all_keys(s) -> set[tuple[int, int, str]]:
    return {
        (c, k, ctrl)
        for c in range(len(s.cells))
        for k in range(s.uncertainty.trials)
        for ctrl in s.controllers
    }


def wipe(d: Path) -> None:
    """Empty a batch directory (keeping it: it may be a mount point)."""
    for p in sorted(d.rglob("*"), reverse=True):
        p.rmdir() if p.is_dir() else p.unlink()


def _fd_path(fd: int) -> str:
    try:
        return os.readlink(f"/proc/self/fd/{fd}")
    except OSError:
        return ""


class Disk:
    """Makes writes to some files fail as a full disk does, at the OS-write level (``os.write``).

    Every ``os.write`` to a file whose path ``match`` accepts counts against ``budget`` bytes (None: no
    limit): the write that crosses it writes what fits and returns that (a short write), the next raises
    ``OSError(ENOSPC)``, as the kernel does. ``fsync_budget``: the number of fsyncs of those files that
    succeed before one fails with ENOSPC (None: all succeed). ``calls`` records each write as
    ``(path, offset, size)`` (the bytes to those files before it) and each ``mark``.
    """

    def __init__(self, monkeypatch: pytest.MonkeyPatch, match: Callable[[str], bool]) -> None:
        self.match = match
        self.budget: int | None = None
        self.fsync_budget: int | None = None
        self.written = 0
        self.calls: list[tuple[str, int, int]] = []
        real_write, real_fsync = os.write, os.fsync

        def write(fd: int, data: Any) -> int:
            path = _fd_path(fd)
            if not self.match(path):
                return real_write(fd, data)
            view = memoryview(data).cast("B")
            n = len(view)
            if self.budget is not None:
                room = self.budget - self.written
                if room <= 0:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                n = min(n, room)
            self.calls.append((path, self.written, len(view)))
            k = real_write(fd, view[:n])
            self.written += k
            return k

        def fsync(fd: int) -> None:
            if self.fsync_budget is not None and self.match(_fd_path(fd)):
                if self.fsync_budget <= 0:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                self.fsync_budget -= 1
            real_fsync(fd)

        monkeypatch.setattr(os, "write", write)
        monkeypatch.setattr(os, "fsync", fsync)

    def mark(self, name: str) -> None:
        self.calls.append((f"mark:{name}", self.written, 0))

    def free(self) -> None:
        """The fault is gone (space was freed)."""
        self.budget = self.fsync_budget = None


class _OsFile(io.RawIOBase):
    """A raw file whose writes go through ``os.write`` (so that :class:`Disk` sees a log's writes)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        return os.write(self.fd, b)

    def seek(self, offset: int, whence: int = 0) -> int:
        return os.lseek(self.fd, offset, whence)

    def fileno(self) -> int:
        return self.fd

    def close(self) -> None:
        if not self.closed:
            os.close(self.fd)
        super().close()


@pytest.fixture
def log_writes_through_os(monkeypatch: pytest.MonkeyPatch) -> None:
    """The log writer's ``open(path, "wb")``: a buffered file writing with ``os.write``."""

    def open_(path: Any, mode: str = "r", *a: Any, **kw: Any) -> Any:
        assert mode == "wb"
        return io.BufferedWriter(_OsFile(path))

    monkeypatch.setattr(writer_mod, "open", open_, raising=False)


def _mark_recorder(monkeypatch: pytest.MonkeyPatch, disk: Disk) -> None:
    """Mark in ``disk.calls`` where each log's flushes and its closing begin."""
    flush, close = TrialRecorder.flush, TrialRecorder.close

    def flush_(self: TrialRecorder) -> None:
        disk.mark(f"flush {self.path.name}")
        flush(self)

    def close_(self: TrialRecorder, *a: Any) -> None:
        disk.mark(f"close {self.path.name}")
        close(self, *a)

    monkeypatch.setattr(TrialRecorder, "flush", flush_)
    monkeypatch.setattr(TrialRecorder, "close", close_)


def _budget_in(disk: Disk, after_mark: str, nth_write: int = 0) -> tuple[int, str]:
    """The budget that cuts the ``nth_write``-th log write after ``after_mark`` in half, and its file."""
    i = next(k for k, c in enumerate(disk.calls) if c[0] == f"mark:{after_mark}")
    writes = [c for c in disk.calls[i + 1 :] if not c[0].startswith("mark:")]
    path, offset, size = writes[nth_write]
    assert size > 1
    return offset + size // 2, path


def assert_nothing_false(d: Path, clean: bytes) -> None:
    """The journal is a prefix of the uninterrupted one's complete lines: no error row, no part of a row."""
    data = (d / "results.jsonl").read_bytes() if (d / "results.jsonl").exists() else b""
    assert clean.startswith(data) and (not data or data.endswith(b"\n")), data[-80:]
    assert all(r["status"] == "ok" for r in rows_of(d)) if data else True


# --- the journal ---------------------------------------------------------------------------------------


def _journal(path: str) -> bool:
    return path.endswith("/results.jsonl")


def _run(s, d: Path, fn=fake_trial, log: bool = False):
    return run_batch(s, d, trial_fn=fn, executor=serial_executor, progress=False, log=log)


def _row_bytes(clean: bytes, n: int) -> int:
    return len(b"".join(clean.splitlines(keepends=True)[:n]))


@pytest.mark.parametrize(
    "where",
    ["first row, nothing written", "first row, half written", "mid-batch, half a row", "mid-batch fsync"],
)
def test_a_refused_journal_write_stops_and_resumes_to_the_same_rows(tmp_path, monkeypatch, where):
    s = scen("uncertainty.trials=2")
    d = tmp_path / "b"
    _run(s, d)
    clean = (d / "results.jsonl").read_bytes()
    assert len(clean.splitlines()) == 16
    wipe(d)
    disk = Disk(monkeypatch, _journal)
    if where == "first row, nothing written":
        disk.budget = 0
    elif where == "first row, half written":
        disk.budget = 37
    elif where == "mid-batch, half a row":
        disk.budget = _row_bytes(clean, 5) + 20
    else:
        disk.fsync_budget = 1 + 6  # the fsync of opening the file, then 6 rows
    with pytest.raises(OutputError, match=rf"results\.jsonl': {ENOSPC_TEXT}; the batch stopped") as exc:
        _run(s, d)
    assert str(d / "results.jsonl") in str(exc.value) and "\n" not in str(exc.value)
    assert exc.value.errno == errno.ENOSPC
    assert_nothing_false(d, clean)
    done = len(rows_of(d))
    assert done == {"mid-batch, half a row": 5, "mid-batch fsync": 6}.get(where, 0)
    disk.free()
    res = _run(s, d)
    assert (res.skipped, res.ran, res.errors, res.dropped_line) == (done, 16 - done, 0, None)
    assert (d / "results.jsonl").read_bytes() == clean  # every row once, as an uninterrupted batch


def test_a_half_row_left_by_a_refused_write_is_cut_on_resume(tmp_path, monkeypatch):
    """Should cutting the half row fail too, what is left is a last line without its newline: dropped."""
    s = scen("uncertainty.trials=1")
    d = tmp_path / "b"
    _run(s, d)
    clean = (d / "results.jsonl").read_bytes()
    wipe(d)
    disk = Disk(monkeypatch, _journal)
    disk.budget = _row_bytes(clean, 3) + 50
    real_ftruncate = os.ftruncate

    def ftruncate(fd: int, size: int) -> None:
        if _journal(_fd_path(fd)):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_ftruncate(fd, size)

    monkeypatch.setattr(os, "ftruncate", ftruncate)
    with pytest.raises(OutputError, match=ENOSPC_TEXT):
        _run(s, d)
    data = (d / "results.jsonl").read_bytes()
    assert data == clean[: _row_bytes(clean, 3) + 50] and not data.endswith(b"\n")
    disk.free()
    monkeypatch.setattr(os, "ftruncate", real_ftruncate)
    res = _run(s, d)
    assert (res.skipped, res.ran, res.errors, res.dropped_line) == (3, 5, 0, 4)
    assert (d / "results.jsonl").read_bytes() == clean


def test_cli_batch_on_a_full_disk_exits_2_with_one_line_then_resumes(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(batch.FAKE_TRIAL_ENV, "tests.fake_trial:fake_trial")
    for k in ("FAKE_TRIAL_SLEEP", "FAKE_TRIAL_CALLS", "FAKE_TRIAL_FAIL"):
        monkeypatch.delenv(k, raising=False)
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    out = tmp_path / "b"
    args = ["batch", str(sp), "--out", str(out), "--trials", "1", "--workers", "1", "--no-log"]
    disk = Disk(monkeypatch, _journal)
    disk.budget = 1500  # two rows and a half
    assert main(args) == 2
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert f"cannot write '{out / 'results.jsonl'}': No space left on device (ENOSPC)" in lines[0]
    assert "re-run the same command to resume" in lines[0]
    assert all(r["status"] == "ok" for r in rows_of(out)) and (out / "results.jsonl").read_bytes().endswith(
        b"\n"
    )
    disk.free()
    assert main(args) == 0
    rows = rows_of(out)
    assert sorted(keys_of(rows)) == sorted(all_keys(scen("uncertainty.trials=1")))
    assert all(r["status"] == "ok" for r in rows)


# --- the logs ------------------------------------------------------------------------------------------


def _mcap(path: str) -> bool:
    return path.endswith(".mcap")


def _assert_logs_whole(d: Path, n: int, steps: int = 20) -> None:
    rows = rows_of(d)
    assert len(rows) == n
    for r in rows:
        log = read_trial(r["log_path"])
        assert (log.n_steps, log.truncated) == (steps, False), r["log_path"]
    assert len(list(d.rglob("*.mcap"))) == n


def test_the_recorder_names_a_refused_write_and_is_spent(tmp_path, monkeypatch, log_writes_through_os):
    from balance_harness.logs.metadata import LogError, LogWriteError
    from tests.fake_trial import _Out

    disk = Disk(monkeypatch, _mcap)
    path = tmp_path / "x.mcap"
    rec = TrialRecorder(path, metadata={"controller": "c"}, attachments={"a": b"x" * 100}, flush_every=5)
    disk.budget = disk.written + 10  # the first chunk does not fit
    for k in range(5):
        x = [0.0, 1.0, 2.0]
        rec.record(k * 0.002, [0.0] * 10, [0.0] * 9, _Out(x), x, x, x[:2], x, x, [0.0] * 3)
    with pytest.raises(LogWriteError, match=rf"cannot write '{path}': {ENOSPC_TEXT}") as exc:
        rec.flush()
    assert isinstance(exc.value, LogError) and isinstance(exc.value, OutputError)
    assert exc.value.path == path and exc.value.errno == errno.ENOSPC
    with pytest.raises(LogWriteError):  # spent: the same fault again
        rec.flush()
    disk.free()
    rec.close({"status": "error"})  # only closes the file
    assert rec._file.closed
    rec.close()  # a second call does nothing


@pytest.mark.parametrize(
    "mark,nth,before",
    [
        ("flush classic-0.mcap", -1, 0),  # creating the first log: its header (the first write of all)
        ("flush classic-0.mcap", 0, 0),  # the first log's first flush (its first chunk)
        ("flush robust-1.mcap", 0, 3),  # mid-batch, the 4th log's first flush
        ("flush robust-1.mcap", 2, 3),  # mid-batch, the 4th log's third flush
        ("close classic-2.mcap", 0, 4),  # closing the 5th log (its footer)
    ],
)
def test_a_refused_log_write_is_retried_on_resume_not_an_error_row(
    tmp_path, monkeypatch, log_writes_through_os, mark, nth, before
):
    s = scen("uncertainty.trials=3")
    d = tmp_path / "b"
    disk = Disk(monkeypatch, _mcap)
    _mark_recorder(monkeypatch, disk)
    _run(s, d, fake_trial_logged, log=True)
    clean = (d / "results.jsonl").read_bytes()
    if nth == -1:
        budget, path = disk.calls[0][2] // 2, disk.calls[0][0]
    else:
        budget, path = _budget_in(disk, mark, nth)
    wipe(d)
    disk.calls.clear()
    disk.written, disk.budget = 0, budget
    name = Path(path).relative_to(d)
    with pytest.raises(OutputError, match=rf"{name}': {ENOSPC_TEXT}; the batch stopped") as exc:
        _run(s, d, fake_trial_logged, log=True)
    assert exc.value.path == Path(path)
    assert_nothing_false(d, clean)  # the trial whose log failed has no row (not an error row)
    assert not Path(path).exists()  # its partial log is removed
    done = len(rows_of(d))
    assert done == before == len(list(d.rglob("*.mcap")))
    disk.free()
    res = _run(s, d, fake_trial_logged, log=True)
    assert (res.skipped, res.ran, res.errors) == (done, 24 - done, 0)
    assert (d / "results.jsonl").read_bytes() == clean  # the failed trial ran again, every row once
    _assert_logs_whole(d, 24)


def test_a_refused_write_of_a_real_trials_log_is_retried(tmp_path, monkeypatch, log_writes_through_os):
    """The real loop: its log fails at its flush (step 250), then at its closing; each time resumed."""
    s = scen('controllers=["classic"]', "uncertainty.trials=1", "duration=0.6")
    kw = dict(cells=[3], trial_fn=None, executor=serial_executor, progress=False)
    d = tmp_path / "b"
    disk = Disk(monkeypatch, _mcap)
    _mark_recorder(monkeypatch, disk)
    run_batch(s, d, **kw)
    (clean,) = rows_of(d)
    assert clean["status"] == "ok" and clean["steps"] == 300
    log_name = Path(clean["log_path"]).name
    points = [_budget_in(disk, f"flush {log_name}", 0), _budget_in(disk, f"close {log_name}", 0)]
    varying = {"wall_time_s", "control_step_median_us", "control_time_s", *TIMING_FIELDS}
    for budget, path in points:
        wipe(d)
        disk.calls.clear()
        disk.written, disk.budget = 0, budget
        with pytest.raises(OutputError, match=rf"{log_name}': {ENOSPC_TEXT}"):
            run_batch(s, d, **kw)
        assert not (d / "results.jsonl").read_text() and not Path(path).exists()
        disk.free()
        res = run_batch(s, d, **kw)
        assert (res.ran, res.errors) == (1, 0)
        (row,) = rows_of(d)
        assert {k: v for k, v in row.items() if k not in varying} == {
            k: v for k, v in clean.items() if k not in varying
        }
        log = read_trial(row["log_path"])
        assert (log.n_steps, log.truncated) == (300, False)


def test_a_full_disk_inside_the_trial_is_no_error_row(tmp_path):
    """Any ENOSPC a trial meets (not only its log's) stops the batch and re-runs that trial."""
    from balance_harness.batches.jobs import WRITE_FAULT, run_job

    s = scen("uncertainty.trials=1")
    job = batch.plan_jobs(s, tmp_path, [0], log=False)[0]

    def full(spec):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "cache.bin"))

    row = run_job(full, job)
    assert row[WRITE_FAULT] == {
        "path": str(tmp_path / "cache.bin"),
        "reason": "No space left on device (ENOSPC)",
    }

    def other(spec):
        raise OSError(errno.ENOENT, "No such file", "x")

    assert WRITE_FAULT not in run_job(other, job)  # the trial's own error: an error row


# --- a real small file system --------------------------------------------------------------------------


@contextlib.contextmanager
def tmpfs(path: Path, options: str) -> Iterator[Path]:
    """A tmpfs mounted at ``path`` (skips the test where this process may not mount one)."""
    path.mkdir(parents=True, exist_ok=True)
    try:
        r = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)],
            capture_output=True,
            text=True,
            timeout=30,
        )
    except (OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f"cannot mount a tmpfs here ({exc}): the injected faults are the test everywhere")
    if r.returncode != 0:
        pytest.skip(
            f"cannot mount a tmpfs here (mount: {r.stderr.strip() or r.returncode}; needs root and mount "
            "permission): the injected faults are the test everywhere"
        )
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True, timeout=30)


def _remount(path: Path, options: str) -> None:
    subprocess.run(
        ["mount", "-o", f"remount,{options}", str(path)], check=True, capture_output=True, timeout=30
    )


def _relative_rows(d: Path) -> list[dict[str, Any]]:
    out = []
    for r in rows_of(d):
        r = dict(r)
        r["log_path"] = str(Path(r["log_path"]).relative_to(d))
        out.append(r)
    return sorted(out, key=lambda r: (r["cell"], r["trial"], r["controller"]))


def test_a_batch_on_a_really_full_disk_stops_and_resumes(tmp_path, monkeypatch, capsys):
    """A 200 kB tmpfs: the logs (~16 kB each, written by the pool's workers) fill it; resumed once grown."""
    monkeypatch.setenv(batch.FAKE_TRIAL_ENV, "tests.fake_trial:fake_trial_logged")
    monkeypatch.setenv("FAKE_TRIAL_LOG_BYTES", "8192")
    for k in ("FAKE_TRIAL_SLEEP", "FAKE_TRIAL_CALLS", "FAKE_TRIAL_FAIL"):
        monkeypatch.delenv(k, raising=False)
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    s = scen()

    def cmd(out: Path) -> list[str]:
        return ["batch", str(sp), "--out", str(out), "--workers", "1"]

    assert main(cmd(tmp_path / "clean")) == 0
    capsys.readouterr()
    with tmpfs(tmp_path / "disk", "size=200k") as disk:
        out = disk / "b"
        assert main(cmd(out)) == 2
        err = capsys.readouterr().err
        lines = [x for x in err.splitlines() if x.startswith("error:")]
        assert len(lines) == 1 and "Traceback" not in err, err
        assert f"cannot write '{disk}/" in lines[0] and "No space left on device (ENOSPC)" in lines[0]
        rows = rows_of(out) if (out / "results.jsonl").exists() else []
        assert 0 < len(rows) < 24 and all(r["status"] == "ok" for r in rows)
        assert len(set(keys_of(rows))) == len(rows)
        _remount(disk, "size=4m")  # the space is freed
        assert main(cmd(out)) == 0, capsys.readouterr().err
        rows = rows_of(out)
        assert sorted(keys_of(rows)) == sorted(all_keys(s)) and all(r["status"] == "ok" for r in rows)
        assert _relative_rows(out) == _relative_rows(tmp_path / "clean")
        _assert_logs_whole(out, 24)


# --- read-only output directories ------------------------------------------------------------------------

_WRITE_FLAGS = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND


def read_only(monkeypatch: pytest.MonkeyPatch, d: Path) -> None:
    """Make ``d`` refuse every write under it with ``EACCES``, as ``chmod a-w`` does for a non-root user.

    Injected at the calls that create or write files (``open``, ``os.open``, ``os.mkdir``, ``os.replace``):
    this process runs as root here, and root writes into a read-only directory regardless.
    """
    root = os.path.realpath(d)

    def under(p: Any) -> bool:
        try:
            real = os.path.realpath(os.fsdecode(p))
        except TypeError:  # a file descriptor
            return False
        return real == root or real.startswith(root + os.sep)

    def refuse(p: Any) -> None:
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), os.fsdecode(p))

    real_open, real_os_open, real_mkdir, real_replace = builtins.open, os.open, os.mkdir, os.replace

    def open_(file: Any, mode: str = "r", *a: Any, **kw: Any) -> Any:
        if any(c in mode for c in "wax+") and under(file):
            refuse(file)
        return real_open(file, mode, *a, **kw)

    def os_open(path: Any, flags: int, *a: Any, **kw: Any) -> int:
        if flags & _WRITE_FLAGS and under(path):
            refuse(path)
        return real_os_open(path, flags, *a, **kw)

    def mkdir(path: Any, *a: Any, **kw: Any) -> None:
        if under(path):
            if os.path.exists(path):
                raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), os.fsdecode(path))
            refuse(path)
        real_mkdir(path, *a, **kw)

    def replace(src: Any, dst: Any, *a: Any, **kw: Any) -> None:
        if under(dst):
            refuse(dst)
        real_replace(src, dst, *a, **kw)

    monkeypatch.setattr(builtins, "open", open_)
    monkeypatch.setattr(io, "open", open_)
    monkeypatch.setattr(os, "open", os_open)
    monkeypatch.setattr(os, "mkdir", mkdir)
    monkeypatch.setattr(os, "replace", replace)


@pytest.fixture(scope="module")
def real_log(tmp_path_factory) -> Path:
    """One real trial's log (25 steps), for plot-cp and replay."""
    d = tmp_path_factory.mktemp("run")
    args = ["run", str(Path(__file__).parents[1] / "scenarios" / "reach_far.toml"), "--controller", "classic"]
    assert main([*args, "--set", "duration=0.05", "--out", str(d)]) == 0
    (log,) = d.glob("*.mcap")
    return log


def _fake_batch(tmp: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[Path, Path]:
    """A finished fake batch ``tmp/b`` (for report) and its scenario file."""
    sp = tmp / "s.toml"
    sp.write_text(SCENARIO_TOML)
    b = tmp / "b"
    _run(scen("uncertainty.trials=1"), b)
    return sp, b


def _commands(ro: Path, sp: Path, b: Path, log: Path) -> dict[str, tuple[list[str], Path]]:
    """Each command writing under the read-only ``ro``, and the path its message must name."""
    reach = str(Path(__file__).parents[1] / "scenarios" / "reach_far.toml")
    run = ["run", reach, "--controller", "classic", "--set", "duration=0.01"]
    return {
        "batch into it": (
            ["batch", str(sp), "--out", str(ro), "--trials", "1", "--no-log"],
            ro / ".batch.lock",
        ),
        "batch under it": (["batch", str(sp), "--out", str(ro / "new"), "--no-log"], ro / "new"),
        "report": (["report", str(b), "--no-plots"], b / "summary.md"),
        "report plots": (["report", str(b)], b / "summary.md"),
        "run --out": ([*run, "--out", str(ro)], ro / "classic-0.mcap"),
        "run --out --no-log": ([*run, "--out", str(ro), "--no-log"], ro / "classic-0.json"),
        "run --out new": ([*run, "--out", str(ro / "new")], ro / "new"),
        "replay --save": (["replay", str(log), "--save", str(ro / "r.rrd")], ro / "r.rrd"),
        "plot-cp": (["plot-cp", str(log), "--out", str(ro / "cp.png")], ro / "cp.png"),
        "export-mjcf": (["export-mjcf", "--out", str(ro / "t.xml")], ro / "t.xml"),
        "export-foxglove": (["export-foxglove", str(log), "--out", str(ro / "f.mcap")], ro / "f.mcap"),
        "compare --out": (["compare", str(b), str(b), "--out", str(ro / "c.md")], ro / "c.md"),
    }


def _expect_one_line(rc: int, err: str, path: Path, reason: str) -> None:
    lines = [x for x in err.splitlines() if x.startswith("error:")]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert f"cannot write '{path}': {reason}" in lines[0], lines[0]


@pytest.mark.parametrize(
    "name",
    [
        "batch into it",
        "batch under it",
        "report",
        "run --out",
        "run --out --no-log",
        "run --out new",
        "plot-cp",
        "export-mjcf",
        "export-foxglove",
        "compare --out",
    ],
)
def test_a_read_only_output_directory_is_exit_2_naming_the_path(
    tmp_path, monkeypatch, capsys, real_log, name
):
    """Injected: ``EACCES`` on every write under the directory (as root, ``chmod`` would not stop one)."""
    sp, b = _fake_batch(tmp_path, monkeypatch)
    ro = tmp_path / "ro"
    ro.mkdir()
    monkeypatch.setenv(batch.FAKE_TRIAL_ENV, "tests.fake_trial:fake_trial")
    args, path = _commands(ro, sp, b, real_log)[name]
    read_only(monkeypatch, b if name.startswith("report") else ro)
    rc = main(args)
    _expect_one_line(rc, capsys.readouterr().err, path, r"Permission denied (EACCES)")


def test_a_chmod_read_only_directory_is_refused_where_chmod_binds(tmp_path, monkeypatch, capsys):
    """The real ``chmod``: as root a write goes through regardless, so the assertion needs a non-root user."""
    monkeypatch.setenv(batch.FAKE_TRIAL_ENV, "tests.fake_trial:fake_trial")
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        try:
            (ro / "probe").write_text("x")
        except PermissionError:
            pass
        else:
            (ro / "probe").unlink()
            pytest.skip(
                "running as root: chmod does not stop a write (the injected and tmpfs tests cover it)"
            )
        rc = main(["batch", str(sp), "--out", str(ro), "--trials", "1", "--no-log"])
        _expect_one_line(rc, capsys.readouterr().err, ro / ".batch.lock", "Permission denied (EACCES)")
    finally:
        ro.chmod(0o755)


@pytest.mark.parametrize(
    "name",
    [
        "batch into it",
        "batch under it",
        "report plots",
        "run --out",
        "run --out --no-log",
        "replay --save",
        "plot-cp",
        "export-mjcf",
        "export-foxglove",
        "compare --out",
    ],
)
def test_a_read_only_file_system_is_exit_2_naming_the_path(tmp_path, monkeypatch, capsys, real_log, name):
    """Real: a read-only tmpfs (skipped where this process may not mount one)."""
    monkeypatch.setenv(batch.FAKE_TRIAL_ENV, "tests.fake_trial:fake_trial")
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    with tmpfs(tmp_path / "ro", "size=1m") as ro:
        b = ro / "b"
        _run(scen("uncertainty.trials=1"), b)
        _remount(ro, "ro")
        args, path = _commands(ro, sp, b, real_log)[name]
        rc = main(args)
        _expect_one_line(rc, capsys.readouterr().err, path, "Read-only file system (EROFS)")


def _fill(d: Path) -> None:
    """Fill the file system of ``d`` up (a filler file written until ENOSPC)."""
    with open(d / "filler", "wb", buffering=0) as fh:
        with contextlib.suppress(OSError):
            while True:
                fh.write(b"\0" * 4096)


@pytest.mark.parametrize("name", ["export-mjcf", "export-foxglove", "compare --out", "report plots"])
def test_other_commands_on_a_really_full_disk_are_exit_2_naming_the_path(
    tmp_path, monkeypatch, capsys, real_log, name
):
    """A full tmpfs: a buffered write's ENOSPC names no file; the message names the command's output."""
    sp = tmp_path / "s.toml"
    sp.write_text(SCENARIO_TOML)
    with tmpfs(tmp_path / "disk", "size=256k") as disk:
        b = disk / "b"
        _run(scen("uncertainty.trials=1"), b)
        _fill(disk)
        args, path = _commands(disk, sp, b, real_log)[name]
        rc = main(args)
        err = capsys.readouterr().err
        lines = [x for x in err.splitlines() if x.startswith("error:")]
        assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
        shown = b if name == "report plots" else path  # a report names its directory or its file
        assert f"'{shown}" in lines[0] and "No space left on device (ENOSPC)" in lines[0], lines[0]
