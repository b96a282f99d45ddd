"""Compiled kernels against plain formulations: the SO(3) logarithm, the wrench Jacobians, the torques."""

import numpy as np
import pinocchio as pin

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
