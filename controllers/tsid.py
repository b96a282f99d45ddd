r"""Task-space inverse dynamics with capture-point balance constraints (paper §2).

The QP of the paper's problem (1) with the capture-point rows of eq. (2), in ``x = (v̇, w̃)`` (base + joint
accelerations and the two feet's contact wrenches), built from the named blocks of
:mod:`balance_harness.controllers.blocks` (dynamics, contacts, friction, torque and joint-acceleration limits,
capture point; the reach, posture and contact-force costs of Table 1) and solved by the solver of
``balance.qp_solver`` (:mod:`balance_harness.controllers.qp_backend`). Each tick: Pinocchio computes the model
terms (:meth:`TSIDController._terms`), the blocks write their rows, the solver solves, and the torques are
recovered from the dynamics' actuated rows.

Capture-point discretization: with ``Δt`` the preview horizon (the control period by default),
``'paper'`` is the paper's first-order prediction ``ξ + Δt ξ̇``, which puts ``γ = Δt/ω`` on ``c̈``;
``'exact'`` is the TSID library's exact integration of a constant ``c̈`` over ``Δt``, which puts
``γ = Δt²/2 + Δt/ω`` on ``c̈``. The default is ``'paper'``, because this harness reproduces the paper; at
``Δt = 2 ms`` and ``ω ≈ 3.3 rad/s`` the two coefficients differ by 0.3 %.

When the hard QP fails, the relaxed QP (penalized slacks on the capture-point and joint-acceleration
rows, :meth:`balance_harness.controllers.qp.BlockQP.relaxed`) is solved; when that fails too, the previous
torques are held (:meth:`TSIDController._solve`). While a failure persists, each QP that failed at the
previous step is tried on a budget (``max_iter_failing``).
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
    QPStatus,
    ReachTask,
    RobotState,
    TSIDDiagnostics,
)
from balance_harness.controllers.model_terms import ModelTerms
from balance_harness.controllers.params import param
from balance_harness.controllers.polygon import support_polygon_rows
from balance_harness.controllers.qp import BlockQP
from balance_harness.controllers.qp_backend import QP_SOLVERS, SolverSettings, make_solver
from balance_harness.models.nominal import NominalModel

MAX_POLY_ROWS = bl.MAX_POLY_ROWS


@dataclass(frozen=True)
class TSIDConfig:
    """Parameters of the TSID controllers: the schema of a scenario's ``[controllers.<name>]`` table.

    The defaults are the paper's Table 1 (and the posture gain of this harness's scenarios). ``dt`` is
    not a table key: the factory sets the scenario's control period. The reach task (hand, target, gains)
    is the harness's (:class:`balance_harness.controllers.base.ReachTask`, given to
    :meth:`TSIDController.reset`).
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
    slack_weight: float = param(1e4, "weight of the slacks in the relaxed fallback QP [-]", 0.0, 1e12)
    qp_solver: str = param(
        "daqp",
        "QP solver: 'daqp' (exact active set; docs/performance.md) or 'proxsuite'",
        choices=("daqp", "proxsuite"),
    )
    eps_abs: float = param(1e-6, "QP solver absolute tolerance [-]", 1e-12, 1e-2, lo_open=True)
    qp_eq_reduction: bool = param(
        False,
        "DAQP eliminates the equality rows before solving (same solution to rounding; faster with the "
        "reach task as a cost, slower with qp_diagonal_hessian); proxsuite has no such setting and solves "
        "the QP as it is",
    )
    qp_screen_lazy_rows: bool = param(
        True,
        "solve first without the torque-limit rows, with them only when a torque is out of its limits "
        "(where none binds, the same solution; faster)",
    )
    qp_diagonal_hessian: bool = param(
        True,
        "the reach task's error as 3 variables with 3 equality rows, so that the QP's Hessian is diagonal "
        "(the same QP once they are eliminated; DAQP then skips its factorization; best with "
        "qp_eq_reduction = false)",
    )
    max_iter: int = param(100, "QP solver iteration limit per solve attempt [-]", 1, 100000)
    max_iter_failing: int = param(
        20,
        "iteration limit of a QP while its failure persists (the hard QP after a relaxed or held step, the "
        "relaxed QP after a held one) [-]",
        1,
        100000,
    )
    eps_inf_failing: float = param(
        1e-4, "proxsuite infeasibility thresholds of a QP while its failure persists [-]", 0.0, 1.0
    )
    wrench_regularization: float = param(
        1e-8, "weight of ‖w‖² on every contact wrench component [1/N², 1/(N·m)²]", 0.0, 1e-2
    )
    regularization: float = param(1e-8, "weight of ‖x‖² (conditioning) [-]", 0.0, 1e-2)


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
        if config.qp_solver not in QP_SOLVERS:
            raise ControllerError(
                f"qp_solver={config.qp_solver!r}: allowed {', '.join(map(repr, QP_SOLVERS))}"
            )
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
        reach = bl.ReachErrorTask if config.qp_diagonal_hessian else bl.ReachTask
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
                bl.WrenchRegularization(nv, config.wrench_regularization),
                bl.Regularization(config.regularization, self.n),
            ],
        )  # fmt: skip
        st = SolverSettings(
            config.eps_abs,
            config.max_iter,
            config.max_iter_failing,
            config.eps_inf_failing,
            eq_reduction=config.qp_eq_reduction,
        )
        b = self.blocks
        self.solver = make_solver(config.qp_solver, b.n, b.n_eq, b.n_in, st)
        self.relaxed_solver = make_solver(config.qp_solver, b.n + b.n_slack, b.n_eq, b.n_in, st)
        self.screened_solver = (
            make_solver(config.qp_solver, b.n, b.n_eq, b.n_in - b.n_lazy, st)
            if config.qp_screen_lazy_rows
            else None
        )
        self.cp_rows = b.rows("capture_point")
        self.cp_slack = b.slack_columns("capture_point")
        self._corner_map = corner_force_map(self.corners - self.centre)
        self._xi = np.zeros(2)  # the estimated capture point [m]
        self.terms = bl.TickTerms.zeros(nominal.nq, nv)
        self.hand_frame = nominal.hand_frame
        self.sole_frames = nominal.sole_frames
        # the Pinocchio terms of a tick in one compiled call, and the views tick_terms takes of them
        self.pin_terms = ModelTerms(self.model, (self.sole_frames[0], self.sole_frames[1]), self.hand_frame)
        pt = self.pin_terms
        self._feet_terms = (
            (pt.J_feet[0], pt.J_feet[1]),
            (pt.a_feet[0], pt.a_feet[1]),
            (pt.H_feet[0], pt.H_feet[1]),
        )
        self._com_terms = (pt.com[0], pt.com[1], pt.com[2])  # the CoM, its velocity, its acceleration
        self.tau_prev = np.zeros(na)
        self.target = np.zeros(3)
        #: outcome of the previous step: the failure mode of :meth:`_solve` while it is not SOLVED
        self._last_status = QPStatus.SOLVED
        # the applied relaxed solution (primal, equality and inequality duals): warm start of the hard QP
        # on the next step while the failure persists
        self._relaxed_xyz = (np.zeros(b.n), np.zeros(b.n_eq), np.zeros(b.n_in))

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
        self.solver.reset()
        self.relaxed_solver.reset()
        if self.screened_solver is not None:
            self.screened_solver.reset()
        self._last_status = QPStatus.SOLVED

    def compute(self, t: float, state: RobotState) -> ControlOutput:
        """One control step: model terms, QP blocks, solve, torques (see the module docstring)."""
        terms = self._terms(state.q, state.v)
        self.blocks.update(terms)
        t0 = time.perf_counter()
        status, iters, slack, x = self._solve()
        solve_time = time.perf_counter() - t0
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
            qp_iterations=iters,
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
        j_feet, a_feet, h_feet = self._feet_terms
        com, com_vel, com_acc = self._com_terms
        alpha, t.gamma = K.tick_terms(
            pt.M, pt.nle, pt.Jcom, com, com_vel, com_acc, j_feet, a_feet, h_feet,
            pt.J_hand, pt.a_hand, pt.p_hand,
            self.centre, self.corners, self.cp_dt, self.cfg.cp_discretization == "exact",
            t.M, t.h, t.jcom_xy, t.com, t.com_vel, t.com_drift, t.jf, t.foot_drift, t.sole_pos, t.sole_rot,
            t.jc, t.points, t.jh, t.hand_drift, t.hand_pos, t.rhs_point, self._xi,
        )  # fmt: skip
        t.ns = support_polygon_rows(t.points, t.B, t.b)
        self._robust_offsets(t, alpha)
        return t

    # ------------------------------------------------------------------ solve
    def _solve(self) -> tuple[QPStatus, int, float, np.ndarray | None]:
        """Solve the hard QP; when it fails, the relaxed QP; when that fails too, nothing (hold).

        While a failure persists from the previous step (the hard QP was infeasible, e.g. robust rows wider
        than the polygon, or a robot already tipping), the hard QP is tried on a budget
        (``max_iter_failing`` iterations and, for proxsuite, its own infeasibility thresholds
        ``eps_inf_failing``), warm started from the applied relaxed solution when there is one. Without
        the budget an infeasible QP runs to ``max_iter`` every step (proxsuite's normal thresholds are set
        low enough never to flag a feasible QP). The relaxed QP has the normal settings, but after a held
        step (below). A feasible QP misjudged in failure mode costs one more relaxed (or held) step; the next
        step tries again.

        After a held step the relaxed QP is on the budget too. A relaxed QP that fails is nearly always
        infeasible (the torque limits cannot be met with the feet's contacts held, on a robot tipping
        over), and DAQP took 126–1271 iterations, 3–23 ms, to say so at each held step: a held step cost
        15–20 normal ones. In the rotor-inertia ablation's trials with the most held steps, all falling, 32
        of the 1433 relaxed QPs after a held step were solved, in 115–741 iterations
        (``docs/performance.md``).

        With ``qp_screen_lazy_rows`` (outside failure mode) the screened QP, without the torque-limit rows,
        is solved first; its solution is kept when it satisfies them (to ``eps_abs``), and is then the full
        QP's. Otherwise the full QP is solved as above (its solver warm started from the last tick it ran).
        """
        last = self._last_status
        failing = last != QPStatus.SOLVED
        warm = self._relaxed_xyz if last == QPStatus.RELAXED else None
        qp = self.blocks.qp
        iters = 0
        sc = self.screened_solver
        if sc is not None and not failing:  # the QP without the lazy rows, kept if it satisfies them
            if sc.solve(self.blocks.screened()) and self.blocks.lazy_violation(sc.x) <= self.cfg.eps_abs:
                return QPStatus.SOLVED, sc.iterations, 0.0, sc.x
            iters = sc.iterations
        if self.solver.solve(qp, budget=failing, warm=warm):
            self._last_status = QPStatus.SOLVED
            return QPStatus.SOLVED, iters + self.solver.iterations, 0.0, self.solver.x
        iters += self.solver.iterations
        relaxed = self.blocks.relaxed(self.cfg.slack_weight)
        r = self.relaxed_solver
        ok = r.solve(relaxed, budget=last == QPStatus.HELD)
        iters += r.iterations
        if ok:
            n = qp.n
            x, y, z = self._relaxed_xyz
            x[:] = r.x[:n]
            y_r, z_r = r.duals()
            y[:] = y_r
            z[:] = z_r
            self._last_status = QPStatus.RELAXED
            slack = float(np.max(r.x[self.cp_slack], initial=0.0))
            return QPStatus.RELAXED, iters, slack, r.x[:n]
        self._last_status = QPStatus.HELD
        return QPStatus.HELD, iters, 0.0, None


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
