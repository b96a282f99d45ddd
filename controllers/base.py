"""The one controller interface shared by every balance controller.

Controllers never import MuJoCo: they see only the nominal Pinocchio model and a :class:`RobotState` in
Pinocchio's conventions. The trial loop (``harness.loop``) knows nothing of which controller runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Protocol, runtime_checkable

import numpy as np


class QPStatus(IntEnum):
    """Outcome of one control step's QP."""

    SOLVED = 0
    #: the QP failed; the relaxed QP (penalized slacks on the capture-point rows and the joint-acceleration
    #: bounds) solved
    RELAXED = 1
    #: every QP failed; the previous torques were held
    HELD = 2


@dataclass
class RobotState:
    """Measured robot state in Pinocchio's conventions.

    Attributes:
        q: configuration ``[p_base, quat_xyzw, joints]``.  # (nq,)
        v: velocity ``[v_base (base frame), ω_base (base frame), joints]``.  # (nv,)
    """

    q: np.ndarray
    v: np.ndarray


@dataclass
class ControlOutput:
    """Everything one control step computed (logged every step).

    Attributes:
        tau: actuated joint torques, Pinocchio order [N·m].  # (na,)
        dv: base + joint accelerations of the QP solution.  # (nv,)
        contact_points: contact point positions, world frame [m].  # (nc, 3)
        contact_forces: contact point forces, world frame [N] (for TSID, a decomposition of the feet's
            wrenches onto the sole corners, for drawing).  # (nc, 3)
        com: estimated (nominal-model) CoM [m].  # (3,)
        com_vel: estimated CoM velocity [m/s].  # (3,)
        capture_point: estimated capture point ``c + ċ/ω`` (xy) [m].  # (2,)
        polygon_B: support polygon half-planes ``B x ≤ b``, unit outward normals.  # (ns, 2)
        polygon_b: offsets [m].  # (ns,)
        cp_rows_A: capture-point rows imposed, ``A v̇ ≤ u``: matrix.  # (ns, nv)
        cp_rows_u: capture-point rows' right-hand side.  # (ns,)
        robust_offset: per polygon row, ``max_U B_j F φ − B_j F φ̂`` [m] (zeros for classic).  # (ns,)
        hand_pos: hand frame position [m].  # (3,)
        qp_status: outcome of the QP.
        qp_iterations: solver iterations (summed over the attempts).
        qp_solve_time: solver wall time [s].
        slack: largest capture-point slack used by the relaxed QP [m] (0 when SOLVED).
        contact_wrenches: each foot's contact wrench ``(f, τ)``, sole axes at the sole rectangle's centre
            [N, N·m] (empty when the controller has none).  # (nfeet, 6)
    """

    tau: np.ndarray
    dv: np.ndarray
    contact_points: np.ndarray
    contact_forces: np.ndarray
    com: np.ndarray
    com_vel: np.ndarray
    capture_point: np.ndarray
    polygon_B: np.ndarray
    polygon_b: np.ndarray
    cp_rows_A: np.ndarray
    cp_rows_u: np.ndarray
    robust_offset: np.ndarray
    hand_pos: np.ndarray
    qp_status: QPStatus = QPStatus.SOLVED
    qp_iterations: int = 0
    qp_solve_time: float = 0.0
    slack: float = 0.0
    contact_wrenches: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))


@runtime_checkable
class Controller(Protocol):
    """A balance controller: the trial loop calls ``reset`` once, then ``compute`` every control period."""

    name: str

    def reset(self, state: RobotState) -> None:
        """Prepare for a new trial starting at ``state`` (sets references, warm starts)."""
        ...

    def compute(self, t: float, state: RobotState) -> ControlOutput:
        """Compute the torques for time ``t`` [s] from the measured ``state``."""
        ...


class ControllerError(RuntimeError):
    """A controller cannot be built or run (bad configuration, not a failed QP)."""
