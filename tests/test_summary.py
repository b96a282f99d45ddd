"""The statistics of result rows: Wilson intervals and McNemar's exact test, against independent formulas."""

import math

import pytest

from balance_harness.analysis.summary import mcnemar_exact_p, wilson_interval


def hand_wilson(k, n, z=1.96):
    """Wilson's formula written out independently (z = 1.96 as in the textbooks)."""
    p = k / n
    centre = p + z * z / (2 * n)
    spread = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (centre - spread) / (1 + z * z / n), (centre + spread) / (1 + z * z / n)


@pytest.mark.parametrize(
    "k,n,published",
    [
        (0, 10, (0.0, 0.2775)),  # Newcombe (1998), Stat. Med. 17:857, Table I
        (5, 10, (0.2366, 0.7634)),
        (10, 10, (0.7225, 1.0)),
        (31, 100, (0.2278, 0.4063)),
        (1, 100, (0.0018, 0.0545)),
    ],
)
def test_wilson_interval_known_values(k, n, published):
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(published[0], abs=6e-5) and hi == pytest.approx(published[1], abs=6e-5)
    hlo, hhi = hand_wilson(k, n)
    assert lo == pytest.approx(max(0.0, hlo), abs=1e-4) and hi == pytest.approx(min(1.0, hhi), abs=1e-4)
    scipy_stats = pytest.importorskip("scipy.stats")
    ci = scipy_stats.binomtest(k, n).proportion_ci(method="wilson")
    assert (lo, hi) == pytest.approx((ci.low, ci.high), abs=1e-12)


def test_wilson_edge_cases():
    assert all(math.isnan(x) for x in wilson_interval(0, 0))
    assert wilson_interval(0, 5)[0] == 0.0 and wilson_interval(5, 5)[1] == 1.0
    with pytest.raises(ValueError, match="need 0 <= k <= n"):
        wilson_interval(6, 5)


@pytest.mark.parametrize("b,c", [(0, 0), (0, 1), (7, 0), (3, 9), (12, 12), (30, 5), (0, 60)])
def test_mcnemar_exact_against_binomial_test(b, c):
    p = mcnemar_exact_p(b, c)
    if b + c == 0:
        assert p == 1.0
        return
    scipy_stats = pytest.importorskip("scipy.stats")
    assert p == pytest.approx(scipy_stats.binomtest(b, b + c, 0.5).pvalue, rel=1e-12)


@pytest.mark.parametrize("n", [1, 2, 3, 7, 20, 101])
def test_percentile_is_numpys_linear_one(n):
    import random

    np = pytest.importorskip("numpy")
    from balance_harness.analysis.summary import Distribution, percentile

    rng = random.Random(n)
    xs = [rng.uniform(-100.0, 100.0) for _ in range(n)]
    for q in (0.0, 5.0, 50.0, 95.0, 100.0):
        assert percentile(xs, q) == pytest.approx(float(np.percentile(xs, q)), rel=1e-12, abs=1e-12)
    d = Distribution.of(xs)
    assert (d.n, d.min) == (n, min(xs))
    assert d.median == pytest.approx(float(np.median(xs)), abs=1e-12)
    assert d.p5 == pytest.approx(float(np.percentile(xs, 5)), abs=1e-12)


def test_no_value_has_no_distribution():
    from balance_harness.analysis.summary import Distribution, percentile

    assert Distribution.of([]) == Distribution(0, None, None, None)
    with pytest.raises(ValueError, match="percentile of no value"):
        percentile([], 50.0)
