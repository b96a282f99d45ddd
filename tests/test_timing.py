import numpy as np

from balance_harness.measure.timing import duration_stats


def test_duration_stats_in_microseconds():
    rng = np.random.default_rng(0)
    s = rng.uniform(1e-4, 2e-4, size=1001)  # [s]
    st = duration_stats(s)
    assert st["n"] == 1001
    assert st["median"] == np.median(s) * 1e6
    assert 100.0 <= st["median"] <= st["p90"] <= 200.0
    assert abs(np.mean(s * 1e6 <= st["p90"]) - 0.9) < 1e-3
