r"""Task-space inverse dynamics with capture-point balance constraints (paper §2).

The QP of the paper's problem (1) with the capture-point rows of eq. (2), in ``x = (v̇, w̃)`` (base + joint
accelerations and the two feet's contact wrenches), built from the named blocks of
:mod:`balance_harness.controllers.blocks` (dynamics, contacts, friction, torque and joint-acceleration limits,
capture point; the reach, posture and contact-force costs of Table 1) and solved by the solver of
``solver.name`` (:mod:`balance_harness.controllers.qp_backend`). Each tick: Pinocchio computes the model
terms (:meth:`TSIDController._terms`), the blocks write their rows, the solver solves, and the torques are
recovered from the dynamics' actuated rows.

Capture-point discretization: with ``Δt`` the preview horizon (the control period by default),
``'paper'`` is the paper's first-order prediction ``ξ + Δt ξ̇``, which puts ``γ = Δt/ω`` on ``c̈``;
``'exact'`` is the TSID library's exact integration of a constant ``c̈`` over ``Δt``, which puts
``γ = Δt²/2 + Δt/ω`` on ``c̈``. The default is ``'paper'``, because this harness reproduces the paper; at
``Δt = 2 ms`` and ``ω ≈ 3.3 rad/s`` the two coefficients differ by 0.3 %.

How the QP is solved (the screened QP first, the relaxed QP when the full one fails, the previous
torques held when that fails too, budgets while a failure persists) is
:class:`balance_harness.controllers.solve.SolvePolicy`'s, with the settings of the ``solver`` sub-table.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from balance_harness.controllers import blocks as bl
from balance_harness.controllers import kernels as K
from balance_harness.controllers.base import (
    ControllerError,
    ControlOutput,
    ReachTask,
    RobotState,
    TSIDDiagnostics,
)
from balance_harness.controllers.model_terms import ModelTerms
from balance_harness.controllers.params import param
from balance_harness.controllers.polygon import support_polygon_rows
from balance_harness.controllers.qp import BlockQP
from balance_harness.controllers.solve import SolvePolicy, SolverConfig
from balance_harness.models.nominal import NominalModel

MAX_POLY_ROWS = bl.MAX_POLY_ROWS


@dataclass(frozen=True)
class TSIDConfig:
    """Parameters of the TSID controllers: the schema of a scenario's ``[controllers.<name>]`` table.

    The defaults are the paper's Table 1 (and the posture gain of this harness's scenarios); the solver
    and the numerics are the ``solver`` sub-table
    (:class:`balance_harness.controllers.solve.SolverConfig`). ``dt`` is not a table key: the factory
    sets the scenario's control period. The reach task (hand, target, gains) is the harness's
    (:class:`balance_harness.controllers.base.ReachTask`, given to :meth:`TSIDController.reset`).
    """

    dt: float = param(0.002, "control period [s]", context=True)
    kp_posture: float = param(100.0, "posture proportional gain [1/s²]", 0.0, 1e5)
    kd_posture: float = param(-1.0, "posture derivative gain [1/s]; < 0 means 2·sqrt(kp_posture)", -1.0, 1e4)
    w_reach: float = param(1.0, "reaching weight [-] (paper Table 1)", 0.0, 1e6)
    w_posture: float = param(1e-2, "posture weight [-] (paper Table 1)", 0.0, 1e6)
    w_force: float = param(
        1e-5, "contact moment and tangential force weight [1/N²] (paper Table 1)", 0.0, 1e6
    )
    mu: float = param(
        0.3, "friction coefficient of the linearized cones [-] (paper Table 1)", 0.0, 2.0, lo_open=True
    )
    kp_contact: float = param(
        10.0, "gain pulling each sole back to its initial placement [1/s²] (kd = 2·sqrt(kp))", 0.0, 1e5
    )
    max_joint_acc: float = param(
        10.0, "joint acceleration bound [rad/s²] (paper Table 1)", 0.0, 1e4, lo_open=True
    )
    max_joint_vel: float = param(
        9.14, "joint velocity bound [rad/s] (paper Table 1; the URDF limit applies too)", 0.0, 100.0
    )
    cp_discretization: str = param(
        "paper",
        "capture-point prediction: 'paper' (ξ + Δt ξ̇, eq. 2) or 'exact' (Δt²/2 + Δt/ω on c̈, TSID library)",
        choices=("paper", "exact"),
    )
    cp_horizon: float = param(-1.0, "Δt of eq. (2) [s]; < 0 means the control period", -1.0, 1.0)
    cp_margin: float = param(
        0.0, "the capture-point rows use the support polygon shrunk by this distance [m]", 0.0, 0.1
    )
    solver: SolverConfig = param(
        SolverConfig(), "the solver and the numerics: the [controllers.<name>.solver] table (solve.py)"
    )


class TSIDController:
    """The classic TSID controller with capture-point inequalities (paper §2).

    Subclasses change only :meth:`_robust_offsets` (the robust controllers lower each capture-point row
    by the worst case of its uncertain term, :mod:`balance_harness.controllers.robust`).

    Args:
        nominal: the nominal model.
        config: controller parameters.

    Raises:
        ControllerError: a bad configuration.
    """

    name = "classic"

    def __init__(self, nominal: NominalModel, config: TSIDConfig) -> None:
        if config.cp_discretization not in ("paper", "exact"):
            raise ControllerError(f"cp_discretization={config.cp_discretization!r}: allowed 'paper', 'exact'")
        self.nom = nominal
        self.cfg = config
        self.model = nominal.model
        self.data = self.model.createData()
        nv, na = nominal.nv, nominal.na
        self.nv, self.na = nv, na
        self.n = nv + 12
        self.dt = config.dt
        self.cp_dt = config.cp_horizon if config.cp_horizon > 0 else config.dt
        self.ia = np.asarray(nominal.idx_v, dtype=np.int64)
        self.iq = np.asarray(nominal.idx_q, dtype=np.int64)
        lim = nominal.limits
        corners = nominal.robot.sole_corners()  # (4, 3) sole frame
        self.corners = np.ascontiguousarray(corners)
        self.centre = 0.5 * (corners.min(axis=0) + corners.max(axis=0))  # the rectangle's centre, sole frame
        half = 0.5 * (corners.max(axis=0) - corners.min(axis=0))
        kd_posture = config.kd_posture if config.kd_posture >= 0 else 2.0 * math.sqrt(config.kp_posture)
        self.contacts = bl.RigidContacts(config.kp_contact)
        reach = bl.ReachErrorTask if config.solver.diagonal_hessian else bl.ReachTask
        self.reach = reach(config.w_reach, 0.0, 0.0)  # the task's gains, set by reset
        self.posture = bl.PostureTask(self.ia, self.iq, config.w_posture, config.kp_posture, kd_posture)
        self.blocks = BlockQP(
            self.n,
            [
                bl.BaseDynamics(),
                self.contacts,
                # inner pyramids (μ/√2) of the friction cones
                bl.ContactWrenchCones(nv, float(half[0]), float(half[1]), config.mu / math.sqrt(2.0)),
                bl.TorqueLimits(self.ia, lim.effort),
                bl.JointAccelerationBounds(
                    self.ia, self.iq, lim.lower, lim.upper, np.minimum(lim.velocity, config.max_joint_vel),
                    config.max_joint_acc, config.dt,
                ),
                bl.CapturePoint(config.cp_margin),
                self.reach,
                self.posture,
                bl.ContactForceTask(nv, config.w_force),
                bl.WrenchRegularization(nv, config.solver.wrench_regularization),
                bl.Regularization(config.solver.regularization, self.n),
            ],
        )  # fmt: skip
        b = self.blocks
        try:
            self.policy = SolvePolicy(config.solver, b.n, b.n_eq, b.n_in, b.n_lazy, b.n_slack)
        except ValueError as exc:
            raise ControllerError(str(exc)) from exc
        self.cp_rows = b.rows("capture_point")
        self.cp_slack = b.slack_columns("capture_point")
        self._corner_map = corner_force_map(self.corners - self.centre)
        self._xi = np.zeros(2)  # the estimated capture point [m]
        self.terms = bl.TickTerms.zeros(nominal.nq, nv)
        self.hand_frame = nominal.hand_frame
        self.sole_frames = nominal.sole_frames
        # the Pinocchio terms of a tick in one compiled call, and the records tick_terms takes: their arrays,
        # the soles' geometry, and the arrays it fills (self.terms' and the capture point self._xi), as
        # plain tuples, which numba types faster (balance_harness.controllers.kernels, "Records")
        self.pin_terms = ModelTerms(self.model, (self.sole_frames[0], self.sole_frames[1]), self.hand_frame)
        pt, t = self.pin_terms, self.terms
        records = (
            K.PinocchioTerms(*(getattr(pt, f) for f in K.PinocchioTerms._fields)),
            K.SoleGeometry(centre=self.centre, corners=self.corners),
            K.TickArrays(**{f: getattr(t, f) for f in K.TickArrays._fields if f != "xi"}, xi=self._xi),
        )
        self._tick_records = tuple(tuple(r) for r in records)
        self.tau_prev = np.zeros(na)
        self.target = np.zeros(3)

    # ------------------------------------------------------------------ interface
    def reset(self, state: RobotState, task: ReachTask) -> None:
        """Posture reference := ``state``'s joints; the reach task's frame, target and gains := ``task``'s.

        Raises:
            ControllerError: the task's frame is not a frame of the nominal model.
        """
        try:
            self.hand_frame = self.nom.frame_id(task.frame)
        except ValueError as exc:
            raise ControllerError(f"task frame: {exc}") from exc
        self.pin_terms.set_hand(self.hand_frame)
        pin.framesForwardKinematics(self.model, self.data, state.q)
        self.posture.q_ref[:] = state.q[self.iq]
        self.target = np.array(task.target, dtype=float)
        self.reach.target[:] = self.target
        self.reach.kp, self.reach.kd = float(task.kp), float(task.kd)
        self.tau_prev = pin.rnea(self.model, self.data, state.q, state.v, np.zeros(self.nv))[self.ia]
        for k, f in enumerate(self.sole_frames):
            self.contacts.ref_pos[k] = self.data.oMf[f].translation
            self.contacts.ref_rot[k] = self.data.oMf[f].rotation
        self.policy.reset()

    def compute(self, t: float, state: RobotState) -> ControlOutput:
        """One control step: model terms, QP blocks, solve, torques (see the module docstring)."""
        terms = self._terms(state.q, state.v)
        self.blocks.update(terms)
        t0 = time.perf_counter()
        attempt = self.policy.solve(self.blocks)
        solve_time = time.perf_counter() - t0
        status, x = attempt.status, attempt.x
        rx = attempt.relaxed_x
        slack = 0.0 if rx is None else float(np.max(rx[self.cp_slack], initial=0.0))
        nv = self.nv
        wrench = np.zeros((2, 6))
        if x is None:
            tau = self.tau_prev.copy()
            dv = np.zeros(nv)
        else:
            dv = x[:nv].copy()
            wrench[:] = (bl.WRENCH_SCALE * x[nv : nv + 12]).reshape(2, 6)
            tau = np.empty(self.na)
            K.decode_torques(terms.M, terms.h, terms.jc, bl.WRENCH_SCALE, self.ia, x, tau)
            self.tau_prev = tau
        ns = terms.ns
        rows = self.cp_rows
        qp = self.blocks.qp
        diag = TSIDDiagnostics(
            dv=dv,
            contact_points=terms.points.copy(),
            contact_forces=self._corner_forces(wrench, terms.sole_rot),
            contact_wrenches=wrench,
            com=terms.com.copy(),
            com_vel=terms.com_vel.copy(),
            capture_point=self._xi.copy(),
            polygon_B=terms.B[:ns].copy(),
            polygon_b=terms.b[:ns].copy(),
            cp_rows_A=qp.C[rows.start : rows.start + ns, :nv].copy(),
            cp_rows_u=qp.up[rows.start : rows.start + ns].copy(),
            robust_offset=terms.offsets[:ns].copy(),
            hand_pos=terms.hand_pos.copy(),
            qp_status=status,
            qp_iterations=attempt.iterations,
            qp_solve_time=solve_time,
            slack=slack,
        )
        return ControlOutput(tau, diag)

    def _corner_forces(self, wrench: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """The wrenches as forces at the sole corners, world frame [N] (:func:`corner_force_map`)."""
        out = np.empty((2 * len(self.corners), 3))
        K.corner_forces(self._corner_map, wrench, rot, out)
        return out

    # ------------------------------------------------------------------ model terms
    def _robust_offsets(self, terms: bl.TickTerms, alpha: float) -> np.ndarray:
        """The robust offsets of the capture-point rows [m] (zero for the classic controller).

        Written into ``terms.offsets``.

        Args:
            terms: this tick's terms (``B``, ``ns``, CoM and velocity filled).
            alpha: ``α = Δt + 1/ω`` of eq. (2) [s].
        """
        terms.offsets[:] = 0.0
        return terms.offsets

    def _terms(self, q: np.ndarray, v: np.ndarray) -> bl.TickTerms:
        """This tick's model quantities (nominal model) and capture-point scalars (eq. 2)."""
        t, pt = self.terms, self.pin_terms
        np.copyto(t.q, q)
        np.copyto(t.v, v)
        # M, h, the CoM, its Jacobian, velocity and acceleration at v̇ = 0 (J̇_com v), and the soles' and
        # the hand's Jacobians, accelerations at v̇ = 0 and placements (LOCAL_WORLD_ALIGNED): Pinocchio's
        # computeAllTerms, centerOfMass, getFrameJacobian, getFrame(Classical)Acceleration and
        # updateFramePlacement, in one compiled call (balance_harness.controllers.model_terms)
        pt.compute(q, v)
        # ... then t's arrays and self._xi from them (self._tick_records: the records of their arrays)
        pin_arrays, sole, out = self._tick_records
        exact = self.cfg.cp_discretization == "exact"
        alpha, t.gamma = K.tick_terms(pin_arrays, sole, self.cp_dt, exact, out)
        t.ns = support_polygon_rows(t.points, t.B, t.b)
        self._robust_offsets(t, alpha)
        return t


def corner_force_map(corners_c: np.ndarray) -> np.ndarray:
    """The minimum-norm map from a foot's wrench to forces at its corners (sole axes), for drawing.

    The corner forces ``f_i`` with ``Σ f_i = f`` and ``Σ c_i × f_i = τ`` of least norm: the QP's unknown is
    the wrench, and these are one set of corner forces producing it (not necessarily in the pyramids).

    Args:
        corners_c: the corners relative to the wrench's point, sole frame [m].  # (nk, 3)

    Returns:
        The map, ``[f_1; …; f_nk] = P (f, τ)``.  # (3 nk, 6)
    """
    nk = len(corners_c)
    g = np.zeros((6, 3 * nk))  # [f; τ] = G [f_1; …; f_nk]
    for i, c in enumerate(corners_c):
        g[:3, 3 * i : 3 * i + 3] = np.eye(3)
        g[3:, 3 * i : 3 * i + 3] = [[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]]
    return np.asarray(np.linalg.pinv(g))
