"""Robust bound of the CoM term of the capture-point inequalities (paper §3, eqs. 3–6).

The CoM xy is linear in the inertial parameters once the total mass is taken as known (eq. 4)::

    c^xy = Σ_i F_i φ_i,    F_i = m_tot⁻¹ P [p_i  R_i  0_3×6],

where ``φ_i = (m_i, m_i c_i, I_i)`` (link frame), ``p_i``/``R_i`` the world placement of link ``i`` and
``P`` the first two rows of ``I_3``. Only the first four entries ``φ_i^com = (m_i, m_i c_i)`` enter, so each
link's uncertainty is a polytope ``U_i`` in those four parameters (:class:`LinkPolytope`). For a polygon row
``B_j`` the worst case over the product polytope ``U = U_1 × … × U_N`` splits into per-link maxima (eq. 6)::

    max_{φ ∈ U} B_j F φ = Σ_i max_{v ∈ vert(U_i)} B_j F_i v,

computed here by vertex enumeration (:class:`RobustCoMBound`). The robust right-hand-side reduction of
row ``j`` (eq. 5) is ``max_val[j] − nominal_val[j]`` [m].

Only the moving links (uncertain inertia) are summed; links attached by fixed joints are certain, and their
contribution cancels in ``max_val − nominal_val``, which is what the controller uses. ``m_tot`` is the
nominal total mass of the whole robot (``NominalModel.total_mass``), so ``nominal_val`` is the moving links'
share of ``B c^xy``.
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


class RobustBoundError(ValueError):
    """Invalid uncertainty polytopes or inputs of the robust bound."""


@dataclass(frozen=True, eq=False)
class LinkPolytope:
    """Uncertainty polytope of one link in ``φ_i^com = (m, m c_x, m c_y, m c_z)`` (paper §2.1).

    Attributes:
        name: URDF link name (a moving link).
        vertices: vertices of the polytope, one per row: mass [kg] and first moment ``m c`` in the link
            frame [kg·m]. Any finite vertex set is allowed (its convex hull is the polytope).  # (k, 4)
    """

    name: str
    vertices: np.ndarray

    def __post_init__(self) -> None:
        v = np.array(self.vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != 4 or v.shape[0] < 1:
            raise RobustBoundError(
                f"link '{self.name}': vertices must have shape (k, 4) with k ≥ 1, "
                f"got {np.shape(self.vertices)}"
            )
        if not np.all(np.isfinite(v)):
            raise RobustBoundError(f"link '{self.name}': vertices must be finite")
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
        One :class:`LinkPolytope` per moving link, each with 16 vertices (duplicates when a bound is 0).

    Raises:
        InertialErrorsError: a negative or non-finite bound, or a mass bound ≥ 100 %.
    """
    check_bounds(mass_error_pct, com_error_mm)
    scales = np.array([1.0 - mass_error_pct / 100.0, 1.0 + mass_error_pct / 100.0])  # (2,)
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=3))) * (com_error_mm / 1000.0)  # (8, 3)
    out = []
    for name, li in zip(nom.links, nom.link_inertials, strict=True):
        m = li.mass * scales[:, None]  # (2, 1)
        c = li.com[None, :] + corners  # (8, 3)
        mass = np.repeat(m, len(c), axis=0)  # (16, 1)
        com = np.tile(c, (len(m), 1))  # (16, 3)
        out.append(LinkPolytope(name, np.hstack([mass, mass * com])))
    return out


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


class RobustCoMBound:
    """Per-tick evaluation of eq. (6) by vertex enumeration, on precomputed flat arrays.

    Each link's vertex set is padded to the largest vertex count ``K`` by repeating its first vertex (which
    leaves the maximum unchanged), and the nominal ``φ̂_i^com`` is appended as column ``K``; everything is
    divided by ``m_tot`` once. A call is then two batched matrix products and two reductions, with no
    per-link Python loop. Buffers are reused between calls, so one instance is not thread-safe.

    Attributes:
        links: moving link names, in ``nom.links`` order.
        total_mass: nominal total mass ``m_tot`` [kg].
        n_vertices: vertex count of each link's polytope.  # (N,)
        nominal_phi: nominal ``(m̂_i, m̂_i ĉ_i)`` per link [kg, kg·m].  # (N, 4)
    """

    def __init__(self, nom: NominalModel, polytopes: Sequence[LinkPolytope]) -> None:
        """Precompute the vertex arrays.

        Args:
            nom: nominal model (moving links, their nominal inertials and the total mass).
            polytopes: one polytope per moving link, in any order.

        Raises:
            RobustBoundError: a moving link without a polytope, an unknown or repeated link name, or a
                non-positive total mass.
        """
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
        self.links: tuple[str, ...] = tuple(nom.links)
        self.total_mass = float(nom.total_mass)
        n = len(self.links)
        verts = [by_name[name].vertices for name in self.links]
        self.n_vertices = np.array([len(v) for v in verts], dtype=np.int64)
        k = int(self.n_vertices.max())
        self._k = k
        self.nominal_phi = np.array([[li.mass, *(li.mass * li.com)] for li in nom.link_inertials])  # (N, 4)
        # columns 0..K-1: vertices (padded), column K: nominal; all pre-divided by m_tot
        vt = np.empty((n, 4, k + 1))
        for i, v in enumerate(verts):
            vt[i, :, : len(v)] = v.T
            vt[i, :, len(v) : k] = v[0][:, None]
            vt[i, :, k] = self.nominal_phi[i]
        vt /= self.total_mass
        self._vt = vt  # (N, 4, K+1)
        self._w = np.zeros((n, 2, 4))  # P [p_i R_i] per link
        # xy CoM contribution F_i v of each vertex (and nominal), world frame [m], vertex axis outermost so
        # that the max over vertices is a fast reduction over contiguous rows
        self._x = np.empty((k + 1, 2, n))  # (K+1, 2, N)
        self._x_t = self._x.transpose(2, 1, 0)  # (N, 2, K+1) view, the matmul output
        self._by_ns: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        #: :meth:`cp_polytope`'s workspaces, per ``(n_dirs, ns)``
        self._cp_workspaces: dict[tuple[int, int], _PolytopeWorkspace] = {}

    @property
    def n_links(self) -> int:
        """Number of moving links ``N``."""
        return len(self.links)

    def _contributions(self, link_pos: np.ndarray, link_rot: np.ndarray) -> np.ndarray:
        """Fill the shared buffer with ``F_i v`` for every vertex and the nominal [m].

        Returns:
            The buffer: ``[k]`` for ``k < K`` is vertex ``k`` (padded), ``[K]`` the nominal.  # (K+1, 2, N)
        """
        n = len(self.links)
        if link_pos.shape != (n, 3) or link_rot.shape != (n, 3, 3):
            raise RobustBoundError(
                f"expected link_pos (N, 3) and link_rot (N, 3, 3) with N = {n}, "
                f"got {link_pos.shape} and {link_rot.shape}"
            )
        w = self._w
        w[:, :, 0] = link_pos[:, :2]
        w[:, :, 1:] = link_rot[:, :2, :]
        np.matmul(w, self._vt, out=self._x_t)
        return self._x

    def compute(
        self, link_pos: np.ndarray, link_rot: np.ndarray, B: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Worst-case and nominal values of ``B_j F φ`` over the moving links (eqs. 4–6).

        Args:
            link_pos: link frame origins ``p_i``, world frame [m], in ``links`` order.  # (N, 3)
            link_rot: link rotations ``R_i`` link → world.  # (N, 3, 3)
            B: support-polygon rows (outward normals; any scale).  # (ns, 2)

        Returns:
            ``(max_val, nominal_val)`` [m] (times the scale of ``B``): ``max_val[j] = Σ_i max_{v ∈ U_i}
            B_j F_i v`` (eq. 6) and ``nominal_val[j] = Σ_i B_j F_i φ̂_i``. The robust offset of row ``j`` is
            ``max_val[j] − nominal_val[j]`` (≥ 0 when each nominal lies in its polytope). Fresh arrays.
            # (ns,), (ns,)

        Raises:
            RobustBoundError: wrong input shapes.
        """
        if B.ndim != 2 or B.shape[1] != 2:
            raise RobustBoundError(f"B must have shape (ns, 2), got {B.shape}")
        x = self._contributions(link_pos, link_rot)
        ns = B.shape[0]
        bufs = self._by_ns.get(ns)
        if bufs is None:
            bufs = (np.empty((self._k + 1, ns, len(self.links))), np.empty((ns, len(self.links))))
            self._by_ns[ns] = bufs
        s, mx = bufs
        np.matmul(B, x, out=s)  # (K+1, ns, N): B_j F_i v
        np.maximum.reduce(s[: self._k], axis=0, out=mx)  # (ns, N): per-link maxima of eq. (6)
        return mx.sum(axis=1), s[self._k].sum(axis=1)

    def cp_polytope(
        self,
        center_xy: np.ndarray,
        link_pos: np.ndarray,
        link_rot: np.ndarray,
        n_dirs: int = 32,
        B: np.ndarray | None = None,
    ) -> np.ndarray:
        """Polygon of the CoM (hence capture-point) xy displacements the uncertainty allows, for drawing.

        For each direction ``d`` the support point ``Σ_i F_i v_i*`` (``v_i*`` the vertex maximizing
        ``d · F_i v``) minus the nominal ``Σ_i F_i φ̂_i`` is taken, shifted by ``center_xy``; the result is
        their convex hull. Every point lies in the exact set (a Minkowski sum of the links' projected
        polytopes), so the polygon is an inner approximation that touches the exact set along each sampled
        direction. Passing the support-polygon rows ``B`` adds them to the directions, so that the
        polygon's support function along each row ``B_j`` equals the robust offset
        ``max_val[j] − nominal_val[j]`` of :meth:`compute`.

        The directions and every intermediate array live in a workspace cached per ``(n_dirs, ns)``
        (:class:`_PolytopeWorkspace`), so a call allocates only the returned vertices (and the hull's
        small lists). The arithmetic is that of the plain formulation: the products ``xv @ d.T``, the
        first maximizer of each link and direction, the maximizers summed link by link in the same
        layout, :func:`convex_hull_ccw`; only the outputs are preallocated, so the vertices are
        bit-identical to it (tested).

        Args:
            center_xy: centre, e.g. the nominal capture point [m].  # (2,)
            link_pos: link frame origins, world frame [m].  # (N, 3)
            link_rot: link rotations link → world.  # (N, 3, 3)
            n_dirs: number of equally spaced directions, ``≥ 1``.
            B: optional extra directions (support-polygon rows).  # (ns, 2)

        Returns:
            Polygon vertices, counter-clockwise, without repetition (a single point when there is no
            uncertainty) [m]; a fresh array.  # (k, 2)

        Raises:
            RobustBoundError: ``n_dirs < 1`` or wrong input shapes.
        """
        if n_dirs < 1:
            raise RobustBoundError(f"n_dirs={n_dirs} must be ≥ 1")
        ns = 0
        if B is not None:
            if B.ndim != 2 or B.shape[1] != 2:
                raise RobustBoundError(f"B must have shape (ns, 2), got {B.shape}")
            ns = B.shape[0]
        cache = self._cp_workspaces
        ws = cache.get((n_dirs, ns))
        if ws is None:
            ws = cache[(n_dirs, ns)] = _PolytopeWorkspace(n_dirs, ns, self._k, len(self.links))
        if ns:
            ws.d[n_dirs:] = B
        x = self._contributions(link_pos, link_rot)  # (K+1, 2, N)
        xv = ws.xv
        np.copyto(xv, x[: self._k].transpose(2, 0, 1))  # (N, K, 2): F_i v per link and vertex
        np.matmul(xv, ws.d_t, out=ws.proj)  # (N, K, nd): d · F_i v
        ws.proj.argmax(axis=1, out=ws.best)  # (N, nd): maximizing vertex (the first of ties)
        np.add(ws.best, ws.link_rows, out=ws.best)  # its row n·K + best in xv viewed as (N·K, 2)
        np.take(ws.xv_rows, ws.best, axis=0, out=ws.gathered)  # (N, nd, 2): the maximizers' F_i v
        pts = ws.pts
        np.add.reduce(ws.gathered, axis=0, out=pts)  # (nd, 2): support points, summed link by link
        np.add.reduce(x[self._k], axis=1, out=ws.nominal)  # (2,): nominal Σ_i F_i φ̂_i
        np.subtract(pts, ws.nominal, out=pts)
        np.add(pts, np.asarray(center_xy, dtype=float), out=pts)
        return _hull_of_rows(pts.tolist())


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
    return _hull_of_rows(pts.tolist())


def _hull_of_rows(rows: list[list[float]]) -> np.ndarray:
    """:func:`convex_hull_ccw` of points given as ``[x, y]`` lists (no checks; collinear points dropped).

    Returns:
        Hull vertices, counter-clockwise from the lexicographically smallest; a fresh array.  # (k, 2)
    """
    return np.array(monotone_chain(rows, 0.0))


class _PolytopeWorkspace:
    """Directions and buffers of :meth:`RobustCoMBound.cp_polytope` for one ``(n_dirs, ns)``.

    Attributes:
        d: directions: ``n_dirs`` equally spaced unit vectors, then the ``ns`` rows of ``B`` (rewritten
            by each call).  # (nd, 2), nd = n_dirs + ns
        d_t: ``d`` transposed (a view).  # (2, nd)
        xv: ``F_i v`` per link and vertex [m].  # (N, K, 2)
        xv_rows: ``xv`` as rows (a view).  # (N·K, 2)
        proj: ``d · F_i v`` per link, vertex and direction [m].  # (N, K, nd)
        best: maximizing vertex per link and direction, then its row in ``xv_rows``.  # (N, nd)
        link_rows: first row of each link in ``xv_rows``, ``n·K``.  # (N, 1)
        gathered: the maximizers' ``F_i v`` [m].  # (N, nd, 2)
        pts: support points, then the polygon's candidate vertices [m].  # (nd, 2)
        nominal: nominal ``Σ_i F_i φ̂_i`` [m].  # (2,)
    """

    def __init__(self, n_dirs: int, ns: int, k: int, n_links: int) -> None:
        """Allocate the buffers and write the equally spaced directions.

        Args:
            n_dirs: equally spaced directions, ``≥ 1``.
            ns: extra directions (rows of ``B``), ``≥ 0``.
            k: padded vertex count ``K``.
            n_links: moving links ``N``.
        """
        nd = n_dirs + ns
        theta = np.arange(n_dirs) * (2.0 * np.pi / n_dirs)
        self.d = np.empty((nd, 2))
        self.d[:n_dirs] = np.column_stack([np.cos(theta), np.sin(theta)])
        self.d_t = self.d.T
        self.xv = np.empty((n_links, k, 2))
        self.xv_rows = self.xv.reshape(n_links * k, 2)
        self.proj = np.empty((n_links, k, nd))
        self.best = np.empty((n_links, nd), dtype=np.intp)
        self.link_rows = (np.arange(n_links, dtype=np.intp) * k)[:, None]
        self.gathered = np.empty((n_links, nd, 2))
        self.pts = np.empty((nd, 2))
        self.nominal = np.empty(2)
