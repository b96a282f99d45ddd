"""Planar geometry helpers: polygons from half-planes, margins, support values, orientations."""

from __future__ import annotations

import numpy as np
import pytest

from balance_harness.models.inertial import rpy_to_matrix
from balance_harness.pictures.geometry import (
    angular_order,
    arrow_quaternions,
    capture_point_margin,
    drop_collinear,
    halfplane_polygon,
    matrix_to_quat_xyzw,
    support_values,
)


def _rect(x0: float, x1: float, y0: float, y1: float) -> tuple[np.ndarray, np.ndarray]:
    B = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    return B, np.array([x1, y1, -x0, -y0])


def _area(v: np.ndarray) -> float:
    return 0.5 * float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))


def test_halfplane_polygon_with_and_without_redundant_rows() -> None:
    B, b = _rect(-1.0, 2.0, -0.5, 0.5)
    v = halfplane_polygon(B, b)
    assert len(v) == 4 and _area(v) == pytest.approx(3.0)  # counter-clockwise: positive area
    v = halfplane_polygon(np.vstack([B, [[0.6, 0.8]]]), np.append(b, 10.0))  # a redundant row
    assert len(v) == 4 and _area(v) == pytest.approx(3.0)
    cut = halfplane_polygon(np.vstack([B, [[0.6, 0.8]]]), np.append(b, 0.0))  # a row that cuts a corner
    assert np.all(cut @ np.array([0.6, 0.8]) <= 1e-9) and _area(cut) < 3.0
    assert len(halfplane_polygon(B[:2], b[:2])) == 0
    assert len(halfplane_polygon(B, np.array([-1.0, 1.0, -1.0, 1.0]))) == 0  # empty set


def test_margin_support_and_collinear_vertices() -> None:
    B, b = _rect(-1.0, 1.0, -1.0, 1.0)
    Bs = np.stack([B, B])
    bs = np.stack([b, np.full(4, np.nan)])
    xi = np.array([[0.5, 0.0], [0.0, 0.0]])
    m = capture_point_margin(Bs, bs, np.array([4, 0]), xi)
    assert m[0] == pytest.approx(0.5) and np.isnan(m[1])  # no rows: no margin
    assert capture_point_margin(Bs[:1], bs[:1], np.array([4]), np.array([[1.5, 0.0]]))[0] == pytest.approx(
        -0.5
    )
    sq = halfplane_polygon(B, b)
    np.testing.assert_allclose(support_values(sq, B), b)
    with_mid = np.array([[-1.0, -1.0], [0.0, -1.0 + 1e-8], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    np.testing.assert_array_equal(drop_collinear(with_mid, 1e-6), with_mid[[0, 2, 3, 4]])
    np.testing.assert_array_equal(drop_collinear(with_mid, 1e-9), with_mid)
    ring = angular_order(np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]))
    assert _area(ring) > 0


def test_orientations() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        rot = rpy_to_matrix(rng.uniform(-3.0, 3.0, 3))
        x, y, z, w = matrix_to_quat_xyzw(rot)
        back = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        np.testing.assert_allclose(back, rot, atol=1e-12)
    d = np.array([[0.0, 0.0, 2.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    for (x, y, z, w), di in zip(arrow_quaternions(d), d, strict=True):
        x_axis = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])
        expect = di / np.linalg.norm(di) if np.any(di) else np.array([1.0, 0.0, 0.0])
        np.testing.assert_allclose(x_axis, expect, atol=1e-12)
