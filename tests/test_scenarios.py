"""The measured figures in the shipped scenarios' comments, re-measured at zero model error.

Each scenario's "Calibration" comment (and its cp_margin note) states figures the harness measures; this
module runs the zero-error trials behind them and checks each figure to the precision the comment states
it (a figure "43 mm" holds for 42.5 ≤ x < 43.5, "0.43 s" for 0.425 ≤ t < 0.435), so that a numerics
change that moves one fails here instead of leaving the comment wrong. Change a comment and its check
together. The paper's figures quoted beside them (``PAPER_*``) are the paper's, not measured.

Every trial is run in-process; each scenario is loaded once and its variants (a push's force, a margin, a
gain) are ``dataclasses.replace`` copies of it.
"""

from __future__ import annotations

from dataclasses import replace
from functools import cache
from typing import Any

import pinocchio as pin
import pytest

from balance_harness.models.nominal import nominal
from balance_harness.trial.loop import run_trial
from balance_harness.trial.scenario import Scenario, load
from balance_harness.trial.spec import TrialSpec

pytestmark = pytest.mark.slow

#: the paper's figures the comments quote beside the measured ones (Giftsun, Del Prete & Lamiraux 2017)
PAPER_REACH_FAR_CLASSIC_ERROR_MM = 49.0  # Test 1, classic: the hand stops 49 mm short
PAPER_REACH_FAST_ERROR_MM = 2.0  # Test 2: final error 2 mm


def stated(value: float | None, figure: float, unit: float) -> bool:
    """``value`` is ``figure`` as stated to ``unit``: ``figure − unit/2 ≤ value < figure + unit/2``."""
    return value is not None and figure - unit / 2 <= value < figure + unit / 2


@cache
def scenario(name: str) -> Scenario:
    return load(name)


def trial(name: str, controller: str = "classic", **variant: float) -> dict[str, Any]:
    """The zero-error row of a shipped scenario, or of a variant of it; each distinct trial runs once.

    ``variant``: ``force`` (the first push's [N]), ``kp_reach`` [1/s²], ``cp_margin`` [m] and
    ``kp_posture`` [1/s²] (the controller's).
    """
    return _row(name, controller, tuple(sorted(variant.items())))


@cache
def _row(name: str, controller: str, variant: tuple[tuple[str, float], ...]) -> dict[str, Any]:
    sc = scenario(name)
    v = dict(variant)
    if "force" in v:
        push = replace(sc.disturbance[0], force=v.pop("force"))
        sc = replace(sc, disturbance=[push, *sc.disturbance[1:]])
    if "kp_reach" in v:
        sc = replace(sc, task=replace(sc.task, kp_reach=v.pop("kp_reach")))
    params = {k: v.pop(k) for k in ("cp_margin", "kp_posture") if k in v}
    if params:
        tables = dict(sc.controller_params)
        tables[controller] = {**tables[controller], **params}
        sc = replace(sc, controller_params=tables)
    assert not v, f"unknown variant keys {sorted(v)}"
    return run_trial(TrialSpec(sc, controller, 0.0, 0.0))


def stands(row: dict[str, Any]) -> bool:
    return row["fell"] is False and row["fall_time_s"] is None


# --- push_recovery ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name,force,error_mm,margin_mm",
    [
        ("push_recovery", 150.0, 1.0, 47),  # "150 N ... 47 mm inside ... ends 1.0 mm from where it was"
        ("g1_push", 40.0, 0.7, 61),  # "40 N ... 61 mm inside ... ends 0.7 mm from where it was"
    ],
)
def test_default_push_recovered_with_room_to_spare(
    name: str, force: float, error_mm: float, margin_mm: int
) -> None:
    row = trial(name)  # the scenario's default push
    assert scenario(name).disturbance[0].force == force
    assert stands(row), row
    assert stated(row["task_error_mm"], error_mm, 0.1), row["task_error_mm"]
    assert stated(row["min_cp_margin_real_mm"], margin_mm, 1), row["min_cp_margin_real_mm"]


def test_push_recovery_threshold_between_245_and_250_n() -> None:
    recovered = trial("push_recovery", force=245.0)
    assert stands(recovered), recovered
    assert stated(recovered["task_error_mm"], 31, 1), recovered["task_error_mm"]  # "its hand 31 mm"
    fell = trial("push_recovery", force=250.0)
    assert fell["fell"] is True, fell
    assert stated(fell["fall_time_s"], 2.6, 0.1), fell["fall_time_s"]  # "falls at 2.6 s"


def test_push_recovery_400_n_falls_earlier() -> None:
    row = trial("push_recovery", force=400.0)
    assert row["fell"] is True, row
    assert stated(row["fall_time_s"], 2.1, 0.1), row["fall_time_s"]  # "400 N at 2.1 s"


def test_g1_push_threshold_between_90_and_92_5_n() -> None:
    recovered = trial("g1_push", force=90.0)
    assert stands(recovered), recovered
    assert stated(recovered["min_cp_margin_real_mm"], 4.8, 0.1), recovered["min_cp_margin_real_mm"]
    assert stated(recovered["task_error_mm"], 1.0, 0.1), recovered["task_error_mm"]  # "ends 1.0 mm"
    fell = trial("g1_push", force=92.5)
    assert fell["fell"] is True, fell
    assert stated(fell["fall_time_s"], 3.2, 0.1), fell["fall_time_s"]  # "falls at 3.2 s"
    assert fell["fall_time_s"] > 3.0  # "not yet ... at 3 s": the reason the trial lasts 6 s
    harder = trial("g1_push", force=150.0)
    assert harder["fell"] is True, harder
    assert stated(harder["fall_time_s"], 1.9, 0.1), harder["fall_time_s"]  # "150 N falls at 1.9 s"


# --- reach_far (Test 1) ----------------------------------------------------------------------------------


def test_reach_far_calibration() -> None:
    row = trial("reach_far")
    assert scenario("reach_far").params_of("classic")["cp_margin"] == 0.005
    assert stands(row), row
    assert row["task_time_s"] is None, row  # the hand never gets within settle_tol of the target
    assert stated(row["task_error_mm"], 43, 1), row["task_error_mm"]  # "stops 43 mm short" (paper: 49 mm)
    # "reaches the shrunk front edge and rides it": its smallest margin in the true polygon is 4.9 mm
    assert stated(row["min_cp_margin_est_mm"], 4.9, 0.1), row["min_cp_margin_est_mm"]


def test_reach_far_no_controller_falls_at_zero_error() -> None:
    for controller in scenario("reach_far").controllers:
        row = trial("reach_far", controller)
        assert stands(row), (controller, row)
        assert row["task_time_s"] is None, (controller, row)


def test_reach_far_cp_margins() -> None:
    exact = trial("reach_far", cp_margin=0.0)
    assert exact["fell"] is True, exact
    assert stated(exact["fall_time_s"], 3.3, 0.1), exact["fall_time_s"]  # "falls at 3.3 s"
    wide = trial("reach_far", cp_margin=0.01)
    assert stands(wide), wide
    assert stated(wide["min_cp_margin_est_mm"], 9.9, 0.1), wide["min_cp_margin_est_mm"]  # "9.9 mm"


# --- reach_fast (Test 2) ---------------------------------------------------------------------------------


def test_reach_fast_calibration() -> None:
    row = trial("reach_fast")
    assert stands(row), row
    assert stated(row["task_time_s"], 0.43, 0.01), row["task_time_s"]  # "reaches the target in 0.43 s"
    assert stated(row["task_error_mm"], 1.4, 0.1), row["task_error_mm"]  # "final error 1.4 mm" (paper: 2)
    assert stated(row["min_cp_margin_est_mm"], 7.4, 0.1), row["min_cp_margin_est_mm"]  # "within 7.4 mm"
    # outside the 5 mm band of the capture-point rows (the cp_margin note)
    assert row["min_cp_margin_est_mm"] > 1000.0 * scenario("reach_fast").params_of("classic")["cp_margin"]


# --- romeo_reach -----------------------------------------------------------------------------------------


def test_romeo_mass_and_arm() -> None:
    model = nominal("romeo").model
    assert stated(pin.computeTotalMass(model), 40.5, 0.1)  # "40.5 kg"
    shoulder = model.getJointId("RShoulderPitch")
    arm = 0.0
    for j in range(1, model.njoints):  # the right arm: the shoulder's joint and every joint below it
        i = j
        while i > 0 and i != shoulder:
            i = model.parents[i]
        arm += model.inertias[j].mass if i == shoulder else 0.0
    assert stated(arm, 2.4, 0.1), arm  # "the right arm's links weigh 2.4 kg"


def test_romeo_reach_calibration() -> None:
    for controller in scenario("romeo_reach").controllers:
        row = trial("romeo_reach", controller)
        assert stands(row), (controller, row)
        assert stated(row["task_time_s"], 0.39, 0.01), (controller, row["task_time_s"])  # "at 0.39 s"
        assert stated(row["task_error_mm"], 0.2, 0.1), (controller, row["task_error_mm"])  # "0.2 mm"


def test_romeo_posture_gain_holds_the_light_arm_back() -> None:
    talos_gain = trial("romeo_reach", kp_reach=10.0, kp_posture=100.0)
    assert stands(talos_gain), talos_gain
    assert stated(talos_gain["task_error_mm"], 16, 1), talos_gain["task_error_mm"]  # "16 mm short"
    assert talos_gain["task_time_s"] is None, talos_gain
    shipped = trial("romeo_reach", kp_reach=10.0)
    assert scenario("romeo_reach").params_of("classic")["kp_posture"] == 10.0
    assert stands(shipped), shipped
    assert shipped["task_time_s"] is not None, shipped  # "it reaches it"
    assert stated(shipped["task_error_mm"], 1.9, 0.1), shipped["task_error_mm"]  # "(1.9 mm)"


# --- g1_reach --------------------------------------------------------------------------------------------


def test_g1_mass() -> None:
    assert stated(pin.computeTotalMass(nominal("g1").model), 33.3, 0.1)  # "33.3 kg"


def test_g1_reach_calibration() -> None:
    assert scenario("g1_reach").params_of("classic")["max_joint_acc"] == 50.0
    assert scenario("g1_reach").params_of("classic")["kp_posture"] == 400.0
    for controller in scenario("g1_reach").controllers:
        row = trial("g1_reach", controller)
        assert stands(row), (controller, row)
        assert stated(row["task_time_s"], 0.48, 0.01), (controller, row["task_time_s"])  # "at 0.48 s"
        assert stated(row["task_error_mm"], 6.7, 0.1), (controller, row["task_error_mm"])  # "6.7 mm"
        margin = row["min_cp_margin_real_mm"]
        assert stated(margin, 12.5, 0.1) or margin > 12.5, (controller, margin)  # "12.5 mm inside at least"
