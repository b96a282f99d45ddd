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

Per tick, the controller gets the links' placements (and velocities) from
:class:`balance_harness.controllers.kinematics.LinkKinematics`, the maps ``a`` (N, 2) and ``G`` (N, 2, 3) from
:func:`com_affine` or :func:`com_velocity_affine`, and calls :meth:`RobustBound.offsets_into`. Every per-tick
function is compiled (numba).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numba import njit

from balance_harness.controllers.polygon import monotone_chain
from balance_harness.models.inertial import check_bounds
from balance_harness.models.nominal import NominalModel

#: ``balance.robust_bound`` values
BOUND_METHODS = ("paper", "exact")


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


def box_polytopes(
    nom: NominalModel, mass_error_pct: float, com_error_mm: float, exact_com: Sequence[str] = ()
) -> list[LinkPolytope]:
    """Box uncertainty of every moving link (paper §4.1 bounds), as 16-vertex polytopes.

    Each link's mass is at either bound ``m̂ (1 ± mass_error_pct/100)`` and its CoM at one of the 8 corners
    of the box ``ĉ ± com_error_mm/1000`` (per axis, link frame); the vertex is ``(m, m c)``. The set of
    ``(m, m c)`` with ``m`` and ``c`` in their intervals is exactly the convex hull of these 16 points
    (``m lo ≤ m c ≤ m hi`` is linear in ``(m, m c)`` for ``m > 0``). Computed once, offline.

    Args:
        nom: nominal model; one polytope per ``nom.links`` entry, same order.
        mass_error_pct: mass bound [%], in ``[0, 100)``.
        com_error_mm: CoM bound per axis [mm], ``≥ 0``.
        exact_com: links whose CoM is known exactly (their box has no CoM width).

    Returns:
        One :class:`LinkPolytope` per moving link, each with 16 vertices (duplicates when a bound is 0) and
        its ``box``.

    Raises:
        InertialErrorsError: a negative or non-finite bound, or a mass bound ≥ 100 %.
    """
    check_bounds(mass_error_pct, com_error_mm)
    scales = np.array([1.0 - mass_error_pct / 100.0, 1.0 + mass_error_pct / 100.0])  # (2,)
    exact = set(exact_com)
    unit = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))  # (8, 3)
    out = []
    for name, li in zip(nom.links, nom.link_inertials, strict=True):
        half = 0.0 if name in exact else com_error_mm / 1000.0
        m = li.mass * scales[:, None]  # (2, 1)
        c = li.com[None, :] + unit * half  # (8, 3)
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


@njit(cache=True)
def com_affine(pos, rot, a_out, g_out):  # type: ignore[no-untyped-def]
    """The CoM's per-link maps (eq. 4): ``a_i = P p_i``, ``G_i = P R_i``.

    Args:
        pos: link frame origins ``p_i``, world frame [m].  # (N, 3)
        rot: link rotations ``R_i`` link → world.  # (N, 3, 3)
        a_out: filled with ``a_i`` [m].  # (N, 2)
        g_out: filled with ``G_i`` [-].  # (N, 2, 3)
    """
    for i in range(pos.shape[0]):
        for x in range(2):
            a_out[i, x] = pos[i, x]
            for y in range(3):
                g_out[i, x, y] = rot[i, x, y]


@njit(cache=True)
def com_velocity_affine(pos, rot, lin, ang, alpha, a_out, g_out):  # type: ignore[no-untyped-def]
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
    for i in range(pos.shape[0]):
        wx, wy, wz = ang[i, 0], ang[i, 1], ang[i, 2]
        a_out[i, 0] = pos[i, 0] + alpha * lin[i, 0]
        a_out[i, 1] = pos[i, 1] + alpha * lin[i, 1]
        for y in range(
            3
        ):  # rows x, y of [ω]× R: (ω × r)_x = ω_y r_z − ω_z r_y, (ω × r)_y = ω_z r_x − ω_x r_z
            rx, ry, rz = rot[i, 0, y], rot[i, 1, y], rot[i, 2, y]
            g_out[i, 0, y] = rx + alpha * (wy * rz - wz * ry)
            g_out[i, 1, y] = ry + alpha * (wz * rx - wx * rz)


# ---------------------------------------------------------------------------------------------------------
# the bound


class RobustBound:
    """``offset_j = max_{φ ∈ U} B_j y(φ) − B_j y(φ̂)`` per polygon row (module docstring), by ``method``.

    Everything that does not change between ticks (the vertex arrays, the nominal ``(m̂_i, m̂_i ĉ_i)``, the
    boxes) is precomputed here; a call gets the per-link maps ``a``, ``G`` and the nominal whole-body point,
    and runs one compiled kernel (:func:`_exact_boxes`, :func:`_paper_boxes`, :func:`_exact_vertices`,
    :func:`_paper_vertices`). One instance is not thread-safe (its buffers are reused).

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
        self._m_nom = np.ascontiguousarray(self.nominal_phi[:, 0])  # (N,) [kg]
        self._h_nom = np.ascontiguousarray(self.nominal_phi[:, 1:])  # (N, 3) [kg·m]
        self.boxes = all(p.box is not None for p in polys)
        self._m_lo = np.zeros(n)
        self._m_hi = np.zeros(n)
        self._c_mid = np.zeros((n, 3))
        self._c_half = np.zeros((n, 3))
        if self.boxes:
            for i, p in enumerate(polys):
                assert p.box is not None
                m_lo, m_hi, lo, hi = p.box
                self._m_lo[i], self._m_hi[i] = m_lo, m_hi
                self._c_mid[i] = 0.5 * (np.asarray(lo) + np.asarray(hi))
                self._c_half[i] = 0.5 * (np.asarray(hi) - np.asarray(lo))  # δ_ia ≥ 0
        self._bufs: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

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
        out = np.empty(len(B))
        self.offsets_into(a, g, np.asarray(y_nom, dtype=float), B, len(B), out)
        return out

    def offsets_into(
        self, a: np.ndarray, g: np.ndarray, y_nom: np.ndarray, B: np.ndarray, ns: int, out: np.ndarray
    ) -> None:
        """:meth:`offsets` of the first ``ns`` rows of ``B`` into ``out[:ns]``, unchecked (500 Hz path)."""
        lam = self._run(a, g, y_nom, B, ns)[0]
        _minus_rows(lam, B, y_nom, ns, out)

    def support_points(self, a: np.ndarray, g: np.ndarray, y_nom: np.ndarray, D: np.ndarray) -> np.ndarray:
        """The point ``y(φ*_d)`` of a maximiser ``φ*_d`` of ``d · y(φ)``, for each direction ``d`` [m].

        For ``"paper"``, the point of eq. (6)'s linear model, ``y(φ̂) + Σ_i F_i (v_i* − φ̂_i)``. Every point is
        a point of the set the uncertainty allows (of its linear model, for ``"paper"``), so their convex
        hull is an inner approximation of it that touches it along each direction (:meth:`polytope`).

        Args:
            a: per-link offsets ``a_i`` [m].  # (N, 2)
            g: per-link linear parts ``G_i``.  # (N, 2, 3)
            y_nom: the nominal whole-body point [m].  # (2,)
            D: directions.  # (nd, 2)

        Returns:
            The maximisers' points [m].  # (nd, 2)
        """
        self._check(a, g, D)
        y_nom = np.asarray(y_nom, dtype=float)
        _, m, c = self._run(a, g, y_nom, D, len(D))
        m, c = m[: len(D)], c[: len(D)]
        pts = a[None] + np.einsum("nab,dnb->dna", g, c)  # (nd, N, 2): the link points at the maximisers
        s, big_m = self._certain(a, g, y_nom)
        if self.method == "paper":  # y(φ̂) + Σ_i (m_i p_i − m̂_i p̂_i) / m_tot, the linear model
            nominal = a + np.einsum("nab,nb->na", g, self._c_nominal())
            moved = np.einsum("dn,dna->da", m, pts) - (self._m_nom[:, None] * nominal).sum(axis=0)
            return y_nom[None, :] + moved / self.total_mass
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

    # ------------------------------------------------------------------ internals
    def _check(self, a: np.ndarray, g: np.ndarray, B: np.ndarray) -> None:
        n = len(self.links)
        if a.shape != (n, 2) or g.shape != (n, 2, 3):
            raise RobustBoundError(
                f"expected a (N, 2) and G (N, 2, 3) with N = {n}, got {a.shape} and {g.shape}"
            )
        if B.ndim != 2 or B.shape[1] != 2:
            raise RobustBoundError(f"B must have shape (ns, 2), got {B.shape}")

    def _c_nominal(self) -> np.ndarray:
        return self._h_nom / self._m_nom[:, None]

    def _certain(self, a: np.ndarray, g: np.ndarray, y_nom: np.ndarray) -> tuple[np.ndarray, float]:
        """``S`` [kg·m] (2,) and ``M`` [kg] of the certain links: ``m̂_tot y(φ̂) − Σ_i (m̂_i a_i + G_i ĥ_i)``."""
        moving = self._m_nom @ a + np.einsum("nab,nb->a", g, self._h_nom)
        return self.total_mass * y_nom - moving, self.total_mass - float(self._m_nom.sum())

    def _run(
        self, a: np.ndarray, g: np.ndarray, y_nom: np.ndarray, B: np.ndarray, ns: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The method's kernel on the first ``ns`` rows.

        Returns:
            ``λ*`` (ns,) [m] and a maximiser's masses [kg] (ns, N) and CoMs, link frame [m] (ns, N, 3)
            (buffers reused between calls).
        """
        bufs = self._bufs.get(ns)
        if bufs is None:
            n = len(self.links)
            bufs = self._bufs[ns] = (np.empty(ns), np.empty((ns, n)), np.empty((ns, n, 3)))
        lam, m, c = bufs
        exact = self.method == "exact"
        if self.boxes:
            box = (
                self._m_nom,
                self._h_nom,
                self._m_lo,
                self._m_hi,
                self._c_mid,
                self._c_half,
                self.total_mass,
            )
            (_exact_boxes if exact else _paper_boxes)(a, g, y_nom, B, ns, *box, lam, m, c)
        else:
            verts = (self._m_nom, self._h_nom, self._v, self.total_mass)
            (_exact_vertices if exact else _paper_vertices)(a, g, y_nom, B, ns, *verts, lam, m, c)
        return lam, m, c


@njit(cache=True)
def _minus_rows(lam, B, y, ns, out):  # type: ignore[no-untyped-def]
    """``out_j = λ*_j − B_j y`` for the first ``ns`` rows [m]."""
    for j in range(ns):
        out[j] = lam[j] - (B[j, 0] * y[0] + B[j, 1] * y[1])


@njit(cache=True)
def _certain_part(a, g, y_nom, m_nom, h_nom, m_tot):  # type: ignore[no-untyped-def]
    """The certain links' ``S = m̂_tot y(φ̂) − Σ_i (m̂_i a_i + G_i ĥ_i)`` [kg·m] and ``M`` [kg].

    ``M = m̂_tot − Σ_i m̂_i``.
    """
    sx, sy, mm = m_tot * y_nom[0], m_tot * y_nom[1], 0.0
    for i in range(a.shape[0]):
        sx -= (
            m_nom[i] * a[i, 0]
            + g[i, 0, 0] * h_nom[i, 0]
            + g[i, 0, 1] * h_nom[i, 1]
            + g[i, 0, 2] * h_nom[i, 2]
        )
        sy -= (
            m_nom[i] * a[i, 1]
            + g[i, 1, 0] * h_nom[i, 0]
            + g[i, 1, 1] * h_nom[i, 1]
            + g[i, 1, 2] * h_nom[i, 2]
        )
        mm += m_nom[i]
    return sx, sy, m_tot - mm


@njit(cache=True)
def _box_values(a, g, bx, by, c_mid, c_half, t, c_row):  # type: ignore[no-untyped-def]
    """``t_i = max_{c ∈ box_i} B_j (a_i + G_i c)`` and each link's maximising CoM, for one row ``B_j``."""
    for i in range(a.shape[0]):
        ti = bx * a[i, 0] + by * a[i, 1]
        for ax in range(3):
            gb = bx * g[i, 0, ax] + by * g[i, 1, ax]  # (G_iᵀ B_jᵀ)_ax
            c = c_mid[i, ax]
            if gb > 0.0:
                c += c_half[i, ax]
            elif gb < 0.0:
                c -= c_half[i, ax]
            c_row[i, ax] = c
            ti += gb * c
        t[i] = ti


@njit(cache=True)
def _exact_boxes(a, g, y_nom, B, ns, m_nom, h_nom, m_lo, m_hi, c_mid, c_half, m_tot, lam, m_out, c_out):  # type: ignore[no-untyped-def]
    """The exact maximum of ``B_j y(φ)`` over box polytopes by the ratio test (module docstring)."""
    n = a.shape[0]
    sx, sy, big_m = _certain_part(a, g, y_nom, m_nom, h_nom, m_tot)
    t = np.empty(n)
    for j in range(ns):
        bx, by = B[j, 0], B[j, 1]
        _box_values(a, g, bx, by, c_mid, c_half, t, c_out[j])
        order = np.argsort(-t)
        num, den = bx * sx + by * sy, big_m
        for i in range(n):  # every mass at its lower bound
            num += m_lo[i] * t[i]
            den += m_lo[i]
        best, kbest = num / den, 0
        for r in range(n):  # then the links of largest t at their upper bound, one more at a time
            i = order[r]
            dm = m_hi[i] - m_lo[i]
            num += dm * t[i]
            den += dm
            if num / den > best:
                best, kbest = num / den, r + 1
        lam[j] = best
        for r in range(n):
            i = order[r]
            m_out[j, i] = m_hi[i] if r < kbest else m_lo[i]


@njit(cache=True)
def _paper_boxes(a, g, y_nom, B, ns, m_nom, h_nom, m_lo, m_hi, c_mid, c_half, m_tot, lam, m_out, c_out):  # type: ignore[no-untyped-def]
    """Eq. (6) over box polytopes: ``B_j y(φ̂) + Σ_i (max_v B_j F_i v − B_j F_i φ̂_i)``.

    ``F_i = m̂_tot⁻¹ [a_i G_i]`` (the total mass taken as known).
    """
    n = a.shape[0]
    t = np.empty(n)
    for j in range(ns):
        bx, by = B[j, 0], B[j, 1]
        _box_values(a, g, bx, by, c_mid, c_half, t, c_out[j])
        acc = 0.0
        for i in range(n):
            m = m_hi[i] if t[i] > 0.0 else m_lo[i]  # max over the mass of m t_i
            m_out[j, i] = m
            nominal = m_nom[i] * (bx * a[i, 0] + by * a[i, 1])
            for ax in range(3):
                nominal += (bx * g[i, 0, ax] + by * g[i, 1, ax]) * h_nom[i, ax]
            acc += m * t[i] - nominal
        lam[j] = bx * y_nom[0] + by * y_nom[1] + acc / m_tot


@njit(cache=True)
def _vertex_values(a, g, bx, by, v, vals):  # type: ignore[no-untyped-def]
    """``B_j (m a_i + G_i h)`` for each link ``i`` and vertex ``(m, h)`` of its polytope [kg·m]."""
    for i in range(v.shape[0]):
        wa = bx * a[i, 0] + by * a[i, 1]
        w0 = bx * g[i, 0, 0] + by * g[i, 1, 0]
        w1 = bx * g[i, 0, 1] + by * g[i, 1, 1]
        w2 = bx * g[i, 0, 2] + by * g[i, 1, 2]
        for k in range(v.shape[1]):
            vals[i, k] = v[i, k, 0] * wa + w0 * v[i, k, 1] + w1 * v[i, k, 2] + w2 * v[i, k, 3]


@njit(cache=True)
def _exact_vertices(a, g, y_nom, B, ns, m_nom, h_nom, v, m_tot, lam, m_out, c_out):  # type: ignore[no-untyped-def]
    """The exact maximum over vertex polytopes by Dinkelbach's iteration (module docstring)."""
    n, nk = v.shape[0], v.shape[1]
    sx, sy, big_m = _certain_part(a, g, y_nom, m_nom, h_nom, m_tot)
    vals = np.empty((n, nk))
    best = np.zeros(n, dtype=np.int64)
    for j in range(ns):
        bx, by = B[j, 0], B[j, 1]
        _vertex_values(a, g, bx, by, v, vals)
        lj = bx * y_nom[0] + by * y_nom[1]  # the nominal's ratio: a feasible start
        for _ in range(100):
            num, den = bx * sx + by * sy, big_m
            for i in range(n):  # the vertex maximizing n_i(v) − λ m(v), per link
                kb, sb = 0, vals[i, 0] - lj * v[i, 0, 0]
                for k in range(1, nk):
                    sk = vals[i, k] - lj * v[i, k, 0]
                    if sk > sb:
                        kb, sb = k, sk
                best[i] = kb
                num += vals[i, kb]
                den += v[i, kb, 0]
            new = num / den
            if new <= lj + 1e-15 * max(1.0, abs(lj)):
                lj = max(lj, new)
                break
            lj = new
        lam[j] = lj
        for i in range(n):
            vb = v[i, best[i]]
            m_out[j, i] = vb[0]
            for ax in range(3):
                c_out[j, i, ax] = vb[1 + ax] / vb[0]


@njit(cache=True)
def _paper_vertices(a, g, y_nom, B, ns, m_nom, h_nom, v, m_tot, lam, m_out, c_out):  # type: ignore[no-untyped-def]
    """Eq. (6) by vertex enumeration: ``B_j y(φ̂) + Σ_i (max_v B_j F_i v − B_j F_i φ̂_i)``."""
    n, nk = v.shape[0], v.shape[1]
    vals = np.empty((n, nk))
    for j in range(ns):
        bx, by = B[j, 0], B[j, 1]
        _vertex_values(a, g, bx, by, v, vals)
        acc = 0.0
        for i in range(n):
            kb = 0
            for k in range(1, nk):
                if vals[i, k] > vals[i, kb]:
                    kb = k
            nominal = m_nom[i] * (bx * a[i, 0] + by * a[i, 1])
            for ax in range(3):
                nominal += (bx * g[i, 0, ax] + by * g[i, 1, ax]) * h_nom[i, ax]
            acc += vals[i, kb] - nominal
            m_out[j, i] = v[i, kb, 0]
            for ax in range(3):
                c_out[j, i, ax] = v[i, kb, 1 + ax] / v[i, kb, 0]
        lam[j] = bx * y_nom[0] + by * y_nom[1] + acc / m_tot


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
