import numpy as np
import pinocchio as pin

from balance_harness.models.inertial import InertialErrors
from balance_harness.models.nominal import build_nominal, com_shift
from tests.conftest import random_states


def test_com_shift_equals_the_perturbed_model_com(nom):
    """The analytic CoM shift equals the CoM of an independently built perturbed Pinocchio model."""
    data = nom.model.createData()
    states = [(nom.q_ref, None)] + random_states(nom, 3, seed=11)
    for seed, (mass_pct, com_mm) in enumerate([(10.0, 10.0), (20.0, 40.0), (0.0, 20.0), (20.0, 0.0)]):
        errors = InertialErrors.sample(nom.links, mass_pct, com_mm, seed)
        true = build_nominal(nom.robot, errors)
        true_data = true.model.createData()
        for q, _ in states:
            want = pin.centerOfMass(true.model, true_data, q) - pin.centerOfMass(nom.model, data, q)
            np.testing.assert_allclose(com_shift(nom, errors, q), want, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(com_shift(nom, InertialErrors.zero()), np.zeros(3), rtol=0.0, atol=1e-15)
