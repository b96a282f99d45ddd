"""The compiled model terms against Pinocchio's Python calls: the same results, bit for bit."""

import numpy as np
import pinocchio as pin
import pytest

from balance_harness.controllers.model_terms import ModelTerms
from balance_harness.models.nominal import nominal


@pytest.fixture(scope="module")
def nom():
    return nominal("talos")


def _states(nom, n, seed):
    """Random configurations around the reference posture and random velocities."""
    rng = np.random.default_rng(seed)
    m = nom.model
    for _ in range(n):
        q = pin.integrate(m, nom.q_ref, 0.2 * rng.standard_normal(m.nv))
        yield q, rng.standard_normal(m.nv)


def test_the_same_terms_as_pinocchios_python_calls_bit_for_bit(nom):
    m = nom.model
    feet = (nom.sole_frames[0], nom.sole_frames[1])
    hands = [nom.hand_frame, nom.frame_id(nom.robot.hand("left"))]
    mt = ModelTerms(m, feet, hands[0])
    d = m.createData()
    lwa = pin.LOCAL_WORLD_ALIGNED
    for k, (q, v) in enumerate(_states(nom, 40, 0)):
        hand = hands[k % 2]
        mt.set_hand(hand)
        mt.compute(q, v)
        pin.computeAllTerms(m, d, q, v)
        com = pin.centerOfMass(m, d, pin.KinematicLevel.ACCELERATION, False)
        np.testing.assert_array_equal(np.triu(mt.M), np.triu(d.M))  # upper triangle (tick_terms mirrors it)
        np.testing.assert_array_equal(mt.nle, d.nle)
        np.testing.assert_array_equal(mt.Jcom, d.Jcom)
        np.testing.assert_array_equal(mt.com, np.array([com, d.vcom[0], d.acom[0]]))
        for j, f in enumerate(feet):
            np.testing.assert_array_equal(mt.J_feet[j], pin.getFrameJacobian(m, d, f, lwa))
            np.testing.assert_array_equal(mt.a_feet[j], pin.getFrameAcceleration(m, d, f, lwa).vector)
            np.testing.assert_array_equal(mt.H_feet[j], pin.updateFramePlacement(m, d, f).homogeneous)
        np.testing.assert_array_equal(mt.J_hand, pin.getFrameJacobian(m, d, hand, lwa))
        np.testing.assert_array_equal(mt.a_hand, pin.getFrameClassicalAcceleration(m, d, hand, lwa).linear)
        np.testing.assert_array_equal(mt.p_hand, pin.updateFramePlacement(m, d, hand).translation)
    assert np.abs(mt.M).max() > 1.0 and np.abs(mt.a_hand).max() > 0.0  # something was computed


def test_bad_frames_and_states_are_clear_errors(nom):
    m = nom.model
    feet = (nom.sole_frames[0], nom.sole_frames[1])
    with pytest.raises(ValueError, match=f"no frame {m.nframes} in the model"):
        ModelTerms(m, feet, m.nframes)
    mt = ModelTerms(m, feet, nom.hand_frame)
    with pytest.raises(ValueError, match="no frame"):
        mt.set_hand(10**6)
    with pytest.raises(ValueError, match=rf"q must have shape \({m.nq},\)"):
        mt.compute(np.zeros(m.nq - 1), np.zeros(m.nv))
    with pytest.raises(ValueError, match=rf"v \({m.nv},\)"):
        mt.compute(nom.q_ref, np.zeros(m.nv + 1))


def test_the_build_pins_pinocchio_and_boost_at_the_constraints_versions():
    """The extension is built against the build environment's pin and links its Boost by full version."""
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    build = tomllib.loads((root / "pyproject.toml").read_text())["build-system"]["requires"]
    lines = (root / "constraints.txt").read_text().splitlines()
    pins = dict(line.split("==") for line in lines if "==" in line)
    for name in ("pin", "cmeel-boost"):
        assert f"{name}=={pins[name]}" in build, (name, build)
    from balance_harness.controllers import _model_terms

    assert _model_terms.PINOCCHIO_VERSION == pins["pin"]


def test_an_output_array_it_could_not_write_in_place_is_refused(nom):
    from balance_harness.controllers import _model_terms

    m = nom.model
    feet = (nom.sole_frames[0], nom.sole_frames[1])
    mt = ModelTerms(m, feet, nom.hand_frame)
    names = ("M", "nle", "Jcom", "com", "J_feet", "a_feet", "H_feet", "J_hand", "a_hand", "p_hand")
    out = {name: getattr(mt, name) for name in names}
    out["nle"] = np.zeros(m.nv, dtype=np.float32)  # would be converted to a copy
    with pytest.raises(ValueError, match="output 'nle' must be a C-ordered float64 numpy array"):
        _model_terms.ModelTerms(m.saveToString(), feet, nom.hand_frame, out)


def test_the_python_implementation_computes_the_extensions_terms_bit_for_bit(nom):
    """Without the extension the same Pinocchio calls run through the bindings: the same numbers."""
    from balance_harness.controllers import model_terms

    m = nom.model
    feet = (nom.sole_frames[0], nom.sole_frames[1])
    compiled = ModelTerms(m, feet, nom.hand_frame, backend="compiled")
    python = ModelTerms(m, feet, nom.hand_frame, backend="python")
    assert (compiled.backend, python.backend) == ("compiled", "python") and model_terms.BACKEND == "compiled"
    for q, v in _states(nom, 20, 1):
        compiled.compute(q, v)
        python.compute(q, v)
        np.testing.assert_array_equal(np.triu(python.M), np.triu(compiled.M))
        for name in ("nle", "Jcom", "com", "J_feet", "a_feet", "H_feet", "J_hand", "a_hand", "p_hand"):
            np.testing.assert_array_equal(getattr(python, name), getattr(compiled, name), err_msg=name)
    with pytest.raises(ValueError, match="backend 'fortran' is not allowed"):
        ModelTerms(m, feet, nom.hand_frame, backend="fortran")  # type: ignore[arg-type]


def test_the_environment_variable_chooses_and_one_line_says_which(tmp_path):
    """``BALANCE_HARNESS_MODEL_TERMS=python`` runs the bindings, and a controller's first tick says so."""
    import os
    import subprocess
    import sys

    code = (
        "import logging; logging.basicConfig(format='%(message)s')\n"
        "from balance_harness.controllers import model_terms as m\n"
        "from balance_harness.models.nominal import nominal\n"
        "n = nominal('talos'); t = m.ModelTerms(n.model, tuple(n.sole_frames[:2]), n.hand_frame)\n"
        "m.ModelTerms(n.model, tuple(n.sole_frames[:2]), n.hand_frame)\n"
        "print(m.BACKEND, t.backend)\n"
    )
    for value, backend in (("python", "python"), ("auto", "compiled")):
        env = {**os.environ, "BALANCE_HARNESS_MODEL_TERMS": value}
        r = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=tmp_path
        )
        assert r.returncode == 0, r.stderr
        assert r.stdout.split() == [backend, backend]
        if backend == "python":  # a warning, once per process
            assert r.stderr.count("Python bindings") == 1, r.stderr
    env = {**os.environ, "BALANCE_HARNESS_MODEL_TERMS": "fast"}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode != 0 and "BALANCE_HARNESS_MODEL_TERMS='fast' is not allowed" in r.stderr
