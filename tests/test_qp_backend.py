"""The two QP solvers on the controller's own QPs: the same solution, forces to 1e-6 N (the QP is well
posed), and the same failure verdicts."""

import copy

import numpy as np
import pytest

from balance_harness.controllers.blocks import WRENCH_SCALE
from balance_harness.controllers.qp import QPData
from balance_harness.controllers.qp_backend import DaqpSolver, ProxsuiteSolver, make_solver
from balance_harness.controllers.solve import SolvePolicy, SolverConfig
from balance_harness.trial.loop import run_trial
from balance_harness.trial.scenario import load
from balance_harness.trial.spec import TrialSpec


@pytest.fixture(scope="module")
def recorded_qps(nom):
    """Every 10th hard QP of a Test 1 robust trial at 10 % / 20 mm (its capture-point rows active) and of
    a Test 2 classic trial."""
    qps: list[QPData] = []
    solve = SolvePolicy.solve
    ticks = [0]

    def recording(self, problem):
        if ticks[0] % 10 == 0:
            qps.append(copy.deepcopy(problem.qp))
        ticks[0] += 1
        return solve(self, problem)

    SolvePolicy.solve = recording  # type: ignore[method-assign]
    try:
        for scen, ctrl in (("reach_far", "robust"), ("reach_fast", "classic")):
            sc = load(f"scenarios/{scen}.toml", ["duration=1.2"])
            run_trial(TrialSpec(sc, ctrl, 10.0, 20.0, seed=3))
    finally:
        SolvePolicy.solve = solve  # type: ignore[method-assign]
    return qps


def test_solvers_agree_on_the_forces(nom, recorded_qps):
    tight = SolverConfig(eps_abs=1e-12, max_iter=1000)
    n, n_eq, n_in = recorded_qps[0].n, recorded_qps[0].A.shape[0], recorded_qps[0].C.shape[0]
    prox, daqp = ProxsuiteSolver(n, n_eq, n_in, tight), DaqpSolver(n, n_eq, n_in, tight)
    nv, w = nom.nv, slice(nom.nv, nom.nv + 12)  # x = (v̇, the two wrenches, the blocks' own variables)
    worst_f = worst_a = 0.0
    for qp in recorded_qps:
        assert prox.solve(qp) and daqp.solve(qp)
        worst_f = max(worst_f, float(np.abs(WRENCH_SCALE * (prox.x[w] - daqp.x[w])).max()))
        worst_a = max(worst_a, float(np.abs(prox.x[:nv] - daqp.x[:nv]).max()))
    assert len(recorded_qps) >= 100
    assert worst_f < 1e-6, worst_f  # [N], [N·m]
    assert worst_a < 1e-8, worst_a  # [m/s², rad/s²]


def test_solutions_satisfy_their_constraints(recorded_qps):
    for name in ("proxsuite", "daqp"):
        qp0 = recorded_qps[0]
        s = make_solver(name, qp0.n, qp0.A.shape[0], qp0.C.shape[0], SolverConfig())
        for qp in recorded_qps[::5]:
            assert s.solve(qp)
            assert np.abs(qp.A @ s.x - qp.b).max() < 1e-5
            cx = qp.C @ s.x
            assert np.all(cx <= qp.up + 1e-5) and np.all(cx >= qp.lo - 1e-5)


def test_an_infeasible_qp_is_refused_by_both(nom, recorded_qps):
    qp = copy.deepcopy(recorded_qps[0])
    # the vertical forces of both feet at most −1 N: no wrench can hold the robot
    nv = nom.nv
    row = np.zeros(qp.n)
    row[nv + 2] = row[nv + 8] = 1.0
    qp.C = np.vstack([qp.C, row])
    qp.lo = np.append(qp.lo, -1e20)
    qp.up = np.append(qp.up, -0.01)
    for cls in (ProxsuiteSolver, DaqpSolver):
        s = cls(qp.n, qp.A.shape[0], qp.C.shape[0], SolverConfig())
        assert not s.solve(qp)
        assert not s.solve(qp, budget=True)


def test_unknown_solver():
    with pytest.raises(ValueError, match="qp_solver = 'osqp': allowed 'proxsuite', 'daqp'"):
        make_solver("osqp", 3, 0, 0, SolverConfig())


def test_daqp_equality_reduction_gives_the_same_solutions_and_verdicts(nom, recorded_qps):
    """``qp_eq_reduction`` (DAQP eliminates the 18 equality rows first) changes the work, not the answer:
    the same solutions to rounding on the recorded QPs, warm started tick after tick, and the same refusal
    of an infeasible one."""
    qp0 = recorded_qps[0]
    n, n_eq, n_in = qp0.n, qp0.A.shape[0], qp0.C.shape[0]
    plain = DaqpSolver(n, n_eq, n_in, SolverConfig())
    reduced = DaqpSolver(n, n_eq, n_in, SolverConfig(eq_reduction=True))
    worst = 0.0
    for qp in recorded_qps:
        assert plain.solve(qp) and reduced.solve(qp)
        worst = max(worst, float(np.abs(plain.x - reduced.x).max() / np.abs(plain.x).max()))
        assert np.abs(qp.A @ reduced.x - qp.b).max() < 1e-9
    assert worst < 1e-10, worst
    bad = copy.deepcopy(qp0)
    nv = nom.nv
    row = np.zeros(n)
    row[nv + 2] = row[nv + 8] = 1.0  # both feet's vertical forces at most −1 N
    bad.C = np.vstack([bad.C, row])
    bad.lo = np.append(bad.lo, -1e20)
    bad.up = np.append(bad.up, -0.01)
    s = DaqpSolver(n, n_eq, n_in + 1, SolverConfig(eq_reduction=True))
    assert not s.solve(bad)
    assert not s.solve(bad, budget=True)


def test_daqp_reads_stacked_rows_in_place_and_the_same_as_a_copy(recorded_qps):
    """A QP whose ``A`` and ``C`` are the parts of one buffer (``QPData.zeros``) goes to DAQP without a
    copy of its rows; one whose rows are apart (a deep copy, or ``C`` replaced) is stacked by the solver.
    Both give the same solutions, bit for bit."""
    qp0 = recorded_qps[0]
    n, n_eq, n_in = qp0.n, qp0.A.shape[0], qp0.C.shape[0]
    assert qp0.stacked_rows() is None  # a deep copy: A and C are no longer views of AC
    stacked = QPData.zeros(n, n_eq, n_in)
    ac = stacked.stacked_rows()
    assert ac is not None and ac.shape == (n_eq + n_in, n)
    apart, together = DaqpSolver(n, n_eq, n_in, SolverConfig()), DaqpSolver(n, n_eq, n_in, SolverConfig())
    for qp in recorded_qps[:40]:
        for name in ("H", "g", "A", "b", "C", "lo", "up"):
            np.copyto(getattr(stacked, name), getattr(qp, name))
        assert apart.solve(qp) and together.solve(stacked)
        np.testing.assert_array_equal(together.x, apart.x)
    assert not together._ac.any()  # never needed
    stacked.C = stacked.C.copy()
    assert stacked.stacked_rows() is None


def test_daqp_cold_start_keeps_its_workspace_and_matches_a_new_one(nom, recorded_qps):
    """A cold start (after ``reset``, a failed solve or refused data: the failure path of every relaxed
    step) clears the working set of the kept workspace: the same iterates as a new solver's, bit for bit,
    and no new DAQP workspace is allocated."""
    qp0 = recorded_qps[0]
    n, n_eq, n_in = qp0.n, qp0.A.shape[0], qp0.C.shape[0]
    settings = SolverConfig(max_iter_failing=1)  # a budget of one iteration: fails when more are needed
    kept = DaqpSolver(n, n_eq, n_in, settings)
    assert kept.solve(qp0)
    workspace = kept._model
    cold_next, colds, failures = False, 0, 0
    for k, qp in enumerate(recorded_qps[1:]):
        if k % 6 == 2:
            kept.reset()
            cold_next = True
        elif k % 6 == 4:
            ok = kept.solve(qp, budget=True)
            failures += not ok
            cold_next = not ok
            continue
        if cold_next:
            colds += 1
            fresh = DaqpSolver(n, n_eq, n_in, settings)
            assert fresh.solve(qp) and kept.solve(qp)
            np.testing.assert_array_equal(kept.x, fresh.x)
            assert kept.iterations == fresh.iterations
            np.testing.assert_array_equal(kept.duals()[1], fresh.duals()[1])
        else:
            assert kept.solve(qp)
        cold_next = False
    assert failures >= 3 and colds >= 10 + failures
    bad = copy.deepcopy(qp0)
    bad.lo[0] = bad.up[0] + 1.0  # a row's lower bound above its upper one: refused, the next start cold
    assert not kept.solve(bad) and kept.iterations == 0
    fresh = DaqpSolver(n, n_eq, n_in, settings)
    assert not fresh.solve(bad) and fresh._model is None  # refused at its set-up: no workspace kept
    assert kept.solve(qp0) and fresh.solve(qp0)
    np.testing.assert_array_equal(kept.x, fresh.x)
    assert kept.iterations == fresh.iterations and kept._model is workspace
