"""The compiled forward pass of the moving links against Pinocchio, and against finite differences."""

import numpy as np
import pinocchio as pin
import pytest

from balance_harness.controllers.kinematics import KinematicsError, LinkKinematics
from tests.conftest import random_states


def test_placements_and_velocities_equal_pinocchios(nom):
    lk = LinkKinematics(nom)
    d = nom.data()
    for q, v in random_states(nom, 20, seed=4):
        q = pin.normalize(nom.model, q)
        lk.update(q, v, velocities=True)
        pin.forwardKinematics(nom.model, d, q, v)
        for i, f in enumerate(nom.link_frames.tolist()):
            M = pin.updateFramePlacement(nom.model, d, f)
            V = pin.getFrameVelocity(nom.model, d, f, pin.LOCAL_WORLD_ALIGNED)
            np.testing.assert_allclose(lk.pos[i], M.translation, atol=1e-12, rtol=0)
            np.testing.assert_allclose(lk.rot[i], M.rotation, atol=1e-12, rtol=0)
            np.testing.assert_allclose(lk.lin[i], V.linear, atol=1e-12, rtol=0)
            np.testing.assert_allclose(lk.ang[i], V.angular, atol=1e-12, rtol=0)


def test_velocities_are_the_placements_time_derivative(nom):
    """Independently of Pinocchio's velocities: central differences of the compiled placements."""
    lk = LinkKinematics(nom)
    h = 1e-6
    for q, v in random_states(nom, 3, seed=5):
        q = pin.normalize(nom.model, q)
        lk.update(q, v, velocities=True)
        lin, ang, rot = lk.lin.copy(), lk.ang.copy(), lk.rot.copy()
        lk.update(pin.integrate(nom.model, q, v * h), v)
        pp, rp = lk.pos.copy(), lk.rot.copy()
        lk.update(pin.integrate(nom.model, q, -v * h), v)
        np.testing.assert_allclose((pp - lk.pos) / (2 * h), lin, atol=1e-7)
        w = np.einsum("nab,ncb->nac", (rp - lk.rot) / (2 * h), rot)  # Ṙ Rᵀ = [ω]×
        np.testing.assert_allclose(np.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], axis=1), ang, atol=1e-7)


def test_unsupported_joint_is_refused(nom):
    from dataclasses import replace

    model = pin.Model()
    jid = model.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    model.appendBodyToJoint(jid, pin.Inertia.Random(), pin.SE3.Identity())
    with pytest.raises(KinematicsError, match="root joint must be a free flyer"):
        LinkKinematics(replace(nom, model=model))
