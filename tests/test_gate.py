"""The refactor gate: the same states dumped twice pass; a perturbed QP or status fails; bad input named."""

import numpy as np
import pytest

from balance_harness.cli.main import main
from balance_harness.controllers.tsid import TSIDConfig


@pytest.fixture(scope="module")
def dumps(tmp_path_factory):
    d = tmp_path_factory.mktemp("gate")
    states, a, b = d / "states.npz", d / "a.npz", d / "b.npz"
    assert main(["gate", "record", str(states), "--cells", "3", "--ticks", "40"]) == 0
    for out in (a, b):
        assert main(["gate", "dump", str(states), str(out), "--controllers", "classic,robust"]) == 0
    return d, states, a, b


def test_the_same_code_passes_the_gate(dumps, capsys):
    _, states, a, b = dumps
    rec = np.load(states)
    assert rec["0/q"].shape[0] == 40 and np.isfinite(rec["0/v"]).all()
    assert main(["gate", "compare", str(a), str(b)]) == 0
    out = capsys.readouterr().out
    assert "gate (QP data and true quantities ≤ 1e-12, the same statuses): passed" in out
    A = np.load(a)
    n = 48 + 3 * TSIDConfig().solver.diagonal_hessian  # v̇ and the wrenches (and the reach error)
    assert A["0/robust/qp_H"].shape == (40, n, n) and A["0/classic/tau"].shape == (40, 30)


def _perturbed(src, dst, key, fn):
    data = dict(np.load(src))
    data[key] = fn(data[key])
    np.savez(dst, **data)


def test_a_perturbed_qp_or_status_fails_the_gate(dumps, capsys):
    d, _, a, _ = dumps
    bad = d / "bad.npz"
    _perturbed(a, bad, "0/robust/qp_g", lambda g: g * (1.0 + 1e-9))
    assert main(["gate", "compare", str(a), str(bad)]) == 1
    assert "FAILED" in capsys.readouterr().out
    assert main(["gate", "compare", str(a), str(bad), "--rtol", "1e-8"]) == 0
    _perturbed(a, bad, "0/classic/status", lambda s: np.where(np.arange(len(s)) == 5, 1.0, s))
    assert main(["gate", "compare", str(a), str(bad)]) == 1
    assert "steps whose QP status differs: 1" in capsys.readouterr().out
    # a torque moved in a solved step is reported, not gated
    _perturbed(a, bad, "0/classic/tau", lambda t: t + 1e-6)
    assert main(["gate", "compare", str(a), str(bad)]) == 0
    assert "torques of solved steps: " in capsys.readouterr().out


def test_bad_input_is_named(dumps, capsys):
    d, states, a, _ = dumps
    assert main(["gate", "record", str(d / "x.npz"), "--cells", "99"]) == 2
    assert "--cells 99" in capsys.readouterr().err
    assert main(["gate", "record", str(d / "x.npz"), "--controller", "nope"]) == 2
    assert "--controller 'nope'" in capsys.readouterr().err
    other = d / "other.npz"
    assert main(["gate", "dump", str(states), str(other), "--controllers", "classic"]) == 0
    assert main(["gate", "compare", str(a), str(other)]) == 2
    assert "different quantities" in capsys.readouterr().err
    for argv, msg in (
        (["record", str(d / "x.npz"), "--cells", ""], "--cells '': no cell given"),
        (["record", str(a / "x.npz")], f"OUT '{a / 'x.npz'}': '{a}' is a file, not a directory"),
        (["dump", str(states), str(d), "--controllers", "classic"], f"OUT '{d}' is a directory"),
        (["dump", str(states), str(d / "y.npz"), "--controllers", ","], "--controllers ',': no controller"),
    ):
        assert main(["gate", *argv]) == 2, argv
        assert msg in capsys.readouterr().err, argv
