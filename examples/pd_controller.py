"""A balance controller that is not TSID: joint-space PD with gravity compensation, reaching by IK.

This file is the example of ``docs/controllers.md``: a controller defined outside the harness, given to it
as ``pd_controller:make`` (this module on ``PYTHONPATH``), for instance::

    PYTHONPATH=examples balance-harness run reach_fast --controller pd_controller:make
    PYTHONPATH=examples balance-harness batch reach_fast --set 'controllers=["pd_controller:make"]'

What it does, each control period, on the nominal model only (it never sees the simulator):

* **gravity compensation with the feet in contact**: the generalized gravity ``g(q)`` is balanced by the
  least-norm pair of foot wrenches ``w`` that carries the floating base (``J_{c,u}ᵀ w = g_u``), and the
  joints get ``τ_g = g_a − J_{c,a}ᵀ w`` (the torques that hold the robot still on its feet);
* **joint-space PD** about a reference posture ``q*``: ``τ = τ_g + K_p (q* − q) − K_d q̇``, with per-joint
  gains set from a natural frequency ``ω`` and a damping ratio ``ζ`` on the diagonal of the mass matrix at
  the initial posture (``K_p = ω² M_jj``, ``K_d = 2 ζ ω M_jj``), clipped to the effort limits;
* **reaching**: a reference hand point follows the task's reference dynamics
  ``ẍ_r = k_p (x* − x_r) − k_d ẋ_r`` (the harness's :class:`balance_harness.controllers.base.ReachTask` gains)
  and the joints of the arm (those moving the hand but not the feet) follow it by damped least-squares inverse
  kinematics of ``q*``.

It does nothing for balance beyond holding its posture: no CoM or capture-point control. It reports its
estimated CoM and capture point (:class:`balance_harness.controllers.base.Diagnostics`), which the harness
logs and replay draws; it has no QP, so the log has no QP fields and the result row's ``qp_failures`` is None.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from balance_harness.controllers.base import (
    ControllerContext,
    ControllerError,
    ControlOutput,
    Diagnostics,
    ReachTask,
    RobotState,
)
from balance_harness.controllers.params import param
from balance_harness.controllers.registry import controller

GRAVITY = 9.81  # [m/s²]


@dataclass(frozen=True)
class PDParams:
    """Parameters of the PD controller: the schema of its ``[controllers."pd_controller:make"]`` table."""

    omega: float = param(30.0, "natural frequency of every joint's PD [rad/s]", 0.0, 1e3, lo_open=True)
    zeta: float = param(1.0, "damping ratio of every joint's PD [-]", 0.0, 10.0)
    ik_damping: float = param(1e-2, "damping of the least-squares inverse kinematics [m]", 0.0, 1.0)


class PDGravityController:
    """Joint-space PD with contact-consistent gravity compensation (module docstring).

    Args:
        nominal: the nominal model (``balance_harness.models.nominal.NominalModel``).
        ctx: the harness's context (control period, task, parameters).

    Raises:
        ControllerError: the task's frame is not in the model.
    """

    def __init__(self, nominal: object, ctx: ControllerContext) -> None:
        self.nom = nominal
        self.model = nominal.model  # type: ignore[attr-defined]
        self.data = self.model.createData()
        self.ref_data = self.model.createData()
        self.params: PDParams = ctx.params if ctx.params is not None else PDParams()
        self.dt = ctx.control_period
        self.iq = np.asarray(nominal.idx_q)  # type: ignore[attr-defined]
        self.iv = np.asarray(nominal.idx_v)  # type: ignore[attr-defined]
        self.soles = list(nominal.sole_frames)  # type: ignore[attr-defined]
        self.effort = np.asarray(nominal.limits.effort)  # type: ignore[attr-defined]
        self.nv = self.model.nv
        self.q_ref = np.zeros(self.model.nq)
        self.kp = np.zeros(len(self.iv))
        self.kd = np.zeros(len(self.iv))
        self.hand = 0
        self.arm = np.zeros(0, dtype=np.int64)
        self.task: ReachTask | None = None
        self.x_r = np.zeros(3)  # the reference hand point [m]
        self.v_r = np.zeros(3)  # its velocity [m/s]

    def reset(self, state: RobotState, task: ReachTask) -> None:
        """Reference posture := ``state``; gains from the mass matrix there; the arm of ``task.frame``."""
        m, d = self.model, self.data
        try:
            self.hand = int(self.nom.frame_id(task.frame))  # type: ignore[attr-defined]
        except ValueError as exc:
            raise ControllerError(f"pd_controller: {exc}") from exc
        self.task = task
        self.q_ref = state.q.copy()
        diag = np.diag(pin.crba(m, d, state.q))[self.iv]
        w, z = self.params.omega, self.params.zeta
        self.kp, self.kd = w * w * diag, 2.0 * z * w * diag
        # the arm: the joints moving the hand frame that move no sole
        hand_joint = m.frames[self.hand].parentJoint
        feet = {j for f in self.soles for j in m.supports[m.frames[f].parentJoint]}
        chain = [j for j in m.supports[hand_joint] if j > 1 and j not in feet]
        self.arm = np.array([m.joints[j].idx_v for j in chain], dtype=np.int64)
        pin.framesForwardKinematics(m, self.ref_data, self.q_ref)
        self.x_r = self.ref_data.oMf[self.hand].translation.copy()
        self.v_r = np.zeros(3)

    def _track_reference(self) -> None:
        """Move the reference hand point by the task's dynamics and the arm's reference posture after it."""
        task, m, d = self.task, self.model, self.ref_data
        assert task is not None
        acc = task.kp * (np.asarray(task.target) - self.x_r) - task.kd * self.v_r
        self.v_r += self.dt * acc
        self.x_r += self.dt * self.v_r
        pin.framesForwardKinematics(m, d, self.q_ref)
        pin.computeJointJacobians(m, d, self.q_ref)
        jac = pin.getFrameJacobian(m, d, self.hand, pin.LOCAL_WORLD_ALIGNED)[:3, self.arm]
        err = self.x_r - d.oMf[self.hand].translation
        lam = self.params.ik_damping
        dq = jac.T @ np.linalg.solve(jac @ jac.T + lam * lam * np.eye(3), err)
        step = np.zeros(self.nv)
        step[self.arm] = dq
        self.q_ref = pin.integrate(m, self.q_ref, step)

    def compute(self, t: float, state: RobotState) -> ControlOutput:
        """The torques of the step, with the estimated CoM and capture point as diagnostics."""
        m, d = self.model, self.data
        q, v = state.q, state.v
        self._track_reference()
        g = pin.computeGeneralizedGravity(m, d, q)
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        jc = np.vstack([pin.getFrameJacobian(m, d, f, pin.LOCAL_WORLD_ALIGNED) for f in self.soles])
        # the least-norm foot wrenches carrying the floating base: J_{c,u}ᵀ w = g_u
        w = np.linalg.lstsq(jc[:, :6].T, g[:6], rcond=None)[0]
        tau_g = g[self.iv] - jc[:, self.iv].T @ w
        tau = tau_g + self.kp * (self.q_ref[self.iq] - q[self.iq]) - self.kd * v[self.iv]
        tau = np.clip(tau, -self.effort, self.effort)
        com = pin.centerOfMass(m, d, q, v).copy()
        com_vel = d.vcom[0].copy()
        z_floor = float(np.mean([d.oMf[f].translation[2] for f in self.soles]))
        omega = math.sqrt(GRAVITY / max(com[2] - z_floor, 1e-3))
        return ControlOutput(
            tau, Diagnostics(com=com, com_vel=com_vel, capture_point=com[:2] + com_vel[:2] / omega)
        )


@controller(params=PDParams, description="joint-space PD with gravity compensation, reaching by IK (example)")
def make(nominal: object, ctx: ControllerContext) -> PDGravityController:
    """The factory the harness calls (``pd_controller:make``)."""
    return PDGravityController(nominal, ctx)
