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
