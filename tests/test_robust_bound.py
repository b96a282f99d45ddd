"""Robust CoM bound (paper eqs. 4–6) against independent oracles: the full 10N-variable LP, Pinocchio's CoM
of the nominal model, and the CoM of perturbed Pinocchio models placed at polytope vertices."""

import numpy as np
import pinocchio as pin
import pytest
import scipy.sparse as sp
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from controllers.robust_bound import (
    LinkPolytope,
    RobustBoundError,
    RobustCoMBound,
    box_polytopes,
    convex_hull_ccw,
    link_placements,
)
from models.inertial import InertialErrors, LinkError, parse_urdf_inertials
from models.nominal import build_nominal
from tests.conftest import random_states

HIGHS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}


# ---------------------------------------------------------------------------------------------------------
# independent helpers (no code of controllers.robust_bound)


def placements(nom, q):
    """World placement of every moving link, straight from Pinocchio: list of SE3."""
    data = nom.data()
    pin.forwardKinematics(nom.model, data, q)
    return [pin.updateFramePlacement(nom.model, data, int(f)).copy() for f in nom.link_frames]


def arrays(placs):
    pos = np.array([M.translation for M in placs])
    rot = np.array([M.rotation for M in placs])
    return pos, rot


def full_F(nom, placs):
    """Eq. (4): F = [F_1 … F_N], F_i = m_tot⁻¹ P [p_i R_i 0_3×6].  # (2, 10N)"""
    P = np.eye(3)[:2]
    blocks = [P @ np.hstack([M.translation[:, None], M.rotation, np.zeros((3, 6))]) for M in placs]
    return np.hstack(blocks) / nom.total_mass


def nominal_inertia_entries(li):
    i = li.rotation @ li.inertia @ li.rotation.T
    return np.array([i[0, 0], i[0, 1], i[0, 2], i[1, 1], i[1, 2], i[2, 2]])


def inertia_bounds(nom):
    """A box on the 6 rotational-inertia entries of every link (they do not enter the CoM)."""
    out = []
    for li in nom.link_inertials:
        e = nominal_inertia_entries(li)
        out += [(None, None)] * 4 + [(x - 0.05, x + 0.05) for x in e]
    return out


def lp_vrep(nom, F, polys, row):
    """max B_j F φ over φ ∈ U_1 × … × U_N, variables (φ (10N), λ (Σ k_i)): φ_i^com = V_iᵀ λ_i, Σ λ_i = 1."""
    n = len(polys)
    ks = [len(p.vertices) for p in polys]
    nl = sum(ks)
    nphi = 10 * n
    c = np.concatenate([-(row @ F), np.zeros(nl)])
    A = sp.lil_matrix((5 * n, nphi + nl))
    b = np.zeros(5 * n)
    off = nphi
    for i, (p, k) in enumerate(zip(polys, ks, strict=True)):
        for a in range(4):
            A[5 * i + a, 10 * i + a] = 1.0
            A[5 * i + a, off : off + k] = -p.vertices[:, a]
        A[5 * i + 4, off : off + k] = 1.0
        b[5 * i + 4] = 1.0
        off += k
    bounds = inertia_bounds(nom) + [(0.0, None)] * nl
    res = linprog(c, A_eq=A.tocsr(), b_eq=b, bounds=bounds, method="highs", options=HIGHS)
    assert res.status == 0, res.message
    return -res.fun


def lp_hrep_box(nom, F, row, mass_pct, com_mm):
    """Same LP for the box uncertainty in H-representation, in the 10N parameters φ only:
    m̂(1−p) ≤ m ≤ m̂(1+p) and m (ĉ−δ) ≤ m c ≤ m (ĉ+δ) per axis (linear in (m, m c) since m > 0)."""
    n = len(nom.links)
    rows, rhs = [], []
    d = com_mm / 1000.0
    bounds = inertia_bounds(nom)
    for i, li in enumerate(nom.link_inertials):
        bounds[10 * i] = (li.mass * (1 - mass_pct / 100), li.mass * (1 + mass_pct / 100))
        for a in range(3):
            up = np.zeros(10 * n)  # h_a − m (ĉ_a + δ) ≤ 0
            up[10 * i + 1 + a] = 1.0
            up[10 * i] = -(li.com[a] + d)
            lo = np.zeros(10 * n)  # −h_a + m (ĉ_a − δ) ≤ 0
            lo[10 * i + 1 + a] = -1.0
            lo[10 * i] = li.com[a] - d
            rows += [up, lo]
            rhs += [0.0, 0.0]
    res = linprog(
        -(row @ F), A_ub=np.array(rows), b_ub=np.array(rhs), bounds=bounds, method="highs", options=HIGHS
    )
    assert res.status == 0, res.message
    return -res.fun


def random_rows(rng, ns):
    ang = np.sort(rng.uniform(0, 2 * np.pi, ns))
    return np.column_stack([np.cos(ang), np.sin(ang)])


def random_polytopes(nom, rng):
    out = []
    for name, li in zip(nom.links, nom.link_inertials, strict=True):
        k = int(rng.integers(1, 13))
        m = li.mass * rng.uniform(0.5, 1.5, k)
        c = li.com + rng.uniform(-0.06, 0.06, (k, 3))
        out.append(LinkPolytope(name, np.column_stack([m, m[:, None] * c])))
    return out


def first_moment_of(model, q):
    """m_tot c of a Pinocchio model (its own masses)."""
    data = model.createData()
    c = pin.centerOfMass(model, data, q)
    return c * data.mass[0]


def errors_at_vertices(nom, polys, idx):
    """InertialErrors placing each link at vertex idx[i] of its (box) polytope."""
    links = {}
    for name, li, p, k in zip(nom.links, nom.link_inertials, polys, idx, strict=True):
        v = p.vertices[k]
        c = v[1:] / v[0]
        links[name] = LinkError(float(v[0] / li.mass), tuple(float(x) for x in c - li.com))
    return InertialErrors(links)


@pytest.fixture(scope="module")
def configs(nom):
    return [pin.normalize(nom.model, q) for q, _ in random_states(nom, 20, seed=20170)]


# ---------------------------------------------------------------------------------------------------------


def test_box_polytopes_shape_and_vertices(nom):
    polys = box_polytopes(nom, 10.0, 20.0)
    assert [p.name for p in polys] == list(nom.links)
    for p, li in zip(polys, nom.link_inertials, strict=True):
        assert p.vertices.shape == (16, 4)
        m = p.vertices[:, 0]
        np.testing.assert_allclose(np.unique(m), [0.9 * li.mass, 1.1 * li.mass], rtol=1e-15)
        c = p.vertices[:, 1:] / m[:, None]
        np.testing.assert_allclose(np.abs(c - li.com), 0.02, rtol=1e-9)
        assert len({tuple(np.sign(np.round(x, 12))) for x in c - li.com}) == 8
    assert not polys[0].vertices.flags.writeable


def test_invalid_inputs(nom):
    with pytest.raises(RobustBoundError, match=r"\(k, 4\)"):
        LinkPolytope("base_link", np.zeros((3, 3)))
    with pytest.raises(RobustBoundError, match="finite"):
        LinkPolytope("base_link", np.full((2, 4), np.nan))
    polys = box_polytopes(nom, 10.0, 20.0)
    with pytest.raises(RobustBoundError, match="missing: \\['base_link'\\]"):
        RobustCoMBound(nom, polys[1:])
    with pytest.raises(RobustBoundError, match="two polytopes"):
        RobustCoMBound(nom, [*polys, polys[0]])
    with pytest.raises(RobustBoundError, match="unknown: \\['nope'\\]"):
        RobustCoMBound(nom, [*polys, LinkPolytope("nope", np.ones((1, 4)))])
    rb = RobustCoMBound(nom, polys[::-1])  # any order
    pos, rot = np.zeros((33, 3)), np.tile(np.eye(3), (33, 1, 1))
    with pytest.raises(RobustBoundError, match="B must"):
        rb.compute(pos, rot, np.zeros((4, 3)))
    with pytest.raises(RobustBoundError, match="link_pos"):
        rb.compute(pos[:-1], rot[:-1], np.zeros((4, 2)))
    with pytest.raises(RobustBoundError, match="n_dirs"):
        rb.cp_polytope(np.zeros(2), pos, rot, n_dirs=0)


def test_link_placements_match_pinocchio(nom, configs):
    data = nom.data()
    pos, rot = np.empty((33, 3)), np.empty((33, 3, 3))
    for q in configs[:3]:
        pin.framesForwardKinematics(nom.model, data, q)
        link_placements(nom, data, pos, rot)
        p_ref, r_ref = arrays(placements(nom, q))
        np.testing.assert_array_equal(pos, p_ref)
        np.testing.assert_array_equal(rot, r_ref)


def test_enumeration_equals_full_lp_general_polytopes(nom, configs):
    """Eq. (6) by enumeration == the 10N-variable LP of eq. (5) over random V-polytopes (V-representation)."""
    rng = np.random.default_rng(1)
    for q in configs:
        polys = random_polytopes(nom, rng)
        rb = RobustCoMBound(nom, polys)
        placs = placements(nom, q)
        pos, rot = arrays(placs)
        F = full_F(nom, placs)
        B = random_rows(rng, int(rng.integers(3, 9)))
        max_val, nominal_val = rb.compute(pos, rot, B)
        assert max_val.shape == nominal_val.shape == (len(B),)
        phi_hat = np.concatenate(
            [
                np.concatenate([[li.mass], li.mass * li.com, nominal_inertia_entries(li)])
                for li in nom.link_inertials
            ]
        )
        np.testing.assert_allclose(nominal_val, B @ F @ phi_hat, atol=1e-13, rtol=0)
        for j, row in enumerate(B):
            assert max_val[j] == pytest.approx(lp_vrep(nom, F, polys, row), abs=1e-9, rel=0)


def test_enumeration_equals_full_lp_box(nom, configs):
    """Same with box_polytopes against the LP in H-representation (no vertices involved)."""
    rng = np.random.default_rng(2)
    rb = RobustCoMBound(nom, box_polytopes(nom, 20.0, 40.0))
    for q in configs:
        placs = placements(nom, q)
        pos, rot = arrays(placs)
        F = full_F(nom, placs)
        B = random_rows(rng, int(rng.integers(3, 9)))
        max_val, nominal_val = rb.compute(pos, rot, B)
        assert np.all(max_val - nominal_val > 0.0)  # the nominal is inside every box
        for j, row in enumerate(B):
            assert max_val[j] == pytest.approx(lp_hrep_box(nom, F, row, 20.0, 40.0), abs=1e-9, rel=0)


def test_zero_uncertainty_gives_nominal_and_pinocchio_com(nom, configs):
    """0 % / 0 mm: max == nominal; nominal + certain (fixed) links == B · Pinocchio CoM."""
    rng = np.random.default_rng(3)
    rb = RobustCoMBound(nom, box_polytopes(nom, 0.0, 0.0))
    inertials = parse_urdf_inertials(nom.urdf_text)
    fixed = [n for n, li in inertials.items() if n not in nom.links and li.mass > 0.0]
    assert "left_sole_link" in fixed
    data = nom.data()
    for q in configs:
        pos, rot = arrays(placements(nom, q))
        B = random_rows(rng, 6)
        max_val, nominal_val = rb.compute(pos, rot, B)
        np.testing.assert_allclose(max_val, nominal_val, atol=1e-15, rtol=0)
        pin.framesForwardKinematics(nom.model, data, q)
        certain = np.zeros(3)
        for n in fixed:
            M = data.oMf[nom.frame_id(n)]
            li = inertials[n]
            certain += li.mass * (M.translation + M.rotation @ li.com)
        com = pin.centerOfMass(nom.model, nom.data(), q)
        np.testing.assert_allclose(
            nominal_val + B @ certain[:2] / nom.total_mass, B @ com[:2], atol=1e-12, rtol=0
        )


def test_perturbed_models_never_exceed_bound_and_maximizer_attains_it(nom, configs):
    """Perturbed Pinocchio models (URDF edited at polytope vertices, or sampled inside the box): the change
    of B · first moment / m̂_tot never exceeds the robust offset; the per-row maximizing vertices attain it."""
    rng = np.random.default_rng(4)
    pct, mm = 20.0, 40.0
    polys = box_polytopes(nom, pct, mm)
    rb = RobustCoMBound(nom, polys)
    for q in configs[:2]:
        placs = placements(nom, q)
        pos, rot = arrays(placs)
        B = random_rows(rng, 6)
        max_val, nominal_val = rb.compute(pos, rot, B)
        offset = max_val - nominal_val
        h_nom = first_moment_of(nom.model, q)

        def delta(errors, q=q, h_nom=h_nom):
            model = build_nominal(nom.robot, errors).model
            return (first_moment_of(model, q) - h_nom)[:2] / nom.total_mass

        for _ in range(4):
            idx = rng.integers(0, 16, len(nom.links))
            assert np.all(B @ delta(errors_at_vertices(nom, polys, idx)) <= offset + 1e-12)
        for s in range(4):
            e = InertialErrors.sample(nom.links, pct, mm, seed=int(rng.integers(1 << 30)) + s)
            assert np.all(B @ delta(e) <= offset + 1e-12)
        F = full_F(nom, placs).reshape(2, len(nom.links), 10)[:, :, :4]  # (2, N, 4)
        for j, row in enumerate(B):
            g = np.einsum("x,xnd->nd", row, F)  # (N, 4)
            idx = [int(np.argmax(p.vertices @ g[i])) for i, p in enumerate(polys)]
            assert row @ delta(errors_at_vertices(nom, polys, idx)) == pytest.approx(
                offset[j], abs=1e-12, rel=0
            )


def _support(poly, d):
    return float(np.max(poly @ d))


def _check_ccw_convex(poly):
    e = np.roll(poly, -1, axis=0) - poly
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    assert np.all(cross > 0.0)


def test_cp_polytope_support_equals_robust_offset(nom, configs):
    rng = np.random.default_rng(5)
    for polys in (box_polytopes(nom, 20.0, 40.0), random_polytopes(nom, rng)):
        rb = RobustCoMBound(nom, polys)
        for q in configs[:5]:
            pos, rot = arrays(placements(nom, q))
            center = rng.uniform(-1, 1, 2)
            B = random_rows(rng, int(rng.integers(3, 9)))
            max_val, nominal_val = rb.compute(pos, rot, B)
            offset = max_val - nominal_val
            poly = rb.cp_polytope(center, pos, rot, n_dirs=32, B=B)
            assert poly.ndim == 2 and poly.shape[1] == 2 and len(poly) >= 3
            _check_ccw_convex(poly)
            for j, row in enumerate(B):
                assert _support(poly - center, row) == pytest.approx(offset[j], abs=1e-12, rel=0)
            # without B: an inner approximation, exact along the sampled directions (here ±x, ±y)
            poly32 = rb.cp_polytope(center, pos, rot, n_dirs=32)
            for d in rng.normal(size=(10, 2)):
                mx, nv = rb.compute(pos, rot, d[None, :])
                assert _support(poly32 - center, d) <= mx[0] - nv[0] + 1e-12
            axes = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
            mx, nv = rb.compute(pos, rot, axes)
            for j, d in enumerate(axes):
                assert _support(poly32 - center, d) == pytest.approx(mx[j] - nv[j], abs=1e-12, rel=0)


def test_cp_polytope_without_uncertainty_is_the_center(nom, configs):
    rb = RobustCoMBound(nom, box_polytopes(nom, 0.0, 0.0))
    pos, rot = arrays(placements(nom, configs[0]))
    poly = rb.cp_polytope(np.array([0.3, -0.2]), pos, rot)
    assert poly.shape == (1, 2)
    np.testing.assert_allclose(poly[0], [0.3, -0.2], atol=1e-15)


def test_convex_hull_matches_scipy():
    rng = np.random.default_rng(6)
    for _ in range(20):
        pts = rng.normal(size=(int(rng.integers(3, 60)), 2))
        hull = convex_hull_ccw(pts)
        ref = pts[ConvexHull(pts).vertices]  # counter-clockwise in 2-D
        assert {tuple(p) for p in hull} == {tuple(p) for p in ref}
        _check_ccw_convex(hull)
    np.testing.assert_array_equal(
        convex_hull_ccw(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])), [[0, 0], [2, 2]]
    )
    with pytest.raises(RobustBoundError):
        convex_hull_ccw(np.zeros((0, 2)))


# ---------------------------------------------------------------------------------------------------------
# cp_polytope and convex_hull_ccw against the plain formulation they were optimized from (bit for bit:
# the vertices are logged)


def _plain_hull(points):
    """Andrew's monotone chain, written plainly (the original convex_hull_ccw)."""
    uniq = sorted({(float(a), float(b)) for a, b in np.asarray(points, dtype=float)})
    if len(uniq) <= 2:
        return np.array(uniq)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in uniq:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0.0:
            lower.pop()
        lower.append(p)
    for p in reversed(uniq):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0.0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def _plain_cp_polytope(rb, center, pos, rot, n_dirs, B):
    """The original cp_polytope: fresh arrays, take_along_axis, sum, plain hull."""
    theta = np.arange(n_dirs) * (2.0 * np.pi / n_dirs)
    d = np.column_stack([np.cos(theta), np.sin(theta)])
    if B is not None:
        d = np.vstack([d, B])
    x = rb._contributions(pos, rot).copy()
    k = rb._k
    xv = x[:k].transpose(2, 0, 1)
    best = np.argmax(xv @ d.T, axis=1)
    support = np.take_along_axis(xv, best[:, :, None], axis=1).sum(axis=0)
    return _plain_hull(support - x[k].sum(axis=1) + np.asarray(center, dtype=float))


def test_cp_polytope_is_bitwise_the_plain_formulation(nom, configs):
    rng = np.random.default_rng(11)
    cases = [box_polytopes(nom, 10.0, 20.0), box_polytopes(nom, 0.0, 20.0), random_polytopes(nom, rng)]
    cases.append(box_polytopes(nom, 0.0, 0.0))
    for polys in cases:
        rb = RobustCoMBound(nom, polys)
        for q in configs[:6]:
            pos, rot = arrays(placements(nom, q))
            for n_dirs in (1, 2, 3, 16, 32):
                for B in (None, np.zeros((0, 2)), random_rows(rng, int(rng.integers(3, 9)))):
                    center = rng.uniform(-1, 1, 2) if n_dirs % 2 else np.zeros(2)
                    ref = _plain_cp_polytope(rb, center, pos, rot, n_dirs, B)
                    for _ in range(2):  # the second call reuses the cached workspace
                        got = rb.cp_polytope(center, pos, rot, n_dirs=n_dirs, B=B)
                        assert got.dtype == ref.dtype and got.shape == ref.shape
                        assert got.tobytes() == ref.tobytes()
    # the result is a fresh array: changing it does not change the next call's
    pos, rot = arrays(placements(nom, configs[0]))
    rb = RobustCoMBound(nom, box_polytopes(nom, 10.0, 20.0))
    first = rb.cp_polytope(np.zeros(2), pos, rot, n_dirs=16)
    keep = first.copy()
    first[:] = np.nan
    np.testing.assert_array_equal(rb.cp_polytope(np.zeros(2), pos, rot, n_dirs=16), keep)


def test_convex_hull_is_bitwise_the_plain_monotone_chain():
    rng = np.random.default_rng(12)
    sets = [rng.normal(size=(int(rng.integers(1, 40)), 2)) for _ in range(200)]
    sets += [np.round(rng.normal(size=(30, 2)), 1) for _ in range(50)]  # duplicates, collinear runs
    line = np.linspace(0.0, 1.0, 7)
    sets += [np.column_stack([line, 2.0 * line]), np.array([[0.0, -0.0], [-0.0, 0.0], [1.0, 0.0]])]
    sets += [np.zeros((5, 2)), np.array([[1.0, 2.0]]), np.array([[1.0, 2.0], [3.0, 4.0], [1.0, 2.0]])]
    for pts in sets:
        ref = _plain_hull(pts)
        got = convex_hull_ccw(pts)
        assert got.shape == ref.shape and got.tobytes() == ref.tobytes()
