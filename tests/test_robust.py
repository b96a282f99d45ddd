"""Robust TSID: robust rows = classic rows tightened by eq. (6); they keep every vertex CP inside."""

import numpy as np
import pinocchio as pin
import pytest

from balance_harness.controllers.base import QPStatus, RobotState
from balance_harness.controllers.robust import RobustTSIDController
from balance_harness.controllers.robust_bound import (
    RobustBound,
    box_polytopes,
    com_affine,
    com_velocity_affine,
)
from balance_harness.controllers.tsid import TSIDController
from balance_harness.models.inertial import InertialErrors, LinkError
from balance_harness.models.nominal import build_nominal
from balance_harness.trial.loop import make_controller, reach_task, run_trial
from balance_harness.trial.scenario import load
from balance_harness.trial.spec import TrialSpec

COM_MM = 20.0


@pytest.fixture(scope="module")
def active_state(nom):
    """(q, v) of the robust controller at t = 1.0 s of the far reach, its robust rows active."""
    sc = load("scenarios/reach_far.toml", ["duration=1.002"])

    class Keep:
        flush_every = 10**9
        state = None

        def record(self, t, q, v, out, *args):
            Keep.state = (q.copy(), v.copy(), out)

        def flush(self):
            pass

        def close(self, summary):
            pass

    r = run_trial(TrialSpec(sc, "robust", 0.0, COM_MM), recorder=Keep())
    assert not r["fell"]
    q, v, out = Keep.state
    out = out.diagnostics
    robust_margin = np.min(
        out.polygon_b
        - sc.params_of("robust")["cp_margin"]
        - out.robust_offset
        - out.polygon_B @ out.capture_point
    )
    assert abs(robust_margin) < 5e-4  # the robust rows are active there
    return q, v, sc


@pytest.mark.parametrize("name", ["robust", "robust_plus"])
def test_robust_rows_are_classic_rows_minus_offsets(nom, active_state, name):
    """Both robust controllers keep the classic rows' matrix and lower their right-hand side by the exact
    offset of their bounded point (c, or c + α ċ), computed independently here with RobustBound."""
    q, v, sc = active_state
    classic = make_controller("classic", nom, sc, 10.0, COM_MM)
    robust = make_controller(name, nom, sc, 10.0, COM_MM)
    assert robust.name == name and robust.bound.method == sc.params_of(name)["bound"] == "exact"
    for c in (classic, robust):
        c.reset(RobotState(nom.q_ref.copy(), np.zeros(nom.nv)), reach_task(sc, nom, nom.q_ref))
    oc = classic.compute(0.0, RobotState(q, v)).diagnostics
    orb = robust.compute(0.0, RobotState(q, v)).diagnostics
    np.testing.assert_allclose(orb.cp_rows_A, oc.cp_rows_A, atol=1e-12)
    np.testing.assert_allclose(orb.cp_rows_u, oc.cp_rows_u - orb.robust_offset, atol=1e-12)
    assert np.all(orb.robust_offset > 0.0) and np.all(oc.robust_offset == 0.0)
    # the offsets, from the model's own quantities
    d = nom.data()
    pin.forwardKinematics(nom.model, d, q, v)
    pin.updateFramePlacements(nom.model, d)
    c = pin.centerOfMass(nom.model, d, q, v).copy()
    cd = d.vcom[0].copy()
    z = np.mean(oc.contact_points[:, 2])
    alpha = sc.control_period + 1.0 / np.sqrt(9.81 / (c[2] - z))
    n = len(nom.links)
    vel = [pin.getFrameVelocity(nom.model, d, int(f), pin.LOCAL_WORLD_ALIGNED) for f in nom.link_frames]
    pos = np.array([d.oMf[int(f)].translation for f in nom.link_frames])
    rot = np.array([d.oMf[int(f)].rotation for f in nom.link_frames])
    a, g = np.zeros((n, 2)), np.zeros((n, 2, 3))
    if name == "robust":
        com_affine(pos, rot, a, g)
        y = c[:2]
    else:
        lin, ang = np.array([x.linear for x in vel]), np.array([x.angular for x in vel])
        com_velocity_affine(pos, rot, lin, ang, alpha, a, g)
        y = c[:2] + alpha * cd[:2]
    want = RobustBound(nom, box_polytopes(nom, 10.0, COM_MM), "exact").offsets(a, g, y, oc.polygon_B)
    np.testing.assert_allclose(orb.robust_offset, want, atol=1e-12)
    zero = make_controller(name, nom, sc, 0.0, 0.0)
    zero.reset(RobotState(nom.q_ref.copy(), np.zeros(nom.nv)), reach_task(sc, nom, nom.q_ref))
    np.testing.assert_allclose(zero.compute(0.0, RobotState(q, v)).diagnostics.robust_offset, 0.0, atol=1e-15)


def test_robust_plus_offsets_grow_with_the_velocity(nom, active_state):
    """At rest c + α ċ is c, so robust+ and robust bound the same point; moving, robust+ also bounds the
    velocity term and its offsets differ."""
    q, v, sc = active_state
    outs = {}
    for name in ("robust", "robust_plus"):
        for vel in ("rest", "moving"):
            c = make_controller(name, nom, sc, 20.0, COM_MM)
            c.reset(RobotState(nom.q_ref.copy(), np.zeros(nom.nv)), reach_task(sc, nom, nom.q_ref))
            vv = np.zeros(nom.nv) if vel == "rest" else 5.0 * v
            outs[name, vel] = c.compute(0.0, RobotState(q, vv)).diagnostics.robust_offset
    np.testing.assert_allclose(outs["robust_plus", "rest"], outs["robust", "rest"], atol=1e-14)
    assert np.max(np.abs(outs["robust_plus", "moving"] - outs["robust", "moving"])) > 1e-5


def _predicted_cp(nom_model, q, v, dv, dt):
    """ξ + Δt ξ̇ of eq. (2) with the CoM position of ``nom_model`` and the nominal velocity terms."""
    m, d = nom_model.model, nom_model.model.createData()
    pin.forwardKinematics(m, d, q, v, np.zeros(nom_model.nv))
    pin.framesForwardKinematics(m, d, q)
    corners = nom_model.robot.sole_corners()
    z = np.mean([(d.oMf[f].act(c))[2] for f in nom_model.sole_frames for c in corners])  # floor height
    c = pin.centerOfMass(m, d, q, v, dv)
    # copies: the arrays are views into ``d``, which is freed when this function returns (reading them
    # afterwards read freed memory, and made this test fail at random)
    return c.copy(), d.vcom[0].copy(), d.acom[0].copy(), z


def test_every_vertex_capture_point_satisfies_the_polygon(nom, active_state):
    """At an active robust row, the predicted CP of the worst vertex combination of each row, and of random
    combinations, computed from perturbed Pinocchio models, satisfies B ξ ≤ b."""
    q, v, sc = active_state
    robust = make_controller("robust", nom, sc, 0.0, COM_MM)
    assert isinstance(robust, RobustTSIDController) and isinstance(robust, TSIDController)
    robust.reset(RobotState(nom.q_ref.copy(), np.zeros(nom.nv)), reach_task(sc, nom, nom.q_ref))
    out = robust.compute(0.0, RobotState(q, v)).diagnostics
    assert out.qp_status == QPStatus.SOLVED
    dt = sc.control_period
    c_nom, cd, cdd, z = _predicted_cp(nom, q, v, out.dv, dt)
    omega = np.sqrt(9.81 / (c_nom[2] - z))
    tail = (dt + 1.0 / omega) * cd[:2] + (dt / omega) * cdd[:2]  # α ċ + (Δt/ω) c̈, nominal
    B, b = out.polygon_B, out.polygon_b - sc.params_of("robust")["cp_margin"]
    assert np.max(B @ (c_nom[:2] + tail) - b) < -1e-3  # the nominal prediction is strictly inside

    d = nom.data()
    pin.framesForwardKinematics(nom.model, d, q)
    polys = box_polytopes(nom, 0.0, COM_MM)
    combos = []
    for j in range(len(B)):  # the maximizing vertex of each link for row j
        links = {}
        for poly, fid in zip(polys, nom.link_frames, strict=True):
            rot = d.oMf[int(fid)].rotation
            vals = poly.vertices[:, 1:] @ rot.T @ np.r_[B[j], 0.0]
            vert = poly.vertices[int(np.argmax(vals))]
            li = nom.link_inertials[nom.links.index(poly.name)]
            off = vert[1:] / vert[0] - li.com
            links[poly.name] = LinkError(1.0, tuple(float(x) for x in off))
        combos.append(InertialErrors(links))
    rng = np.random.default_rng(4)
    for _ in range(5):
        combos.append(
            InertialErrors(
                {
                    n: LinkError(1.0, tuple(float(x) for x in rng.choice([-1, 1], 3) * COM_MM / 1000))
                    for n in nom.links
                }
            )
        )
    worst = -np.inf
    for k, e in enumerate(combos):
        pert = build_nominal(nom.robot, e)
        c_p = pin.centerOfMass(pert.model, pert.model.createData(), q)
        xi_next = c_p[:2] + tail
        worst = max(worst, float(np.max(B @ xi_next - b)))
        if k < len(B):  # the row's maximizing combination attains the robust offset exactly
            assert B[k] @ (c_p[:2] - c_nom[:2]) == pytest.approx(out.robust_offset[k], abs=1e-9)
    # the vertex CPs exceed the polygon by no more than the solver's own violation of the imposed rows
    row_violation = max(0.0, float(np.max(out.cp_rows_A @ out.dv - out.cp_rows_u)))
    assert worst <= row_violation + 1e-9, (worst, row_violation)


@pytest.mark.slow
@pytest.mark.parametrize(
    "scenario,controller,falls",
    [
        ("reach_far", "classic", True),
        ("reach_far", "robust", False),
        ("reach_far", "robust_plus", False),
        ("reach_fast", "robust", False),
        ("reach_fast", "robust_plus", False),
    ],
)
def test_worst_case_robot(nom, scenario, controller, falls):
    """Every moving link's CoM at the corner of its 20 mm box that points forward at half-sitting (the
    whole-body CoM ~30 mm ahead of the estimate), masses nominal, the controllers told 0 % / 20 mm. The
    classic controller, trusting the nominal CoM, falls in Test 1; the robust controllers stand through
    the whole trial of both tests with the real capture point inside the polygon."""
    from tests.worst_case import forward_worst_errors

    sc = load(f"scenarios/{scenario}.toml")
    e = forward_worst_errors(nom, 20.0)
    r = run_trial(TrialSpec(sc, controller, 0.0, 20.0, errors=e))
    assert r["fell"] is falls, r
    if not falls:
        assert r["steps"] == round(sc.duration / sc.control_period)
        assert r["max_cp_violation_real_mm"] == 0.0 and r["tip_time_s"] is None


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["reach_far", "reach_fast"])
@pytest.mark.parametrize("controller", ["classic", "robust", "robust_plus"])
def test_zero_error_all_stand(scenario, controller):
    sc = load(f"scenarios/{scenario}.toml")
    r = run_trial(TrialSpec(sc, controller, 10.0, 20.0, errors=InertialErrors.zero()))
    assert not r["fell"] and r["tip_time_s"] is None
    assert r["qp_failures"] == 0
