"""Classic TSID: the QP solution satisfies what it was given; closed-loop behaviour at zero error."""

import numpy as np
import pinocchio as pin
import pytest

from controllers.base import QPStatus, RobotState
from controllers.tsid import FORCE_SCALE, TSIDConfig, TSIDController, joint_acceleration_bounds
from harness.loop import run_trial
from harness.scenario import load
from harness.trial import TrialSpec
from models.inertial import InertialErrors, LinkError


def _check_solution(c: TSIDController, q, v, out, tol=1e-4):
    nom = c.nom
    m, d = nom.model, nom.model.createData()
    M = pin.crba(m, d, q)
    M = np.triu(M) + np.triu(M, 1).T
    h = pin.rnea(m, d, q, v, np.zeros(nom.nv))
    gen = np.zeros(nom.nv)
    gen[nom.idx_v] = out.tau
    # contact forces act at the corner points: Σ J_kᵀ f_k, J_k from Pinocchio independently of the controller
    pin.computeJointJacobians(m, d, q)
    pin.framesForwardKinematics(m, d, q)
    jf = np.zeros(nom.nv)
    corners = nom.robot.sole_corners()
    for i, fid in enumerate(nom.sole_frames):
        for k, p in enumerate(corners):
            jk = (
                pin.getFrameJacobian(m, d, fid, pin.LOCAL)[:3]
                - pin.skew(p) @ pin.getFrameJacobian(m, d, fid, pin.LOCAL)[3:]
            )
            rot = d.oMf[fid].rotation
            jf += (rot @ jk).T @ out.contact_forces[4 * i + k]
    residual = M @ out.dv + h - gen - jf
    assert np.abs(residual).max() < tol * max(1.0, np.abs(h).max()), np.abs(residual).max()
    f = out.contact_forces
    mu = c.cfg.mu / np.sqrt(2.0)
    assert np.all(f[:, 2] >= -1e-6 * FORCE_SCALE)
    assert np.all(np.abs(f[:, 0]) <= mu * f[:, 2] + 1e-6 * FORCE_SCALE)
    assert np.all(np.abs(f[:, 1]) <= mu * f[:, 2] + 1e-6 * FORCE_SCALE)
    assert np.all(np.abs(out.tau) <= nom.limits.effort + 1e-6)
    # capture-point rows A v̇ ≤ u
    assert np.all(out.cp_rows_A @ out.dv <= out.cp_rows_u + 1e-6)


def test_qp_solution_satisfies_constraints(nom):
    c = TSIDController(nom, TSIDConfig(target_offset=(0.3, 0.0, 0.0), kp_reach=10.0, kp_posture=100.0))
    rng = np.random.default_rng(3)
    q = nom.q_ref.copy()
    c.reset(RobotState(q, np.zeros(nom.nv)))
    for _ in range(5):
        v = np.zeros(nom.nv)
        v[nom.idx_v] = rng.normal(scale=0.2, size=nom.na)
        out = c.compute(0.0, RobotState(q, v))
        assert out.qp_status == QPStatus.SOLVED
        _check_solution(c, q, v, out)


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


@pytest.fixture(scope="module")
def reach_fast():
    return load("scenarios/reach_fast.toml")


@pytest.fixture(scope="module")
def reach_far():
    return load("scenarios/reach_far.toml")


class _Margins:
    """Recorder that keeps the capture-point margins and CoM/hand trajectories of a trial."""

    flush_every = 10**9

    def __init__(self):
        self.margin_est, self.com, self.hand, self.qp = [], [], [], []

    def record(self, t, q, v, out, com, com_vel, cp, target, hand):
        self.margin_est.append(float(np.min(out.polygon_b - out.polygon_B @ out.capture_point)))
        self.com.append(com.copy())
        self.hand.append(out.hand_pos.copy())
        self.qp.append(int(out.qp_status))

    def flush(self):
        pass

    def close(self, summary):
        pass


def test_posture_alone_holds_half_sitting_5s(reach_fast):
    sc = load("scenarios/reach_fast.toml", ["task.w_reach=0.0", "duration=5.0"])
    rec = _Margins()
    r = run_trial(TrialSpec(sc, "classic", 0.0, 0.0), recorder=rec)
    assert not r["fell"] and r["steps"] == 2500
    com = np.array(rec.com)
    hand = np.array(rec.hand)
    assert np.linalg.norm(com - com[0], axis=1).max() < 0.005  # [m]
    assert np.linalg.norm(hand - hand[0], axis=1).max() < 0.005
    assert r["qp_failures"] == 0 and r["qp_relaxed"] == 0


def test_reach_fast_zero_error_reaches_target(reach_fast):
    sc = load("scenarios/reach_fast.toml", ["duration=2.0"])
    r = run_trial(TrialSpec(sc, "classic", 0.0, 0.0))
    assert not r["fell"]
    assert r["task_error_mm"] <= 10.0
    assert r["task_time_s"] is not None and r["task_time_s"] < 2.0


def test_capture_point_constraint_active_far_target(reach_far):
    """Zero error, far target: the estimated CP reaches the edge and stays inside while touching it."""
    sc = load("scenarios/reach_far.toml", ["duration=1.4"])
    rec = _Margins()
    r = run_trial(TrialSpec(sc, "classic", 0.0, 0.0), recorder=rec)
    m = np.array(rec.margin_est) - sc.balance.cp_margin  # margin to the polygon the rows impose
    assert sc.balance.cp_margin > 0.0
    assert not r["fell"]
    # inside up to 1 mm: eq. (2) bounds the one-step prediction of the nominal model, while the simulated
    # robot integrates held torques through soft contacts (measured overshoot: 0.54 mm)
    assert m.min() > -1e-3
    assert r["qp_failures"] == 0 and r["qp_relaxed"] <= 5  # measured: 1 relaxed step
    assert np.sum(m < 5e-4) > 100  # touching the boundary (within 0.5 mm) for > 0.2 s
    assert m[0] > 0.05  # it started well inside


def test_fall_is_detected(nom):
    """A grossly wrong model (torso 90 % heavier, CoM 25 cm forward): the robot falls and it is detected."""
    e = InertialErrors({"torso_2_link": LinkError(1.9, (0.25, 0.0, 0.0))})
    sc = load("scenarios/reach_fast.toml", ["duration=3.0"])
    r = run_trial(TrialSpec(sc, "classic", 0.0, 0.0, errors=e))
    assert r["fell"] and r["fall_reason"] == "com height"
    assert r["fall_time_s"] is not None and r["fall_time_s"] < 3.0
    assert r["tip_time_s"] is not None and r["tip_time_s"] <= r["fall_time_s"]
    assert r["max_cp_violation_real_mm"] > 0.0


def test_failure_mode_gives_up_only_on_infeasible_qps(reach_far, monkeypatch):
    """While a failure persists the QPs get a small budget; a QP given up on is really infeasible.

    A classic trial at 10 % / 40 mm that tips at 0.22 s and then stays in failure mode, with hard QPs given
    up on (relaxed steps) and relaxed QPs given up on too (held steps). Each given-up QP (the first 30 of
    each kind) is re-solved cold by an independent proxsuite QP with the normal settings and 10× the
    iterations (measured on the whole 0.8 s: 269 hard and 198 relaxed QPs given up, none feasible).
    """
    from controllers.qp_backend import proxsuite

    def feasible(c, H, g, A, C):
        ref = proxsuite.proxqp.dense.QP(H.shape[0], c.n_eq, c.n_in)
        ref.settings.eps_abs, ref.settings.eps_rel = c.cfg.eps_abs, 0.0
        ref.settings.max_iter, ref.settings.max_iter_in = 10 * c.cfg.max_iter, 10
        ref.settings.eps_primal_inf = ref.settings.eps_dual_inf = 1e-12
        ref.init(H, g, A, c.b, C, c.lo, c.up)
        ref.solve()
        return ref.results.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED

    hard: list[bool] = []
    relaxed: list[bool] = []
    solve = TSIDController._solve

    def checking_solve(self):
        failing = self._last_status != QPStatus.SOLVED
        relax_failing = self._last_status == QPStatus.HELD
        result = solve(self)
        if failing and result[0] != QPStatus.SOLVED and len(hard) < 30:
            hard.append(feasible(self, self.H, self.g, self.A, self.C))
        if relax_failing and result[0] == QPStatus.HELD and len(relaxed) < 30:
            relaxed.append(feasible(self, self.Hr, self.gr, self.Ar, self.Cr))
        return result

    monkeypatch.setattr(TSIDController, "_solve", checking_solve)
    sc = load("scenarios/reach_far.toml", ["duration=0.6"])
    r = run_trial(TrialSpec(sc, "classic", 10.0, 40.0, seed=8438868033596192154))
    assert r["qp_relaxed"] > 30 and r["qp_failures"] > 30
    assert len(hard) == 30 and len(relaxed) == 30  # both budgets were exercised
    assert not any(hard), f"{sum(hard)} of {len(hard)} given-up hard QPs were feasible"
    assert not any(relaxed), f"{sum(relaxed)} of {len(relaxed)} given-up relaxed QPs were feasible"
