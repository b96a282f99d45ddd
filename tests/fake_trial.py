"""Test-only fake trial functions: fast, deterministic in the spec, importable from worker processes.

Use from the command line with ``BALANCE_HARNESS_FAKE_TRIAL=tests.fake_trial:fake_trial``. Knobs (read
from the environment, so they reach spawned workers and subprocesses):

- ``FAKE_TRIAL_SLEEP``: seconds to sleep per trial (to kill a batch mid-way).
- ``FAKE_TRIAL_CALLS``: a file to which each call appends ``cell trial controller``.
- ``FAKE_TRIAL_FAIL``: comma-separated ``cell:trial:controller`` keys that raise ``RuntimeError``.
- ``FAKE_TRIAL_LOG_BYTES``: :func:`fake_trial_logged`'s attachment size (default 4096).
"""

from __future__ import annotations

import os
import random
import time
from typing import Any

import numpy as np

from balance_harness.trial.spec import RESULT_FIELDS, TrialSpec

#: a small scenario for batches of fake trials: 2 controllers × 4 cells × 3 trials
SCENARIO_TOML = """\
name = "fake"
duration = 1.0
controllers = ["classic", "robust"]
[uncertainty]
mass_error_pct = [10.0, 20.0]
com_error_mm = [10.0, 40.0]
trials = 3
seed = 7
"""


def outcome(seed: int, controller: str) -> tuple[bool, float]:
    """(fell, u): one uniform draw per seed shared by both controllers, so outcomes are correlated."""
    u = random.Random(seed).random()
    threshold = 0.45 if controller == "classic" else 0.15
    return u < threshold, u


def fake_trial(spec: TrialSpec) -> dict[str, Any]:
    """A deterministic stand-in for ``balance_harness.trial.spec.run_trial``."""
    key = f"{spec.cell}:{spec.trial}:{spec.controller}"
    calls = os.environ.get("FAKE_TRIAL_CALLS")
    if calls:
        fd = os.open(calls, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.write(fd, f"{spec.cell} {spec.trial} {spec.controller}\n".encode())
        os.close(fd)
    if key in os.environ.get("FAKE_TRIAL_FAIL", "").split(","):
        raise RuntimeError(f"fake failure of {key}")
    sleep = float(os.environ.get("FAKE_TRIAL_SLEEP", "0"))
    if sleep:
        time.sleep(sleep)
    fell, u = outcome(spec.seed, spec.controller)
    rng = random.Random(f"{spec.seed}/{spec.controller}")
    row: dict[str, Any] = dict.fromkeys(RESULT_FIELDS)
    row.update(
        controller=spec.controller,
        seed=spec.seed,
        mass_error_pct=spec.mass_error_pct,
        com_error_mm=spec.com_error_mm,
        fell=np.bool_(fell),  # numpy types, as the real loop may return
        fall_time_s=1.0 + u if fell else None,
        tip_time_s=0.5 + u if fell else None,
        task_time_s=None if fell or u > 0.9 else float(np.float64(2.0 + u)),
        task_error_mm=np.float64(10.0 + 100.0 * rng.random()),
        max_cp_violation_real_mm=0.0,
        max_cp_violation_est_mm=0.0,
        qp_failures=np.int64(rng.randrange(3)),
        qp_relaxed=rng.randrange(2),
        steps=int(spec.scenario.duration / spec.scenario.control_period),
        wall_time_s=0.001,
        cell=spec.cell,
        trial=spec.trial,
    )
    del row["errors_hash"]  # the batch fills it in
    return row


def fake_trial_wrong_hash(spec: TrialSpec) -> dict[str, Any]:
    """Reports errors of another robot than the batch sampled (a broken pairing)."""
    row = fake_trial(spec)
    row["errors_hash"] = "0" * 16
    return row


def fake_trial_not_a_dict(spec: TrialSpec) -> Any:
    """Returns garbage."""
    return 42


class _Out:
    """A controller's output as the recorder reads it: torques only."""

    def __init__(self, tau: np.ndarray) -> None:
        self.tau = tau


def fake_trial_logged(spec: TrialSpec) -> dict[str, Any]:
    """:func:`fake_trial`, writing a small real MCAP log to ``spec.log_path`` (through ``TrialRecorder``).

    20 steps, flushed every 5 (4 chunks), and an incompressible attachment of ``$FAKE_TRIAL_LOG_BYTES``
    bytes (deterministic in the seed), so that a log's size is known and a small disk fills up.
    """
    row = fake_trial(spec)
    if spec.log_path is None:
        return row
    from balance_harness.logs.writer import TrialRecorder

    size = int(os.environ.get("FAKE_TRIAL_LOG_BYTES", "4096"))
    blob = random.Random(spec.seed).randbytes(size)
    meta = {"controller": spec.controller, "cell": str(spec.cell), "trial": str(spec.trial)}
    rec = TrialRecorder(spec.log_path, metadata=meta, attachments={"blob.bin": blob}, flush_every=5)
    rng = np.random.default_rng(spec.seed)
    try:
        for k in range(20):
            x = rng.normal(size=3)
            rec.record(k * 0.002, np.zeros(10), np.zeros(9), _Out(x), x, x, x[:2], x, x, np.zeros(3))
            if (k + 1) % rec.flush_every == 0:
                rec.flush()
    except BaseException:
        rec.close({"status": "error"})
        raise
    rec.close(row)
    return row
