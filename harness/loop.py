"""The 500 Hz trial loop: true state from MuJoCo → controller → torques held → MuJoCo substeps → fall check.

The loop knows nothing of which controller runs: it talks to the :class:`controllers.base.Controller`
protocol through the :class:`models.bridge.StateBridge`. Real (true) quantities — CoM, CoM velocity,
capture point, hand position, sole poses — come from MuJoCo's own kinematics of the simulated robot.

Fall criterion (physical, fixed before any fall rate was looked at; ``docs/fall-criterion.md``): the
robot has fallen at the first control step where the true CoM height is below
``fall.com_height_ratio`` (0.75) of its initial value (a robot tipping about a sole edge loses that
height after ≈ 40° of rotation, and no reaching posture of these scenarios comes near it), or the
simulation produced a non-finite state. (A pelvis-tilt criterion was tried and dropped before any fall
rate was computed: a zero-error robot reaching far forward bends its pelvis past 30° while balanced.)
The largest pelvis tilt is recorded as ``max_base_tilt_deg``.
Tipping starts at the first step where a sole is tilted from flat by more than ``fall.tip_tilt_deg``
(2°) or a sole corner is lifted more than ``fall.tip_lift`` (5 mm) above the floor: the sole has left
flat contact. Tipping is recorded, not counted as a fall.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from controllers.base import Controller, ControlOutput, QPStatus, RobotState
from harness.recorder import StepRecorder
from harness.scenario import Scenario
from harness.trial import TrialSpec
from models.bridge import StateBridge
from models.inertial import InertialErrors
from models.mjcf import SimOptions, TrueModel, build_true_model
from models.nominal import NominalModel, nominal

GRAVITY = 9.81  # [m/s²]


@dataclass
class TrueQuantities:
    """Quantities of the simulated robot at the current state (MuJoCo kinematics).

    Attributes:
        com: true CoM [m].  # (3,)
        com_vel: true CoM velocity [m/s].  # (3,)
        cp: true capture point ``c + ċ/ω`` with ``ω = sqrt(g / c_z)`` [m].  # (2,)
        hand: true hand position [m].  # (3,)
        base_tilt: angle of the base z axis from the vertical [rad].
        sole_tilt: largest sole tilt from flat [rad].
        sole_lift: largest height of a sole corner above the floor [m].
    """

    com: np.ndarray
    com_vel: np.ndarray
    cp: np.ndarray
    hand: np.ndarray
    base_tilt: float = 0.0
    sole_tilt: float = 0.0
    sole_lift: float = 0.0


class TrueRobot:
    """The MuJoCo side of a trial: model, data, bridge and the true quantities.

    Args:
        true: the true robot model.
        nom: the nominal model (for the bridge's joint mapping).
    """

    def __init__(self, true: TrueModel, nom: NominalModel) -> None:
        self.true = true
        self.model = true.model
        self.data = mujoco.MjData(self.model)
        self.bridge = StateBridge(self.model, nom)
        self.nom = nom
        self.root_body = self.model.body(nom.robot.root_link).id
        self.hand_body = self.model.body(nom.robot.hand_link).id
        self.sole_bodies = [self.model.body(n).id for n in nom.robot.sole_links]
        self.corners = nom.robot.sole_corners()
        self.q = np.zeros(nom.nq)
        self.v = np.zeros(nom.nv)
        self.tq = TrueQuantities(np.zeros(3), np.zeros(3), np.zeros(2), np.zeros(3))

    def set_state(self, q: np.ndarray, v: np.ndarray) -> None:
        """Set the simulator state from Pinocchio ``q, v``."""
        self.bridge.to_mujoco(q, v, self.data.qpos, self.data.qvel)
        mujoco.mj_forward(self.model, self.data)

    def read_state(self) -> RobotState:
        """The measured state in Pinocchio conventions (views on preallocated arrays)."""
        self.bridge.to_pinocchio(self.data.qpos, self.data.qvel, self.q, self.v)
        return RobotState(self.q, self.v)

    def update_true_quantities(self) -> TrueQuantities:
        """Recompute kinematics at the current state and the true CoM, capture point, tilts."""
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_comVel(m, d)
        mujoco.mj_subtreeVel(m, d)
        tq = self.tq
        tq.com[:] = d.subtree_com[0]
        tq.com_vel[:] = d.subtree_linvel[0]
        omega = math.sqrt(GRAVITY / max(tq.com[2], 1e-3))
        tq.cp[:] = tq.com[:2] + tq.com_vel[:2] / omega
        tq.hand[:] = d.xpos[self.hand_body]
        tq.base_tilt = math.acos(max(-1.0, min(1.0, d.xmat[self.root_body][8])))
        tilt = lift = 0.0
        for b in self.sole_bodies:
            rot = d.xmat[b].reshape(3, 3)
            tilt = max(tilt, math.acos(max(-1.0, min(1.0, rot[2, 2]))))
            # z + max_k(c_k · r) = max_k(z + c_k · r), bit for bit: rounding is monotone
            lift = max(lift, float(d.xpos[b][2] + (self.corners @ rot[2]).max()))
        tq.sole_tilt, tq.sole_lift = tilt, lift
        return tq

    def step(self, tau: np.ndarray, substeps: int) -> None:
        """Hold ``tau`` (Pinocchio order) for ``substeps`` MuJoCo steps."""
        self.bridge.torques_to_ctrl(tau, self.data.ctrl)
        for _ in range(substeps):
            mujoco.mj_step(self.model, self.data)


def make_controller(
    name: str, nom: NominalModel, scenario: Scenario, mass_pct: float, com_mm: float
) -> Controller:
    """Build the named controller from the scenario (the robust ones get the uncertainty bounds)."""
    from controllers.tsid import TSIDConfig, TSIDController

    t, b = scenario.task, scenario.balance
    cfg = TSIDConfig(
        dt=scenario.control_period,
        target_offset=(t.target_offset[0], t.target_offset[1], t.target_offset[2]),
        kp_reach=t.kp_reach,
        kd_reach=t.kd_reach,
        kp_posture=t.kp_posture,
        kd_posture=t.kd_posture,
        w_reach=t.w_reach,
        w_posture=t.w_posture,
        w_force=t.w_force,
        mu=b.mu,
        max_joint_acc=b.max_joint_acc,
        max_joint_vel=b.max_joint_vel,
        cp_discretization=b.cp_discretization,
        cp_horizon=b.cp_horizon,
        cp_margin=b.cp_margin,
        slack_weight=b.slack_weight,
        qp_solver=b.qp_solver,
        wrench_regularization=b.wrench_regularization,
        eps_abs=b.eps_abs,
        max_iter=b.max_iter,
    )
    if name == "classic":
        return TSIDController(nom, cfg)
    if name in ("robust", "robust_plus"):
        from controllers.robust import RobustPlusTSIDController, RobustTSIDController
        from controllers.robust_bound import box_polytopes

        cls = RobustTSIDController if name == "robust" else RobustPlusTSIDController
        polys = box_polytopes(nom, mass_pct, com_mm, exact_com_links(scenario, nom))
        return cls(
            nom, cfg, mass_error_pct=mass_pct, com_error_mm=com_mm, polytopes=polys, method=b.robust_bound
        )
    raise ValueError(f"controller {name!r}: allowed 'classic', 'robust', 'robust_plus'")


def cp_violation(B: np.ndarray, b: np.ndarray, xi: np.ndarray) -> float:
    """How far ``xi`` lies outside ``B x ≤ b`` [m] (0 inside)."""
    return max(0.0, float((B @ xi - b).max()))


def resolve_errors(spec: TrialSpec, nom: NominalModel) -> InertialErrors:
    """The true robot's errors: explicit, or sampled from the spec's seed and bounds."""
    if spec.errors is not None:
        spec.errors.validate(nom.links)
        return spec.errors
    return InertialErrors.sample(
        nom.links, spec.mass_error_pct, spec.com_error_mm, spec.seed, exact_com_links(spec.scenario, nom)
    )


def exact_com_links(scenario: Scenario, nom: NominalModel) -> tuple[str, ...]:
    """The moving links whose CoM the scenario's errors leave exact (``uncertainty.exact_com_links``)."""
    from models.inertial import match_links

    return match_links(nom.links, scenario.uncertainty.exact_com_links)


def run_trial(
    spec: TrialSpec, true_model: TrueModel | None = None, recorder: StepRecorder | None = None
) -> dict[str, Any]:
    """Run one trial (see the module docstring for the loop and the fall criterion).

    Args:
        spec: the trial.
        true_model: an already built true robot (e.g. from a log); None: build it from the spec's errors.
        recorder: records every step (:class:`harness.recorder.StepRecorder`, e.g.
            :class:`harness.mcap_log.TrialRecorder`); None: build one when ``spec.log_path`` is set.

    Returns:
        The result row (:data:`harness.trial.RESULT_FIELDS` plus ``cell``, ``trial``).
    """
    wall0 = time.perf_counter()
    sc = spec.scenario
    nom = nominal(sc.robot, sc.rotor_inertia)
    errors = resolve_errors(spec, nom)
    if true_model is None:
        true_model = build_true_model(
            nom.robot, errors, SimOptions(timestep=sc.sim.timestep, friction=sc.sim.friction)
        )
    sim = TrueRobot(true_model, nom)
    ctrl = make_controller(spec.controller, nom, sc, spec.mass_error_pct, spec.com_error_mm)
    sim.set_state(nom.q_ref, np.zeros(nom.nv))
    state = sim.read_state()
    ctrl.reset(state)
    target = np.asarray(getattr(ctrl, "target", np.zeros(3)), dtype=float).copy()
    n_steps = int(round(sc.duration / sc.control_period))
    substeps = sc.substeps
    if recorder is None and spec.log_path is not None:
        recorder = _make_recorder(spec, sim, nom, errors, n_steps)
    flush_every = max(1, int(recorder.flush_every)) if recorder is not None else 0

    tq0 = sim.update_true_quantities()
    com_z0 = float(tq0.com[2])
    fall_cfg = sc.fall
    max_tilt = 0.0
    tip_tilt = math.radians(fall_cfg.tip_tilt_deg)
    fell = False
    fall_time: float | None = None
    fall_reason = ""
    tip_time: float | None = None
    task_time: float | None = None
    max_viol_real = max_viol_est = 0.0
    qp_held = qp_relaxed = 0
    step_times = np.zeros(n_steps)
    steps = 0
    out: ControlOutput | None = None
    t = 0.0
    try:
        for k in range(n_steps):
            t = k * sc.control_period
            state = sim.read_state()
            tq = sim.update_true_quantities()
            if not (np.isfinite(state.q).all() and np.isfinite(state.v).all()):
                fell, fall_time, fall_reason = True, t, "non-finite state"
                break
            if tq.com[2] < fall_cfg.com_height_ratio * com_z0:
                fell, fall_time, fall_reason = True, t, "com height"
                break
            max_tilt = max(max_tilt, tq.base_tilt)
            if tip_time is None and (tq.sole_tilt > tip_tilt or tq.sole_lift > fall_cfg.tip_lift):
                tip_time = t
            c0 = time.perf_counter()
            out = ctrl.compute(t, state)
            step_times[k] = time.perf_counter() - c0
            if out.qp_status == QPStatus.HELD:
                qp_held += 1
            elif out.qp_status == QPStatus.RELAXED:
                qp_relaxed += 1
            max_viol_real = max(max_viol_real, cp_violation(out.polygon_B, out.polygon_b, tq.cp))
            max_viol_est = max(max_viol_est, cp_violation(out.polygon_B, out.polygon_b, out.capture_point))
            if task_time is None:
                dh = tq.hand - target
                if math.sqrt(dh.dot(dh)) <= sc.task.settle_tol:  # = np.linalg.norm, without its overhead
                    task_time = t
            if recorder is not None:
                recorder.record(t, state.q, state.v, out, tq.com, tq.com_vel, tq.cp, target, tq.hand)
                if (k + 1) % flush_every == 0:
                    recorder.flush()
            sim.step(out.tau, substeps)
            steps += 1
        else:
            t = n_steps * sc.control_period
    except BaseException as exc:
        if recorder is not None:
            recorder.close({"status": "error", "error": repr(exc), "steps": steps})
        raise
    tq = sim.update_true_quantities()
    result = {
        "controller": spec.controller,
        "seed": spec.seed,
        "mass_error_pct": spec.mass_error_pct,
        "com_error_mm": spec.com_error_mm,
        "fell": fell,
        "fall_time_s": fall_time,
        "fall_reason": fall_reason,
        "tip_time_s": tip_time,
        "task_time_s": task_time,
        "task_error_mm": float(np.linalg.norm(tq.hand - target)) * 1000.0,
        "max_cp_violation_real_mm": max_viol_real * 1000.0,
        "max_cp_violation_est_mm": max_viol_est * 1000.0,
        "max_base_tilt_deg": math.degrees(max_tilt),
        "qp_failures": qp_held,
        "qp_relaxed": qp_relaxed,
        "steps": steps,
        "control_step_median_us": float(np.median(step_times[:steps]) * 1e6) if steps else None,
        "wall_time_s": 0.0,
        "errors_hash": errors.digest(),
        "cell": spec.cell,
        "trial": spec.trial,
    }
    result["wall_time_s"] = time.perf_counter() - wall0
    if recorder is not None:
        recorder.close(result)
    return result


def _make_recorder(
    spec: TrialSpec, sim: TrueRobot, nom: NominalModel, errors: InertialErrors, n_steps: int
) -> StepRecorder:
    """The MCAP recorder of a trial with its metadata and attachments."""
    from harness.mcap_log import TrialRecorder

    if spec.log_path is None:
        raise ValueError("no log path")
    spec.log_path.parent.mkdir(parents=True, exist_ok=True)
    metadata = {
        "scenario": spec.scenario.to_toml(),
        "controller": spec.controller,
        "cell": str(spec.cell),
        "trial": str(spec.trial),
        "seed": str(spec.seed),
        "mass_error_pct": repr(spec.mass_error_pct),
        "com_error_mm": repr(spec.com_error_mm),
        "errors": errors.to_json(),
        "robot": nom.robot.name,
    }
    attachments = {"true_robot.xml": sim.true.xml.encode(), "errors.json": errors.to_json().encode()}
    return TrialRecorder(
        spec.log_path,
        joint_names=list(nom.actuated_joints),
        n_steps_hint=n_steps,
        metadata=metadata,
        attachments=attachments,
    )
