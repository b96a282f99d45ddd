import numpy as np
import pytest

from models.robot import RobotError, get_robot, read_group_state


def test_talos_from_installed_package():
    r = get_robot("talos")
    assert r.urdf_path.is_file() and r.srdf_path.is_file()
    assert "site-packages" in str(r.urdf_path) or "dist-packages" in str(r.urdf_path)


def test_unknown_robot_lists_known():
    with pytest.raises(RobotError, match="known robots: talos"):
        get_robot("hrp2")


def test_half_sitting_and_limits(nom):
    hs = read_group_state(nom.robot.srdf_path, "half_sitting")
    k = nom.actuated_joints.index("leg_left_4_joint")
    assert nom.q_ref[nom.idx_q[k]] == pytest.approx(hs["leg_left_4_joint"][0])
    assert nom.na == 32 and nom.nv == 38 and nom.nq == 39
    assert np.all(nom.limits.lower < nom.limits.upper)
    assert np.all(nom.limits.effort > 0) and np.all(nom.limits.velocity > 0)


def test_reference_posture_soles_on_floor(nom):
    import pinocchio as pin

    d = nom.model.createData()
    pin.framesForwardKinematics(nom.model, d, nom.q_ref)
    for f in nom.sole_frames:
        assert abs(d.oMf[f].translation[2]) < 1e-6
    corners = nom.robot.sole_corners()
    assert corners.shape == (4, 3)


def test_missing_group_state(nom):
    with pytest.raises(RobotError, match="has no group_state 'crouch'"):
        read_group_state(nom.robot.srdf_path, "crouch")
