"""robust_chance (paper §5.1): its offsets grow as ε falls, stay at or below the exact robust bound, and are
calibrated: on robots sampled from the distribution it is told (independent uniform link errors within the
bounds, InertialErrors.sample), the share whose CoM error along a row's normal is beyond the row's offset is
at most ε, within the sampling error. The CoM errors are the exact mass-weighted ratio of the sampled links
(the affine maps, checked against Pinocchio's centerOfMass of perturbed models), not the linearization."""

import math

import numpy as np
import pinocchio as pin
import pytest

from balance_harness.controllers.base import RobotState
from balance_harness.controllers.params import ParamsError
from balance_harness.controllers.registry import parse_params, resolve
from balance_harness.controllers.robust_bound import (
    RobustBound,
    RobustBoundError,
    box_polytopes,
    com_affine,
    link_placements,
)
from balance_harness.controllers.robust_chance import (
    ChanceBound,
    RobustChanceConfig,
    RobustChanceTSIDController,
    quantile_factor,
)
from balance_harness.models.inertial import InertialErrors
from balance_harness.models.nominal import build_nominal
from balance_harness.trial.loop import make_controller, reach_task, run_trial
from balance_harness.trial.scenario import load
from balance_harness.trial.spec import TrialSpec
from tests.conftest import random_states

CELLS = ((20.0, 40.0), (10.0, 10.0), (20.0, 10.0), (10.0, 40.0))
N_ROBOTS = 2000
#: 16 unit normals, every 22.5°
DIRS = np.array([[math.cos(t), math.sin(t)] for t in np.arange(16) * (2.0 * math.pi / 16)])


@pytest.fixture(scope="module")
def states(nom):
    """The reference posture and 3 random configurations (base anywhere, joints within their limits)."""
    return [nom.q_ref.copy()] + [pin.normalize(nom.model, q) for q, _ in random_states(nom, 3, seed=37)]


def maps(nom, q):
    """``(a, G, c(φ̂) xy)`` at ``q``: the CoM's per-link affine maps and the nominal CoM."""
    data = nom.model.createData()
    pin.framesForwardKinematics(nom.model, data, q)
    n = len(nom.links)
    pos, rot = np.empty((n, 3)), np.empty((n, 3, 3))
    link_placements(nom, data, pos, rot)
    a, g = np.empty((n, 2)), np.empty((n, 2, 3))
    com_affine(pos, rot, a, g)
    return a, g, pin.centerOfMass(nom.model, data, q)[:2].copy()


def chance(nom, polys, eps, a, g, y, B):
    """robust_chance's offsets: ``min(sqrt(2 ln(1/ε)) σ_j, exact_j)``, and the exact bound."""
    exact = RobustBound(nom, polys, "exact").offsets(a, g, y, B)
    return np.minimum(quantile_factor(eps) * ChanceBound(nom, polys).sigmas(a, g, y, B), exact), exact


def sampled_robots(nom, mass_pct, com_mm, n, seed):
    """``n`` robots of the told distribution: masses (n, N) [kg] and CoMs, link frame (n, N, 3) [m]."""
    rng = np.random.default_rng(seed)
    m_nom = np.array([li.mass for li in nom.link_inertials])
    c_nom = np.array([li.com for li in nom.link_inertials])
    mass, com, errs = np.empty((n, len(m_nom))), np.empty((n, len(m_nom), 3)), []
    for k in range(n):
        e = InertialErrors.sample(nom.links, mass_pct, com_mm, rng)
        errs.append(e)
        mass[k] = m_nom * [e.links[name].mass_scale for name in nom.links]
        com[k] = c_nom + np.array([e.links[name].com_offset for name in nom.links])
    return mass, com, errs


def com_of(nom, a, g, y_nom, mass, com):
    """The exact CoM (xy) of each sampled robot, ``(S + Σ_i m_i (a_i + G_i c_i)) / (M + Σ_i m_i)`` [m]."""
    m_nom = np.array([li.mass for li in nom.link_inertials])
    h_nom = m_nom[:, None] * np.array([li.com for li in nom.link_inertials])
    s_cert = nom.total_mass * y_nom - (m_nom @ a + np.einsum("nab,nb->a", g, h_nom))
    m_cert = nom.total_mass - m_nom.sum()
    pts = a[None] + np.einsum("nab,knb->kna", g, com)  # (n, N, 2)
    return (s_cert + np.einsum("kn,kna->ka", mass, pts)) / (m_cert + mass.sum(axis=1))[:, None]


def test_offsets_grow_as_epsilon_falls_and_stay_at_or_below_the_exact_bound(nom, states):
    eps = [0.5, 0.2, 0.05, 0.01, 1e-3, 1e-4, 1e-6, 1e-9, 1e-12]
    for mass, com in CELLS:
        polys = box_polytopes(nom, mass, com)
        for q in states:
            a, g, y = maps(nom, q)
            rows = np.array([chance(nom, polys, e, a, g, y, DIRS)[0] for e in eps])  # (len(eps), 16)
            exact = RobustBound(nom, polys, "exact").offsets(a, g, y, DIRS)
            assert np.all(np.diff(rows, axis=0) >= 0.0), (mass, com)
            assert np.all(rows <= exact) and np.all(rows > 0.0), (mass, com)
            # the quantile bound, not the cap, sets the offsets of the calibrated ε
            assert np.all(rows[eps.index(0.01)] < exact), (mass, com)


def test_no_uncertainty_no_offset_and_a_general_polytope_is_refused(nom, states):
    a, g, y = maps(nom, states[0])
    assert np.all(ChanceBound(nom, box_polytopes(nom, 0.0, 0.0)).sigmas(a, g, y, DIRS) == 0.0)
    # the CoM widths alone (no mass error): σ_j² = Σ_i m̂_i² δ² ‖G_iᵀ B_jᵀ‖² / (3 m̂_tot²), by hand
    sig = ChanceBound(nom, box_polytopes(nom, 0.0, 30.0)).sigmas(a, g, y, DIRS)
    m = np.array([li.mass for li in nom.link_inertials])
    want = [math.sqrt((m**2 * 0.03**2 * (np.einsum("nab,a->nb", g, d) ** 2).sum(1)).sum() / 3) for d in DIRS]
    np.testing.assert_allclose(sig, np.array(want) / nom.total_mass, rtol=1e-12)
    polys = box_polytopes(nom, 10.0, 10.0)
    general = [type(p)(p.name, p.vertices) for p in polys]  # the same vertices, without the box
    with pytest.raises(RobustBoundError, match="general polytope"):
        ChanceBound(nom, general)
    with pytest.raises(RobustBoundError, match="one polytope per moving link"):
        ChanceBound(nom, polys[1:])
    with pytest.raises(RobustBoundError, match="epsilon"):
        quantile_factor(0.0)


def test_the_affine_ratio_is_the_perturbed_models_com(nom, states):
    """The calibration's CoM errors (:func:`com_of`) are Pinocchio's CoM of the perturbed robots."""
    mass, com, errs = sampled_robots(nom, 20.0, 40.0, 3, seed=1)
    for q in states[:2]:
        a, g, y = maps(nom, q)
        ys = com_of(nom, a, g, y, mass, com)
        for k, e in enumerate(errs):
            true = build_nominal(nom.robot, e)
            c = pin.centerOfMass(true.model, true.model.createData(), q)
            np.testing.assert_allclose(ys[k], c[:2], atol=1e-9)


@pytest.mark.parametrize("cell", CELLS)
def test_share_beyond_the_offset_is_at_most_epsilon(nom, states, cell):
    mass_pct, com_mm = cell
    polys = box_polytopes(nom, mass_pct, com_mm)
    mass, com, _ = sampled_robots(nom, mass_pct, com_mm, N_ROBOTS, seed=2017)
    for eps in (0.05, 0.01):
        limit = eps + 3.0 * math.sqrt(eps * (1.0 - eps) / N_ROBOTS)
        for q in states:
            a, g, y = maps(nom, q)
            off, _ = chance(nom, polys, eps, a, g, y, DIRS)
            err = (com_of(nom, a, g, y, mass, com) - y) @ DIRS.T  # (robots, rows) [m]
            share = (err > off).mean(axis=0)
            assert np.all(share <= limit), (cell, eps, share.max(), limit)


def test_the_controller_lowers_its_rows_by_the_chance_offsets(nom):
    """The 500 Hz path's offsets at a state are min(sqrt(2 ln(1/ε)) σ_j, exact_j) of the tick's rows."""
    sc = load("scenarios/reach_far.toml")
    task = reach_task(sc, nom, nom.q_ref)
    ctrl = make_controller("robust_chance", nom, sc, 20.0, 40.0, task)
    assert isinstance(ctrl, RobustChanceTSIDController) and ctrl.epsilon == 1e-3
    q, v = nom.q_ref.copy(), np.zeros(nom.nv)
    ctrl.reset(RobotState(q, v), task)
    t = ctrl._terms(q, v)
    ns = t.ns
    a, g, _ = maps(nom, q)
    want, exact = chance(nom, box_polytopes(nom, 20.0, 40.0), 1e-3, a, g, t.com[:2], t.B[:ns])
    np.testing.assert_allclose(t.offsets[:ns], want, rtol=1e-12, atol=1e-15)
    assert np.all(t.offsets[ns:] == 0.0) and np.all(want < exact)


def test_registered_with_its_epsilon():
    res = resolve("robust_chance")
    assert res.source == "built-in" and res.plugin.params is RobustChanceConfig
    assert parse_params(res, {}, "controllers.robust_chance.").epsilon == 1e-3
    assert parse_params(res, {"epsilon": 0.01}, "controllers.robust_chance.").epsilon == 0.01
    for bad in (0.0, 0.7):
        with pytest.raises(ParamsError, match="epsilon"):
            parse_params(res, {"epsilon": bad}, "controllers.robust_chance.")


def test_zero_error_trial_stands():
    sc = load("scenarios/reach_far.toml", ["duration=1.0"])
    r = run_trial(TrialSpec(sc, "robust_chance", 20.0, 40.0, errors=InertialErrors.zero()))
    assert not r["fell"] and r["tip_time_s"] is None
    assert r["qp_failures"] == 0
    assert r["steps"] == round(sc.duration / sc.control_period)
