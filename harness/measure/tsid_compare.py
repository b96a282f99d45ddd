"""Side by side with the C++ TSID library (``balance-harness bench --tsid``): same problem, same states.

The problem (issue "A control step faster than the C++ TSID library"): the nominal Talos (with its rotor
inertia); two 6D contacts with the 4 sole corners, μ = 0.3 (TSID's pyramids: μ/√2 as ours, so that both
have the same friction set); the right-hand position task (weight 1, the scenario's gains); the posture task
(weight 1e-2, the scenario's gains); force regularisation 1e-5; joint-acceleration and torque bounds.
TSID has no capture-point rows, so it is compared with the classic controller, which has them too (8 rows
more): the comparison is slightly in TSID's favour.

Method: the states of a zero-error closed-loop trial of the scenario (the bench's recorded states) are
fed, in order, to both controllers in the same process, interleaved tick by tick; each one's
``compute`` (ours: state in → torques out; TSID: ``computeProblemData`` + ``solve`` + the torques) is
timed. Run with ``OMP_NUM_THREADS=1`` (TSID's default OpenMP threads slow its step ~20×).

TSID is not a dependency: it must be importable (``import tsid``) in the environment; see
docs/performance.md for how it was built here (its binary wheel crashes with the pinned Pinocchio).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from balance_harness.errors import UsageError


def tsid_available() -> bool:
    """Whether the ``tsid`` Python module imports."""
    try:
        import tsid  # noqa: F401
    except ImportError:
        return False
    return True


class _TsidController:
    """The problem above in the TSID library.

    Args:
        nom: the nominal model.
        scenario: the scenario (gains, limits, control period).
    """

    def __init__(self, nom: Any, scenario: Any, task: Any) -> None:
        import pinocchio as pin
        import tsid

        from balance_harness.controllers.tsid import TSIDConfig

        self.nom = nom
        # the classic controller's parameters (its [controllers.classic] table) and the harness's task
        b = TSIDConfig(**{k: v for k, v in scenario.params_of("classic").items() if k != "dt"})
        self.dt = scenario.control_period
        self.robot = tsid.RobotWrapper(nom.model, False)
        self.inv = tsid.InverseDynamicsFormulationAccForce("tsid", self.robot, False)
        q0, v0 = nom.q_ref.copy(), np.zeros(nom.nv)
        self.inv.computeProblemData(0.0, q0, v0)
        corners = nom.robot.sole_corners().T  # (3, 4)
        self.contacts = []
        normal = np.array([0.0, 0.0, 1.0])
        mu = b.mu / math.sqrt(2.0)
        for name in nom.robot.sole_links:
            c = tsid.Contact6d(f"contact_{name}", self.robot, name, corners, normal, mu, 1e-3, 1e4)
            c.setKp(10.0 * np.ones(6))
            c.setKd(2.0 * math.sqrt(10.0) * np.ones(6))
            c.setReference(self.robot.framePosition(self.inv.data(), self.robot.model().getFrameId(name)))
            self.inv.addRigidContact(c, b.w_force)
            self.contacts.append(c)
        hand = tsid.TaskSE3Equality("hand", self.robot, task.frame)
        mask = np.zeros(6)
        mask[:3] = 1.0
        hand.setMask(mask)
        hand.setKp(task.kp * np.ones(6))
        hand.setKd(task.kd * np.ones(6))
        self.inv.addMotionTask(hand, b.w_reach, 1, 0.0)
        h0 = self.robot.framePosition(self.inv.data(), self.robot.model().getFrameId(task.frame))
        target = pin.SE3(h0.rotation, np.asarray(task.target, dtype=float))
        self.hand_traj = tsid.TrajectorySE3Constant("hand_traj", target)
        self.hand = hand
        post = tsid.TaskJointPosture("posture", self.robot)
        kd_post = b.kd_posture if b.kd_posture >= 0 else 2.0 * math.sqrt(b.kp_posture)
        post.setKp(b.kp_posture * np.ones(nom.na))
        post.setKd(kd_post * np.ones(nom.na))
        self.inv.addMotionTask(post, b.w_posture, 1, 0.0)
        self.post_traj = tsid.TrajectoryEuclidianConstant("post_traj", q0[7:])
        self.post = post
        bounds = tsid.TaskJointBounds("joint_bounds", self.robot, self.dt)
        bounds.setAccelerationBounds(-b.max_joint_acc * np.ones(nom.na), b.max_joint_acc * np.ones(nom.na))
        self.inv.addMotionTask(bounds, 1.0, 0, 0.0)
        act = tsid.TaskActuationBounds("torque_bounds", self.robot)
        act.setBounds(-nom.limits.effort, nom.limits.effort)
        self.inv.addActuationTask(act, 1.0, 0, 0.0)
        # the formulation keeps C++ references only: the Python objects must outlive it
        self._keep = (bounds, act)
        self.solver = tsid.SolverHQuadProgFast("eiquadprog")
        self.solver.resize(self.inv.nVar, self.inv.nEq, self.inv.nIn)

    def compute(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """TSID's step: references, problem data, solve, torques."""
        self.hand.setReference(self.hand_traj.computeNext())
        self.post.setReference(self.post_traj.computeNext())
        data = self.inv.computeProblemData(t, q, v)
        sol = self.solver.solve(data)
        return np.asarray(self.inv.getActuatorForces(sol))


def compare(nom: Any, scenario: Any, rec: Any, ticks: int) -> dict[str, Any]:
    """Time both controllers on the recorded states, interleaved (module docstring).

    Args:
        nom: the nominal model.
        scenario: the scenario.
        rec: the recorded states (``balance_harness.measure.bench._Recorded``).
        ticks: ticks timed.

    Returns:
        ``{"ours_classic_step_us", "tsid_step_us"}`` as ``{median, p90, n}`` and their median ratio.

    Raises:
        UsageError: ``tsid`` is not importable.
    """
    if not tsid_available():
        raise UsageError("--tsid needs the tsid library (import tsid failed); see docs/performance.md")
    from balance_harness.controllers.base import RobotState
    from balance_harness.measure.timing import duration_stats
    from balance_harness.trial.loop import make_controller, reach_task

    task = reach_task(scenario, nom, rec.q[0])
    ours = make_controller("classic", nom, scenario, 0.0, 0.0, task)
    theirs = _TsidController(nom, scenario, task)
    q, v = np.empty(nom.nq), np.empty(nom.nv)
    state = RobotState(q, v)
    ours.reset(RobotState(rec.q[0].copy(), rec.v[0].copy()), task)
    a, b = np.empty(ticks), np.empty(ticks)
    pc = time.perf_counter
    for k in range(ticks):
        q[:] = rec.q[k]
        v[:] = rec.v[k]
        tk = float(rec.times[k])
        t0 = pc()
        ours.compute(tk, state)
        t1 = pc()
        theirs.compute(tk, q, v)
        t2 = pc()
        a[k], b[k] = t1 - t0, t2 - t1
    out: dict[str, Any] = {"ours_classic_step_us": duration_stats(a), "tsid_step_us": duration_stats(b)}
    out["ratio"] = out["ours_classic_step_us"]["median"] / out["tsid_step_us"]["median"]
    return out
