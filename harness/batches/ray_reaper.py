"""The end of a local Ray instance started by the Ray executor: its processes and its temporary folder.

Standard library only: the watchdog runs this file as a script (``python -I -S ray_reaper.py watch
ROOT``), without importing the package (no numpy, no start-up cost).

- **The folder.** A local instance gets a folder of its own, ``ROOT = $RAY_TMPDIR or /tmp`` +
  ``/balance-harness-ray-XXXXXXXX``: Ray's ``session_*`` (``ray.init(_temp_dir=ROOT)``) and the
  workers' temporary log folders (``ROOT/logs``) are inside it. ``ROOT/owner`` names the driver and its
  watchdog (pid and start time), so that a later batch can tell a stale folder (both gone) from a live
  one.
- **The processes.** Every process of the instance (GCS, raylet, agents, workers) inherits
  ``$BALANCE_HARNESS_RAY_SESSION=ROOT`` from the driver (set around ``ray.init``) and holds its log files
  in ``ROOT/session_*/logs`` open; on Linux they are found by either, in ``/proc/PID/environ`` or
  ``/proc/PID/fd`` (the environment alone is not enough: a process that renames itself, as Ray's agents
  do, may overwrite it).
- **The watchdog** is a process of its own session, started before ``ray.init``: it reads a pipe whose
  only writer is the driver. When the driver ends, however it ends (return, exception, ``kill -9``), the
  pipe closes; the watchdog kills (SIGKILL) the processes of the instance still alive and removes
  ``ROOT``. Ray's GCS and raylet already die with the driver (``PR_SET_PDEATHSIG``); without the
  watchdog its two agents would outlive a killed driver by about a minute (docs/ray.md).
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

#: the variable naming a local instance's folder in the environment of each of its processes
SESSION_ENV = "BALANCE_HARNESS_RAY_SESSION"
#: how a local instance's folder is named (in :func:`base_dir`)
ROOT_PREFIX = "balance-harness-ray-"
#: the file of a folder naming its driver and watchdog: one ``PID START_TIME`` line each
OWNER_FILE = "owner"
#: a folder without an owner file older than this (seconds) is stale (its driver died while creating it)
UNOWNED_GRACE_S = 60.0
#: seconds to wait for killed processes to be gone
KILL_WAIT_S = 5.0


def base_dir() -> Path:
    """Where the local instances' folders go: ``$RAY_TMPDIR``, else ``/tmp`` (as Ray's own default).

    ``/tmp`` rather than ``$TMPDIR``: Ray's Unix sockets live under it and their paths must stay below
    about 107 characters.
    """
    env = os.environ.get("RAY_TMPDIR")
    if env:
        return Path(env)
    return Path("/tmp") if os.name == "posix" else Path(tempfile.gettempdir())


def start_time(pid: int) -> str | None:
    """An identity of a running process, so that a reused pid is not taken for it.

    Returns:
        Linux: the start time in ``/proc/PID/stat``; elsewhere: ``""`` for any running process. None:
        no such process, or a zombie.
    """
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rpartition(")")[2].split()
        return None if fields[0] in ("Z", "X") else fields[19]
    except FileNotFoundError:
        return None
    except OSError:  # no /proc (not Linux)
        pass
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        pass
    return ""


def owner_line(pid: int) -> str:
    """``PID START_TIME``: a line of the owner file naming process ``pid``."""
    return f"{pid} {start_time(pid) or '-'}\n"


def owners_alive(root: Path) -> bool | None:
    """Whether a process named in ``root``'s owner file still runs (the same process, not a reused pid).

    Returns:
        None: ``root`` has no readable owner file.
    """
    try:
        lines = (root / OWNER_FILE).read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        pid, _, started = line.partition(" ")
        if not pid.isdigit():
            continue
        now = start_time(int(pid))
        if now is not None and (started in ("", "-") or now == "" or now == started):
            return True
    return False


def _is_ray_process(pid: str) -> bool:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            cmd = fh.read(4096)
    except OSError:
        return False
    return cmd.startswith(b"ray::") or f"{os.sep}ray{os.sep}".encode() in cmd


def _holds_file_under(pid: str, prefix: str) -> bool:
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return False
    for fd in fds:
        try:
            if os.readlink(f"/proc/{pid}/fd/{fd}").startswith(prefix):
                return True
        except OSError:
            continue
    return False


def session_pids(root: Path) -> list[int]:
    """The processes of this user that belong to the instance of ``root``; Linux only.

    A process belongs to it if its environment names ``root`` (:data:`SESSION_ENV`), or if it is a Ray
    process (its command line names Ray's package or its title starts with ``ray::``) with a file under
    ``root`` open (not, say, a ``tail -f`` of one of its logs).

    Returns:
        Their pids ([] where there is no ``/proc``); never this process.
    """
    needle = f"{SESSION_ENV}={root}\0".encode()
    prefix = f"{root}{os.sep}"
    out = []
    try:
        entries = os.listdir("/proc")
    except OSError:
        return []
    uid = os.getuid() if hasattr(os, "getuid") else None
    for name in entries:
        if not name.isdigit() or int(name) == os.getpid():
            continue
        try:
            if uid is not None and os.stat(f"/proc/{name}").st_uid != uid:
                continue
            with open(f"/proc/{name}/environ", "rb") as fh:
                env = b"\0" + fh.read()
        except OSError:  # gone, or not ours to read
            continue
        if b"\0" + needle in env or (_is_ray_process(name) and _holds_file_under(name, prefix)):
            out.append(int(name))
    return out


def kill_session(root: Path, wait_s: float = KILL_WAIT_S) -> list[int]:
    """SIGKILL every process of the instance of ``root`` and wait (at most ``wait_s``) until they are gone.

    Returns:
        The pids killed.
    """
    pids = {pid: start_time(pid) for pid in session_pids(root)}
    pids = {pid: st for pid, st in pids.items() if st is not None}
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    deadline = time.monotonic() + wait_s
    left = set(pids)
    while left and time.monotonic() < deadline:
        left = {pid for pid in left if start_time(pid) == pids[pid]}
        if left:
            time.sleep(0.02)
    return sorted(pids)


def remove(root: Path) -> list[int]:
    """End the instance of ``root``: kill its processes still alive, then remove the folder.

    Returns:
        The pids killed.
    """
    killed = kill_session(root)
    shutil.rmtree(root, ignore_errors=True)
    return killed


def remove_stale(base: Path | None = None) -> list[Path]:
    """Remove the folders (and kill the processes) of local instances whose driver and watchdog are gone.

    A folder whose owner file names a running process is in use and left alone; so is one without an
    owner file younger than :data:`UNOWNED_GRACE_S` (being created).

    Returns:
        The folders removed.
    """
    base = base_dir() if base is None else base
    removed = []
    try:
        candidates = sorted(base.glob(ROOT_PREFIX + "*"))
    except OSError:
        return []
    uid = os.getuid() if hasattr(os, "getuid") else None
    for root in candidates:
        try:
            st = root.lstat()
        except OSError:
            continue
        if not root.is_dir() or root.is_symlink() or (uid is not None and st.st_uid != uid):
            continue
        alive = owners_alive(root)
        if alive or (alive is None and time.time() - st.st_mtime < UNOWNED_GRACE_S):
            continue
        remove(root)
        removed.append(root)
    return removed


def watch(root: Path) -> None:
    """The watchdog: wait for the end of standard input (the driver ended or let go), then :func:`remove`."""
    for sig in (signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)  # a Ctrl-C or a closed terminal ends the driver, not this
    stdin = sys.stdin.buffer
    while stdin.read(4096):
        pass
    remove(root)


def main(argv: list[str]) -> int:
    """``ray_reaper.py watch ROOT``: run the watchdog of ``ROOT``."""
    if len(argv) != 2 or argv[0] != "watch":
        print("usage: ray_reaper.py watch ROOT", file=sys.stderr)
        return 2
    watch(Path(argv[1]))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
