"""Support polygon: convex hull of the contact points as half-planes ``B x ≤ b``.

:func:`support_polygon_rows` is the 500 Hz path (compiled); :func:`convex_hull_2d`, :func:`halfplanes` and
:func:`support_polygon` are the same computation for any caller, returning fresh arrays.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: a point is dropped from the hull when the turn it makes has a cross product ``≤`` this [m²] (so
#: collinear and near-collinear corners go)
HULL_TOL = 1e-15


def monotone_chain(rows: list[list[float]], tol: float) -> list[tuple[float, float]]:
    """Andrew's monotone-chain hull of points given as ``[x, y]`` lists.

    A point is dropped from a chain when the cross product of the turn it makes is ``≤ tol`` (so
    collinear points are dropped for ``tol ≥ 0``).

    Args:
        rows: the points [m].  # n × [x, y]
        tol: cross-product threshold [m²].

    Returns:
        Hull vertices, counter-clockwise from the lexicographically smallest, without repetition (the
        sorted distinct points when there are at most two).
    """
    pts: list[tuple[float, float]] = sorted(set(map(tuple, rows)))  # type: ignore[arg-type]
    if len(pts) <= 2:
        return pts

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    upper: list[tuple[float, float]] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= tol:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= tol:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]


def convex_hull_2d(points: np.ndarray) -> np.ndarray:
    """Convex hull of 2D points, counter-clockwise, no repeated or collinear vertices (monotone chain).

    Args:
        points: points [m].  # (n, 2)

    Returns:
        Hull vertices [m].  # (k, 2)
    """
    return np.array(monotone_chain(np.asarray(points, dtype=float).tolist(), HULL_TOL), dtype=float).reshape(
        -1, 2
    )


def halfplanes(hull: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Half-plane form of a counter-clockwise convex polygon: ``x ∈ S ⇔ B x ≤ b``.

    Args:
        hull: vertices, counter-clockwise [m].  # (k, 2)

    Returns:
        ``B`` unit outward normals (k, 2) and ``b`` offsets [m] (k,).
    """
    nxt = np.roll(hull, -1, axis=0)
    edge = nxt - hull
    normal = np.stack([edge[:, 1], -edge[:, 0]], axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    return normal, np.einsum("ij,ij->i", normal, hull)


def support_polygon(points_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Support polygon of contact points: hull vertices (k, 2), ``B`` (k, 2), ``b`` (k,)."""
    hull = convex_hull_2d(points_xy)
    if len(hull) < 3:
        return hull, np.zeros((0, 2)), np.zeros(0)
    B, b = halfplanes(hull)
    return hull, B, b


@njit(cache=True)
def support_polygon_rows(points, B, b):  # type: ignore[no-untyped-def]
    """:func:`support_polygon` of a few points (compiled): ``B x ≤ b`` written into ``B``, ``b``.

    Args:
        points: contact points; only their x, y are read [m].  # (n, ≥2)
        B: filled (first ``ns`` rows) with the unit outward normals, counter-clockwise.  # (≥n, 2)
        b: filled with the offsets [m].  # (≥n,)

    Returns:
        ``ns``, the number of edges (0 when the points span no area).
    """
    n = points.shape[0]
    xs = np.empty(n)
    ys = np.empty(n)
    m = 0
    for i in range(n):  # insertion sort, lexicographic, without repeats
        x, y = points[i, 0], points[i, 1]
        j = m
        while j > 0 and (xs[j - 1] > x or (xs[j - 1] == x and ys[j - 1] > y)):
            j -= 1
        if j > 0 and xs[j - 1] == x and ys[j - 1] == y:
            continue
        for k in range(m, j, -1):
            xs[k], ys[k] = xs[k - 1], ys[k - 1]
        xs[j], ys[j] = x, y
        m += 1
    if m < 3:
        return 0
    hx = np.empty(2 * m)
    hy = np.empty(2 * m)
    k = 0
    for i in range(m):  # lower chain
        while (
            k >= 2
            and (hx[k - 1] - hx[k - 2]) * (ys[i] - hy[k - 2]) - (hy[k - 1] - hy[k - 2]) * (xs[i] - hx[k - 2])
            <= HULL_TOL
        ):
            k -= 1
        hx[k], hy[k] = xs[i], ys[i]
        k += 1
    low = k + 1
    for i in range(m - 2, -1, -1):  # upper chain
        while (
            k >= low
            and (hx[k - 1] - hx[k - 2]) * (ys[i] - hy[k - 2]) - (hy[k - 1] - hy[k - 2]) * (xs[i] - hx[k - 2])
            <= HULL_TOL
        ):
            k -= 1
        hx[k], hy[k] = xs[i], ys[i]
        k += 1
    ns = k - 1  # the last point repeats the first
    if ns < 3:
        return 0
    for i in range(ns):
        ex, ey = hx[i + 1] - hx[i], hy[i + 1] - hy[i]
        norm = np.sqrt(ey * ey + ex * ex)
        B[i, 0], B[i, 1] = ey / norm, -ex / norm
        b[i] = B[i, 0] * hx[i] + B[i, 1] * hy[i]
    return ns
