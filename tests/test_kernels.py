"""Compiled kernels against plain formulations: the SO(3) logarithm, the wrench Jacobians, the torques,
and the controller's per-tick terms against Pinocchio's own functions."""

import numpy as np
import pinocchio as pin
import pytest

from controllers import kernels as K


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
    K.contact_terms(jf, rot, pos, centre, corners, jc, pts)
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
    from controllers.polygon import support_polygon
    from controllers.tsid import TSIDConfig, TSIDController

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
