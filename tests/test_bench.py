"""The bench command runs and writes every key (it never asserts a speed)."""

import json
import math

from harness.cli import main

KEYS = (
    "classic_step_us",
    "robust_step_us",
    "robust_bound_us",
    "qp_solve_us",
    "mj_substep_us",
    "reference_us",
)


def test_bench_writes_every_key(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--ticks", "50", "--trial-duration", "0.2", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    for k in KEYS:
        for stat in ("median", "p90"):
            x = r[k][stat]
            assert isinstance(x, float) and math.isfinite(x) and x > 0.0, (k, stat, x)
        assert r[k]["n"] >= 50
    for k in ("trial_realtime_factor", "trial_realtime_factor_logged"):
        assert isinstance(r[k], float) and math.isfinite(r[k]) and r[k] > 0.0, (k, r[k])
    m = r["machine"]
    assert m["cpu_count"] >= 1 and m["platform"] and m["packages"]["numpy"]
    assert "robust_step_us" in capsys.readouterr().out


def test_bench_rejects_bad_ticks(capsys):
    assert main(["bench", "--ticks", "0"]) == 2
    assert "--ticks 0" in capsys.readouterr().err
