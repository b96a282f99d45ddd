r"""Robust bounds of the capture-point inequalities over the inertial uncertainty (paper §3, eqs. 3–6).

A capture-point row ``j`` of eq. (2) contains ``B_j y(φ)``, where ``y`` is a whole-body point that the
inertial parameters ``φ`` move: the CoM ``c^{xy}`` (the robust controller, eq. 3b) or ``c^{xy} + α ċ^{xy}``
(the robust+ controller, paper §5.1's extension). Both are mass-weighted means of per-link points that are
affine in the link's CoM ``c_i`` (link frame)::

    y(φ) = (S + Σ_i m_i (a_i + G_i c_i)) / (M + Σ_i m_i),

with, for the CoM, ``a_i = P p_i`` and ``G_i = P R_i`` (``p_i``, ``R_i`` the world placement of link ``i``,
``P`` the first two rows of ``I₃``) and, for ``c + α ċ``, ``a_i = P (p_i + α v_i)`` and
``G_i = P (I + α [ω_i]×) R_i`` (``v_i``, ``ω_i`` the link frame's linear and angular velocity, world
axes); ``S`` [kg·m] and ``M`` [kg] gather the links whose inertia is certain (attached by fixed joints).
Only ``φ_i^com = (m_i, m_i c_i)`` enters, so each uncertain link has a polytope ``U_i`` in those four
parameters (:class:`LinkPolytope`). The robust right-hand-side reduction of row ``j`` (eq. 5) is::

    offset_j = max_{φ ∈ U} B_j y(φ) − B_j y(φ̂)   [m].

Two methods (:data:`BOUND_METHODS`, ``balance.robust_bound``):

``"paper"``
    eqs. 4–6 exactly as written: the total mass is taken as known (``m_tot`` nominal), so ``y`` is linear in
    ``φ`` and the maximum separates per link, ``Σ_i max_{v ∈ vert U_i} B_j F_i v`` (eq. 6). With masses
    uncertain this is not a bound of the true ratio, and it depends on where the robot stands: a mass
    error ``Δm_i`` moves the bound by ``Δm_i B_j a_i / m_tot``, with ``a_i`` measured from the world origin.

``"exact"``
    the exact worst case of the ratio: a linear-fractional program, solved exactly.

    * Box polytopes (mass in ``[m_lo, m_hi]``, CoM in an axis-aligned box of the link frame,
      :func:`box_polytopes`): for any masses each link's CoM goes to the box vertex that maximises
      ``B_j G_i c_i``, giving a per-link value ``t_ij = B_j (a_i + G_i ĉ_i) + Σ_a δ_ia |(G_iᵀ B_jᵀ)_a|``.
      The optimal ratio ``λ*`` puts ``m_i = m_hi`` exactly where ``t_ij > λ*`` (the ratio test), so with
      the links sorted by ``t_ij`` the optimum is the best of the ``N + 1`` prefixes at ``m_hi``:
      O(N log N) per row.
    * Any other :class:`LinkPolytope`: Dinkelbach's iteration, ``λ ← ratio at argmax_φ Σ_i (n_i(φ_i) −
      λ m_i)``, which over the (finite) vertex sets reaches the optimum in a few steps and stops when the
      maximiser repeats.

    The result is a bound of every ``φ ∈ U`` (tested against sampled robots), equals the optimum of the
    linear-fractional program (tested against a Charnes–Cooper LP), and is unchanged when the robot is
    moved or turned about z (tested to 1e-12): translating every ``a_i`` and ``S/M`` by ``d`` translates
    every ``y(φ)`` by ``d``.

Per tick, the controller gathers ``a`` (N, 2) and ``G`` (N, 2, 3) with :func:`com_affine` or
:func:`com_velocity_affine` from Pinocchio's data, and calls :meth:`RobustBound.offsets`.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from controllers.polygon import monotone_chain
from models.inertial import check_bounds
from models.nominal import NominalModel

#: ``balance.robust_bound`` values
BOUND_METHODS = ("paper", "exact")
#: Dinkelbach's iteration limit (it reaches the optimum in 2–4 steps on the polytopes tested)
_MAX_DINKELBACH = 100


class RobustBoundError(ValueError):
    """Invalid uncertainty polytopes or inputs of the robust bound."""


@dataclass(frozen=True, eq=False)
class LinkPolytope:
    """Uncertainty polytope of one link in ``φ_i^com = (m, m c_x, m c_y, m c_z)`` (paper §2.1).

    Attributes:
        name: URDF link name (a moving link).
        vertices: vertices of the polytope, one per row: mass [kg] and first moment ``m c`` in the link
            frame [kg·m]. Any finite vertex set with positive masses is allowed (its convex hull is the
            polytope).  # (k, 4)
        box: for a box polytope, ``(m_lo, m_hi, c_lo, c_hi)``: the mass interval [kg] and the CoM box of
            the link frame [m] whose product the vertices span (set by :func:`box_polytopes`; the exact
            bound then takes its O(N log N) path). None: a general polytope.
    """

    name: str
    vertices: np.ndarray
    box: tuple[float, float, tuple[float, float, float], tuple[float, float, float]] | None = None

    def __post_init__(self) -> None:
        v = np.array(self.vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != 4 or v.shape[0] < 1:
            raise RobustBoundError(
                f"link '{self.name}': vertices must have shape (k, 4) with k ≥ 1, "
                f"got {np.shape(self.vertices)}"
            )
        if not np.all(np.isfinite(v)):
            raise RobustBoundError(f"link '{self.name}': vertices must be finite")
        if not np.all(v[:, 0] > 0.0):
            raise RobustBoundError(f"link '{self.name}': every vertex mass must be > 0 kg, got {v[:, 0]}")
        v.setflags(write=False)
        object.__setattr__(self, "vertices", v)


def box_polytopes(nom: NominalModel, mass_error_pct: float, com_error_mm: float) -> list[LinkPolytope]:
    """Box uncertainty of every moving link (paper §4.1 bounds), as 16-vertex polytopes.

    Each link's mass is at either bound ``m̂ (1 ± mass_error_pct/100)`` and its CoM at one of the 8 corners
    of the box ``ĉ ± com_error_mm/1000`` (per axis, link frame); the vertex is ``(m, m c)``. The set of
    ``(m, m c)`` with ``m`` and ``c`` in their intervals is exactly the convex hull of these 16 points
    (``m lo ≤ m c ≤ m hi`` is linear in ``(m, m c)`` for ``m > 0``). Computed once, offline.

    Args:
        nom: nominal model; one polytope per ``nom.links`` entry, same order.
        mass_error_pct: mass bound [%], in ``[0, 100)``.
        com_error_mm: CoM bound per axis [mm], ``≥ 0``.

    Returns:
        One :class:`LinkPolytope` per moving link, each with 16 vertices (duplicates when a bound is 0) and
        its ``box``.

    Raises:
        InertialErrorsError: a negative or non-finite bound, or a mass bound ≥ 100 %.
    """
    check_bounds(mass_error_pct, com_error_mm)
    scales = np.array([1.0 - mass_error_pct / 100.0, 1.0 + mass_error_pct / 100.0])  # (2,)
    half = com_error_mm / 1000.0
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=3))) * half  # (8, 3)
    out = []
    for name, li in zip(nom.links, nom.link_inertials, strict=True):
        m = li.mass * scales[:, None]  # (2, 1)
        c = li.com[None, :] + corners  # (8, 3)
        mass = np.repeat(m, len(c), axis=0)  # (16, 1)
        com = np.tile(c, (len(m), 1))  # (16, 3)
        lo, hi = li.com - half, li.com + half
        box = (float(m[0, 0]), float(m[1, 0]), _xyz(lo), _xyz(hi))
        out.append(LinkPolytope(name, np.hstack([mass, mass * com]), box))
    return out


def _xyz(a: np.ndarray) -> tuple[float, float, float]:
    return float(a[0]), float(a[1]), float(a[2])


# ---------------------------------------------------------------------------------------------------------
# the per-link affine maps y_i(c_i) = a_i + G_i c_i, from Pinocchio's data


def link_placements(nom: NominalModel, data: pin.Data, pos_out: np.ndarray, rot_out: np.ndarray) -> None:
    """Copy the world placements of the moving links out of ``data.oMf``.

    Call after ``pin.framesForwardKinematics`` (or ``pin.forwardKinematics`` + ``pin.updateFramePlacements``).

    Args:
        nom: nominal model (``nom.link_frames`` are the BODY frames read).
        data: Pinocchio data with up-to-date frame placements.
        pos_out: filled with the link frame origins ``p_i``, world frame [m].  # (N, 3)
        rot_out: filled with the rotations ``R_i`` link → world.  # (N, 3, 3)
    """
    oMf = data.oMf
    h = np.array([oMf[f].homogeneous for f in nom.link_frames.tolist()])  # (N, 4, 4)
    np.copyto(pos_out, h[:, :3, 3])
    np.copyto(rot_out, h[:, :3, :3])


def com_affine(pos: np.ndarray, rot: np.ndarray, a_out: np.ndarray, g_out: np.ndarray) -> None:
    """The CoM's per-link maps (eq. 4): ``a_i = P p_i``, ``G_i = P R_i``.

    Args:
        pos: link frame origins ``p_i``, world frame [m].  # (N, 3)
        rot: link rotations ``R_i`` link → world.  # (N, 3, 3)
        a_out: filled with ``a_i`` [m].  # (N, 2)
        g_out: filled with ``G_i`` [-].  # (N, 2, 3)
    """
    np.copyto(a_out, pos[:, :2])
    np.copyto(g_out, rot[:, :2, :])


def com_velocity_affine(
    pos: np.ndarray,
    rot: np.ndarray,
    lin: np.ndarray,
    ang: np.ndarray,
    alpha: float,
    a_out: np.ndarray,
    g_out: np.ndarray,
) -> None:
    """The per-link maps of ``c + α ċ`` (robust+): ``a_i = P (p_i + α v_i)``, ``G_i = P (I + α [ω_i]×) R_i``.

    A link's CoM moves at ``v_i + ω_i × R_i c_i``, so its contribution to ``c + α ċ`` is
    ``p_i + α v_i + (I + α [ω_i]×) R_i c_i``: affine in ``c_i``, hence in ``(m_i, m_i c_i)`` once weighted.

    Args:
        pos: link frame origins ``p_i``, world frame [m].  # (N, 3)
        rot: link rotations ``R_i`` link → world.  # (N, 3, 3)
        lin: linear velocities ``v_i`` of the link frame origins, world axes [m/s].  # (N, 3)
        ang: angular velocities ``ω_i``, world axes [rad/s].  # (N, 3)
        alpha: ``α = Δt + 1/ω`` of eq. (2) [s].
        a_out: filled with ``a_i`` [m].  # (N, 2)
        g_out: filled with ``G_i`` [-].  # (N, 2, 3)
    """
    np.copyto(a_out, pos[:, :2] + alpha * lin[:, :2])
    # rows x, y of [ω]× R = ω × (columns of R): (ω × r)_x = ω_y r_z − ω_z r_y, (ω × r)_y = ω_z r_x − ω_x r_z
    wx, wy, wz = (ang[:, k, None] for k in range(3))  # (N, 1) each
    rx, ry, rz = rot[:, 0, :], rot[:, 1, :], rot[:, 2, :]  # (N, 3): the rows of R
    g_out[:, 0, :] = rx + alpha * (wy * rz - wz * ry)
    g_out[:, 1, :] = ry + alpha * (wz * rx - wx * rz)


def link_velocities(
    nom: NominalModel, model: pin.Model, data: pin.Data, lin_out: np.ndarray, ang_out: np.ndarray
) -> None:
    """World-axes velocities of the moving links' frames, after ``pin.forwardKinematics(model, data, q, v)``.

    Args:
        nom: nominal model (``nom.link_frames``).
        model: its Pinocchio model.
        data: data with up-to-date joint velocities and frame placements.
        lin_out: filled with the frame origins' linear velocities [m/s].  # (N, 3)
        ang_out: filled with the angular velocities [rad/s].  # (N, 3)
    """
    lwa = pin.LOCAL_WORLD_ALIGNED
    for i, f in enumerate(nom.link_frames.tolist()):
        vel = pin.getFrameVelocity(model, data, f, lwa)
        lin_out[i] = vel.linear
        ang_out[i] = vel.angular


# ---------------------------------------------------------------------------------------------------------
# the bound


class RobustBound:
    """``offset_j = max_{φ ∈ U} B_j y(φ) − B_j y(φ̂)`` per polygon row (module docstring), by ``method``.

    Everything that does not change between ticks (the vertex arrays, the nominal ``(m̂_i, m̂_i ĉ_i)``, the
    boxes) is precomputed here; a call gets the per-link maps ``a``, ``G`` and the nominal whole-body point.
    One instance is not thread-safe (its buffers are reused).

    Args:
        nom: nominal model (moving links, their nominal inertials and the total mass).
        polytopes: one polytope per moving link, in any order.
        method: ``"paper"`` (eqs. 4–6 as written) or ``"exact"``.

    Attributes:
        links: moving link names, in ``nom.links`` order.
        method: the method.
        total_mass: nominal total mass ``m̂_tot`` [kg].
        nominal_phi: nominal ``(m̂_i, m̂_i ĉ_i)`` per link [kg, kg·m].  # (N, 4)
        boxes: every polytope is a box (the exact method's sort path).

    Raises:
        RobustBoundError: a moving link without a polytope, an unknown or repeated link name, an unknown
            method, or a non-positive total mass.
    """

    def __init__(self, nom: NominalModel, polytopes: Sequence[LinkPolytope], method: str = "exact") -> None:
        if method not in BOUND_METHODS:
            raise RobustBoundError(
                f"robust_bound = {method!r}: allowed {', '.join(map(repr, BOUND_METHODS))}"
            )
        by_name: dict[str, LinkPolytope] = {}
        for p in polytopes:
            if p.name in by_name:
                raise RobustBoundError(f"two polytopes for link '{p.name}'")
            by_name[p.name] = p
        unknown = sorted(set(by_name) - set(nom.links))
        missing = [n for n in nom.links if n not in by_name]
        if unknown or missing:
            raise RobustBoundError(
                f"polytopes must cover exactly the moving links; unknown: {unknown or 'none'}, "
                f"missing: {missing or 'none'}"
            )
        if not nom.total_mass > 0.0:
            raise RobustBoundError(f"total mass {nom.total_mass} kg must be > 0")
        self.method = method
        self.links: tuple[str, ...] = tuple(nom.links)
        self.total_mass = float(nom.total_mass)
        polys = [by_name[name] for name in self.links]
        n = len(polys)
        k = max(len(p.vertices) for p in polys)
        # vertices padded to k by repeating the first (which changes no maximum)
        self._v = np.empty((n, k, 4))  # (N, K, 4)
        for i, p in enumerate(polys):
            self._v[i, : len(p.vertices)] = p.vertices
            self._v[i, len(p.vertices) :] = p.vertices[0]
        self.nominal_phi = np.array([[li.mass, *(li.mass * li.com)] for li in nom.link_inertials])  # (N, 4)
        self._m_nom = self.nominal_phi[:, 0].copy()  # (N,) [kg]
        self._moving_mass = float(self._m_nom.sum())
        self.boxes = all(p.box is not None for p in polys)
        if self.boxes:
            bx = [p.box for p in polys if p.box is not None]
            self._m_lo = np.array([b[0] for b in bx])  # (N,) [kg]
            self._m_hi = np.array([b[1] for b in bx])
            lo, hi = np.array([b[2] for b in bx]), np.array([b[3] for b in bx])  # (N, 3) [m]
            self._c_mid = 0.5 * (lo + hi)
            self._c_half = 0.5 * (hi - lo)  # δ_ia ≥ 0

    @property
    def n_links(self) -> int:
        """Number of moving links ``N``."""
        return len(self.links)

    # ------------------------------------------------------------------ per tick
    def offsets(self, a: np.ndarray, g: np.ndarray, y_nom: np.ndarray, B: np.ndarray) -> np.ndarray:
        """Robust offset ``max_U B_j y(φ) − B_j y(φ̂)`` of each row [m] (times the scale of ``B``).

        Args:
            a: per-link offsets ``a_i`` [m] (:func:`com_affine`, :func:`com_velocity_affine`).  # (N, 2)
            g: per-link linear parts ``G_i``.  # (N, 2, 3)
            y_nom: the nominal whole-body point ``y(φ̂)`` (the nominal CoM, or ``c + α ċ``) [m].  # (2,)
            B: support-polygon rows (outward normals; any scale).  # (ns, 2)

        Returns:
            The offsets, ``≥ 0`` when each nominal lies in its polytope; a fresh array.  # (ns,)

        Raises:
            RobustBoundError: wrong input shapes.
        """
        self._check(a, g, B)
        if len(B) == 0:
            return np.zeros(0)
        if self.method == "paper":
            return self._paper(a, g, B)
        lam = self._exact_boxes(a, g, y_nom, B)[0] if self.boxes else self._exact_general(a, g, y_nom, B)[0]
        return lam - B @ y_nom

    def support_points(self, a: np.ndarray, g: np.ndarray, y_nom: np.ndarray, D: np.ndarray) -> np.ndarray:
        """The point ``y(φ*_d)`` of a maximiser ``φ*_d`` of ``d · y(φ)``, for each direction ``d`` [m].

        For ``"paper"``, the point of eq. (6)'s linear model, ``y(φ̂) + Σ_i F_i (v_i* − φ̂_i)``. Every point is
        a point of the set the uncertainty allows, so their convex hull is an inner approximation of it
        that touches it along each direction (:meth:`polytope`).

        Args:
            a: per-link offsets ``a_i`` [m].  # (N, 2)
            g: per-link linear parts ``G_i``.  # (N, 2, 3)
            y_nom: the nominal whole-body point [m].  # (2,)
            D: directions.  # (nd, 2)

        Returns:
            The maximisers' points [m].  # (nd, 2)
        """
        self._check(a, g, D)
        if self.method == "paper":
            vals = self._vertex_values(a, g, D) / self.total_mass  # (nd, N, K)
            best = vals.argmax(axis=2)  # (nd, N)
            phi = np.take_along_axis(self._v[None], best[:, :, None, None], axis=2)[:, :, 0, :]  # (nd, N, 4)
            dphi = phi - self.nominal_phi[None]
            moved = dphi[:, :, :1] * a[None] + np.einsum("nab,dnb->dna", g, dphi[:, :, 1:])  # (nd, N, 2)
            return np.asarray(y_nom)[None, :] + moved.sum(axis=1) / self.total_mass
        m, c = (
            self._exact_boxes(a, g, y_nom, D)[1:] if self.boxes else self._exact_general(a, g, y_nom, D)[1:]
        )
        s, big_m = self._certain(a, g, y_nom)
        pts = a[None] + np.einsum("nab,dnb->dna", g, c)  # (nd, N, 2): link points at the maximising CoMs
        return (s[None] + np.einsum("dn,dna->da", m, pts)) / (big_m + m.sum(axis=1))[:, None]

    def polytope(self, a: np.ndarray, g: np.ndarray, y_nom: np.ndarray, n_dirs: int = 32) -> np.ndarray:
        """Polygon of the points ``y(φ)`` the uncertainty allows, for drawing (an inner approximation).

        Args:
            a: per-link offsets ``a_i`` [m].  # (N, 2)
            g: per-link linear parts ``G_i``.  # (N, 2, 3)
            y_nom: the nominal whole-body point [m].  # (2,)
            n_dirs: number of equally spaced directions, ``≥ 1``.

        Returns:
            Vertices, counter-clockwise (one point when there is no uncertainty) [m].  # (k, 2)

        Raises:
            RobustBoundError: ``n_dirs < 1``.
        """
        if n_dirs < 1:
            raise RobustBoundError(f"n_dirs={n_dirs} must be ≥ 1")
        theta = np.arange(n_dirs) * (2.0 * np.pi / n_dirs)
        d = np.column_stack([np.cos(theta), np.sin(theta)])
        return convex_hull_ccw(self.support_points(a, g, y_nom, d))

    # ------------------------------------------------------------------ methods
    def _check(self, a: np.ndarray, g: np.ndarray, B: np.ndarray) -> None:
        n = len(self.links)
        if a.shape != (n, 2) or g.shape != (n, 2, 3):
            raise RobustBoundError(
                f"expected a (N, 2) and G (N, 2, 3) with N = {n}, got {a.shape} and {g.shape}"
            )
        if B.ndim != 2 or B.shape[1] != 2:
            raise RobustBoundError(f"B must have shape (ns, 2), got {B.shape}")

    def _vertex_values(self, a: np.ndarray, g: np.ndarray, B: np.ndarray) -> np.ndarray:
        """``B_j (m a_i + G_i h)`` for each row ``j``, link ``i`` and vertex ``(m, h)`` [kg·m].

        Returns:
            The values.  # (ns, N, K)
        """
        w = np.empty((len(B), len(a), 4))
        w[:, :, 0] = B @ a.T  # B_j a_i
        w[:, :, 1:] = np.einsum("nab,ja->jnb", g, B)  # G_iᵀ B_jᵀ
        return np.einsum("jnf,nkf->jnk", w, self._v)

    def _paper(self, a: np.ndarray, g: np.ndarray, B: np.ndarray) -> np.ndarray:
        """Eq. (6): ``Σ_i max_v B_j F_i v − Σ_i B_j F_i φ̂_i`` with ``F_i = m_tot⁻¹ [a_i G_i]``."""
        vals = self._vertex_values(a, g, B)  # (ns, N, K)
        nominal = B @ a.T * self._m_nom + np.einsum("nab,ja,nb->jn", g, B, self.nominal_phi[:, 1:])  # (ns, N)
        return (vals.max(axis=2) - nominal).sum(axis=1) / self.total_mass

    def _certain(self, a: np.ndarray, g: np.ndarray, y_nom: np.ndarray) -> tuple[np.ndarray, float]:
        """``S`` [kg·m] (2,) and ``M`` [kg] of the certain links: ``m̂_tot y(φ̂) − Σ_i (m̂_i a_i + G_i ĥ_i)``."""
        moving = self._m_nom @ a + np.einsum("nab,nb->a", g, self.nominal_phi[:, 1:])
        return self.total_mass * np.asarray(y_nom, dtype=float) - moving, self.total_mass - self._moving_mass

    def _exact_boxes(
        self, a: np.ndarray, g: np.ndarray, y_nom: np.ndarray, B: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The exact maximum over box polytopes by the ratio test (module docstring).

        Returns:
            ``λ*`` per row [m] (ns,), and a maximiser: masses [kg] (ns, N) and CoMs, link frame [m]
            (ns, N, 3).
        """
        s, big_m = self._certain(a, g, y_nom)
        gb = np.einsum("nab,ja->jnb", g, B)  # (ns, N, 3): G_iᵀ B_jᵀ
        com = self._c_mid[None] + self._c_half[None] * np.sign(gb)  # the maximising box vertex
        t = B @ a.T + np.einsum("jnb,jnb->jn", gb, com)  # (ns, N): t_ij = max_c B_j (a_i + G_i c)
        order = np.argsort(-t, axis=1, kind="stable")
        ts = np.take_along_axis(t, order, axis=1)
        dm = (self._m_hi - self._m_lo)[order]  # (ns, N)
        num0 = B @ s + t @ self._m_lo  # (ns,): every mass at its lower bound
        den0 = big_m + float(self._m_lo.sum())
        num = np.concatenate([num0[:, None], num0[:, None] + np.cumsum(dm * ts, axis=1)], axis=1)
        den = den0 + np.concatenate([np.zeros((len(B), 1)), np.cumsum(dm, axis=1)], axis=1)
        ratio = num / den  # (ns, N+1): the first k links (by t) at m_hi
        kbest = ratio.argmax(axis=1)
        lam = ratio[np.arange(len(B)), kbest]
        rank = np.empty_like(order)
        np.put_along_axis(rank, order, np.arange(len(a))[None, :].repeat(len(B), 0), axis=1)
        m = np.where(rank < kbest[:, None], self._m_hi[None], self._m_lo[None])
        return lam, m, com

    def _exact_general(
        self, a: np.ndarray, g: np.ndarray, y_nom: np.ndarray, B: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The exact maximum over vertex polytopes by Dinkelbach's iteration (module docstring).

        Returns:
            As :meth:`_exact_boxes`.
        """
        s, big_m = self._certain(a, g, y_nom)
        vals = self._vertex_values(a, g, B)  # (ns, N, K): numerators of each vertex
        mass = self._v[:, :, 0]  # (N, K): denominators
        sb = B @ s
        lam = B @ np.asarray(y_nom, dtype=float)  # the nominal's ratio: a feasible start
        rows = np.arange(len(B))[:, None]
        links = np.arange(len(a))[None, :]
        best = np.zeros((len(B), len(a)), dtype=np.intp)
        for _ in range(_MAX_DINKELBACH):
            best = (vals - lam[:, None, None] * mass[None]).argmax(axis=2)  # (ns, N)
            new = (sb + vals[rows, links, best].sum(axis=1)) / (big_m + mass[links, best].sum(axis=1))
            done = new <= lam + 1e-15 * np.maximum(1.0, np.abs(lam))
            lam = np.maximum(lam, new)
            if done.all():
                break
        else:  # pragma: no cover - never seen: the iteration converges superlinearly
            raise RobustBoundError(f"Dinkelbach's iteration did not converge in {_MAX_DINKELBACH} steps")
        phi = self._v[links, best]  # (ns, N, 4)
        return lam, phi[:, :, 0], phi[:, :, 1:] / phi[:, :, :1]


def convex_hull_ccw(points: np.ndarray) -> np.ndarray:
    """Convex hull of planar points by Andrew's monotone chain.

    Args:
        points: the points.  # (n, 2), n ≥ 1

    Returns:
        Hull vertices in counter-clockwise order, starting from the lexicographically smallest, without
        collinear or repeated points.  # (k, 2)

    Raises:
        RobustBoundError: no points or a wrong shape.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
        raise RobustBoundError(f"points must have shape (n, 2) with n ≥ 1, got {pts.shape}")
    return np.array(monotone_chain(pts.tolist(), 0.0))
