import mujoco
import numpy as np
import pytest

from balance_harness.models.bridge import BridgeError, StateBridge
from tests.conftest import random_states


def test_round_trip_state(nom, true_zero):
    br = StateBridge(true_zero.model, nom)
    qpos = np.zeros(true_zero.model.nq)
    qvel = np.zeros(true_zero.model.nv)
    for q, v in random_states(nom, 10, seed=0):
        br.to_mujoco(q, v, qpos, qvel)
        q2, v2 = br.to_pinocchio(qpos, qvel, np.empty(nom.nq), np.empty(nom.nv))
        np.testing.assert_allclose(q2, q, atol=1e-15)
        np.testing.assert_allclose(v2, v, atol=1e-13)


def test_quaternion_and_velocity_frames(nom, true_zero):
    """A base yawed by 90°: Pinocchio xyzw ↔ MuJoCo wxyz; base-frame x velocity is world y velocity."""
    br = StateBridge(true_zero.model, nom)
    q = nom.q_ref.copy()
    s = np.sqrt(0.5)
    q[3:7] = [0.0, 0.0, s, s]  # xyzw, yaw 90°
    v = np.zeros(nom.nv)
    v[0] = 1.0
    qpos, qvel = np.zeros(true_zero.model.nq), np.zeros(true_zero.model.nv)
    br.to_mujoco(q, v, qpos, qvel)
    np.testing.assert_allclose(qpos[3:7], [s, 0.0, 0.0, s])
    np.testing.assert_allclose(qvel[0:3], [0.0, 1.0, 0.0], atol=1e-15)


def test_joint_order_differs_and_is_mapped_by_name(nom, true_zero):
    m = true_zero.model
    br = StateBridge(m, nom)
    mj_order = [m.joint(j).name for j in range(1, m.njnt)]
    assert mj_order != list(nom.actuated_joints)
    for k, name in enumerate(nom.actuated_joints):
        assert m.joint(name).qposadr[0] == br.mj_qadr[k]
        assert m.actuator(int(br.ctrl_idx[k])).name == name
    ctrl = np.zeros(m.nu)
    tau = np.arange(nom.na, dtype=float)
    br.torques_to_ctrl(tau, ctrl)
    assert ctrl[m.actuator("leg_left_4_joint").id] == tau[nom.actuated_joints.index("leg_left_4_joint")]


def test_mismatched_models_rejected(nom):
    m = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><freejoint name='root_joint'/><geom size='.1'/>"
        "<body><joint name='j'/><geom size='.1'/></body></body></worldbody></mujoco>"
    )
    with pytest.raises(BridgeError, match="joint sets differ"):
        StateBridge(m, nom)
