"""Shared fixtures: the nominal model and the zero-error true model are built once per session."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from balance_harness.models.mjcf import TrueModel, build_true_model
from balance_harness.models.nominal import NominalModel, nominal


@pytest.fixture(scope="session")
def nom() -> NominalModel:
    return nominal("talos")


@pytest.fixture(scope="session")
def true_zero(nom: NominalModel) -> TrueModel:
    return build_true_model(nom.robot)


def random_states(nom: NominalModel, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` random (q, v): base anywhere in a 1 m box, joints inside their limits, v ~ N(0, 1)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q = np.empty(nom.nq)
        q[0:3] = rng.uniform(-1.0, 1.0, 3)
        quat = rng.normal(size=4)
        q[3:7] = quat / np.linalg.norm(quat)
        q[nom.idx_q] = rng.uniform(nom.limits.lower, nom.limits.upper)
        v = rng.normal(size=nom.nv)
        out.append((q, v))
    return out


def pin_normalized(nom: NominalModel, q: np.ndarray) -> np.ndarray:
    return pin.normalize(nom.model, q)
