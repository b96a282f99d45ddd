"""Robust bounds (paper eqs. 4–6 and the exact worst case of the mass-weighted ratio) against independent
oracles: LPs (the 10N-variable LP of eq. 5; a Charnes–Cooper LP of the linear-fractional program), brute
force, robots sampled inside the bounds, and perturbed Pinocchio models."""

import itertools

import numpy as np
import pinocchio as pin
import pytest
import scipy.sparse as sp
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from balance_harness.controllers.robust_bound import (
    LinkPolytope,
    RobustBound,
    RobustBoundError,
    box_polytopes,
    com_affine,
    com_velocity_affine,
    convex_hull_ccw,
    link_placements,
)
from balance_harness.models.inertial import InertialErrors, parse_urdf_inertials
from balance_harness.models.nominal import build_nominal
from tests.conftest import random_states

HIGHS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}


# ---------------------------------------------------------------------------------------------------------
# independent helpers (no code of balance_harness.controllers.robust_bound)


def placements(nom, q):
    """World placement of every moving link, straight from Pinocchio: list of SE3."""
    data = nom.data()
    pin.forwardKinematics(nom.model, data, q)
    return [pin.updateFramePlacement(nom.model, data, int(f)).copy() for f in nom.link_frames]


def arrays(placs):
    pos = np.array([M.translation for M in placs])
    rot = np.array([M.rotation for M in placs])
    return pos, rot


def fd_velocities(nom, q, v, h=1e-6):
    """Link frame linear and angular velocities (world axes) by central differences of the placements."""
    qp = pin.integrate(nom.model, q, v * h)
    qm = pin.integrate(nom.model, q, -v * h)
    pp, rp = arrays(placements(nom, qp))
    pm, rm = arrays(placements(nom, qm))
    _, r0 = arrays(placements(nom, q))
    lin = (pp - pm) / (2 * h)
    rdot = (rp - rm) / (2 * h)  # Ṙ = [ω]× R
    w = np.einsum("nab,ncb->nac", rdot, r0)  # [ω]×
    ang = np.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], axis=1)
    return lin, ang


def pin_velocities(nom, q, v):
    """Link frame velocities (world axes) from Pinocchio's frame velocities."""
    data = nom.data()
    pin.forwardKinematics(nom.model, data, q, v)
    vel = [pin.getFrameVelocity(nom.model, data, int(f), pin.LOCAL_WORLD_ALIGNED) for f in nom.link_frames]
    return np.array([x.linear for x in vel]), np.array([x.angular for x in vel])


def point_maps(pos, rot, lin=None, ang=None, alpha=0.0):
    """a_i, G_i of y = c (lin None) or y = c + α ċ, written out with explicit cross products."""
    if lin is None:
        return pos[:, :2].copy(), rot[:, :2, :].copy()
    cross = np.stack([np.cross(ang, rot[:, :, k]) for k in range(3)], axis=2)  # [ω]× R, column by column
    return (pos + alpha * lin)[:, :2], (rot + alpha * cross)[:, :2, :]


def certain_links(nom, q, v=None, alpha=0.0):
    """Mass M [kg] and the moment S of y [kg·m] of the links with certain inertia (fixed-joint links)."""
    inertials = parse_urdf_inertials(nom.urdf_text)
    fixed = [n for n, li in inertials.items() if n not in nom.links and li.mass > 0.0]
    data = nom.data()
    if v is None:
        pin.framesForwardKinematics(nom.model, data, q)
    else:
        pin.forwardKinematics(nom.model, data, q, v)
        pin.updateFramePlacements(nom.model, data)
    s, m = np.zeros(3), 0.0
    for n in fixed:
        f = nom.frame_id(n)
        M = data.oMf[f]
        li = inertials[n]
        x = M.translation + M.rotation @ li.com
        if v is not None:
            vel = pin.getFrameVelocity(nom.model, data, f, pin.LOCAL_WORLD_ALIGNED)
            x = x + alpha * (vel.linear + np.cross(vel.angular, M.rotation @ li.com))
        s += li.mass * x
        m += li.mass
    return s[:2], m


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


def nominal_point(nom, a, g, s_cert, m_cert):
    """y(φ̂) from the maps and the certain links (the nominal masses and CoMs of the URDF)."""
    num = s_cert + sum(li.mass * (a[i] + g[i] @ li.com) for i, li in enumerate(nom.link_inertials))
    return num / (m_cert + sum(li.mass for li in nom.link_inertials))


def lp_ratio_vrep(polys, a, g, s_cert, m_cert, row):
    """max_φ B·y(φ) over vertex polytopes, by the Charnes–Cooper LP: variables μ_ik = t λ_ik ≥ 0, t ≥ 0;
    Σ_k μ_ik = t; m_cert t + Σ_ik m_ik μ_ik = 1; objective (B·S) t + Σ_ik (B·(m a_i + G_i h)) μ_ik."""
    ks = [len(p.vertices) for p in polys]
    nl = sum(ks)
    c = np.zeros(nl + 1)
    norm = np.zeros(nl + 1)
    A = sp.lil_matrix((len(polys) + 1, nl + 1))
    off = 0
    for i, (p, k) in enumerate(zip(polys, ks, strict=True)):
        V = p.vertices
        c[off : off + k] = -(V[:, 0] * (row @ a[i]) + V[:, 1:] @ (g[i].T @ row))
        norm[off : off + k] = V[:, 0]
        A[i, off : off + k] = 1.0
        A[i, nl] = -1.0
        off += k
    c[nl] = -(row @ s_cert)
    norm[nl] = m_cert
    A[len(polys), :] = norm
    b = np.zeros(len(polys) + 1)
    b[-1] = 1.0
    res = linprog(c, A_eq=A.tocsr(), b_eq=b, bounds=[(0.0, None)] * (nl + 1), method="highs", options=HIGHS)
    assert res.status == 0, res.message
    return -res.fun


def lp_ratio_hrep_box(nom, a, g, s_cert, m_cert, row, pct, mm):
    """Same for the box uncertainty in H-representation: variables (t, y_i = t (m_i, m_i c_i)):
    t m̂(1−p) ≤ y_m ≤ t m̂(1+p), y_m (ĉ−δ) ≤ y_h ≤ y_m (ĉ+δ), m_cert t + Σ y_m = 1."""
    n = len(nom.links)
    d = mm / 1000.0
    nv = 1 + 4 * n
    c = np.zeros(nv)
    c[0] = -(row @ s_cert)
    rows, rhs = [], []
    eq = np.zeros(nv)
    eq[0] = m_cert
    for i, li in enumerate(nom.link_inertials):
        o = 1 + 4 * i
        c[o] = -(row @ a[i])
        c[o + 1 : o + 4] = -(g[i].T @ row)
        eq[o] = 1.0
        for sign, bound in ((1.0, li.mass * (1 + pct / 100)), (-1.0, li.mass * (1 - pct / 100))):
            r = np.zeros(nv)  # sign (y_m − t bound) ≤ 0
            r[o], r[0] = sign, -sign * bound
            rows.append(r)
            rhs.append(0.0)
        for ax in range(3):
            up = np.zeros(nv)  # y_h − y_m (ĉ + δ) ≤ 0
            up[o + 1 + ax], up[o] = 1.0, -(li.com[ax] + d)
            lo = np.zeros(nv)  # −y_h + y_m (ĉ − δ) ≤ 0
            lo[o + 1 + ax], lo[o] = -1.0, li.com[ax] - d
            rows += [up, lo]
            rhs += [0.0, 0.0]
    bounds = [(0.0, None)] + [(None, None)] * (4 * n)
    res = linprog(
        c,
        A_ub=np.array(rows),
        b_ub=np.array(rhs),
        A_eq=eq[None],
        b_eq=[1.0],
        bounds=bounds,
        method="highs",
        options=HIGHS,
    )
    assert res.status == 0, res.message
    return -res.fun


def moved(q, dx=1.0, dy=-0.6, yaw=0.8):
    """``q`` with the base moved by (dx, dy) and turned by ``yaw`` about the world z axis."""
    out = q.copy()
    rz = pin.utils.rotate("z", yaw)
    base = pin.XYZQUATToSE3(q[:7])
    new = pin.SE3(rz, np.array([dx, dy, 0.0])) * base
    out[:7] = pin.SE3ToXYZQUAT(new)
    return out, rz[:2, :2]


@pytest.fixture(scope="module")
def configs(nom):
    return [pin.normalize(nom.model, q) for q, _ in random_states(nom, 20, seed=20170)]


@pytest.fixture(scope="module")
def states(nom):
    """22 (q, v): the reference posture at rest, 20 random states, and a random state moved 1 m and
    turned about z."""
    out = [(nom.q_ref.copy(), np.zeros(nom.nv))]
    out += [(pin.normalize(nom.model, q), 0.3 * v) for q, v in random_states(nom, 20, seed=7)]
    q, v = out[3]
    out.append((moved(q)[0], v.copy()))  # v is in the base frame: unchanged by the move
    return out


# ---------------------------------------------------------------------------------------------------------
# polytopes and inputs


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
        assert p.box is not None
        np.testing.assert_allclose(p.box[0], 0.9 * li.mass, rtol=1e-15)
        np.testing.assert_allclose(np.array(p.box[3]) - p.box[2], 0.04, rtol=1e-12)
    assert not polys[0].vertices.flags.writeable


def test_invalid_inputs(nom):
    with pytest.raises(RobustBoundError, match=r"\(k, 4\)"):
        LinkPolytope("base_link", np.zeros((3, 3)))
    with pytest.raises(RobustBoundError, match="finite"):
        LinkPolytope("base_link", np.full((2, 4), np.nan))
    with pytest.raises(RobustBoundError, match="mass must be > 0"):
        LinkPolytope("base_link", np.zeros((2, 4)))
    polys = box_polytopes(nom, 10.0, 20.0)
    with pytest.raises(RobustBoundError, match="missing: \\['base_link'\\]"):
        RobustBound(nom, polys[1:])
    with pytest.raises(RobustBoundError, match="two polytopes"):
        RobustBound(nom, [*polys, polys[0]])
    with pytest.raises(RobustBoundError, match="unknown: \\['nope'\\]"):
        RobustBound(nom, [*polys, LinkPolytope("nope", np.ones((1, 4)))])
    with pytest.raises(RobustBoundError, match="robust_bound = 'lp'"):
        RobustBound(nom, polys, "lp")
    rb = RobustBound(nom, polys[::-1])  # any order
    n = rb.n_links
    a, g = np.zeros((n, 2)), np.zeros((n, 2, 3))
    with pytest.raises(RobustBoundError, match="B must"):
        rb.offsets(a, g, np.zeros(2), np.zeros((4, 3)))
    with pytest.raises(RobustBoundError, match="expected a"):
        rb.offsets(a[:-1], g[:-1], np.zeros(2), np.zeros((4, 2)))
    with pytest.raises(RobustBoundError, match="n_dirs"):
        rb.polytope(a, g, np.zeros(2), n_dirs=0)


def test_link_placements_match_pinocchio(nom, configs):
    data = nom.data()
    n = len(nom.links)
    pos, rot = np.empty((n, 3)), np.empty((n, 3, 3))
    for q in configs[:3]:
        pin.framesForwardKinematics(nom.model, data, q)
        link_placements(nom, data, pos, rot)
        p_ref, r_ref = arrays(placements(nom, q))
        np.testing.assert_array_equal(pos, p_ref)
        np.testing.assert_array_equal(rot, r_ref)


def test_point_maps_give_the_perturbed_models_com_and_velocity(nom, states):
    """y = (S + Σ m_i (a_i + G_i c_i)) / (M + Σ m_i) with the maps of com_affine / com_velocity_affine equals
    c and c + α ċ of an independently built perturbed Pinocchio model (URDF edited)."""
    alpha = 0.31
    n = len(nom.links)
    a, g = np.empty((n, 2)), np.empty((n, 2, 3))
    for k, (q, v) in enumerate(states[1:4]):
        e = InertialErrors.sample(nom.links, 20.0, 40.0, seed=100 + k)
        true = build_nominal(nom.robot, e)
        td = true.model.createData()
        c_true = pin.centerOfMass(true.model, td, q, v).copy()
        y_true = c_true[:2] + alpha * td.vcom[0][:2]
        m = np.array(
            [li.mass * e.links[nm].mass_scale for nm, li in zip(nom.links, nom.link_inertials, strict=True)]
        )
        c = np.array(
            [li.com + e.links[nm].com_offset for nm, li in zip(nom.links, nom.link_inertials, strict=True)]
        )
        pos, rot = arrays(placements(nom, q))
        lin, ang = fd_velocities(nom, q, v)
        for y_want, (lin_k, ang_k, alp) in ((c_true[:2], (None, None, 0.0)), (y_true, (lin, ang, alpha))):
            if lin_k is None:
                com_affine(pos, rot, a, g)
            else:
                com_velocity_affine(pos, rot, lin_k, ang_k, alp, a, g)
            s_cert, m_cert = certain_links(nom, q, None if lin_k is None else v, alp)
            y = (s_cert + np.einsum("n,na->a", m, a + np.einsum("nab,nb->na", g, c))) / (m_cert + m.sum())
            np.testing.assert_allclose(y, y_want, atol=1e-7)


# ---------------------------------------------------------------------------------------------------------
# "paper": eqs. 4–6 exactly as written


def full_F(nom, placs):
    """Eq. (4): F = [F_1 … F_N], F_i = m_tot⁻¹ P [p_i R_i 0_3×6].  # (2, 10N)"""
    P = np.eye(3)[:2]
    blocks = [P @ np.hstack([M.translation[:, None], M.rotation, np.zeros((3, 6))]) for M in placs]
    return np.hstack(blocks) / nom.total_mass


def nominal_phi(nom):
    return np.concatenate(
        [np.concatenate([[li.mass], li.mass * li.com, np.zeros(6)]) for li in nom.link_inertials]
    )


def lp_linear_vrep(F, polys, row):
    """max B_j F φ over φ ∈ U_1 × … × U_N (eq. 5), variables (φ (10N), λ): φ_i^com = V_iᵀ λ_i, Σ λ_i = 1."""
    n = len(polys)
    ks = [len(p.vertices) for p in polys]
    nl = sum(ks)
    c = np.concatenate([-(row @ F), np.zeros(nl)])
    A = sp.lil_matrix((5 * n, 10 * n + nl))
    b = np.zeros(5 * n)
    off = 10 * n
    for i, (p, k) in enumerate(zip(polys, ks, strict=True)):
        for ax in range(4):
            A[5 * i + ax, 10 * i + ax] = 1.0
            A[5 * i + ax, off : off + k] = -p.vertices[:, ax]
        A[5 * i + 4, off : off + k] = 1.0
        b[5 * i + 4] = 1.0
        off += k
    bounds = ([(None, None)] * 4 + [(0.0, 0.0)] * 6) * n + [(0.0, None)] * nl
    res = linprog(c, A_eq=A.tocsr(), b_eq=b, bounds=bounds, method="highs", options=HIGHS)
    assert res.status == 0, res.message
    return -res.fun


@pytest.mark.parametrize("kind", ["box", "general"])
def test_paper_bound_equals_the_lp_of_eq5(nom, configs, kind):
    """Eq. (6) by enumeration == the 10N-variable LP of eq. (5), minus the nominal B F φ̂."""
    rng = np.random.default_rng(1)
    n = len(nom.links)
    a, g = np.empty((n, 2)), np.empty((n, 2, 3))
    for q in configs[:10]:
        polys = box_polytopes(nom, 20.0, 40.0) if kind == "box" else random_polytopes(nom, rng)
        rb = RobustBound(nom, polys, "paper")
        placs = placements(nom, q)
        pos, rot = arrays(placs)
        com_affine(pos, rot, a, g)
        F = full_F(nom, placs)
        B = random_rows(rng, int(rng.integers(3, 9)))
        off = rb.offsets(a, g, np.zeros(2), B)
        for j, row in enumerate(B):
            want = lp_linear_vrep(F, polys, row) - row @ F @ nominal_phi(nom)
            assert off[j] == pytest.approx(want, abs=1e-9, rel=0)


def test_paper_bound_depends_on_where_the_robot_stands_and_exact_does_not(nom):
    """The flaw of the paper's linearization: a mass error Δm_i moves B_j F φ by Δm_i B_j p_i / m_tot, with
    p_i measured from the world origin, so moving the robot 1 m inflates the paper's offsets; the exact
    offsets are unchanged."""
    polys = box_polytopes(nom, 20.0, 40.0)
    paper, exact = RobustBound(nom, polys, "paper"), RobustBound(nom, polys, "exact")
    n = len(nom.links)
    a, g = np.empty((n, 2)), np.empty((n, 2, 3))
    B = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    out = {}
    for name, q in (("here", nom.q_ref), ("1 m away", moved(nom.q_ref, 1.0, 0.0, 0.0)[0])):
        com_affine(*arrays(placements(nom, q)), a, g)
        c = pin.centerOfMass(nom.model, nom.data(), q)[:2]
        out[name] = (paper.offsets(a, g, c, B), exact.offsets(a, g, c, B))
    assert out["1 m away"][0][0] > out["here"][0][0] + 0.1  # +x row: tens of mm → over 150 mm
    np.testing.assert_allclose(out["1 m away"][1], out["here"][1], atol=1e-12, rtol=0)


# ---------------------------------------------------------------------------------------------------------
# "exact": the worst case of the mass-weighted ratio


def _maps(nom, q, v=None, alpha=0.0):
    pos, rot = arrays(placements(nom, q))
    if v is None:
        a, g = point_maps(pos, rot)
    else:
        lin, ang = pin_velocities(nom, q, v)  # checked against finite differences below
        a, g = point_maps(pos, rot, lin, ang, alpha)
    s_cert, m_cert = certain_links(nom, q, v, alpha)
    return a, g, s_cert, m_cert


@pytest.mark.parametrize("point", ["com", "com+alpha*vcom"])
def test_exact_bound_contains_every_sampled_robot(nom, states, point):
    """2000 robots drawn inside the 20 % / 40 mm bounds (uniform, and at random vertices), at 22 states
    (rest, random, and one moved 1 m and turned about z): every true B_j y lies within the exact bound,
    and the maximiser the bound reports attains it."""
    rng = np.random.default_rng(2)
    pct, mm = 20.0, 40.0
    rb = RobustBound(nom, box_polytopes(nom, pct, mm), "exact")
    m_hat = np.array([li.mass for li in nom.link_inertials])
    c_hat = np.array([li.com for li in nom.link_inertials])
    n, r = len(nom.links), 2000
    ms = m_hat * (1 + rng.uniform(-1, 1, (r, n)) * pct / 100)
    cs = c_hat + rng.uniform(-1, 1, (r, n, 3)) * mm / 1000
    corners = slice(0, r // 4)  # a quarter of the robots at vertices of their boxes
    ms[corners] = m_hat * (1 + rng.choice([-1.0, 1.0], (r // 4, n)) * pct / 100)
    cs[corners] = c_hat + rng.choice([-1.0, 1.0], (r // 4, n, 3)) * mm / 1000
    alpha = 0.35
    B = np.array([[np.cos(t), np.sin(t)] for t in np.linspace(0, 2 * np.pi, 9)[:-1]])
    for q, v in states:
        a, g, s_cert, m_cert = _maps(nom, q, None if point == "com" else v, alpha)
        y_nom = nominal_point(nom, a, g, s_cert, m_cert)
        off = rb.offsets(a, g, y_nom, B)
        pts = a[None] + np.einsum("nab,rnb->rna", g, cs)  # (r, N, 2)
        y = (s_cert + np.einsum("rn,rna->ra", ms, pts)) / (m_cert + ms.sum(axis=1))[:, None]
        gap = (B @ y_nom + off)[None, :] - y @ B.T  # ≥ 0: the bound holds
        assert gap.min() >= -1e-12, gap.min()
        star = rb.support_points(a, g, y_nom, B)
        np.testing.assert_allclose(np.einsum("ja,ja->j", star, B), B @ y_nom + off, atol=1e-12, rtol=0)


@pytest.mark.parametrize("kind", ["box", "general"])
@pytest.mark.parametrize("point", ["com", "com+alpha*vcom"])
def test_exact_bound_equals_a_linear_fractional_lp(nom, states, kind, point):
    """The exact offsets equal the optimum of the linear-fractional program (Charnes–Cooper LP) to 1e-9;
    box polytopes also against the LP in H-representation."""
    rng = np.random.default_rng(3)
    for q, v in states[::4]:
        polys = box_polytopes(nom, 20.0, 40.0) if kind == "box" else random_polytopes(nom, rng)
        rb = RobustBound(nom, polys, "exact")
        assert rb.boxes is (kind == "box")
        a, g, s_cert, m_cert = _maps(nom, q, None if point == "com" else v, 0.3)
        y_nom = nominal_point(nom, a, g, s_cert, m_cert)
        B = random_rows(rng, int(rng.integers(3, 9)))
        off = rb.offsets(a, g, y_nom, B)
        for j, row in enumerate(B):
            lp = lp_ratio_vrep(polys, a, g, s_cert, m_cert, row)
            assert off[j] + row @ y_nom == pytest.approx(lp, abs=1e-9, rel=0)
            if kind == "box":
                lp_h = lp_ratio_hrep_box(nom, a, g, s_cert, m_cert, row, 20.0, 40.0)
                assert off[j] + row @ y_nom == pytest.approx(lp_h, abs=1e-9, rel=0)


def test_exact_bound_equals_brute_force_on_three_links(nom, states):
    """Three uncertain links (the others certain): every one of the 16³ vertex combinations, enumerated."""
    pick = [nom.links.index(n) for n in ("arm_right_4_link", "torso_2_link", "leg_left_3_link")]
    boxes = box_polytopes(nom, 20.0, 40.0)
    box_only = [p if i in pick else box_polytopes(nom, 0.0, 0.0)[i] for i, p in enumerate(boxes)]
    general = [
        LinkPolytope(p.name, p.vertices if i in pick else p.vertices[:1]) for i, p in enumerate(box_only)
    ]
    rng = np.random.default_rng(4)
    for q, v in states[1:4]:
        a, g, s_cert, m_cert = _maps(nom, q, v, 0.3)
        y_nom = nominal_point(nom, a, g, s_cert, m_cert)
        B = random_rows(rng, 6)
        # the non-picked links are certain: fold them into S and M
        s = s_cert + sum(
            li.mass * (a[i] + g[i] @ li.com) for i, li in enumerate(nom.link_inertials) if i not in pick
        )
        m0 = m_cert + sum(li.mass for i, li in enumerate(nom.link_inertials) if i not in pick)
        best = np.full(len(B), -np.inf)
        for combo in itertools.product(range(16), repeat=3):
            num, den = s.copy(), m0
            for i, k in zip(pick, combo, strict=True):
                vert = boxes[i].vertices[k]
                num = num + vert[0] * a[i] + g[i] @ vert[1:]
                den += vert[0]
            best = np.maximum(best, B @ (num / den))
        for polys in (box_only, general):
            off = RobustBound(nom, polys, "exact").offsets(a, g, y_nom, B)
            np.testing.assert_allclose(off + B @ y_nom, best, atol=1e-12, rtol=0)


@pytest.mark.parametrize("kind", ["box", "general"])
def test_exact_bound_is_unchanged_when_the_robot_moves_or_turns(nom, states, kind):
    """The same state moved 1 m and turned 0.8 rad about z (with B turned alike): offsets equal to 1e-12,
    for the CoM and for c + α ċ."""
    rng = np.random.default_rng(5)
    polys = box_polytopes(nom, 20.0, 40.0) if kind == "box" else random_polytopes(nom, rng)
    rb = RobustBound(nom, polys, "exact")
    B = random_rows(rng, 8)
    for q, v in states[1:6]:
        q2, rz = moved(q)
        for vel in (None, v):
            outs = []
            for qq, rows in ((q, B), (q2, B @ rz.T)):
                a, g, s_cert, m_cert = _maps(nom, qq, vel, 0.3)
                outs.append(rb.offsets(a, g, nominal_point(nom, a, g, s_cert, m_cert), rows))
            np.testing.assert_allclose(outs[1], outs[0], atol=1e-12, rtol=0)


def test_zero_uncertainty_gives_zero_offsets(nom, states):
    rng = np.random.default_rng(6)
    for method in ("paper", "exact"):
        rb = RobustBound(nom, box_polytopes(nom, 0.0, 0.0), method)
        for q, v in states[:4]:
            a, g, s_cert, m_cert = _maps(nom, q, v, 0.3)
            off = rb.offsets(a, g, nominal_point(nom, a, g, s_cert, m_cert), random_rows(rng, 6))
            np.testing.assert_allclose(off, 0.0, atol=1e-15)


def test_mass_only_and_com_only_uncertainty(nom, states):
    """0 % mass error: the exact bound equals the paper's (the ratio's denominator is certain); 0 mm CoM
    error: the exact offsets are still positive (the masses alone move the CoM)."""
    rng = np.random.default_rng(7)
    for q, _ in states[1:4]:
        a, g, s_cert, m_cert = _maps(nom, q)
        y_nom = nominal_point(nom, a, g, s_cert, m_cert)
        B = random_rows(rng, 6)
        polys = box_polytopes(nom, 0.0, 20.0)
        np.testing.assert_allclose(
            RobustBound(nom, polys, "exact").offsets(a, g, y_nom, B),
            RobustBound(nom, polys, "paper").offsets(a, g, y_nom, B),
            atol=1e-13,
        )
        assert np.all(RobustBound(nom, box_polytopes(nom, 20.0, 0.0), "exact").offsets(a, g, y_nom, B) > 0)


# ---------------------------------------------------------------------------------------------------------
# the polygon drawn in replay


def _support(poly, d):
    return float(np.max(poly @ d))


def _check_ccw_convex(poly):
    e = np.roll(poly, -1, axis=0) - poly
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    assert np.all(cross > 0.0)


@pytest.mark.parametrize("method", ["paper", "exact"])
def test_polytope_is_an_inner_approximation_exact_along_its_directions(nom, states, method):
    rng = np.random.default_rng(8)
    for polys in (box_polytopes(nom, 20.0, 40.0), random_polytopes(nom, rng)):
        rb = RobustBound(nom, polys, method)
        for q, v in states[:4]:
            a, g, s_cert, m_cert = _maps(nom, q, v, 0.3)
            y_nom = nominal_point(nom, a, g, s_cert, m_cert)
            poly = rb.polytope(a, g, y_nom, n_dirs=32)
            assert poly.ndim == 2 and poly.shape[1] == 2 and len(poly) >= 3
            _check_ccw_convex(poly)
            dirs = np.array([[np.cos(t), np.sin(t)] for t in np.arange(32) * (2 * np.pi / 32)])
            off = rb.offsets(a, g, y_nom, dirs)
            for j, d in enumerate(dirs):
                assert _support(poly - y_nom, d) == pytest.approx(off[j], abs=1e-12, rel=0)
            other = rng.normal(size=(10, 2))
            off_o = rb.offsets(a, g, y_nom, other)
            for j, d in enumerate(other):
                assert _support(poly - y_nom, d) <= off_o[j] + 1e-12


def test_polytope_without_uncertainty_is_the_nominal_point(nom, states):
    rb = RobustBound(nom, box_polytopes(nom, 0.0, 0.0), "exact")
    a, g, s_cert, m_cert = _maps(nom, states[0][0])
    y_nom = nominal_point(nom, a, g, s_cert, m_cert)
    poly = rb.polytope(a, g, y_nom)
    assert poly.shape == (1, 2)
    np.testing.assert_allclose(poly[0], y_nom, atol=1e-15)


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


def test_box_polytopes_with_exact_com_links(nom):
    exact = [n for n in nom.links if n.startswith("arm_")]
    polys = box_polytopes(nom, 10.0, 20.0, exact)
    for p, li in zip(polys, nom.link_inertials, strict=True):
        c = p.vertices[:, 1:] / p.vertices[:, :1]
        width = 0.0 if p.name in exact else 0.02
        np.testing.assert_allclose(np.abs(c - li.com), width, atol=1e-15)
