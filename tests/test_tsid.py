"""Classic TSID: the QP solution satisfies what it was given; closed-loop behaviour at zero error."""

import numpy as np
import pinocchio as pin
import pytest

from balance_harness.controllers.base import QPStatus, RobotState
from balance_harness.controllers.solve import SolvePolicy, SolverConfig
from balance_harness.controllers.tsid import TSIDConfig, TSIDController
from balance_harness.models.inertial import InertialErrors, LinkError
from balance_harness.trial.loop import reach_task, run_trial
from balance_harness.trial.scenario import load
from balance_harness.trial.spec import TrialSpec


def corner_decomposition(w, half_x, half_y, mu):
    """Corner forces inside friction pyramids producing the wrench ``w`` (at the centre, sole axes), by LP;
    None when there are none (``w`` outside the contact wrench cone)."""
    from scipy.optimize import linprog

    corners = [(sx * half_x, sy * half_y, 0.0) for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
    gens = []
    for c in corners:
        for a, b in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            f = np.array([a * mu, b * mu, 1.0])
            gens.append(np.concatenate([f, np.cross(c, f)]))
    G = np.array(gens).T
    scale = max(1.0, np.abs(w).max())
    r = linprog(np.zeros(16), A_eq=G / scale, b_eq=w / scale, bounds=[(0, None)] * 16, method="highs")
    return None if r.status != 0 else G @ r.x


def _check_solution(c: TSIDController, q, v, res, tol=1e-4):
    """Independently of the controller: the dynamics with the feet's wrenches, every wrench produced by
    corner forces inside the friction pyramids (LP), the torque limits and the capture-point rows."""
    nom = c.nom
    out = res.diagnostics
    out.tau = res.tau
    m, d = nom.model, nom.model.createData()
    M = pin.crba(m, d, q)
    M = np.triu(M) + np.triu(M, 1).T
    h = pin.rnea(m, d, q, v, np.zeros(nom.nv))
    gen = np.zeros(nom.nv)
    gen[nom.idx_v] = out.tau
    # each wrench acts at its sole rectangle's centre r, sole axes: J_c = [J_v − [r]× J_ω; J_ω] (LOCAL)
    pin.computeJointJacobians(m, d, q)
    pin.framesForwardKinematics(m, d, q)
    corners = nom.robot.sole_corners()
    r = 0.5 * (corners.min(axis=0) + corners.max(axis=0))
    half = 0.5 * (corners.max(axis=0) - corners.min(axis=0))
    jf = np.zeros(nom.nv)
    for i, fid in enumerate(nom.sole_frames):
        J = pin.getFrameJacobian(m, d, fid, pin.LOCAL)
        jc = np.vstack([J[:3] - pin.skew(r) @ J[3:], J[3:]])
        jf += jc.T @ out.contact_wrenches[i]
    residual = M @ out.dv + h - gen - jf
    assert np.abs(residual).max() < tol * max(1.0, np.abs(h).max()), np.abs(residual).max()
    mu = c.cfg.mu / np.sqrt(2.0)
    for w in out.contact_wrenches:
        # the cone up to the solver's tolerance (1e-6 per scaled row, 1e-4 N): 10 mN more normal load
        # relaxes every row of the cone by more than that
        w_in = w.copy()
        w_in[2] += 1e-2
        assert corner_decomposition(w_in, half[0], half[1], mu) is not None, w
    assert np.all(np.abs(out.tau) <= nom.limits.effort + 1e-6)
    # capture-point rows A v̇ ≤ u
    assert np.all(out.cp_rows_A @ out.dv <= out.cp_rows_u + 1e-6)


def test_qp_solution_satisfies_constraints(nom):
    c = TSIDController(nom, TSIDConfig(kp_posture=100.0))
    rng = np.random.default_rng(3)
    q = nom.q_ref.copy()
    c.reset(RobotState(q, np.zeros(nom.nv)), reach_task(load("scenarios/reach_far.toml"), nom, q))
    for _ in range(5):
        v = np.zeros(nom.nv)
        v[nom.idx_v] = rng.normal(scale=0.2, size=nom.na)
        out = c.compute(0.0, RobotState(q, v))
        assert out.diagnostics.qp_status == QPStatus.SOLVED
        _check_solution(c, q, v, out)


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

    def record(self, t, q, v, out, com, com_vel, cp, target, hand, pushes):
        d = out.diagnostics
        self.margin_est.append(float(np.min(d.polygon_b - d.polygon_B @ d.capture_point)))
        self.com.append(com.copy())
        self.hand.append(d.hand_pos.copy())
        self.qp.append(int(d.qp_status))

    def flush(self):
        pass

    def close(self, summary):
        pass


def test_posture_alone_holds_half_sitting_5s(reach_fast):
    sc = load("scenarios/reach_fast.toml", ["controllers.classic.w_reach=0.0", "duration=5.0"])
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
    margin = sc.params_of("classic")["cp_margin"]
    m = np.array(rec.margin_est) - margin  # margin to the polygon the rows impose
    assert margin > 0.0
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


def _cfg(**solver):
    """The default TSID parameters with the solver table's ``solver`` keys."""
    return TSIDConfig(solver=SolverConfig(**solver))


def _feasible(qp, max_iter=10000):
    """An independent verdict: DAQP, a dual active-set solver whose infeasibility detection is exact, cold."""
    import daqp

    n_eq = qp.A.shape[0]
    ac = np.vstack([qp.A, qp.C])
    up = np.concatenate([qp.b, qp.up])
    lo = np.concatenate([qp.b, qp.lo])
    sense = np.zeros(len(up), dtype=np.int32)
    sense[:n_eq] = 5
    _, _, flag, _ = daqp.solve(qp.H, qp.g, ac, up, lo, sense, iter_limit=max_iter)
    return flag > 0


@pytest.mark.parametrize("solver", ["proxsuite", "daqp"])
def test_failure_mode_gives_up_only_on_infeasible_qps(monkeypatch, solver):
    """While a failure persists the hard QP gets a small budget; a QP given up on is really infeasible.

    A grossly wrong model (:func:`test_fall_is_detected`: torso 90 % heavier, CoM 25 cm forward) in Test 2
    tips at once and stays in failure mode, the hard QP given up on at every relaxed step. Each given-up
    hard QP (the first 30), and the relaxed QP of each held step, is re-solved cold by DAQP with 10000
    iterations, which detects infeasibility exactly.
    """
    hard: list[bool] = []
    relaxed: list[bool] = []
    solve = SolvePolicy.solve

    def checking_solve(self, problem):
        failing = self.last != QPStatus.SOLVED
        result = solve(self, problem)
        if failing and result.status != QPStatus.SOLVED and len(hard) < 30:
            hard.append(_feasible(problem.qp))
        if result.status == QPStatus.HELD and len(relaxed) < 30:
            relaxed.append(_feasible(problem.relaxed_qp))
        return result

    monkeypatch.setattr(SolvePolicy, "solve", checking_solve)
    sc = load("scenarios/reach_fast.toml", ["duration=1.0", f"controllers.classic.solver.name={solver}"])
    e = InertialErrors({"torso_2_link": LinkError(1.9, (0.25, 0.0, 0.0))})
    r = run_trial(TrialSpec(sc, "classic", 0.0, 0.0, errors=e))
    assert r["qp_relaxed"] > 30
    assert len(hard) == 30  # the budget was exercised
    assert not any(hard), f"{sum(hard)} of {len(hard)} given-up hard QPs were feasible"
    assert not any(relaxed), f"{sum(relaxed)} of {len(relaxed)} relaxed QPs of held steps were feasible"


def test_held_steps_hold_the_previous_torques(monkeypatch):
    """When the relaxed QP fails too, the step holds the previous torques (the first step's: the gravity
    torques of the reset) and the trial goes on; from the second held step on, the relaxed QP is tried on
    the failure budget, as the hard QP is. (Few trials of the shipped scenarios hold a step, robots that
    are falling; the relaxed solver is made to fail here.)"""
    import balance_harness.trial.loop as loop

    made = []
    budgets: dict[str, list[bool]] = {"hard": [], "relaxed": []}
    original = loop.make_controller

    def failing_relaxed(*args, **kwargs):
        c = original(*args, **kwargs)
        # the hard QP fails at once (a new array: the block's own aliases the cached nominal model's limits)
        limits = c.blocks.block("torque_limits")
        limits.tau_max = np.full_like(limits.tau_max, 1e-3)
        hard_solve = c.policy.full.solve

        def hard(qp, budget=False, warm=None):
            budgets["hard"].append(budget)
            return hard_solve(qp, budget=budget, warm=warm)

        def relaxed(qp, budget=False, warm=None):
            budgets["relaxed"].append(budget)
            return False

        monkeypatch.setattr(c.policy.full, "solve", hard)
        monkeypatch.setattr(c.policy.relaxed, "solve", relaxed)
        made.append(c)
        return c

    monkeypatch.setattr(loop, "make_controller", failing_relaxed)
    sc = load("scenarios/reach_fast.toml", ["duration=0.05"])
    r = loop.run_trial(TrialSpec(sc, "classic", 0.0, 0.0))
    assert r["steps"] == 25 and r["qp_failures"] == 25 and r["qp_relaxed"] == 0
    # the first step's QPs have the normal iteration limit, every later one the budget
    assert budgets["hard"] == budgets["relaxed"] == [False] + [True] * 24
    c = made[0]
    gravity = pin.rnea(c.model, c.model.createData(), c.nom.q_ref, np.zeros(c.nv), np.zeros(c.nv))[c.ia]
    np.testing.assert_allclose(c.tau_prev, gravity, atol=1e-9)


def test_equality_elimination_is_daqps_setting_only(nom):
    """Off by default (with the diagonal Hessian it costs more than it saves); on, it reaches DAQP's
    settings; proxsuite (no such setting) builds either way."""
    assert not SolverConfig().eq_reduction and SolverConfig().diagonal_hessian
    on = TSIDController(nom, _cfg(name="daqp", eq_reduction=True))
    assert on.policy.full.settings.eq_reduction and on.policy.relaxed.settings.eq_reduction
    assert not TSIDController(nom, _cfg(name="daqp")).policy.full.settings.eq_reduction
    TSIDController(nom, _cfg(name="proxsuite", eq_reduction=True))  # builds


def _replayed_torques(nom, cfg, states, scale_tau_max=1.0):
    """The torques and QP statuses of a controller replaying ``states`` (reach_fast's task)."""
    sc = load("scenarios/reach_fast.toml", [])
    task = reach_task(sc, nom, states[0][0])
    c = TSIDController(nom, cfg)
    limits = c.blocks.block("torque_limits")
    limits.tau_max = limits.tau_max * scale_tau_max  # a new array: the nominal model's limits stay
    c.reset(RobotState(states[0][0].copy(), states[0][1].copy()), task)
    out = [c.compute(0.002 * k, RobotState(q.copy(), v.copy())) for k, (q, v) in enumerate(states)]
    return np.array([o.tau for o in out]), [o.diagnostics.qp_status for o in out], c


@pytest.fixture(scope="module")
def reach_states(nom):
    """200 measured states of a zero-error closed-loop reach_fast trial."""
    from balance_harness.measure.bench import _record_trial

    rec = _record_trial(load("scenarios/reach_fast.toml", []), "classic", 200, 0.4)
    return list(zip(rec.q[:200], rec.v[:200], strict=True))


def test_screening_the_torque_rows_gives_the_same_torques_where_no_limit_binds(nom, reach_states):
    base, st_base, _ = _replayed_torques(nom, _cfg(screen_lazy_rows=False), reach_states)
    scr, st_scr, c = _replayed_torques(nom, TSIDConfig(), reach_states)  # screened by default
    assert c.blocks.n_lazy == 30 and c.blocks.screened_qp.C.shape == (70, c.blocks.n)
    assert st_base == st_scr == [QPStatus.SOLVED] * len(reach_states)
    np.testing.assert_array_equal(scr, base)  # bit for bit: the same active constraints
    assert c.policy.full.iterations == 0  # the full QP was never needed


def test_screening_falls_back_to_the_full_qp_where_a_limit_binds(nom, reach_states):
    """With limits at 40 % some torques bind: the screened solution violates them and the full QP decides."""
    base, st_base, _ = _replayed_torques(nom, _cfg(screen_lazy_rows=False), reach_states, 0.4)
    scr, st_scr, c = _replayed_torques(nom, TSIDConfig(), reach_states, 0.4)
    tau_max = c.blocks.block("torque_limits").tau_max
    binding = np.isclose(np.abs(base), tau_max, rtol=0, atol=1e-6).any(axis=1)
    assert binding.sum() >= 10  # the case is exercised
    assert st_base == st_scr
    solved = np.array([s == QPStatus.SOLVED for s in st_base])
    assert (np.abs(scr[solved]) <= tau_max + 1e-6).all()
    np.testing.assert_allclose(scr, base, rtol=0, atol=1e-6 * np.abs(base).max())


def test_the_reach_error_form_is_the_same_qp_with_a_diagonal_hessian(nom, reach_states):
    """``solver.diagonal_hessian``: the reach task's error as 3 variables. The Hessian is diagonal (and the
    same every tick), and the torques are the reach cost's, to rounding, with and without DAQP's equality
    elimination, and with proxsuite (to its tolerance); so are the wrenches and accelerations."""
    cost = _cfg(diagonal_hessian=False, eq_reduction=True)  # the reach task as a cost
    base, st_base, c0 = _replayed_torques(nom, cost, reach_states)
    for cfg, tol in (
        (_cfg(diagonal_hessian=True, eq_reduction=False), 1e-9),
        (_cfg(diagonal_hessian=True), 1e-9),
        (_cfg(diagonal_hessian=True, name="proxsuite"), 1e-3),
    ):
        states = reach_states if tol < 1e-6 else reach_states[:60]
        tau, st, c = _replayed_torques(nom, cfg, states)
        H = c.blocks.qp.H
        assert c.blocks.n == c0.blocks.n + 3 and c.blocks.n_eq == c0.blocks.n_eq + 3
        np.testing.assert_array_equal(H, np.diag(np.diag(H)))
        np.testing.assert_array_equal(np.diag(H)[-3:], c.cfg.w_reach)  # w on e, no regularization
        assert st == st_base[: len(states)]
        np.testing.assert_allclose(tau, base[: len(states)], rtol=0, atol=tol * np.abs(base).max())
        if tol < 1e-6:  # both replayed every state: the same warm start for one more step
            q, v = reach_states[-1]
            out = c.compute(0.0, RobotState(q.copy(), v.copy())).diagnostics
            ref = c0.compute(0.0, RobotState(q.copy(), v.copy())).diagnostics
            np.testing.assert_allclose(out.contact_wrenches, ref.contact_wrenches, rtol=0, atol=1e-6)
            np.testing.assert_allclose(out.dv, ref.dv, rtol=0, atol=1e-9)
