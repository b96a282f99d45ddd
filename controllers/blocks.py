r"""The blocks of the TSID QP (paper §2, eqs. 1–2, and §3, eq. 3b), each owning its rows.

Decision variables ``x = (v̇, w̃)``: base + joint accelerations (``nv``) and, per foot, the 6D contact wrench
``w_k = s w̃_k`` (``s`` = :data:`WRENCH_SCALE`, so that wrenches and accelerations have comparable
magnitudes), expressed in the sole frame at the centre of the sole rectangle: ``(f_x, f_y, f_z, τ_x, τ_y,
τ_z)``. A wrench does the generalized force ``J_{c,k}ᵀ w_k``, with ``J_{c,k}`` the LOCAL Jacobian of the
rectangle's centre. The torques are eliminated as in the TSID library and recovered from the actuated rows
of the dynamics, ``τ = M_a v̇ + h_a − Σ_k J_{c,k,a}ᵀ w_k``.

The 4 sole corners with linearized friction pyramids (paper (1c)) and the 6D wrench in its contact
wrench cone are the same set of contact forces: the cone of a rectangle with friction pyramids has the
closed form of Caron, Pham & Nakamura (2015), 16 rows per foot (:func:`contact_wrench_cone`, tested
against the corner-force LP). The wrench is unique where corner forces are not (8 of their 24 directions
change no wrench), so the QP is well posed.

=========================  ========  ======  ====================================================
block                      kind      rows    math
=========================  ========  ======  ====================================================
``dynamics``               eq        6       ``M_u v̇ − Σ_k J_{c,k,u}ᵀ w_k = −h_u`` (eq. 1)
``contacts``               eq        12      ``J_k v̇ = −J̇_k v − kp e_k − kd J_k v``
``friction``               ineq      32      ``U w_k ≤ 0``, the contact wrench cone (1c)
``torque_limits``          ineq      na      ``|M_a v̇ + h_a − Σ_k J_{c,k,a}ᵀ w_k| ≤ τ_max`` (1a)
``joint_acceleration``     ineq      na      ``v̇⁻ ≤ v̇_a ≤ v̇⁺`` (1b), relaxable
``capture_point``          ineq      8       eq. (2) (robust: minus eq. 5's offset), relaxable
``reach``                  cost              ``w_reach ‖J_h v̇ + J̇_h v − ẍ_des‖²``
``reach`` (error form)     eq        3       ``J_h v̇ − e = ẍ_des − J̇_h v``, cost ``w_reach ‖e‖²``
``posture``                cost              ``w_post ‖v̇_a − (kp (q* − q) − kd q̇)‖²``
``contact_force``          cost              ``w_force Σ_k ‖(f_x, f_y, τ_x, τ_y, τ_z)_k‖²``
``wrench_regularization``  cost              ``ε_w Σ_k ‖w_k‖²``
``regularization``         cost              ``ε ‖x‖²`` (conditioning)
=========================  ========  ======  ====================================================

(All costs carry the ½ of the QP's ``½ xᵀHx + gᵀx``.) The reach task comes in one of two forms: a cost
(:class:`ReachTask`), or with its error ``e`` as 3 variables of its own (:class:`ReachErrorTask`, the
controllers' ``solver.diagonal_hessian``): the same QP once ``e`` is eliminated, with a diagonal Hessian.
Each block's per-tick numbers come from a compiled kernel of :mod:`balance_harness.controllers.kernels`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from balance_harness.controllers import kernels as K
from balance_harness.controllers.qp import INF, BlockBase, QPData

WRENCH_SCALE = 100.0  # [N] or [N·m] per unit of the wrench variables
#: the support polygon of 8 sole corners has at most 8 edges
MAX_POLY_ROWS = 8


@dataclass
class TickTerms:
    """The model quantities of one control tick (nominal model), read by the blocks.

    Attributes:
        q: configuration.  # (nq,)
        v: velocity.  # (nv,)
        M: mass matrix (with the rotor inertia), symmetric.  # (nv, nv)
        h: bias forces ``C(q, v) v + g(q)`` [N, N·m].  # (nv,)
        jf: feet Jacobians at the sole origins, LOCAL_WORLD_ALIGNED.  # (2, 6, nv)
        foot_drift: the feet's spatial acceleration at ``v̇ = 0``, ``J̇ v`` (LOCAL_WORLD_ALIGNED).  # (2, 6)
        sole_pos: sole origins [m].  # (2, 3)
        sole_rot: sole rotations.  # (2, 3, 3)
        jc: wrench Jacobians (LOCAL, at the rectangles' centres).  # (2, 6, nv)
        points: the 8 sole corners, world [m].  # (8, 3)
        jh: hand Jacobian (linear, LOCAL_WORLD_ALIGNED).  # (3, nv)
        hand_drift: hand classical acceleration at ``v̇ = 0`` [m/s²].  # (3,)
        hand_pos: hand position [m].  # (3,)
        jcom_xy: CoM Jacobian, xy rows.  # (2, nv)
        com: CoM [m].  # (3,)
        com_vel: CoM velocity [m/s].  # (3,)
        com_drift: CoM acceleration at ``v̇ = 0``, ``J̇_com v`` [m/s²].  # (3,)
        B: support polygon rows, unit outward normals (first ``ns``).  # (8, 2)
        b: their offsets [m].  # (8,)
        ns: polygon rows in use.
        gamma: the coefficient of ``c̈`` in eq. (2) [s²].
        rhs_point: ``c + α ċ + γ J̇_com v`` (xy) [m].  # (2,)
        offsets: robust offsets per polygon row [m] (zeros for the classic controller).  # (8,)
    """

    q: np.ndarray
    v: np.ndarray
    M: np.ndarray
    h: np.ndarray
    jf: np.ndarray
    foot_drift: np.ndarray
    sole_pos: np.ndarray
    sole_rot: np.ndarray
    jc: np.ndarray
    points: np.ndarray
    jh: np.ndarray
    hand_drift: np.ndarray
    hand_pos: np.ndarray
    jcom_xy: np.ndarray
    com: np.ndarray
    com_vel: np.ndarray
    com_drift: np.ndarray
    B: np.ndarray
    b: np.ndarray
    ns: int = 0
    gamma: float = 0.0
    rhs_point: np.ndarray = field(default_factory=lambda: np.zeros(2))
    offsets: np.ndarray = field(default_factory=lambda: np.zeros(MAX_POLY_ROWS))

    @staticmethod
    def zeros(nq: int, nv: int) -> TickTerms:
        """Buffers of the right sizes, all zero (the sole rotations the identity).

        Args:
            nq: configuration size.
            nv: velocity size.
        """
        return TickTerms(
            q=np.zeros(nq),
            v=np.zeros(nv),
            M=np.zeros((nv, nv)),
            h=np.zeros(nv),
            jf=np.zeros((2, 6, nv)),
            foot_drift=np.zeros((2, 6)),
            sole_pos=np.zeros((2, 3)),
            sole_rot=np.tile(np.eye(3), (2, 1, 1)),
            jc=np.zeros((2, 6, nv)),
            points=np.zeros((8, 3)),
            jh=np.zeros((3, nv)),
            hand_drift=np.zeros(3),
            hand_pos=np.zeros(3),
            jcom_xy=np.zeros((2, nv)),
            com=np.zeros(3),
            com_vel=np.zeros(3),
            com_drift=np.zeros(3),
            B=np.zeros((MAX_POLY_ROWS, 2)),
            b=np.zeros(MAX_POLY_ROWS),
        )


def contact_wrench_cone(half_x: float, half_y: float, mu: float) -> np.ndarray:
    """The contact wrench cone of a rectangle with friction pyramids, ``U w ≤ 0`` (Caron et al. 2015).

    The wrenches ``w = (f, τ)``, at the rectangle's centre in its frame, that four corner forces
    ``(±X, ±Y, 0)`` with ``|f_x|, |f_y| ≤ μ f_z`` can produce: ``|f_x|, |f_y| ≤ μ f_z``, ``|τ_x| ≤ Y f_z``,
    ``|τ_y| ≤ X f_z`` (the centre of pressure inside the rectangle), and
    ``τ_min ≤ τ_z ≤ τ_max`` with ``τ_min = −μ(X+Y) f_z + |Y f_x − μ τ_x| + |X f_y − μ τ_y|`` and
    ``τ_max = μ(X+Y) f_z − |Y f_x + μ τ_x| − |X f_y + μ τ_y|`` (each absolute value is two rows).

    Args:
        half_x: half length of the rectangle along its x axis, ``X`` [m].
        half_y: half width along y, ``Y`` [m].
        mu: friction coefficient of the pyramids [-].

    Returns:
        ``U``, one row per inequality.  # (16, 6)
    """
    x, y, m = half_x, half_y, mu
    rows = [
        [1, 0, -m, 0, 0, 0],
        [-1, 0, -m, 0, 0, 0],
        [0, 1, -m, 0, 0, 0],
        [0, -1, -m, 0, 0, 0],
        [0, 0, -y, 1, 0, 0],
        [0, 0, -y, -1, 0, 0],
        [0, 0, -x, 0, 1, 0],
        [0, 0, -x, 0, -1, 0],
    ]
    for s1, s2 in itertools.product((1.0, -1.0), repeat=2):
        # τ_z ≥ τ_min:  s1 (Y f_x − μ τ_x) + s2 (X f_y − μ τ_y) − μ (X+Y) f_z − τ_z ≤ 0
        rows.append([s1 * y, s2 * x, -m * (x + y), -s1 * m, -s2 * m, -1.0])
        # τ_z ≤ τ_max:  s1 (Y f_x + μ τ_x) + s2 (X f_y + μ τ_y) − μ (X+Y) f_z + τ_z ≤ 0
        rows.append([s1 * y, s2 * x, -m * (x + y), s1 * m, s2 * m, 1.0])
    return np.array(rows, dtype=float)


# ---------------------------------------------------------------------------------------------------------
# equalities


class BaseDynamics(BlockBase):
    """The floating-base rows of the dynamics (eq. 1): ``M_u v̇ − Σ_k J_{c,k,u}ᵀ w_k = −h_u``."""

    name = "dynamics"
    kind = "eq"

    def __init__(self) -> None:
        self.n_rows = 6

    def update(self, terms: TickTerms, qp: QPData, rows: slice) -> None:
        """Rows from ``M``, ``h`` and the wrench Jacobians."""
        K.base_dynamics_rows(terms.M, terms.h, terms.jc, WRENCH_SCALE, qp.A[rows], qp.b[rows])


class RigidContacts(BlockBase):
    """Both soles held rigid: ``J_k v̇ = −J̇_k v − kp e_k − kd J_k v`` (6 rows per foot).

    Args:
        kp: stiffness pulling a sole back to its reference placement [1/s²] (``kd = 2 sqrt(kp)``).

    Attributes:
        ref_pos: the soles' reference origins, set by the controller at reset [m].  # (2, 3)
        ref_rot: their reference rotations.  # (2, 3, 3)
    """

    name = "contacts"
    kind = "eq"

    def __init__(self, kp: float) -> None:
        self.n_rows = 12
        self.kp = kp
        self.kd = 2.0 * math.sqrt(kp)
        self.ref_pos = np.zeros((2, 3))
        self.ref_rot = np.tile(np.eye(3), (2, 1, 1))

    def update(self, terms: TickTerms, qp: QPData, rows: slice) -> None:
        """Rows from the feet Jacobians, drifts and placement errors."""
        nv = terms.jf.shape[2]
        K.rigid_contact_rows(
            terms.jf, terms.foot_drift, terms.v, terms.sole_pos, terms.sole_rot, self.ref_pos, self.ref_rot,
            self.kp, self.kd, qp.A[rows, :nv], qp.b[rows],
        )  # fmt: skip


# ---------------------------------------------------------------------------------------------------------
# inequalities


class ContactWrenchCones(BlockBase):
    """The friction constraints (1c): each foot's wrench in its contact wrench cone (constant rows).

    Args:
        nv: velocity size (the wrench columns start there).
        half_x: half length of the sole rectangle [m].
        half_y: half width [m].
        mu: friction coefficient of the pyramids [-].
    """

    name = "friction"
    kind = "ineq"
    dynamic = False

    def __init__(self, nv: int, half_x: float, half_y: float, mu: float) -> None:
        self.nv = nv
        self.U = contact_wrench_cone(half_x, half_y, mu)  # (16, 6)
        self.n_rows = 2 * len(self.U)

    def setup(self, qp: QPData, rows: slice) -> None:
        """``U w̃_k ≤ 0`` (the cone is invariant to the scale ``s``)."""
        nu = len(self.U)
        for k in range(2):
            r = slice(rows.start + nu * k, rows.start + nu * (k + 1))
            qp.C[r, self.nv + 6 * k : self.nv + 6 * k + 6] = self.U
            qp.lo[r] = -INF
            qp.up[r] = 0.0


class TorqueLimits(BlockBase):
    """Eq. (1a): ``|τ| ≤ τ_max``, ``τ = M_a v̇ + h_a − Σ_k J_{c,k,a}ᵀ w_k``.

    Args:
        ia: actuated joints' indices in ``v``.  # (na,)
        tau_max: torque limits [N·m].  # (na,)
    """

    name = "torque_limits"
    kind = "ineq"
    lazy = True  # rarely active: left out of the screened QP (``solver.screen_lazy_rows``)

    def __init__(self, ia: np.ndarray, tau_max: np.ndarray) -> None:
        self.ia = np.ascontiguousarray(ia, dtype=np.int64)
        self.tau_max = np.array(tau_max, dtype=float)  # a copy: the model's limits stay untouched
        self.n_rows = len(self.ia)

    def update(self, terms: TickTerms, qp: QPData, rows: slice) -> None:
        """Rows from ``M``, ``h`` and the wrench Jacobians."""
        K.torque_rows(
            terms.M,
            terms.h,
            terms.jc,
            WRENCH_SCALE,
            self.ia,
            self.tau_max,
            qp.C[rows],
            qp.lo[rows],
            qp.up[rows],
        )


class JointAccelerationBounds(BlockBase):
    """Eq. (1b) and its footnote: acceleration bounds that keep positions and velocities within limits.

    Args:
        ia: actuated joints' indices in ``v``.  # (na,)
        iq: their indices in ``q``.  # (na,)
        q_min: lower position limits [rad].  # (na,)
        q_max: upper position limits [rad].  # (na,)
        v_max: velocity limits [rad/s].  # (na,)
        a_max: acceleration limit [rad/s²].
        dt: control period [s].
    """

    name = "joint_acceleration"
    kind = "ineq"
    relaxable = True

    def __init__(
        self,
        ia: np.ndarray,
        iq: np.ndarray,
        q_min: np.ndarray,
        q_max: np.ndarray,
        v_max: np.ndarray,
        a_max: float,
        dt: float,
    ) -> None:
        self.ia = np.asarray(ia, dtype=np.int64)
        self.iq = np.asarray(iq, dtype=np.int64)
        self.q_min, self.q_max, self.v_max = (np.array(x, dtype=float) for x in (q_min, q_max, v_max))
        self.a_max, self.dt = float(a_max), float(dt)
        self.n_rows = len(self.ia)

    def setup(self, qp: QPData, rows: slice) -> None:
        """The unit rows selecting ``v̇_a``."""
        qp.C[np.arange(rows.start, rows.stop), self.ia] = 1.0

    def update(self, terms: TickTerms, qp: QPData, rows: slice) -> None:
        """This tick's bounds."""
        K.joint_acceleration_rows(
            terms.q, terms.v, self.iq, self.ia, self.q_min, self.q_max, self.v_max, self.a_max, self.dt,
            qp.lo[rows], qp.up[rows],
        )  # fmt: skip


class CapturePoint(BlockBase):
    """The capture-point inequalities, eq. (2), lowered by the robust offsets of eq. (5) (zero: classic).

    ``γ B J_com v̇ ≤ b − margin − B (c + α ċ + γ J̇_com v) − offset``: the predicted capture point
    ``ξ + Δt ξ̇`` stays in the support polygon shrunk by ``margin`` (``terms`` carries ``B``, ``b``, ``γ``,
    the point and the offsets, which the controller computes).

    Args:
        margin: the polygon is shrunk by this [m].
    """

    name = "capture_point"
    kind = "ineq"
    relaxable = True

    def __init__(self, margin: float) -> None:
        self.margin = float(margin)
        self.n_rows = MAX_POLY_ROWS

    def update(self, terms: TickTerms, qp: QPData, rows: slice) -> None:
        """The rows of this tick's polygon (unused rows inactive)."""
        K.capture_point_rows(
            terms.jcom_xy, terms.B, terms.b, terms.ns, terms.gamma, terms.rhs_point, self.margin,
            terms.offsets, qp.C[rows], qp.up[rows],
        )  # fmt: skip


# ---------------------------------------------------------------------------------------------------------
# costs


class ReachTask(BlockBase):
    """The hand reaches its target: ``w ‖J_h v̇ + J̇_h v − ẍ_des‖²``, ``ẍ_des = kp (x* − x) − kd ẋ``.

    Args:
        w: weight [-].
        kp: proportional gain [1/s²].
        kd: derivative gain [1/s].

    Attributes:
        target: the hand target, world frame [m] (set by the controller at reset).  # (3,)
    """

    name = "reach"

    def __init__(self, w: float, kp: float, kd: float) -> None:
        self.w, self.kp, self.kd = float(w), float(kp), float(kd)
        self.target = np.zeros(3)

    def update(self, terms: TickTerms, qp: QPData, rows: slice) -> None:
        """``H_vv += w J_hᵀ J_h``, ``g_v −= w J_hᵀ (ẍ_des − J̇_h v)``."""
        K.reach_cost(
            terms.jh,
            terms.hand_drift,
            terms.hand_pos,
            self.target,
            terms.v,
            self.kp,
            self.kd,
            self.w,
            qp.H,
            qp.g,
        )


class ReachErrorTask(ReachTask):
    """:class:`ReachTask` with the task's error as variables: ``J_h v̇ − e = ẍ_des − J̇_h v``, ``w ‖e‖²``.

    The same QP as :class:`ReachTask`'s once ``e`` is eliminated, but its Hessian is diagonal and constant:
    the reach task is the only term coupling the accelerations (``J_hᵀ J_h``), and here it adds ``w`` on
    ``e``'s diagonal instead. A solver that factorizes ``H`` every tick (DAQP: ``H = RᵀR``, then every
    constraint row through ``R⁻¹``) is left a diagonal scaling (docs/performance.md).

    Args:
        w: weight [-].
        kp: proportional gain [1/s²].
        kd: derivative gain [1/s].
    """

    kind = "eq"
    n_rows = 3
    n_vars = 3  # e, the hand's acceleration error [m/s²]

    def setup(self, qp: QPData, rows: slice) -> None:
        """``−I`` on ``e`` in the rows, ``w I`` in its Hessian."""
        c = self.cols
        qp.A[rows, c] = -np.eye(3)
        qp.H[c, c] += self.w * np.eye(3)

    def update(self, terms: TickTerms, qp: QPData, rows: slice) -> None:
        """``J_h`` and the right-hand side."""
        K.reach_error_rows(
            terms.jh, terms.hand_drift, terms.hand_pos, self.target, terms.v, self.kp, self.kd, qp.A[rows],
            qp.b[rows],
        )  # fmt: skip


class PostureTask(BlockBase):
    """The joints keep their initial posture: ``w ‖v̇_a − (kp (q* − q) − kd q̇)‖²``.

    Args:
        ia: actuated joints' indices in ``v``.  # (na,)
        iq: their indices in ``q``.  # (na,)
        w: weight [-].
        kp: proportional gain [1/s²].
        kd: derivative gain [1/s].

    Attributes:
        q_ref: the posture, set by the controller at reset [rad].  # (na,)
    """

    name = "posture"
    updates_hessian = False  # its Hessian is constant (setup)

    def __init__(self, ia: np.ndarray, iq: np.ndarray, w: float, kp: float, kd: float) -> None:
        self.ia = np.asarray(ia, dtype=np.int64)
        self.iq = np.asarray(iq, dtype=np.int64)
        self.w, self.kp, self.kd = float(w), float(kp), float(kd)
        self.q_ref = np.zeros(len(self.ia))

    def setup(self, qp: QPData, rows: slice) -> None:
        """The constant Hessian ``w I`` on the actuated accelerations."""
        qp.H[self.ia, self.ia] += self.w

    def update(self, terms: TickTerms, qp: QPData, rows: slice) -> None:
        """The gradient."""
        K.posture_gradient(self.q_ref, terms.q, terms.v, self.iq, self.ia, self.kp, self.kd, self.w, qp.g)


class ContactForceTask(BlockBase):
    """Minimize contact moments and tangential forces (Righetti et al. 2013; paper §4.2), constant.

    ``w Σ_k ‖(f_x, f_y, τ_x, τ_y, τ_z)_k‖²`` [N², (N·m)²], at the sole rectangle's centre: the centre of
    pressure is pulled to the centre of each foot.

    Args:
        nv: velocity size.
        w: weight [1/N²].
    """

    name = "contact_force"
    dynamic = False

    def __init__(self, nv: int, w: float) -> None:
        self.nv, self.w = nv, float(w)

    def setup(self, qp: QPData, rows: slice) -> None:
        """``w s²`` on the diagonal of every wrench component but ``f_z``."""
        for k in range(2):
            for c in (0, 1, 3, 4, 5):
                i = self.nv + 6 * k + c
                qp.H[i, i] += self.w * WRENCH_SCALE**2


class WrenchRegularization(BlockBase):
    """``ε_w Σ_k ‖w_k‖²`` on every wrench component, so that H is positive definite (constant).

    Without it ``f_z`` of each foot has no cost: H is singular in those directions (the equalities make
    the QP's solution unique, but a solver factorizing H meets a condition number of 1e8).

    Args:
        nv: velocity size.
        eps: weight [1/N², 1/(N·m)²].
    """

    name = "wrench_regularization"
    dynamic = False

    def __init__(self, nv: int, eps: float) -> None:
        self.nv, self.eps = nv, float(eps)

    def setup(self, qp: QPData, rows: slice) -> None:
        """``ε_w s²`` on the wrench diagonal."""
        for i in range(self.nv, self.nv + 12):
            qp.H[i, i] += self.eps * WRENCH_SCALE**2


class Regularization(BlockBase):
    """``ε ‖x‖²`` on the problem's variables ``x = (v̇, w̃)`` (conditioning), constant.

    Args:
        eps: weight [-].
        n: the variables regularized, the first ``n`` (the blocks' own variables, e.g. a task's error,
            have their own cost).
    """

    name = "regularization"
    dynamic = False

    def __init__(self, eps: float, n: int) -> None:
        self.eps, self.n = float(eps), int(n)

    def setup(self, qp: QPData, rows: slice) -> None:
        """``ε`` on the diagonal."""
        qp.H[np.diag_indices(self.n)] += self.eps
