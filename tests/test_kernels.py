"""Compiled kernels against plain formulations: the SO(3) logarithm, the wrench Jacobians, the torques,
the controller's per-tick terms against Pinocchio's own functions, and eq. (1b)'s joint bounds."""

import numpy as np
import pinocchio as pin
import pytest

from balance_harness.controllers import kernels as K


def test_log3_equals_pinocchios():
    rng = np.random.default_rng(0)
    out = np.empty(3)
    for scale in (1e-9, 1e-5, 1e-2, 0.5, 2.0, 3.0):
        for _ in range(50):
            w = rng.normal(size=3)
            w *= scale / np.linalg.norm(w)
            r = pin.exp3(w)
            K.log3(r, out)
            np.testing.assert_allclose(out, pin.log3(r), atol=1e-12, rtol=0)


def test_wrench_jacobians_are_the_centre_jacobians(nom):
    """jc = the LOCAL Jacobian of a frame placed at the rectangle's centre, from Pinocchio directly."""
    d = nom.data()
    q = pin.normalize(
        nom.model, nom.q_ref + np.r_[np.zeros(7), np.random.default_rng(1).normal(0, 0.1, nom.na)]
    )
    pin.computeJointJacobians(nom.model, d, q)
    pin.framesForwardKinematics(nom.model, d, q)
    corners = nom.robot.sole_corners()
    centre = 0.5 * (corners.min(axis=0) + corners.max(axis=0))
    jf = np.stack([pin.getFrameJacobian(nom.model, d, f, pin.LOCAL_WORLD_ALIGNED) for f in nom.sole_frames])
    rot = np.stack([d.oMf[f].rotation for f in nom.sole_frames])
    pos = np.stack([d.oMf[f].translation for f in nom.sole_frames])
    jc, pts = np.empty_like(jf), np.empty((8, 3))
    K.contact_terms(jf, rot, pos, K.SoleGeometry(centre, corners), jc, pts)
    model = nom.model.copy()
    for k, f in enumerate(nom.sole_frames):
        fr = model.frames[f]
        fid = model.addFrame(
            pin.Frame(
                f"centre{k}", fr.parentJoint, f, fr.placement * pin.SE3(np.eye(3), centre), pin.OP_FRAME
            )
        )
        dd = model.createData()
        pin.computeJointJacobians(model, dd, q)
        pin.framesForwardKinematics(model, dd, q)
        np.testing.assert_allclose(jc[k], pin.getFrameJacobian(model, dd, fid, pin.LOCAL), atol=1e-12)
        for i, c in enumerate(corners):
            np.testing.assert_allclose(pts[4 * k + i], d.oMf[f].act(c), atol=1e-12)


def test_a_record_or_its_plain_tuple_gives_the_same_terms():
    """A record argument may be the NamedTuple or the tuple of its arrays; the floor is their mean z."""
    rng = np.random.default_rng(4)
    nv = 8
    jf = rng.normal(size=(2, 6, nv))
    rot = np.stack([pin.exp3(rng.normal(size=3)) for _ in range(2)])
    pos = rng.normal(size=(2, 3))
    sole = K.SoleGeometry(centre=rng.normal(size=3), corners=rng.normal(size=(4, 3)))
    results = []
    for arg in (sole, tuple(sole)):
        jc, pts = np.empty_like(jf), np.empty((8, 3))
        K.contact_terms(jf, rot, pos, arg, jc, pts)
        results.append((jc, pts))
    np.testing.assert_array_equal(results[0][0], results[1][0])
    np.testing.assert_array_equal(results[0][1], results[1][1])
    pts = results[0][1]
    assert K.floor_height(pts) == pytest.approx(pts[:, 2].mean(), rel=1e-15)


def test_symmetrize_and_decode(nom):
    rng = np.random.default_rng(2)
    m_up = np.triu(rng.normal(size=(nom.nv, nom.nv)))
    m = np.empty_like(m_up)
    K.symmetrize_upper(m_up, m)
    np.testing.assert_array_equal(m, np.triu(m_up) + np.triu(m_up, 1).T)
    h = rng.normal(size=nom.nv)
    jc = rng.normal(size=(2, 6, nom.nv))
    x = rng.normal(size=nom.nv + 12)
    ia = np.asarray(nom.idx_v, dtype=np.int64)
    tau = np.empty(nom.na)
    K.decode_torques(m, h, jc, 100.0, ia, x, tau)
    want = (m @ x[: nom.nv] + h - 100.0 * (jc[0].T @ x[nom.nv : nom.nv + 6] + jc[1].T @ x[nom.nv + 6 :]))[ia]
    np.testing.assert_allclose(tau, want, atol=1e-10)


def test_tick_terms_are_pinocchios_quantities(nom):
    """The controller's one-call terms against Pinocchio's own functions and plain numpy (random states)."""
    from balance_harness.controllers.polygon import support_polygon
    from balance_harness.controllers.tsid import TSIDConfig, TSIDController

    rng = np.random.default_rng(3)
    for cp_disc in ("paper", "exact"):
        ctrl = TSIDController(nom, TSIDConfig(cp_discretization=cp_disc))
        for _ in range(5):  # near the reference posture (the CoM above the soles), moving
            q = nom.q_ref.copy()
            q[:3] += rng.uniform(-0.1, 0.1, 3)
            q[3:7] += rng.uniform(-0.05, 0.05, 4)
            q[nom.idx_q] += rng.uniform(-0.2, 0.2, nom.na)
            q = pin.normalize(nom.model, q)
            v = rng.normal(0.0, 0.5, nom.nv)
            t = ctrl._terms(q, v)
            m, d = nom.model, nom.data()
            mass = pin.crba(m, d, q)
            np.testing.assert_allclose(t.M, np.triu(mass) + np.triu(mass, 1).T, rtol=0, atol=1e-12)
            np.testing.assert_allclose(t.h, pin.nonLinearEffects(m, d, q, v), rtol=1e-12, atol=1e-10)
            com = pin.centerOfMass(m, d, q, v, np.zeros(nom.nv))
            np.testing.assert_allclose(t.com, com, atol=1e-13)
            np.testing.assert_allclose(t.com_vel, d.vcom[0], atol=1e-12)
            np.testing.assert_allclose(t.com_drift, d.acom[0], atol=1e-10)
            np.testing.assert_allclose(t.jcom_xy, pin.jacobianCenterOfMass(m, d, q)[:2], atol=1e-12)
            pin.forwardKinematics(m, d, q, v, np.zeros(nom.nv))
            pin.computeJointJacobians(m, d, q)
            pin.updateFramePlacements(m, d)
            lwa = pin.LOCAL_WORLD_ALIGNED
            for k, f in enumerate(nom.sole_frames):
                np.testing.assert_allclose(t.jf[k], pin.getFrameJacobian(m, d, f, lwa), atol=1e-12)
                np.testing.assert_allclose(
                    t.foot_drift[k], pin.getFrameAcceleration(m, d, f, lwa).vector, atol=1e-10
                )
                np.testing.assert_allclose(t.sole_pos[k], d.oMf[f].translation, atol=1e-13)
                np.testing.assert_allclose(t.sole_rot[k], d.oMf[f].rotation, atol=1e-13)
            hf = ctrl.hand_frame
            np.testing.assert_allclose(t.jh, pin.getFrameJacobian(m, d, hf, lwa)[:3], atol=1e-12)
            want_drift = pin.getFrameClassicalAcceleration(m, d, hf, lwa).linear
            np.testing.assert_allclose(t.hand_drift, want_drift, atol=1e-10)
            np.testing.assert_allclose(t.hand_pos, d.oMf[hf].translation, atol=1e-13)
            _, B, b = support_polygon(t.points[:, :2])
            assert t.ns == len(b)
            np.testing.assert_allclose(t.B[: t.ns], B, atol=1e-12)
            np.testing.assert_allclose(t.b[: t.ns], b, atol=1e-12)
            # eq. (2): ω from the CoM height above the mean corner height, α = Δt + 1/ω
            omega = np.sqrt(9.81 / (com[2] - t.points[:, 2].mean()))
            dt = ctrl.cp_dt
            gamma = dt / omega if cp_disc == "paper" else 0.5 * dt * dt + dt / omega
            assert t.gamma == pytest.approx(gamma, rel=1e-12)
            want_point = com[:2] + (dt + 1 / omega) * d.vcom[0][:2] + gamma * d.acom[0][:2]
            np.testing.assert_allclose(t.rhs_point, want_point, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(ctrl._xi, com[:2] + d.vcom[0][:2] / omega, rtol=1e-12, atol=1e-12)


def joint_acceleration_bounds(q, dq, q_min, q_max, v_max, a_max, dt):
    lo, up = np.empty(len(q)), np.empty(len(q))
    K.joint_acceleration_bounds(q, dq, q_min, q_max, v_max, a_max, dt, lo, up)
    return lo, up


def _plain_upper_bound(q, dq, q_max, v_max, a_max, dt):
    """Eq. (1b)'s upper bound, vectorized: a_max, velocity, position and viability (the docstring's root)."""
    room = q_max - q - dt * dq
    disc = a_max**2 * dt**2 + 4 * a_max * dt * dq + 8 * a_max * room
    viable = np.where(disc >= 0, (-(2 * dq + a_max * dt) + np.sqrt(np.maximum(disc, 0.0))) / (2 * dt), -a_max)
    return np.minimum.reduce([np.full_like(q, a_max), (v_max - dq) / dt, 2 * room / dt**2, viable])


def test_joint_acceleration_bounds_keep_joints_viable():
    rng = np.random.default_rng(0)
    n, dt, a_max = 200, 0.002, 10.0
    q_min, q_max, v_max = -np.ones(n), np.ones(n), np.full(n, 2.0)
    q = rng.uniform(-0.9, 0.9, n)
    dq = rng.uniform(-1.0, 1.0, n)
    for step in range(3000):
        lb, ub = joint_acceleration_bounds(q, dq, q_min, q_max, v_max, a_max, dt)
        assert np.all(lb <= ub + 1e-12)
        ddq = ub if step % 1000 < 500 else lb  # push against the bounds, both ways
        dq = dq + dt * ddq
        q = q + dt * dq - 0.5 * dt * dt * ddq  # q_{k+1} = q + Δt q̇ + Δt²/2 q̈
        assert np.all(q <= q_max + 1e-9) and np.all(q >= q_min - 1e-9)
        assert np.all(np.abs(dq) <= v_max + 1e-9)


def test_joint_acceleration_bounds_treat_both_limits_alike():
    """Mirroring a joint (q → −q, limits swapped) mirrors its bounds, inside and past the limits; where the
    limits conflict, the bound asking for the larger acceleration is kept, beyond ``a_max`` if need be."""
    rng = np.random.default_rng(1)
    n, dt, a_max = 20000, 0.002, 10.0
    q_min, q_max = rng.uniform(-2.0, -0.2, n), rng.uniform(0.2, 2.0, n)
    v_max = rng.uniform(0.5, 4.0, n)
    q = rng.uniform(1.3 * q_min, 1.3 * q_max)  # some past a limit
    dq = rng.uniform(-1.2 * v_max, 1.2 * v_max)  # some past the velocity limit
    lo, up = joint_acceleration_bounds(q, dq, q_min, q_max, v_max, a_max, dt)
    lo_m, up_m = joint_acceleration_bounds(-q, -dq, -q_max, -q_min, v_max, a_max, dt)
    np.testing.assert_array_equal(lo, -up_m)
    np.testing.assert_array_equal(up, -lo_m)
    assert np.all(lo <= up)
    fixed = lo == up
    assert 0 < fixed.sum() < n  # the sample reaches the states that fix a joint's acceleration
    assert np.any(up[fixed] < -a_max) and np.any(lo[fixed] > a_max)  # braked beyond a_max, both ways
    # The rule written out plainly: each side's least bound, and where they cross the one farther from 0.
    u, low = (
        _plain_upper_bound(q, dq, q_max, v_max, a_max, dt),
        -_plain_upper_bound(-q, -dq, -q_min, v_max, a_max, dt),
    )
    keep = np.where(np.abs(u) > np.abs(low), u, low)
    np.testing.assert_allclose(lo, np.where(low > u, keep, low), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(up, np.where(low > u, keep, u), rtol=1e-12, atol=1e-9)
    # A mirror pair that can no longer stop (±0.99 of a ±1 rad range, 2 rad/s outwards): the viability
    # root, −804.9 rad/s², and its mirror image.
    lo, up = joint_acceleration_bounds(
        np.array([0.99, -0.99]), np.array([2.0, -2.0]), -np.ones(2), np.ones(2), np.full(2, 2.0), a_max, dt
    )
    root = _plain_upper_bound(np.array(0.99), np.array(2.0), 1.0, 2.0, a_max, dt)  # the viability term binds
    np.testing.assert_allclose(lo, [root, -root], rtol=1e-12)
    np.testing.assert_array_equal(lo, up)
    assert root < -800.0


def test_joint_acceleration_rows_gather_the_bounds():
    rng = np.random.default_rng(2)
    nq, nv, na, dt, a_max = 12, 11, 6, 0.002, 10.0
    iq, ia = rng.choice(nq, na, replace=False), rng.choice(nv, na, replace=False)
    q_min, q_max, v_max = -np.ones(na), np.ones(na), np.full(na, 2.0)
    for _ in range(50):
        q, v = rng.uniform(-1.3, 1.3, nq), rng.uniform(-2.5, 2.5, nv)
        lo, up = np.empty(na), np.empty(na)
        K.joint_acceleration_rows(q, v, iq, ia, q_min, q_max, v_max, a_max, dt, lo, up)
        lo_b, up_b = joint_acceleration_bounds(q[iq], v[ia], q_min, q_max, v_max, a_max, dt)
        np.testing.assert_array_equal(lo, lo_b)
        np.testing.assert_array_equal(up, up_b)
