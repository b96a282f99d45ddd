import numpy as np

from harness.loop import TrueRobot, cp_violation, run_trial
from harness.scenario import load
from harness.trial import RESULT_FIELDS, TrialSpec, trial_seed


def test_result_row_and_reproducibility():
    sc = load("scenarios/reach_fast.toml", ["duration=0.2"])
    spec = TrialSpec(sc, "robust", 10.0, 20.0, seed=trial_seed(0, 1, 2))
    a, b = run_trial(spec), run_trial(spec)
    assert set(RESULT_FIELDS) <= set(a)
    assert a["steps"] == 100
    for k in ("fell", "task_error_mm", "max_cp_violation_real_mm", "errors_hash", "qp_relaxed"):
        assert a[k] == b[k], k


def test_true_quantities_capture_point(nom, true_zero):
    sim = TrueRobot(true_zero, nom)
    v = np.zeros(nom.nv)
    v[0] = 0.1  # base moving forward at 0.1 m/s (base frame = world at the reference posture)
    sim.set_state(nom.q_ref, v)
    tq = sim.update_true_quantities()
    omega = np.sqrt(9.81 / tq.com[2])
    np.testing.assert_allclose(tq.cp, tq.com[:2] + tq.com_vel[:2] / omega)
    assert tq.com_vel[0] > 0.05
    assert tq.sole_tilt < 0.01  # the SRDF posture has a 0.0017 rad ankle roll


def test_cp_violation():
    B = np.array([[1.0, 0.0], [-1.0, 0.0]])
    b = np.array([0.1, 0.1])
    assert cp_violation(B, b, np.array([0.05, 0.0])) == 0.0
    assert abs(cp_violation(B, b, np.array([0.13, 0.0])) - 0.03) < 1e-12
