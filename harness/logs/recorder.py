"""The interface between the trial loop and whatever records its steps (``writer.TrialRecorder``).

Kept apart from :mod:`balance_harness.logs.writer` so that the loop can name the type without importing
the MCAP and protobuf libraries (an unlogged trial never imports them).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np


class StepRecorder(Protocol):
    """Records a trial's control steps.

    The loop calls ``record`` every step and ``flush`` every ``flush_every`` steps, then ``close`` once
    (also on an exception, with an error summary).

    Attributes:
        flush_every: steps between two ``flush`` calls.
    """

    flush_every: int

    def record(
        self,
        t: float,
        q: np.ndarray,
        v: np.ndarray,
        out: Any,
        com: np.ndarray,
        com_vel: np.ndarray,
        cp: np.ndarray,
        target: np.ndarray,
        hand: np.ndarray,
        disturbance: np.ndarray,
        /,
    ) -> None:
        """Record one control step (must not keep references to the arrays: the loop reuses them).

        Args:
            t: simulation time [s].
            q: measured configuration, Pinocchio conventions.  # (nq,)
            v: measured velocity, Pinocchio conventions.  # (nv,)
            out: the controller's output of the step (``balance_harness.controllers.base.ControlOutput``):
                ``out.tau`` are the torques applied [N·m] (na,); ``out.diagnostics`` (optional) the
                controller's diagnostics.
            com: true CoM [m].  # (3,)
            com_vel: true CoM velocity [m/s].  # (3,)
            cp: true capture point [m].  # (2,)
            target: hand target [m].  # (3,)
            hand: true hand position [m].  # (3,)
            disturbance: the force of each disturbance applied, world frame [N], flattened.  # (3 nd,)
        """
        ...

    def flush(self) -> None:
        """Make the steps recorded so far durable (a killed trial keeps them)."""
        ...

    def close(self, summary: Mapping[str, Any] | None = None, /) -> None:
        """Flush and finish, with the trial's result row (or an error summary) when given."""
        ...
