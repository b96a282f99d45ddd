"""One trial's identity: :class:`TrialSpec`, its seed, its cell's label and the fields of its result row.

:func:`balance_harness.trial.loop.run_trial` runs a spec (the unit every executor, local pool or Ray, runs).
It is deterministic: the same spec gives bit-identical metrics. This module imports no simulator, so that a
batch can plan its trials without one.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from balance_harness.models.inertial import InertialErrors
from balance_harness.trial.scenario import Scenario

#: fields of the result row (``run --json`` and every line of ``results.jsonl``)
RESULT_FIELDS = (
    "controller",
    "seed",
    "mass_error_pct",
    "com_error_mm",
    "fell",
    "fall_time_s",
    "tip_time_s",
    "task_time_s",
    "task_error_mm",
    "max_cp_violation_real_mm",
    "max_cp_violation_est_mm",
    "qp_failures",
    "qp_relaxed",
    "steps",
    "wall_time_s",
    "errors_hash",
)

#: fields of a result row that measure the machine, not the trial: they differ between any two runs of the
#: same spec (``control_time_s`` is the controller's steps summed, part of ``wall_time_s``)
TIMING_FIELDS = ("wall_time_s", "control_step_median_us", "control_time_s")


#: environment of every trial worker: one thread for each numerical library, since the workers are the
#: parallelism (OpenMP threads inside a 2 ms control step only contend with the other workers)
SINGLE_THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
}


def cell_label(mass_error_pct: float, com_error_mm: float) -> str:
    """Directory-safe label of a cell: ``m10_c20`` (``m12.5_c7.5``)."""
    return f"m{mass_error_pct:g}_c{com_error_mm:g}"


#: characters a controller's name keeps in a file name: the POSIX portable file-name set, ASCII only
_FILE_SAFE = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789._-")
_HEX = "0123456789ABCDEF"


def controller_file_name(name: str) -> str:
    """A controller's name as it is written in file names: one to one, without a colon (docs/batches.md).

    ``:`` becomes ``+``; a letter, digit, ``_``, ``-`` or ``.`` (but a leading one) stays; every other
    character (``+`` and ``~`` included) becomes ``~`` and two upper-case hex digits per UTF-8 byte:
    ``pd_controller:make`` → ``pd_controller+make``, ``my.pkg:Make`` → ``my.pkg+Make``, ``a b`` →
    ``a~20b``. :func:`controller_from_file_name` reverses it.
    """
    out = []
    for i, ch in enumerate(name):
        if ch == ":":
            out.append("+")
        elif ch in _FILE_SAFE and not (i == 0 and ch == "."):
            out.append(ch)
        else:
            out.extend(f"~{b:02X}" for b in ch.encode())
    return "".join(out)


def controller_from_file_name(text: str) -> str:
    """The controller's name of :func:`controller_file_name`'s ``text``.

    A text the mapping cannot have written (one holding a ``:``, as the log names of batches written
    before it did) is the name itself, so that old batch directories read.
    """
    raw = bytearray()
    i = 0
    while i < len(text):
        ch = text[i]
        if ch == "+":
            raw += b":"
        elif ch == "~" and len(text) >= i + 3 and all(h in _HEX for h in text[i + 1 : i + 3]):
            raw.append(int(text[i + 1 : i + 3], 16))
            i += 2
        elif ch in _FILE_SAFE:
            raw += ch.encode()
        else:  # not written by the mapping: a name as it was
            return text
        i += 1
    try:
        return raw.decode()
    except UnicodeDecodeError:
        return text


def log_file_name(controller: str, trial: int) -> str:
    """The file name of a trial's log in a batch directory's cell folder: ``<controller>-<trial>.mcap``.

    The controller's name is written by :func:`controller_file_name` (``pd_controller+make-3.mcap``).
    """
    return f"{controller_file_name(controller)}-{trial}.mcap"


def parse_log_file_name(name: str) -> tuple[str, int] | None:
    """``(controller, trial)`` of a log's file name (or stem); None: not a trial log's name.

    The name is :func:`log_file_name`'s, or one written before the mapping (``pd_controller:make-3.mcap``).
    """
    stem = name[:-5] if name.endswith(".mcap") else name
    ctrl, sep, k = stem.rpartition("-")
    if not sep or not ctrl or not k.isdigit():
        return None
    return controller_from_file_name(ctrl), int(k)


def trial_log_path(cell_dir: Path, controller: str, trial: int) -> Path:
    """Where a batch writes a trial's log: ``cell_dir /`` :func:`log_file_name`.

    In a directory written before the mapping, where only the old name (``pd_controller:make-3.mcap``)
    exists, that one: a resumed old batch rewrites its own file.
    """
    path = cell_dir / log_file_name(controller, trial)
    if controller_file_name(controller) != controller and not path.exists():
        legacy = cell_dir / f"{controller}-{trial}.mcap"
        if "/" not in controller and legacy.exists():
            return legacy
    return path


def trial_seed(base_seed: int, cell: int, trial: int) -> int:
    """Seed of trial ``trial`` of grid cell ``cell``: a hash of (base seed, cell, trial), 63 bits.

    Both controllers of a trial use this seed, so they run on exactly the same true robot.
    """
    h = hashlib.sha256(f"{base_seed}/{cell}/{trial}".encode()).digest()
    return int.from_bytes(h[:8], "little") >> 1


@dataclass(frozen=True)
class TrialSpec:
    """Everything that defines one trial.

    Attributes:
        scenario: the resolved scenario.
        controller: the controller's name (a built-in, an entry point or ``module:factory``; resolved by
            :mod:`balance_harness.controllers.registry` where the trial runs).
        mass_error_pct: mass error bound [%]: the sampling bound, and the bound the controller is told.
        com_error_mm: CoM error bound [mm], same roles.
        seed: seed of the sampled errors (ignored when ``errors`` is given).
        errors: explicit true-robot errors (e.g. from ``--errors-file``); None: sample from ``seed``.
        cell: grid cell index (-1 outside a batch).
        trial: trial index in the cell (-1 outside a batch).
        log_path: where to write the trial's MCAP log; None: no log.
    """

    scenario: Scenario
    controller: str
    mass_error_pct: float
    com_error_mm: float
    seed: int = 0
    errors: InertialErrors | None = None
    cell: int = -1
    trial: int = -1
    log_path: Path | None = None
