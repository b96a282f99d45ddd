r"""Task-space inverse dynamics with capture-point balance constraints (paper §2), solved with proxsuite.

Decision variables ``x = (v̇, f̃)``: base + joint accelerations (nv) and the 3D world-frame forces of the
4 sole corners of each foot (8 points, 24 numbers), scaled by :data:`FORCE_SCALE` (``f = FORCE_SCALE·f̃``)
so that forces and accelerations have comparable magnitudes in the QP. The torques are eliminated as in the
TSID library and recovered from the actuated rows of the dynamics, ``τ = M_a v̇ + h_a − J_{c,a}ᵀ f``.

Equalities (paper eq. 1)
  * floating-base rows of ``M v̇ + h = Sᵀτ + J_cᵀ f``  (6)
  * rigid flat contacts for each sole, 6D (12): ``J_foot v̇ + J̇_foot v = −kp e − kd J_foot v``, with
    ``e`` the sole's placement error from its initial placement (as the TSID library's contact task:
    a rigid contact whose simulated counterpart drifted is pulled back instead of left to drift)

Inequalities
  * linearized friction cones (inner pyramid, μ/√2) and unilateral normal forces, 5 rows per point (1c)
  * torque limits ``|τ| ≤ τ_max``  (1a)
  * joint-acceleration bounds that keep positions and velocities inside their limits (1b, footnote 1,
    viability bound of Del Prete 2018)
  * capture-point inequalities (eq. 2) over the convex hull of the 8 corners, padded to 8 rows

Costs (weighted, paper Table 1): right-hand position task (PD towards the target), joint posture (PD
towards the initial posture), contact moments and tangential forces.

Capture-point discretization: with ``Δt`` the preview horizon (the control period by default),
``'paper'`` is the paper's first-order prediction ``ξ + Δt ξ̇``, which puts ``Δt/ω`` on ``c̈``;
``'exact'`` is the TSID library's exact integration of a constant ``c̈`` over ``Δt``, which puts
``Δt²/2 + Δt/ω`` on ``c̈``. The default is ``'paper'``, because this harness reproduces the paper; at
``Δt = 2 ms`` and ``ω ≈ 3.3 rad/s`` the two coefficients differ by 0.3 %.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from controllers.base import ControllerError, ControlOutput, QPStatus, RobotState
from controllers.polygon import support_polygon
from controllers.qp_backend import proxsuite
from models.nominal import NominalModel

GRAVITY = 9.81  # [m/s²]
FORCE_SCALE = 100.0  # [N] per unit of the force variables
MAX_POLY_ROWS = 8  # the hull of 8 corners has at most 8 edges
INF = 1e20
_SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
#: proxsuite infeasibility thresholds of the hard QP (see ``_new_qp``)
_EPS_INF = 1e-12
#: ``[r]× = [[0, −r_z, r_y], [r_z, 0, −r_x], [−r_y, r_x, 0]]``: its six off-diagonal entries (row, column),
#: each the component ``_SKEW_COMP`` of ``r`` times ``_SKEW_SIGN``
_SKEW_ROWS = np.array([0, 0, 1, 1, 2, 2])
_SKEW_COLS = np.array([1, 2, 0, 2, 0, 1])
_SKEW_COMP = np.array([2, 1, 2, 0, 1, 0])
_SKEW_SIGN = np.array([-1.0, 1.0, 1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class TSIDConfig:
    """Controller parameters (paper Table 1 defaults).

    Attributes:
        dt: control period [s].
        target_offset: hand target minus the initial hand position, world frame [m].  # (3,)
        kp_reach: reaching proportional gain [1/s²].
        kd_reach: reaching derivative gain [1/s]; < 0: 2·sqrt(kp_reach).
        kp_posture: posture proportional gain [1/s²].
        kd_posture: posture derivative gain [1/s]; < 0: 2·sqrt(kp_posture).
        w_reach: reaching weight.
        w_posture: posture weight.
        w_force: contact moment / tangential force weight.
        mu: friction coefficient of the cones.
        kp_contact: gain pulling each sole back to its initial placement [1/s²] (kd = 2·sqrt(kp)).
        max_joint_acc: joint acceleration bound [rad/s²].
        max_joint_vel: joint velocity bound [rad/s].
        cp_discretization: ``'paper'`` or ``'exact'``.
        cp_horizon: Δt of eq. (2) [s]; < 0: the control period.
        cp_margin: the capture-point rows use the support polygon shrunk by this distance [m].
        slack_weight: weight of the capture-point slack in the fallback QP.
        eps_abs: proxsuite absolute tolerance.
        max_iter: proxsuite iteration limit.
        max_iter_failing: iteration limit of a QP (hard or relaxed) while its failure persists.
        eps_inf_failing: proxsuite infeasibility thresholds of a QP while its failure persists.
        regularization: weight of ``‖x‖²`` (conditioning).
    """

    dt: float = 0.002
    target_offset: tuple[float, float, float] = (0.3, 0.0, 0.0)
    kp_reach: float = 10.0
    kd_reach: float = -1.0
    kp_posture: float = 10.0
    kd_posture: float = -1.0
    w_reach: float = 1.0
    w_posture: float = 1e-2
    w_force: float = 1e-5
    mu: float = 0.3
    kp_contact: float = 10.0
    max_joint_acc: float = 10.0
    max_joint_vel: float = 9.14
    cp_discretization: str = "paper"
    cp_horizon: float = -1.0
    cp_margin: float = 0.0
    slack_weight: float = 1e4
    eps_abs: float = 1e-6
    max_iter: int = 100
    max_iter_failing: int = 20
    eps_inf_failing: float = 1e-4
    regularization: float = 1e-8


@dataclass
class _BalanceTerms:
    """Capture-point quantities of one control step (nominal model)."""

    com: np.ndarray  # (3,) [m]
    com_vel: np.ndarray  # (3,) [m/s]
    xi: np.ndarray  # (2,) capture point [m]
    B: np.ndarray  # (ns, 2)
    b: np.ndarray  # (ns,) [m]
    ns: int
    offset: np.ndarray  # (ns,) robust offsets [m]
    polytope: np.ndarray  # (k, 2) capture-point polytope [m]


def joint_acceleration_bounds(
    q: np.ndarray,
    dq: np.ndarray,
    q_min: np.ndarray,
    q_max: np.ndarray,
    v_max: np.ndarray,
    a_max: float,
    dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Acceleration bounds keeping joint positions and velocities inside their limits (Del Prete 2018).

    The upper bound is the minimum of: ``a_max``; the velocity bound ``(v_max − q̇)/Δt``; the position bound
    ``2(q_max − q − Δt q̇)/Δt²``; and the viability bound — after the step the joint must still be able to
    stop before ``q_max`` decelerating at ``a_max``: ``(q̇ + Δt q̈)² ≤ 2 a_max (q_max − q − Δt q̇ − Δt² q̈/2)``,
    whose larger root is ``(−(2q̇ + a_max Δt) + sqrt(a_max²Δt² + 4 a_max Δt q̇ + 8 a_max (q_max − q − Δt q̇)))
    / (2Δt)``. The lower bound is symmetric. Where the bounds conflict (a state already beyond a limit),
    the lower bound is lowered to the upper one so the QP stays feasible.

    Args:
        q: joint positions [rad].  # (na,)
        dq: joint velocities [rad/s].  # (na,)
        q_min: lower position limits [rad].  # (na,)
        q_max: upper position limits [rad].  # (na,)
        v_max: velocity limits [rad/s].  # (na,)
        a_max: acceleration limit [rad/s²].
        dt: control period [s].

    Returns:
        Lower and upper acceleration bounds [rad/s²].  # (na,), (na,)
    """
    # both sides in one pass over stacked vectors: the lower bound is the mirrored joint's upper bound
    # (elementwise, so each entry is computed exactly as by two separate calls)
    n = len(q)
    both = _upper_acceleration_bound(
        np.concatenate((q, -q)),
        np.concatenate((dq, -dq)),
        np.concatenate((q_max, -q_min)),
        np.concatenate((v_max, v_max)),
        a_max,
        dt,
    )
    ub = both[:n]
    return np.minimum(-both[n:], ub), ub


def _upper_acceleration_bound(
    q: np.ndarray, dq: np.ndarray, q_max: np.ndarray, v_max: np.ndarray, a_max: float, dt: float
) -> np.ndarray:
    """Upper bound of :func:`joint_acceleration_bounds` [rad/s²] (the lower one: the mirrored joint's)."""
    room = q_max - q - dt * dq  # [rad] left after coasting one step
    ub = np.minimum(a_max, (v_max - dq) / dt)
    ub = np.minimum(ub, 2.0 * room / (dt * dt))
    disc = a_max * a_max * dt * dt + 4.0 * a_max * dt * dq + 8.0 * a_max * room
    viable = (-(2.0 * dq + a_max * dt) + np.sqrt(np.maximum(disc, 0.0))) / (2.0 * dt)
    return np.minimum(ub, np.where(disc >= 0.0, viable, -a_max))


def _index(idx: np.ndarray) -> slice | np.ndarray:
    """``idx`` as a slice when it is a contiguous increasing range (a view instead of a copy), else as is."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


class TSIDController:
    """The classic TSID controller with capture-point inequalities (paper §2).

    Subclasses change only :meth:`_robust_offsets` (the robust controllers lower each capture-point row
    by the worst case of its uncertain term, :mod:`controllers.robust`).

    Args:
        nominal: the nominal model.
        config: controller parameters.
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
        self.corners = nominal.robot.sole_corners()  # (4, 3) sole frame
        self.nc = 2 * len(self.corners)
        self.nf = 3 * self.nc
        self.n = nv + self.nf
        self.n_eq = 6 + 12
        self.n_fric = 5 * self.nc
        self.r_tau = self.n_fric
        self.r_acc = self.r_tau + na
        self.r_cp = self.r_acc + na
        self.n_in = self.r_cp + MAX_POLY_ROWS
        self.dt = config.dt
        self.cp_dt = config.cp_horizon if config.cp_horizon > 0 else config.dt
        self.kd_reach = config.kd_reach if config.kd_reach >= 0 else 2.0 * math.sqrt(config.kp_reach)
        self.kd_contact = 2.0 * math.sqrt(config.kp_contact)
        self.kd_posture = config.kd_posture if config.kd_posture >= 0 else 2.0 * math.sqrt(config.kp_posture)
        lim = nominal.limits
        self.q_min, self.q_max = lim.lower, lim.upper
        self.v_max = np.minimum(lim.velocity, config.max_joint_vel)
        self.tau_max = lim.effort
        # actuated joints in v and in q (slices for a free-flyer robot: the last na entries)
        self._ia = _index(nominal.idx_v)
        self._iq = _index(nominal.idx_q)

        # QP data, allocated once and filled in place
        self.H = np.zeros((self.n, self.n))
        self.g = np.zeros(self.n)
        self.A = np.zeros((self.n_eq, self.n))
        self.b = np.zeros(self.n_eq)
        self.C = np.zeros((self.n_in, self.n))
        self.lo = np.full(self.n_in, -INF)
        self.up = np.full(self.n_in, INF)
        self.M = np.zeros((nv, nv))
        self.Jc = np.zeros((3 * self.nc, nv))  # point Jacobians, world frame
        self.Jfeet = np.zeros((12, nv))
        # flat indices of M's strict lower triangle and of its transposed (upper) entries: Pinocchio fills
        # the upper triangle only
        low_r, low_c = np.tril_indices(nv, -1)
        self._m_low = low_r * nv + low_c
        self._m_up = low_c * nv + low_r
        self._m_flat = self.M.reshape(-1)  # a view of M
        # [r]× of the 4 corners of a sole, refilled in place (the _SKEW_* entries)
        self._skew4 = np.zeros((len(self.corners), 3, 3))
        self._corners_t = np.ascontiguousarray(self.corners.T)  # (3, 4)
        self._diag = np.diag_indices(self.n)
        self._zero_v = np.zeros(nv)
        # force-cost selection ``wsel`` (10, nf), already scaled by FORCE_SCALE: per sole, the tangential
        # rows (constant) and the moment rows ``[r_j]×`` of its corners, refilled every tick in place
        self._wsel = np.zeros((10, self.nf))
        self._wsel_r = np.zeros((2, 4, 3))  # corner minus sole origin [m]
        rows, cols = [], []
        for i in range(2):
            for k in range(4):
                c = 3 * (4 * i + k)
                self._wsel[5 * i, c] = self._wsel[5 * i + 1, c + 1] = FORCE_SCALE
                # the moment rows 5i+2..5i+4 hold [r_j]× (the _SKEW_* entries) over the corner's columns
                rows.append(5 * i + 2 + _SKEW_ROWS)
                cols.append(c + _SKEW_COLS)
        self._wsel_rows = np.concatenate(rows)
        self._wsel_cols = np.concatenate(cols)
        self._wsel_scale = FORCE_SCALE * _SKEW_SIGN
        self._wsel_vals = np.zeros((8, 6))
        mu_ = config.mu / math.sqrt(2.0)
        for k in range(self.nc):
            c = nv + 3 * k
            r = 5 * k
            self.C[r + 0, c : c + 3] = [1.0, 0.0, -mu_]
            self.C[r + 1, c : c + 3] = [-1.0, 0.0, -mu_]
            self.C[r + 2, c : c + 3] = [0.0, 1.0, -mu_]
            self.C[r + 3, c : c + 3] = [0.0, -1.0, -mu_]
            self.C[r + 4, c : c + 3] = [0.0, 0.0, -1.0]
            self.up[r : r + 5] = 0.0
        for k in range(na):
            self.C[self.r_acc + k, int(nominal.idx_v[k])] = 1.0

        self.qp = self._new_qp(self.n, self.n_in)
        # relaxed QP: x plus one free slack per capture-point row (8) and per joint-acceleration row (na)
        nr = self.n + MAX_POLY_ROWS + na
        self.Hr = np.zeros((nr, nr))
        self.Hr[np.arange(self.n, nr), np.arange(self.n, nr)] = config.slack_weight
        self.gr = np.zeros(nr)
        self.Ar = np.zeros((self.n_eq, nr))
        self.Cr = np.zeros((self.n_in, nr))
        self.Cr[self.r_cp : self.r_cp + MAX_POLY_ROWS, self.n : self.n + MAX_POLY_ROWS] = -np.eye(
            MAX_POLY_ROWS
        )
        self.Cr[self.r_acc : self.r_acc + na, self.n + MAX_POLY_ROWS :] = np.eye(na)
        self.qp_relax = self._new_qp(nr, self.n_in)
        self._qp_data = (self.H, self.g, self.A, self.b, self.C, self.lo, self.up)
        self._relax_data = (self.Hr, self.gr, self.Ar, self.b, self.Cr, self.lo, self.up)
        self._qp_initialized = False
        self._relax_initialized = False
        #: outcome of the previous step: the failure mode of :meth:`_solve` while it is not SOLVED
        self._last_status = QPStatus.SOLVED
        # the applied relaxed solution (primal, equality and inequality duals): warm start of the hard QP
        # on the next step while the failure persists
        self._relaxed_xyz = (np.zeros(self.n), np.zeros(self.n_eq), np.zeros(self.n_in))
        self.tau_prev = np.zeros(na)
        self.q_posture = nominal.q_ref[nominal.idx_q].copy()
        self.target = np.zeros(3)
        self.hand_frame = nominal.hand_frame
        self.sole_frames = nominal.sole_frames
        self._set_foot_ref([pin.SE3.Identity() for _ in self.sole_frames])
        self._err = np.zeros(6)  # a sole's placement error [m, rad]
        self._sole_p = [np.zeros(3) for _ in self.sole_frames]  # the soles' origins this tick [m]

    def _set_foot_ref(self, refs: list[pin.SE3]) -> None:
        """The soles' reference placements, with their translations and transposed rotations (views)."""
        self.foot_ref = refs
        self._foot_ref_p = [ref.translation for ref in refs]
        self._foot_ref_rt = [ref.rotation.T for ref in refs]

    def _new_qp(self, n: int, n_in: int) -> Any:
        qp = proxsuite.proxqp.dense.QP(n, self.n_eq, n_in)
        qp.settings.eps_abs = self.cfg.eps_abs
        qp.settings.eps_rel = 0.0
        qp.settings.max_iter = self.cfg.max_iter
        qp.settings.max_iter_in = 10
        # proxsuite's default infeasibility thresholds (1e-4) flag these QPs infeasible after one or two
        # iterations although they are feasible (measured: re-solved with 1e-12 they converge in ~10)
        qp.settings.eps_primal_inf = _EPS_INF
        qp.settings.eps_dual_inf = _EPS_INF
        qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        qp.settings.verbose = False
        return qp

    # ------------------------------------------------------------------ interface
    def reset(self, state: RobotState) -> None:
        """Posture reference := ``state``'s joints; hand target := initial hand position + offset."""
        pin.framesForwardKinematics(self.model, self.data, state.q)
        self.q_posture = state.q[self.nom.idx_q].copy()
        self.target = self.data.oMf[self.hand_frame].translation + np.asarray(self.cfg.target_offset)
        self.tau_prev = pin.rnea(self.model, self.data, state.q, state.v, np.zeros(self.nv))[self.nom.idx_v]
        self._set_foot_ref([self.data.oMf[f].copy() for f in self.sole_frames])
        self._qp_initialized = False
        self._relax_initialized = False
        self._last_status = QPStatus.SOLVED

    def compute(self, t: float, state: RobotState) -> ControlOutput:
        """One control step: Pinocchio terms, QP build, solve, torques (see module docstring)."""
        q, v = state.q, state.v
        cp = self._build(q, v)
        t0 = time.perf_counter()
        status, iters, slack, x = self._solve()
        solve_time = time.perf_counter() - t0
        nv = self.nv
        if x is None:
            tau = self.tau_prev.copy()
            dv = np.zeros(nv)
            f = np.zeros(self.nf)
        else:
            dv = x[:nv].copy()
            f = FORCE_SCALE * x[nv : nv + self.nf]
            # index arrays, not the slice views: the strided view takes another BLAS path, which rounds
            # differently (measured: a changed trial)
            ia = self.nom.idx_v
            tau = self.M[ia] @ dv + self.h[ia] - self.Jc[:, ia].T @ f
            self.tau_prev = tau
        return ControlOutput(
            tau=tau,
            dv=dv,
            contact_points=self.points.copy(),
            contact_forces=f.reshape(self.nc, 3),
            com=cp.com,
            com_vel=cp.com_vel,
            capture_point=cp.xi,
            polygon_B=cp.B,
            polygon_b=cp.b,
            cp_rows_A=self.C[self.r_cp : self.r_cp + cp.ns, :nv].copy(),
            cp_rows_u=self.up[self.r_cp : self.r_cp + cp.ns].copy(),
            robust_offset=cp.offset,
            hand_pos=self.hand_pos.copy(),
            qp_status=status,
            qp_iterations=iters,
            qp_solve_time=solve_time,
            slack=slack,
            cp_polytope=cp.polytope,
        )

    # ------------------------------------------------------------------ QP construction
    def _robust_offsets(
        self, B: np.ndarray, com: np.ndarray, com_vel: np.ndarray, alpha: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-row robust offsets (zero for the classic) and the bounded point's polytope, for drawing.

        The offsets [m] are subtracted from the rows' right-hand side; the polytope's vertices are
        displacements from the nominal point [m].

        Args:
            B: support-polygon rows.  # (ns, 2)
            com: nominal CoM [m].  # (3,)
            com_vel: nominal CoM velocity [m/s].  # (3,)
            alpha: ``α = Δt + 1/ω`` of eq. (2) [s].
        """
        return np.zeros(len(B)), np.zeros((0, 2))

    def _build(self, q: np.ndarray, v: np.ndarray) -> _BalanceTerms:
        model, data, nv, cfg = self.model, self.data, self.nv, self.cfg
        pin.computeAllTerms(model, data, q, v)
        self.M[:] = data.M
        mf = self._m_flat
        mf[self._m_low] = mf[self._m_up]
        self.h = data.nle.copy()
        jcom_xy = data.Jcom[:2].copy()
        pin.forwardKinematics(model, data, q, v, self._zero_v)
        pin.updateFramePlacements(model, data)
        pin.centerOfMass(model, data, pin.KinematicLevel.ACCELERATION, False)
        com = data.com[0].copy()
        com_vel = data.vcom[0].copy()
        acom_drift = data.acom[0].copy()

        # contacts: feet Jacobians (6D, LOCAL_WORLD_ALIGNED), corner points
        points = np.empty((self.nc, 3))
        for i, fid in enumerate(self.sole_frames):
            jf = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
            self.Jfeet[6 * i : 6 * i + 6] = jf
            oMf = data.oMf[fid]
            p_sole, rot = oMf.translation, oMf.rotation
            self._sole_p[i] = p_sole
            drift = pin.getFrameAcceleration(model, data, fid, pin.LOCAL_WORLD_ALIGNED).vector
            # J v̇ = −J̇ v − kp e − kd J v: the sole is held at its initial placement (TSID's contact task)
            err = self._err
            np.subtract(p_sole, self._foot_ref_p[i], out=err[:3])
            err[3:] = pin.log3(rot @ self._foot_ref_rt[i])
            self.A[6 + 6 * i : 12 + 6 * i, :nv] = jf
            self.b[6 + 6 * i : 12 + 6 * i] = -drift - cfg.kp_contact * err - self.kd_contact * (jf @ v)
            # the sole's corners: p + R c_k, and their point Jacobians J_v − [R c_k]× J_ω, all 4 at once
            r = (rot @ self._corners_t).T  # (4, 3) [m]
            nk = len(r)
            np.add(p_sole, r, out=points[nk * i : nk * i + nk])
            S = self._skew4
            S[:, _SKEW_ROWS, _SKEW_COLS] = r[:, _SKEW_COMP] * _SKEW_SIGN
            jc = self.Jc[3 * nk * i : 3 * nk * (i + 1)].reshape(nk, 3, nv)
            np.subtract(jf[:3], (S.reshape(3 * nk, 3) @ jf[3:]).reshape(nk, 3, nv), out=jc)
        self.points = points
        # base dynamics rows: M_u v̇ − J_c,uᵀ f = −h_u
        self.A[:6, :nv] = self.M[:6]
        self.A[:6, nv:] = -FORCE_SCALE * self.Jc[:, :6].T
        self.b[:6] = -self.h[:6]

        # torque limits
        ia = self._ia
        rt = self.r_tau
        self.C[rt : rt + self.na, :nv] = self.M[ia]
        self.C[rt : rt + self.na, nv:] = -FORCE_SCALE * self.Jc[:, ia].T
        self.lo[rt : rt + self.na] = -self.tau_max - self.h[ia]
        self.up[rt : rt + self.na] = self.tau_max - self.h[ia]

        # joint acceleration bounds
        lb, ub = joint_acceleration_bounds(
            q[self._iq], v[ia], self.q_min, self.q_max, self.v_max, cfg.max_joint_acc, self.dt
        )
        self.lo[self.r_acc : self.r_acc + self.na] = lb
        self.up[self.r_acc : self.r_acc + self.na] = ub

        # capture-point inequalities, eq. (2)
        z_floor = float(np.add.reduce(points[:, 2])) / self.nc  # = np.mean, without its overhead
        omega = math.sqrt(GRAVITY / max(com[2] - z_floor, 1e-3))
        xi = com[:2] + com_vel[:2] / omega
        dt = self.cp_dt
        alpha = dt + 1.0 / omega
        gamma = dt / omega if cfg.cp_discretization == "paper" else 0.5 * dt * dt + dt / omega
        _, B, bb = support_polygon(points[:, :2])
        ns = len(B)
        offset, polytope = self._robust_offsets(B, com, com_vel, alpha)
        polytope = polytope + xi  # displacements → capture points around the estimate
        rc = self.r_cp
        self.C[rc : rc + MAX_POLY_ROWS] = 0.0
        self.C[rc : rc + ns, :nv] = gamma * B @ jcom_xy
        self.up[rc : rc + MAX_POLY_ROWS] = INF
        self.up[rc : rc + ns] = (
            bb - cfg.cp_margin - B @ (com[:2] + alpha * com_vel[:2] + gamma * acom_drift[:2]) - offset
        )
        self.lo[rc : rc + MAX_POLY_ROWS] = -INF

        # costs
        self.H[:] = 0.0
        self.g[:] = 0.0
        # reaching: ‖J_h v̇ + J̇_h v − ẍ_des‖²
        jh = pin.getFrameJacobian(model, data, self.hand_frame, pin.LOCAL_WORLD_ALIGNED)[:3]
        hand_drift = pin.getFrameClassicalAcceleration(
            model, data, self.hand_frame, pin.LOCAL_WORLD_ALIGNED
        ).linear
        self.hand_pos = data.oMf[self.hand_frame].translation.copy()
        hand_vel = jh @ v
        a_des = cfg.kp_reach * (self.target - self.hand_pos) - self.kd_reach * hand_vel
        self.H[:nv, :nv] += cfg.w_reach * jh.T @ jh
        self.g[:nv] -= cfg.w_reach * jh.T @ (a_des - hand_drift)
        # posture: ‖q̈_a − (kp (q* − q) − kd q̇)‖²
        qa = q[self._iq]
        post = cfg.kp_posture * (self.q_posture - qa) - self.kd_posture * v[ia]
        iv = self.nom.idx_v
        self.H[iv, iv] += cfg.w_posture  # the diagonal entries of the actuated joints
        self.g[ia] -= cfg.w_posture * post
        # contact tangential forces and moments about each sole origin
        wsel, r = self._wsel, self._wsel_r
        for i, p_sole in enumerate(self._sole_p):
            np.subtract(points[4 * i : 4 * i + 4], p_sole, out=r[i])
        vals = self._wsel_vals
        np.take(r.reshape(8, 3), _SKEW_COMP, axis=1, out=vals)
        vals *= self._wsel_scale  # ±FORCE_SCALE: the same products as scaling [r]× (negation is exact)
        wsel[self._wsel_rows, self._wsel_cols] = vals.ravel()
        self.H[nv:, nv:] += cfg.w_force * wsel.T @ wsel
        self.H[self._diag] += cfg.regularization
        return _BalanceTerms(com, com_vel, xi, B, bb, ns, offset, polytope)

    def _solve(self) -> tuple[QPStatus, int, float, np.ndarray | None]:
        """Solve the hard QP; when it fails, the relaxed QP; when that fails too, nothing (hold).

        While a failure persists from the previous step (the hard QP was infeasible, e.g. robust rows wider
        than the polygon, or a robot already tipping), the hard QP is first tried on a budget:
        ``max_iter_failing`` iterations and proxsuite's own infeasibility thresholds ``eps_inf_failing``
        (its defaults), warm started from the applied relaxed solution when there is one. The relaxed QP
        always has the normal settings (it is infeasible only when the torque limits or the friction cones
        cannot be met, which the robot as built, with its rotor inertia, seldom reaches; with the same
        budget it gave up on feasible relaxed QPs). Without the budget an infeasible hard QP runs to
        ``max_iter``
        (≈ 1000 inner iterations, ≈ 80 ms) every step, because the thresholds used otherwise (1e-12) are
        set low enough never to flag a feasible QP (at 1e-4 proxsuite flags about half of the feasible
        warm-started QPs of a standing trial as infeasible). A feasible QP misjudged in failure mode costs
        one more relaxed (or held) step, and the next step tries again.
        """
        qp, last = self.qp, self._last_status
        failing = last != QPStatus.SOLVED
        warm = self._relaxed_xyz if last == QPStatus.RELAXED else None
        self._run(qp, self._qp_data, self._qp_initialized, budget=failing, warm=warm)
        self._qp_initialized = True
        iters = int(qp.results.info.iter)
        if qp.results.info.status != _SOLVED and not failing:
            # a warm start from a far-away previous solution can stall at max_iter: retry cold once
            # (not while the failure persists from the previous step: then it is infeasibility, and the
            # cold retry only costs time)
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
            qp.solve()
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            iters += int(qp.results.info.iter)
        if qp.results.info.status == _SOLVED:
            self._last_status = QPStatus.SOLVED
            return QPStatus.SOLVED, iters, 0.0, qp.results.x
        # fallback: capture-point rows and joint-acceleration bounds relaxed by penalized slacks
        n = self.n
        self.Hr[:n, :n] = self.H
        self.gr[:n] = self.g
        self.Ar[:, :n] = self.A
        self.Cr[:, :n] = self.C
        r = self.qp_relax
        self._run(r, self._relax_data, self._relax_initialized, budget=False)
        self._relax_initialized = True
        iters += int(r.results.info.iter)
        if r.results.info.status == _SOLVED:
            res = r.results
            x, y, z = self._relaxed_xyz
            x[:] = res.x[:n]
            y[:] = res.y
            z[:] = res.z
            self._last_status = QPStatus.RELAXED
            slack = float(np.max(res.x[n : n + MAX_POLY_ROWS], initial=0.0))
            return QPStatus.RELAXED, iters, slack, res.x[:n]
        self._last_status = QPStatus.HELD
        return QPStatus.HELD, iters, 0.0, None

    def _run(
        self,
        qp: Any,
        data: tuple[np.ndarray, ...],
        initialized: bool,
        budget: bool,
        warm: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """Load ``data`` (init the first time, update after) and solve ``qp``.

        Args:
            qp: the proxsuite QP.
            data: ``(H, g, A, b, C, lo, up)``.
            initialized: ``qp`` was initialized before.
            budget: solve with the failure-mode settings (``max_iter_failing``, ``eps_inf_failing``).
            warm: with ``budget``, an explicit warm start ``(x, y, z)``; None: the previous result.
        """
        if initialized:
            qp.update(*data)
        else:
            qp.init(*data)
        if not budget:
            qp.solve()
            return
        st, cfg = qp.settings, self.cfg
        st.max_iter = cfg.max_iter_failing
        st.eps_primal_inf = st.eps_dual_inf = cfg.eps_inf_failing
        try:
            if warm is None:
                qp.solve()
            else:
                st.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
                qp.solve(*warm)
        finally:
            st.max_iter = cfg.max_iter
            st.eps_primal_inf = st.eps_dual_inf = _EPS_INF
            st.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
