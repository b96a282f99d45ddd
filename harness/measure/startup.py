"""What a fresh process pays once before its first tick (the bench's ``one_time``).

Every ``run``, ``replay`` and batch worker pays these once: the interpreter's start-up, the imports, numba's
first cached kernel, a trial's set-up and the controller's first build and step. :func:`one_time_costs`
runs each probe in its own process, the kinds alternating, and reports their medians.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

import numpy as np

#: the controllers of the loop-cost trials and of the one-time probes
LOOP_CONTROLLERS = ("classic", "robust", "robust_plus")
#: runs of each one-time probe (fresh processes; their medians are reported)
ONE_TIME_REPEATS = 3
#: the whole command timed by :func:`one_time_costs` (``balance-harness`` and these arguments)
RUN_COMMAND = ("run", "reach_far", "--set", "duration=0.05")

# One fresh process's one-time costs (:func:`one_time_costs`): argv = scenario, controller, --set overrides.
# numba's first cached kernel is called alone first (its target's set-up), then a trial's set-up follows.
_ONE_TIME_PROBE = r"""
import json, sys, time
pc = time.perf_counter
t0 = pc()
import balance_harness.trial.loop as loop
t1 = pc()
import numpy as np
from balance_harness.models.inertial import InertialErrors
from balance_harness.models.mjcf import SimOptions, build_true_model
from balance_harness.models.nominal import nominal
from balance_harness.trial import scenario as sc_mod
path, name, *sets = sys.argv[1:]
scipy_before = "scipy.linalg" in sys.modules
t2 = pc()
loop.cp_violation(np.zeros((0, 2)), np.zeros(0), np.zeros(2))
t3 = pc()
scipy_by_numba = not scipy_before and "scipy.linalg" in sys.modules
sc = sc_mod.load(path, [*sets, "controllers=" + json.dumps([name])])
t4 = pc()
nom = nominal(sc.robot, sc.rotor_inertia)
t5 = pc()
errors = InertialErrors.sample(nom.links, 0.0, 0.0, 0)
true = build_true_model(nom.robot, errors, SimOptions(timestep=sc.sim.timestep, friction=sc.sim.friction))
sim = loop.TrueRobot(true, nom, nom.robot.hand(sc.task.hand))
sim.set_state(nom.q_ref, np.zeros(nom.nv))
state = sim.read_state()
sim.update_true_quantities()
t6 = pc()
task = loop.reach_task(sc, nom, state.q)
ctrl = loop.make_controller(name, nom, sc, 0.0, 0.0, task)
ctrl.reset(state, task)
t7 = pc()
ctrl.compute(0.0, state)
t8 = pc()
ctrl.compute(sc.control_period, state)
t9 = pc()
print(json.dumps({
    "import_loop_s": t1 - t0, "first_kernel_s": t3 - t2, "first_kernel_imported_scipy": scipy_by_numba,
    "scenario_s": t4 - t3, "nominal_s": t5 - t4, "true_robot_s": t6 - t5, "controller_build_s": t7 - t6,
    "first_compute_s": t8 - t7, "second_compute_s": t9 - t8, "modules": len(sys.modules),
}))
"""


def _python(code: list[str]) -> tuple[float, str]:
    """Wall time [s] and standard output of ``python CODE…`` in a fresh process (this interpreter).

    Raises:
        RuntimeError: the process failed (its standard error's end in the message).
    """
    import subprocess

    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, *code], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"python {' '.join(code)[:80]}… failed: {done.stderr[-2000:]}")
    return wall, done.stdout


def one_time_costs(
    scenario_path: str,
    controllers: tuple[str, ...] = LOOP_CONTROLLERS,
    repeats: int = ONE_TIME_REPEATS,
    overrides: list[str] | None = None,
) -> dict[str, Any]:
    """What a fresh process pays once before its first tick, each measured in fresh processes.

    Every ``run``, ``replay`` and batch worker pays these once: the interpreter's start-up, importing the
    trial loop, numba's first cached kernel (its typing and lowering set-up, in which numba probes for a
    BLAS by importing ``scipy.linalg`` when scipy is installed), a trial's set-up, the controller's build
    and its first ``compute`` (its kernels' first loads), and a whole ``run`` command
    (:data:`RUN_COMMAND`). Each is measured ``repeats`` times, the kinds alternating; the medians are
    reported with every run.

    Args:
        scenario_path: the scenario of the probes (the run command runs :data:`RUN_COMMAND`'s).
        controllers: the controllers probed, each in its own processes.
        repeats: runs of each probe, ``≥ 1``.
        overrides: ``--set`` overrides of the scenario (the run command's too).

    Returns:
        ``python_startup_s`` (``python -c pass``), ``scipy_linalg_import_s`` (``import scipy.linalg``
        after numpy; None without scipy), ``run_command`` (``argv`` and each run's wall time ``s``
        [s]), ``run_command_s`` (their median), and per controller ``probe`` (each run's phases [s]:
        ``import_loop_s``, ``first_kernel_s``, ``scenario_s``, ``nominal_s``, ``true_robot_s``,
        ``controller_build_s``, ``first_compute_s``, ``second_compute_s``) and the medians
        ``import_loop_s``, ``first_kernel_s`` (over every probe) and ``first_controller_s`` (per controller:
        its build and first compute).

    Raises:
        ValueError: ``repeats < 1``.
        RuntimeError: a probe failed.
    """
    if repeats < 1:
        raise ValueError(f"repeats = {repeats}: must be ≥ 1")
    sets = list(overrides or [])
    argv = [*RUN_COMMAND, *(x for o in sets for x in ("--set", o))]
    probes: dict[str, list[dict[str, Any]]] = {c: [] for c in controllers}
    startup: list[float] = []
    scipy_s: list[float] = []
    run_s: list[float] = []
    scipy_probe = (
        "import importlib.util, time\nimport numpy\nt = time.perf_counter()\n"
        "if importlib.util.find_spec('scipy') is None:\n    print('none')\nelse:\n"
        "    import scipy.linalg\n    print(time.perf_counter() - t)"
    )
    for _ in range(repeats):
        startup.append(_python(["-c", "pass"])[0])
        line = _python(["-c", scipy_probe])[1].split()[-1]
        if line != "none":
            scipy_s.append(float(line))
        for c in controllers:
            out = _python(["-c", _ONE_TIME_PROBE, scenario_path, c, *sets])[1]
            probes[c].append(json.loads(out.splitlines()[-1]))
        run_s.append(_python(["-m", "balance_harness", *argv])[0])
    every = [p for runs in probes.values() for p in runs]
    return {
        "repeats": repeats,
        "scenario": str(scenario_path),
        "python_startup_s": float(np.median(startup)),
        "scipy_linalg_import_s": float(np.median(scipy_s)) if scipy_s else None,
        "run_command": {"argv": ["balance-harness", *argv], "s": run_s},
        "run_command_s": float(np.median(run_s)),
        "probe": probes,
        "import_loop_s": float(np.median([p["import_loop_s"] for p in every])),
        "first_kernel_s": float(np.median([p["first_kernel_s"] for p in every])),
        "first_controller_s": {
            c: float(np.median([p["controller_build_s"] + p["first_compute_s"] for p in runs]))
            for c, runs in probes.items()
        },
    }
