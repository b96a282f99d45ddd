import mujoco
import numpy as np
import pytest

from balance_harness.models.bridge import StateBridge
from balance_harness.models.inertial import InertialErrors
from balance_harness.models.mjcf import SimOptions, build_true_model
from balance_harness.models.nominal import build_nominal
from tests.conftest import random_states
from tests.parity import TOL, link_mass_com_errors, parity_errors


def test_zero_error_masses_and_coms(nom, true_zero):
    total, dm, dc = link_mass_com_errors(true_zero.model, nom)
    assert abs(nom.total_mass - 90.272192) < 1e-6
    assert total < TOL and dm < TOL and dc < TOL


def test_zero_error_parity_20_random_states(nom, true_zero):
    for q, v in random_states(nom, 20, seed=1):
        errs = parity_errors(true_zero.model, nom, q, v)
        assert max(errs.values()) < TOL, errs


def test_no_damping_friction_and_motor_limits(nom, true_zero):
    m = true_zero.model
    assert np.all(m.dof_damping == 0) and np.all(m.dof_frictionloss == 0)
    br = StateBridge(m, nom)
    np.testing.assert_array_equal(m.actuator_ctrlrange[br.ctrl_idx, 1], nom.limits.effort)
    assert m.opt.timestep == 0.001
    assert build_true_model(nom.robot, options=SimOptions(timestep=0.0005)).model.opt.timestep == 0.0005


def test_only_soles_collide(true_zero):
    m = true_zero.model
    colliding = [m.geom(g).name for g in range(m.ngeom) if m.geom_contype[g] or m.geom_conaffinity[g]]
    assert sorted(colliding) == ["floor", "left_sole", "right_sole"]


def test_forward_dynamics_matches_aba(nom, true_zero):
    import pinocchio as pin

    m = true_zero.model
    m_nc = mujoco.MjModel.from_xml_string(true_zero.xml)
    m_nc.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_LIMIT
    br = StateBridge(m, nom)
    rng = np.random.default_rng(7)
    for q, v in random_states(nom, 5, seed=2):
        tau = rng.uniform(-0.5, 0.5, nom.na) * nom.limits.effort
        d = mujoco.MjData(m_nc)
        br.to_mujoco(q, v, d.qpos, d.qvel)
        br.torques_to_ctrl(tau, d.ctrl)
        mujoco.mj_forward(m_nc, d)
        full_tau = np.zeros(nom.nv)
        full_tau[nom.idx_v] = tau
        a_pin = pin.aba(nom.model, nom.model.createData(), q, v, full_tau)
        a_mj = br.acceleration_to_pinocchio(d.qpos, d.qvel, d.qacc)
        assert np.abs(a_mj - a_pin).max() < 1e-7 * max(1.0, np.abs(a_pin).max())


def test_sampled_errors_within_bounds(nom):
    e = InertialErrors.sample(nom.links, 20.0, 40.0, seed=5)
    assert set(e.links) == set(nom.links)
    for le in e.links.values():
        assert 0.8 <= le.mass_scale <= 1.2
        assert all(abs(x) <= 0.040 for x in le.com_offset)
    t = build_true_model(nom.robot, e)
    for name, le in e.links.items():
        b = t.model.body(name).id
        li = nom.link_inertials[nom.links.index(name)]
        assert t.model.body_mass[b] == pytest.approx(li.mass * le.mass_scale, rel=1e-12)
        np.testing.assert_allclose(t.model.body_ipos[b], li.com + np.array(le.com_offset), atol=1e-12)


def test_same_seed_same_mjcf_bytes_different_seed_differs(nom):
    a = build_true_model(nom.robot, InertialErrors.sample(nom.links, 10, 20, seed=11)).xml
    b = build_true_model(nom.robot, InertialErrors.sample(nom.links, 10, 20, seed=11)).xml
    c = build_true_model(nom.robot, InertialErrors.sample(nom.links, 10, 20, seed=12)).xml
    assert a.encode() == b.encode()
    assert a != c


def test_perturbed_mjcf_matches_perturbed_pinocchio(nom):
    """With errors, MuJoCo (errors applied in MjSpec) and Pinocchio (errors applied to the URDF) agree."""
    e = InertialErrors.sample(nom.links, 20.0, 40.0, seed=9)
    t = build_true_model(nom.robot, e)
    nom_e = build_nominal(nom.robot, e)
    assert abs(t.model.body_mass.sum() - nom_e.total_mass) < TOL
    for q, v in random_states(nom, 5, seed=3):
        errs = parity_errors(t.model, nom_e, q, v)
        assert max(errs.values()) < TOL, errs


def test_written_mjcf_is_the_simulated_model(nom, tmp_path):
    e = InertialErrors.sample(nom.links, 20.0, 40.0, seed=4)
    t = build_true_model(nom.robot, e)
    # 6-digit rounding of MjSpec.to_xml would lose this: masses carry full precision in the text
    masses = [float(x) for x in __import__("re").findall(r'mass="([^"]+)"', t.xml)]
    assert any(len(repr(m).replace(".", "").lstrip("0")) > 7 for m in masses)
    p = tmp_path / "true.xml"
    p.write_text(t.xml)
    loaded = mujoco.MjModel.from_xml_path(str(p))
    for f in ("body_mass", "body_ipos", "body_inertia", "body_iquat", "body_pos", "body_quat", "jnt_axis"):
        np.testing.assert_array_equal(getattr(loaded, f), getattr(t.model, f), err_msg=f)


def test_both_models_carry_the_srdf_rotor_inertia(nom, true_zero):
    """armature = rotor inertia × gear ratio², from the SRDF's rotor_params (1e-5 kg·m², ratio 100 for
    Talos): 0.1 kg·m² at every actuated joint, in Pinocchio's model.armature and MuJoCo's dof_armature,
    in the written MJCF too; the free joint has none. The errors never change it."""
    import re
    import xml.etree.ElementTree as ET

    root = ET.parse(nom.robot.srdf_path).getroot()
    srdf = {
        j.get("name"): float(j.get("mass")) * float(j.get("gear_ratio")) ** 2
        for rp in root.iter("rotor_params")
        for j in rp.iter("joint")
    }
    assert set(srdf) == set(nom.actuated_joints) and len(srdf) == 30
    want = np.array([srdf[n] for n in nom.actuated_joints])
    np.testing.assert_allclose(want, 0.1, rtol=1e-12)
    np.testing.assert_array_equal(nom.model.armature[nom.idx_v], want)
    np.testing.assert_array_equal(nom.model.armature[:6], 0.0)
    br = StateBridge(true_zero.model, nom)
    for t in (true_zero, build_true_model(nom.robot, InertialErrors.sample(nom.links, 20.0, 40.0, seed=3))):
        m = t.model
        np.testing.assert_array_equal(m.dof_armature[br.mj_dadr], want)
        np.testing.assert_array_equal(m.dof_armature[:6], 0.0)
        assert len(re.findall(r'armature="0.1"', t.xml)) == 30


def test_locked_grippers_are_welded_in_both_models(nom, true_zero):
    m = true_zero.model
    for j in nom.robot.locked_joints:
        assert not nom.model.existJointName(j)
        assert all(m.joint(i).name != j for i in range(m.njnt))
        child = {"gripper_left_joint": "gripper_left_motor_double_link"}.get(
            j, j.replace("_joint", "_motor_double_link")
        )
        assert child not in nom.links and nom.model.existFrame(child)
        assert m.body(child).id > 0  # still a body (fusestatic off), welded to its parent


def test_rotor_inertia_ablation_removes_it_from_both_models():
    from balance_harness.models.nominal import nominal

    off = nominal("talos", rotor_inertia=False)
    assert np.all(off.model.armature == 0.0) and not off.robot.rotor_inertia
    t = build_true_model(off.robot)
    assert np.all(t.model.dof_armature == 0.0)
    for q, v in random_states(off, 3, seed=8):
        errs = parity_errors(t.model, off, q, v)
        assert max(errs.values()) < TOL, errs


def test_per_process_caches_give_the_model_built_from_scratch(nom):
    """The stripped URDF, the moving links and the armature are cached per process: same MJCF bytes."""
    from balance_harness.models import inertial, mjcf, robot

    errors = InertialErrors.sample(nom.links, 20, 40, seed=5)
    cached = build_true_model(nom.robot, errors).xml  # caches warm (the fixtures built models before)
    for f in (mjcf._urdf_without_geometry, inertial.moving_links, robot._joint_armature):
        f.cache_clear()
    fresh = build_true_model(nom.robot, errors).xml
    assert cached.encode() == fresh.encode()
    # the armature map handed out is a copy: changing it does not change the next model
    robot.joint_armature(nom.robot).clear()
    assert build_true_model(nom.robot, errors).xml.encode() == fresh.encode()
