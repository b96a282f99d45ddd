r"""Compiled (numba) kernels of the 500 Hz path: the per-tick numbers of the QP blocks.

Each kernel fills preallocated arrays in place from Pinocchio's outputs; the math is the blocks' own
(:mod:`balance_harness.controllers.blocks`, with the paper's equations cited there). Small matrix products are
written as loops: numba's matrix product needs SciPy's BLAS, and these are tiny (36 columns).

Index conventions: ``nv`` base + joint velocities (free-flyer base first), ``ia`` the actuated joints'
indices in ``v``, feet ``k = 0, 1``, wrench columns ``nv + 6k + c`` (``c``: fx, fy, fz, τx, τy, τz in the
sole frame at the sole rectangle's centre), wrench variables scaled by ``s`` (``w = s w̃``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

GRAVITY = 9.81  # [m/s²]

# The kernels are untyped for mypy (numba infers their types); their callers are typed.
#
# Records: a kernel's argument that is one of the NamedTuples below may also be the plain tuple of its
# arrays, in its fields' order; the kernel names them (``SoleGeometry(*sole)``, free in compiled code). A
# caller on the 500 Hz path passes the plain tuple: numba types a tuple's arrays in C at each call, a
# NamedTuple's in Python, about 0.2 µs an array (the 29 of tick_terms: 5 µs a tick). The records are
# defined in this file for the reason of the rule of :func:`tick_terms`.


class PinocchioTerms(NamedTuple):
    """Pinocchio's outputs of a tick.

    The arrays of :class:`balance_harness.controllers.model_terms.ModelTerms` of the same names.

    Attributes:
        M: mass matrix, its upper triangle filled [kg, kg·m, kg·m²].  # (nv, nv)
        nle: bias forces [N, N·m].  # (nv,)
        Jcom: CoM Jacobian.  # (3, nv)
        com: rows: the CoM [m], its velocity [m/s], its acceleration at ``v̇ = 0`` [m/s²].  # (3, 3)
        J_feet: the soles' Jacobians, LOCAL_WORLD_ALIGNED (linear rows first).  # (2, 6, nv)
        a_feet: the soles' spatial accelerations at ``v̇ = 0`` (linear first).  # (2, 6)
        H_feet: the soles' placements, homogeneous.  # (2, 4, 4)
        J_hand: the hand's Jacobian, LOCAL_WORLD_ALIGNED (linear rows first).  # (6, nv)
        a_hand: the hand's classical acceleration at ``v̇ = 0`` [m/s²].  # (3,)
        p_hand: the hand's position [m].  # (3,)
    """

    M: np.ndarray
    nle: np.ndarray
    Jcom: np.ndarray
    com: np.ndarray
    J_feet: np.ndarray
    a_feet: np.ndarray
    H_feet: np.ndarray
    J_hand: np.ndarray
    a_hand: np.ndarray
    p_hand: np.ndarray


class SoleGeometry(NamedTuple):
    """The sole rectangle, in the sole frame (both feet's).

    Attributes:
        centre: the rectangle's centre [m].  # (3,)
        corners: its corners [m].  # (4, 3)
    """

    centre: np.ndarray
    corners: np.ndarray


class TickArrays(NamedTuple):
    """The arrays :func:`tick_terms` fills.

    Views of the :class:`balance_harness.controllers.blocks.TickTerms` arrays of the same names, and ``xi``.

    Attributes:
        M: the symmetric mass matrix [kg, kg·m, kg·m²].  # (nv, nv)
        h: bias forces [N, N·m].  # (nv,)
        jcom_xy: the CoM Jacobian's xy rows.  # (2, nv)
        com: CoM [m].  # (3,)
        com_vel: CoM velocity [m/s].  # (3,)
        com_drift: CoM acceleration at ``v̇ = 0`` [m/s²].  # (3,)
        jf: the soles' Jacobians, LOCAL_WORLD_ALIGNED.  # (2, 6, nv)
        foot_drift: the soles' spatial accelerations at ``v̇ = 0``.  # (2, 6)
        sole_pos: the soles' origins [m].  # (2, 3)
        sole_rot: their rotations.  # (2, 3, 3)
        jc: the wrench Jacobians (:func:`contact_terms`).  # (2, 6, nv)
        points: the sole corners, world [m].  # (8, 3)
        jh: the hand Jacobian's linear rows.  # (3, nv)
        hand_drift: the hand's classical acceleration at ``v̇ = 0`` [m/s²].  # (3,)
        hand_pos: the hand's position [m].  # (3,)
        rhs_point: eq. (2)'s point (:func:`capture_point_terms`) [m].  # (2,)
        xi: the estimated capture point [m].  # (2,)
    """

    M: np.ndarray
    h: np.ndarray
    jcom_xy: np.ndarray
    com: np.ndarray
    com_vel: np.ndarray
    com_drift: np.ndarray
    jf: np.ndarray
    foot_drift: np.ndarray
    sole_pos: np.ndarray
    sole_rot: np.ndarray
    jc: np.ndarray
    points: np.ndarray
    jh: np.ndarray
    hand_drift: np.ndarray
    hand_pos: np.ndarray
    rhs_point: np.ndarray
    xi: np.ndarray


@njit(cache=True)
def symmetrize_upper(m_upper, out):  # type: ignore[no-untyped-def]
    """``out`` := the symmetric matrix whose upper triangle is ``m_upper``'s (Pinocchio fills only it)."""
    n = m_upper.shape[0]
    for i in range(n):
        for j in range(i, n):
            x = m_upper[i, j]
            out[i, j] = x
            out[j, i] = x


@njit(cache=True)
def log3(r, out):  # type: ignore[no-untyped-def]
    """The rotation vector ``θ u`` of a rotation matrix (SO(3) logarithm) [rad]; ``θ < π``."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    c = min(1.0, max(-1.0, 0.5 * (tr - 1.0)))
    theta = math.acos(c)
    # (R − Rᵀ)/2 = sin θ [u]×: θ/sin θ → 1 + θ²/6 near 0
    k = 0.5 * (1.0 + theta * theta / 6.0) if theta < 1e-4 else 0.5 * theta / math.sin(theta)
    out[0] = k * (r[2, 1] - r[1, 2])
    out[1] = k * (r[0, 2] - r[2, 0])
    out[2] = k * (r[1, 0] - r[0, 1])


@njit(cache=True)
def contact_terms(jf, rot, pos, sole, jc, points):  # type: ignore[no-untyped-def]
    """Wrench Jacobians and corner points of the feet.

    Args:
        jf: feet Jacobians at the sole origins, LOCAL_WORLD_ALIGNED (linear rows first).  # (2, 6, nv)
        rot: sole rotations (sole → world).  # (2, 3, 3)
        pos: sole origins, world [m].  # (2, 3)
        sole: the sole rectangle (:class:`SoleGeometry` or its tuple, sole frame; ``nk`` corners).
        jc: filled with the LOCAL Jacobians at the centres, ``[Rᵀ (J_v − [R r]× J_ω); Rᵀ J_ω]``, so that a
            wrench ``w`` (sole axes, at the centre) does the generalized force ``jcᵀ w``.  # (2, 6, nv)
        points: filled with the corners' world positions ``p + R c``, foot by foot [m].  # (2 nk, 3)
    """
    geometry = SoleGeometry(*sole)
    centre, corners = geometry.centre, geometry.corners
    nv = jf.shape[2]
    nk = corners.shape[0]
    rw = np.empty(3)
    for k in range(2):
        for x in range(3):
            rw[x] = rot[k, x, 0] * centre[0] + rot[k, x, 1] * centre[1] + rot[k, x, 2] * centre[2]
        for col in range(nv):
            wx, wy, wz = jf[k, 3, col], jf[k, 4, col], jf[k, 5, col]
            # velocity of the centre, world axes: v + ω × (R r)
            vx = jf[k, 0, col] + wy * rw[2] - wz * rw[1]
            vy = jf[k, 1, col] + wz * rw[0] - wx * rw[2]
            vz = jf[k, 2, col] + wx * rw[1] - wy * rw[0]
            for a in range(3):  # Rᵀ: sole axes
                jc[k, a, col] = rot[k, 0, a] * vx + rot[k, 1, a] * vy + rot[k, 2, a] * vz
                jc[k, 3 + a, col] = rot[k, 0, a] * wx + rot[k, 1, a] * wy + rot[k, 2, a] * wz
        for i in range(nk):
            for x in range(3):
                points[nk * k + i, x] = pos[k, x] + (
                    rot[k, x, 0] * corners[i, 0] + rot[k, x, 1] * corners[i, 1] + rot[k, x, 2] * corners[i, 2]
                )


@njit(cache=True)
def floor_height(points):  # type: ignore[no-untyped-def]
    """The floor's height under the feet, which sets ``ω`` of eq. (2): the mean height of the corners.

    Args:
        points: the sole corners, world [m].  # (n, 3)

    Returns:
        The mean of their ``z`` [m].
    """
    n = points.shape[0]
    z = 0.0
    for i in range(n):
        z += points[i, 2]
    return z / n


@njit(cache=True)
def capture_point_terms(com, com_vel, com_drift, z_floor, dt, exact, rhs_point, xi):  # type: ignore[no-untyped-def]
    """The scalars and the point of eq. (2), and the estimated capture point.

    ``ω = sqrt(g / (c_z − z_floor))``, ``α = Δt + 1/ω``, ``γ = Δt/ω`` (paper) or ``Δt²/2 + Δt/ω`` (exact
    discretization); ``rhs_point = c + α ċ + γ J̇_com v`` and ``ξ = c + ċ/ω`` (xy).

    Args:
        com: CoM [m].  # (3,)
        com_vel: CoM velocity [m/s].  # (3,)
        com_drift: CoM acceleration at ``v̇ = 0`` [m/s²].  # (3,)
        z_floor: the floor's height [m].
        dt: ``Δt`` of eq. (2) [s].
        exact: the exact discretization instead of the paper's.
        rhs_point: filled with ``c + α ċ + γ J̇_com v`` [m].  # (2,)
        xi: filled with the estimated capture point [m].  # (2,)

    Returns:
        ``(α [s], γ [s²])``.
    """
    omega = math.sqrt(GRAVITY / max(com[2] - z_floor, 1e-3))
    alpha = dt + 1.0 / omega
    gamma = 0.5 * dt * dt + dt / omega if exact else dt / omega
    for a in range(2):
        rhs_point[a] = com[a] + alpha * com_vel[a] + gamma * com_drift[a]
        xi[a] = com[a] + com_vel[a] / omega
    return alpha, gamma


@njit(cache=True)
def tick_terms(pin_terms, sole, cp_dt, exact_cp, out):  # type: ignore[no-untyped-def]
    """A tick's model terms from Pinocchio's outputs, in one call: the controller's ``TickTerms``.

    The inputs are what Pinocchio returns (``computeAllTerms``, ``centerOfMass`` at the acceleration level,
    and the frames' Jacobians, accelerations and placements, LOCAL_WORLD_ALIGNED); the outputs are the
    :class:`balance_harness.controllers.blocks.TickTerms` arrays of the same names. Computes the symmetric
    ``M``, the wrench Jacobians and sole corners (:func:`contact_terms`), the floor's height
    (:func:`floor_height`) and eq. (2)'s terms (:func:`capture_point_terms`). The caller computes the
    support polygon of ``out.points`` (:func:`balance_harness.controllers.polygon.support_polygon_rows`): a
    compiled function calls only the compiled functions of its own file, because numba's cache does not
    notice a change in another file's.

    Args:
        pin_terms: Pinocchio's outputs (:class:`PinocchioTerms` or its tuple).
        sole: the sole rectangle (:class:`SoleGeometry` or its tuple).
        cp_dt: ``Δt`` of eq. (2) [s].
        exact_cp: the exact discretization of eq. (2) instead of the paper's.
        out: filled (:class:`TickArrays` or its tuple): ``M`` symmetrized from ``pin_terms.M``;
            ``h`` := ``nle``; ``jcom_xy`` := ``Jcom``'s xy rows; ``com``, ``com_vel``, ``com_drift`` := the
            rows of ``pin_terms.com``; ``jf`` := ``J_feet``; ``foot_drift`` := ``a_feet``; ``sole_pos``,
            ``sole_rot`` from ``H_feet``; ``jc`` and ``points`` (:func:`contact_terms`); ``jh`` :=
            ``J_hand``'s linear rows; ``hand_drift`` := ``a_hand``; ``hand_pos`` := ``p_hand``;
            ``rhs_point`` and ``xi`` (:func:`capture_point_terms`).

    Returns:
        ``(α [s], γ [s²])``, eq. (2)'s scalars.
    """
    p = PinocchioTerms(*pin_terms)
    out = TickArrays(*out)
    symmetrize_upper(p.M, out.M)
    nle, jcom, jac_hand, com = p.nle, p.Jcom, p.J_hand, p.com
    nv = out.M.shape[0]
    for col in range(nv):
        out.h[col] = nle[col]
        out.jcom_xy[0, col] = jcom[0, col]
        out.jcom_xy[1, col] = jcom[1, col]
        for a in range(3):
            out.jh[a, col] = jac_hand[a, col]
    for a in range(3):
        out.com[a] = com[0, a]
        out.com_vel[a] = com[1, a]
        out.com_drift[a] = com[2, a]
        out.hand_drift[a] = p.a_hand[a]
        out.hand_pos[a] = p.p_hand[a]
    for k in range(2):
        out.jf[k] = p.J_feet[k]
        out.foot_drift[k] = p.a_feet[k]
        out.sole_rot[k] = p.H_feet[k, :3, :3]
        out.sole_pos[k] = p.H_feet[k, :3, 3]
    contact_terms(out.jf, out.sole_rot, out.sole_pos, sole, out.jc, out.points)
    z_floor = floor_height(out.points)
    return capture_point_terms(
        out.com, out.com_vel, out.com_drift, z_floor, cp_dt, exact_cp, out.rhs_point, out.xi
    )


@njit(cache=True)
def base_dynamics_rows(m, h, jc, s, a_rows, b_rows):  # type: ignore[no-untyped-def]
    """Eq. (1), floating-base rows: ``M_u v̇ − Σ_k J_{c,k,u}ᵀ (s w̃_k) = −h_u`` (u: the 6 base rows)."""
    nv = m.shape[0]
    for r in range(6):
        for col in range(nv):
            a_rows[r, col] = m[r, col]
        for k in range(2):
            for c in range(6):
                a_rows[r, nv + 6 * k + c] = -s * jc[k, c, r]
        b_rows[r] = -h[r]


@njit(cache=True)
def rigid_contact_rows(jf, drift, v, pos, rot, ref_pos, ref_rot, kp, kd, a_rows, b_rows):  # type: ignore[no-untyped-def]
    """Rigid 6D contacts: ``J_k v̇ = −J̇_k v − kp e_k − kd J_k v`` per foot (LOCAL_WORLD_ALIGNED).

    ``e_k = (p_k − p_k*, log(R_k R_k*ᵀ))`` is the sole's placement error from its initial placement: a
    contact whose simulated counterpart drifted is pulled back (the TSID library's contact task).
    """
    nv = jf.shape[2]
    rr = np.empty((3, 3))
    err = np.empty(6)
    for k in range(2):
        for x in range(3):
            err[x] = pos[k, x] - ref_pos[k, x]
            for y in range(3):  # R R*ᵀ
                rr[x, y] = (
                    rot[k, x, 0] * ref_rot[k, y, 0]
                    + rot[k, x, 1] * ref_rot[k, y, 1]
                    + rot[k, x, 2] * ref_rot[k, y, 2]
                )
        log3(rr, err[3:])
        for r in range(6):
            jv = 0.0
            for col in range(nv):
                a_rows[6 * k + r, col] = jf[k, r, col]
                jv += jf[k, r, col] * v[col]
            b_rows[6 * k + r] = -drift[k, r] - kp * err[r] - kd * jv


@njit(cache=True)
def torque_rows(m, h, jc, s, ia, tau_max, c_rows, lo, up):  # type: ignore[no-untyped-def]
    """Eq. (1a): ``|τ| ≤ τ_max`` with ``τ = M_a v̇ + h_a − Σ_k J_{c,k,a}ᵀ (s w̃_k)`` (a: actuated rows)."""
    nv = m.shape[0]
    for r in range(ia.shape[0]):
        j = ia[r]
        for col in range(nv):
            c_rows[r, col] = m[j, col]
        for k in range(2):
            for c in range(6):
                c_rows[r, nv + 6 * k + c] = -s * jc[k, c, j]
        lo[r] = -tau_max[r] - h[j]
        up[r] = tau_max[r] - h[j]


@njit(cache=True)
def joint_acceleration_rows(q, v, iq, ia, q_min, q_max, v_max, a_max, dt, lo, up):  # type: ignore[no-untyped-def]
    """:func:`joint_acceleration_bounds` of the actuated joints of ``(q, v)`` (indices ``iq``, ``ia``)."""
    for j in range(iq.shape[0]):
        lo[j], up[j] = _joint_bounds(q[iq[j]], v[ia[j]], q_min[j], q_max[j], v_max[j], a_max, dt)


@njit(cache=True)
def joint_acceleration_bounds(q, dq, q_min, q_max, v_max, a_max, dt, lo, up):  # type: ignore[no-untyped-def]
    """Eq. (1b): joint-acceleration bounds keeping positions and velocities inside their limits.

    The upper bound of joint ``j`` is the least of: ``a_max``; the velocity bound ``(v_max − q̇)/Δt``; the
    position bound ``2 (q_max − q − Δt q̇)/Δt²``; and the viability bound (Del Prete 2018): after the step
    the joint must still be able to stop before ``q_max`` decelerating at ``a_max``,
    ``(q̇ + Δt q̈)² ≤ 2 a_max (q_max − q − Δt q̇ − Δt² q̈/2)``, whose larger root in ``q̈`` is
    ``(−(2 q̇ + a_max Δt) + sqrt(a_max² Δt² + 4 a_max Δt q̇ + 8 a_max (q_max − q − Δt q̇))) / (2 Δt)``
    (``−a_max`` when the root is not real). The lower bound is the mirrored joint's upper bound, negated.

    Where the two conflict (a joint that can no longer stop inside a limit braking at ``a_max``, or is
    already past one), both are set to the one of larger magnitude, so that they never cross: such a
    joint is braked as hard as its limit needs, which can exceed ``a_max`` (``a_max`` is the
    controller's setting; the position limit is the robot's, and its torque limits say what it can do).
    This treats the two limits alike: mirroring a joint (``q → −q``) mirrors its bounds. A row with
    equal bounds fixes that joint's acceleration; with many such rows a hard QP can still be
    infeasible.

    Args:
        q: joint positions [rad].  # (n,)
        dq: joint velocities [rad/s].  # (n,)
        q_min: lower position limits [rad].  # (n,)
        q_max: upper position limits [rad].  # (n,)
        v_max: velocity limits [rad/s].  # (n,)
        a_max: acceleration limit [rad/s²].
        dt: control period [s].
        lo: filled with the lower bounds [rad/s²].  # (n,)
        up: filled with the upper bounds [rad/s²].  # (n,)
    """
    for j in range(q.shape[0]):
        lo[j], up[j] = _joint_bounds(q[j], dq[j], q_min[j], q_max[j], v_max[j], a_max, dt)


@njit(cache=True)
def _joint_bounds(q, dq, q_min, q_max, v_max, a_max, dt):  # type: ignore[no-untyped-def]
    """One joint's ``(lower, upper)`` bounds of :func:`joint_acceleration_bounds` [rad/s²]."""
    up = _upper_bound(q, dq, q_max, v_max, a_max, dt)
    lo = -_upper_bound(-q, -dq, -q_min, v_max, a_max, dt)
    if lo > up:  # the limits conflict: keep the bound farther from zero (0 at a tie)
        s = lo + up
        fixed = up if s < 0.0 else (lo if s > 0.0 else 0.0)
        return fixed, fixed
    return lo, up


@njit(cache=True)
def _upper_bound(q, dq, q_max, v_max, a_max, dt):  # type: ignore[no-untyped-def]
    room = q_max - q - dt * dq  # [rad] left after coasting one step
    ub = min(a_max, (v_max - dq) / dt, 2.0 * room / (dt * dt))
    disc = a_max * a_max * dt * dt + 4.0 * a_max * dt * dq + 8.0 * a_max * room
    viable = (-(2.0 * dq + a_max * dt) + math.sqrt(disc)) / (2.0 * dt) if disc >= 0.0 else -a_max
    return min(ub, viable)


@njit(cache=True)
def capture_point_rows(jcom_xy, B, b, ns, gamma, rhs_point, margin, offsets, c_rows, up):  # type: ignore[no-untyped-def]
    """Eq. (2): ``γ B J_com v̇ ≤ b − margin − B (c + α ċ + γ J̇_com v) − offset``, rows ``ns..`` inactive.

    Args:
        jcom_xy: the CoM Jacobian's xy rows.  # (2, nv)
        B: support-polygon rows (unit outward normals).  # (ns_max, 2)
        b: their offsets [m].  # (ns_max,)
        ns: rows in use.
        gamma: ``Δt/ω`` (paper) or ``Δt²/2 + Δt/ω`` (exact discretization) [s²].
        rhs_point: ``c + α ċ + γ J̇_com v`` (xy) [m].  # (2,)
        margin: the polygon is shrunk by this [m].
        offsets: robust offsets per row [m] (zeros for the classic controller).  # (ns_max,)
        c_rows: filled with the rows' matrix (v̇ columns; the wrench columns stay 0).  # (ns_max, n)
        up: filled with the right-hand sides (+∞ for unused rows).  # (ns_max,)
    """
    nv = jcom_xy.shape[1]
    for r in range(c_rows.shape[0]):
        if r < ns:
            bx, by = B[r, 0], B[r, 1]
            for col in range(nv):
                c_rows[r, col] = gamma * (bx * jcom_xy[0, col] + by * jcom_xy[1, col])
            up[r] = b[r] - margin - (bx * rhs_point[0] + by * rhs_point[1]) - offsets[r]
        else:
            for col in range(nv):
                c_rows[r, col] = 0.0
            up[r] = 1e20


@njit(cache=True)
def reach_cost(jh, hand_drift, hand_pos, target, v, kp, kd, w, h_out, g_out):  # type: ignore[no-untyped-def]
    """Reaching task ``w ‖J_h v̇ + J̇_h v − ẍ_des‖²`` with ``ẍ_des = kp (x* − x) − kd J_h v``.

    ``H_vv += w J_hᵀ J_h`` and ``g_v −= w J_hᵀ (ẍ_des − J̇_h v)``.
    """
    nv = jh.shape[1]
    a_des = np.empty(3)
    for a in range(3):
        xd = 0.0
        for col in range(nv):
            xd += jh[a, col] * v[col]
        a_des[a] = kp * (target[a] - hand_pos[a]) - kd * xd
    for i in range(nv):
        for j in range(i, nv):
            x = w * (jh[0, i] * jh[0, j] + jh[1, i] * jh[1, j] + jh[2, i] * jh[2, j])
            h_out[i, j] += x
            if j != i:
                h_out[j, i] += x
        g_out[i] -= w * (
            jh[0, i] * (a_des[0] - hand_drift[0])
            + jh[1, i] * (a_des[1] - hand_drift[1])
            + jh[2, i] * (a_des[2] - hand_drift[2])
        )


@njit(cache=True)
def reach_error_rows(jh, hand_drift, hand_pos, target, v, kp, kd, a_rows, b_rows):  # type: ignore[no-untyped-def]
    """The reaching task's error ``e`` as variables: ``J_h v̇ − e = ẍ_des − J̇_h v``.

    ``ẍ_des = kp (x* − x) − kd J_h v``, as in :func:`reach_cost`. Writes ``J_h`` into ``a_rows`` (the
    ``v̇`` columns; the ``−I`` on ``e`` is constant) and the right-hand side into ``b_rows``.
    """
    nv = jh.shape[1]
    for a in range(3):
        xd = 0.0
        for col in range(nv):
            a_rows[a, col] = jh[a, col]
            xd += jh[a, col] * v[col]
        b_rows[a] = kp * (target[a] - hand_pos[a]) - kd * xd - hand_drift[a]


@njit(cache=True)
def posture_gradient(q_ref, q, v, iq, ia, kp, kd, w, g_out):  # type: ignore[no-untyped-def]
    """Posture task ``w ‖q̈_a − (kp (q* − q) − kd q̇)‖²``: its gradient (its Hessian ``w I`` is constant)."""
    for r in range(ia.shape[0]):
        g_out[ia[r]] -= w * (kp * (q_ref[r] - q[iq[r]]) - kd * v[ia[r]])


@njit(cache=True)
def decode_torques(m, h, jc, s, ia, x, tau):  # type: ignore[no-untyped-def]
    """``τ = M_a v̇ + h_a − Σ_k J_{c,k,a}ᵀ (s w̃_k)`` from a QP solution ``x = (v̇, w̃)`` [N·m]."""
    nv = m.shape[0]
    for r in range(ia.shape[0]):
        j = ia[r]
        acc = h[j]
        for col in range(nv):
            acc += m[j, col] * x[col]
        for k in range(2):
            for c in range(6):
                acc -= s * jc[k, c, j] * x[nv + 6 * k + c]
        tau[r] = acc


@njit(cache=True)
def corner_forces(pmap, wrench, rot, out):  # type: ignore[no-untyped-def]
    """Each foot's wrench as forces at its corners, world frame: ``R_k (P w_k)`` per corner [N].

    Args:
        pmap: the minimum-norm map from a wrench to corner forces, sole axes.  # (3 nk, 6)
        wrench: per foot ``(f, τ)``, sole axes at the rectangle's centre [N, N·m].  # (2, 6)
        rot: sole rotations.  # (2, 3, 3)
        out: filled with the corner forces, foot by foot.  # (2 nk, 3)
    """
    nk = pmap.shape[0] // 3
    f = np.empty(3)
    for k in range(2):
        for i in range(nk):
            for a in range(3):
                acc = 0.0
                for c in range(6):
                    acc += pmap[3 * i + a, c] * wrench[k, c]
                f[a] = acc
            for x in range(3):
                out[nk * k + i, x] = rot[k, x, 0] * f[0] + rot[k, x, 1] * f[1] + rot[k, x, 2] * f[2]
