"""Support polygon: convex hull of the contact points as half-planes ``B x ≤ b``."""

from __future__ import annotations

import math

import numpy as np


def monotone_chain(rows: list[list[float]], tol: float) -> list[tuple[float, float]]:
    """Andrew's monotone-chain hull of points given as ``[x, y]`` lists, on plain Python floats.

    A point is dropped from a chain when the cross product of the turn it makes is ``≤ tol`` (so
    collinear points are dropped for ``tol ≥ 0``). Plain floats: for a handful of points this is ~5x
    faster than numpy element access, with the same IEEE operations.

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
    lower = _chain(pts, tol)
    pts.reverse()
    upper = _chain(pts, tol)
    return lower[:-1] + upper[:-1]


def _chain(pts: list[tuple[float, float]], tol: float) -> list[tuple[float, float]]:
    """One chain of :func:`monotone_chain` over sorted (lower) or reverse-sorted (upper) points."""
    chain: list[tuple[float, float]] = []
    for p in pts:
        px, py = p
        while len(chain) >= 2:
            ox, oy = chain[-2]
            ax, ay = chain[-1]
            if (ax - ox) * (py - oy) - (ay - oy) * (px - ox) <= tol:
                chain.pop()
            else:
                break
        chain.append(p)
    return chain


def _hull_tuples(points: np.ndarray) -> list[tuple[float, float]]:
    """Hull vertices of :func:`convex_hull_2d` as tuples (near-collinear points, ``≤ 1e-15``, dropped)."""
    return monotone_chain(np.asarray(points, dtype=float).tolist(), 1e-15)


def convex_hull_2d(points: np.ndarray) -> np.ndarray:
    """Convex hull of 2D points, counter-clockwise, no repeated or collinear vertices (monotone chain).

    Args:
        points: points [m].  # (n, 2)

    Returns:
        Hull vertices [m].  # (k, 2)
    """
    return np.array(_hull_tuples(points), dtype=float).reshape(-1, 2)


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
    """Support polygon of contact points: hull vertices (k, 2), ``B`` (k, 2), ``b`` (k,).

    The same numbers as ``halfplanes(convex_hull_2d(points_xy))``, bit for bit (the same IEEE operations
    in the same order, on Python floats instead of numpy arrays: a 500 Hz call, ~3x faster).
    """
    hull = _hull_tuples(points_xy)
    k = len(hull)
    if k < 3:
        h = np.array(hull, dtype=float).reshape(-1, 2)
        big_b, small_b = halfplanes(h)
        return h, big_b, small_b
    rows: list[tuple[float, float]] = []
    offs: list[float] = []
    for i in range(k):
        x0, y0 = hull[i]
        x1, y1 = hull[i + 1 - k]  # the next vertex, cyclically
        nx, ny = y1 - y0, -(x1 - x0)
        norm = math.sqrt(nx * nx + ny * ny)
        nx, ny = nx / norm, ny / norm
        rows.append((nx, ny))
        offs.append(nx * x0 + ny * y0)
    return np.array(hull), np.array(rows), np.array(offs)
