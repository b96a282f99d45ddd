import numpy as np

from balance_harness.controllers.polygon import convex_hull_2d, support_polygon


def test_hull_halfplanes_match_membership():
    rng = np.random.default_rng(0)
    for _ in range(20):
        pts = rng.normal(size=(12, 2))
        hull, B, b = support_polygon(pts)
        np.testing.assert_allclose(np.linalg.norm(B, axis=1), 1.0)
        assert np.all(B @ pts.T <= b[:, None] + 1e-12)  # every point inside
        # each hull vertex lies on two edges
        on = np.isclose(B @ hull.T, b[:, None], atol=1e-12)
        assert np.all(on.sum(axis=0) == 2)
        # counter-clockwise
        x, y = hull[:, 0], hull[:, 1]
        assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0


def test_two_feet_rectangle():
    feet = np.array([[-0.1, 0.02], [0.1, 0.02], [0.1, 0.15], [-0.1, 0.15]])
    pts = np.vstack([feet, feet * [1, -1]])
    hull = convex_hull_2d(pts)
    assert len(hull) == 4  # collinear corners dropped


def test_compiled_support_polygon_equals_the_numpy_halfplanes():
    """The compiled 500 Hz path gives ``halfplanes(convex_hull_2d(·))`` (the plain form) to 1e-15."""
    from balance_harness.controllers.polygon import halfplanes, support_polygon_rows

    rng = np.random.default_rng(7)
    sole = np.array([[-0.11, -0.062], [0.10, -0.062], [0.10, 0.062], [-0.11, 0.062]])
    for k in range(3000):
        if k % 3 == 0:
            pts = rng.normal(size=(8, 2)) * 0.1
        elif k % 3 == 1:  # two soles, slightly moved, as in a trial
            pts = np.vstack([sole + [0.0, 0.1], sole - [0.0, 0.1]]) + rng.normal(size=(8, 2)) * 1e-4
        else:
            pts = np.round(rng.normal(size=(int(rng.integers(3, 9)), 2)), 1)  # repeats and collinear points
        B, b = np.zeros((len(pts), 2)), np.zeros(len(pts))
        ns = support_polygon_rows(pts, B, b)
        h0 = convex_hull_2d(pts)
        if len(h0) < 3:
            assert ns == 0
            continue
        B0, b0 = halfplanes(h0)
        assert ns == len(h0)
        np.testing.assert_allclose(B[:ns], B0, atol=1e-15, rtol=0)
        np.testing.assert_allclose(b[:ns], b0, atol=1e-15, rtol=0)
