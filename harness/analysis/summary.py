"""Per-cell, per-controller statistics of result rows (:func:`summarize`).

For each cell and controller: falls, task time and task error, the capture point's smallest margin in the
support polygon (its distribution: :class:`Distribution`), QP fallbacks and trial errors
(:class:`ControllerStats`); for every two controllers, the paired comparison on the same true robots
(:class:`PairedStats`). And the two statistics they use: the Wilson score interval of a fall rate
(:func:`wilson_interval`) and McNemar's exact test of the discordant pairs (:func:`mcnemar_exact_p`).
See docs/batches.md for every definition.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

#: two-sided 95 % standard normal quantile
Z95 = 1.959963984540054


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n``.

    ``(p̂ + z²/2n ± z·sqrt(p̂(1−p̂)/n + z²/4n²)) / (1 + z²/n)``, with ``p̂ = k/n``.

    Args:
        k: successes (here: falls), ``0 ≤ k ≤ n``.
        n: trials.
        z: standard normal quantile (default: 95 % two-sided).

    Returns:
        ``(low, high)`` as fractions in [0, 1]; ``(nan, nan)`` when ``n == 0``.

    Raises:
        ValueError: ``k`` outside ``[0, n]`` or ``n < 0``.
    """
    if n < 0 or k < 0 or k > n:
        raise ValueError(f"wilson_interval(k={k}, n={n}): need 0 <= k <= n")
    if n == 0:
        return math.nan, math.nan
    p = k / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z2 / (4 * n * n)) / denom
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


def mcnemar_exact_p(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value: binomial test of ``b`` discordant pairs of ``b + c`` at 1/2.

    ``p = min(1, 2 · Σ_{i ≤ min(b, c)} C(b + c, i) / 2^(b + c))``; 1 when there is no discordant pair.

    Raises:
        ValueError: a negative count.
    """
    if b < 0 or c < 0:
        raise ValueError(f"mcnemar_exact_p(b={b}, c={c}): counts must be >= 0")
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1))
    return min(1.0, 2 * tail / 2**n)


def percentile(values: Sequence[float], q: float) -> float:
    """The ``q``-th percentile of ``values``, linear between the closest ranks (numpy's default).

    For the values sorted, ``x_0 ≤ … ≤ x_{n−1}``, and ``h = (n − 1) q / 100``: ``x_⌊h⌋ + (h − ⌊h⌋)
    (x_⌊h⌋+1 − x_⌊h⌋)``; the median is ``q = 50``.

    Raises:
        ValueError: no value, or ``q`` outside [0, 100].
    """
    if not values:
        raise ValueError("percentile of no value")
    if not 0.0 <= q <= 100.0:
        raise ValueError(f"percentile q = {q} is outside [0, 100]")
    xs = sorted(values)
    h = (len(xs) - 1) * q / 100.0
    lo = math.floor(h)
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (h - lo) * (xs[hi] - xs[lo])


@dataclass
class Distribution:
    """A per-trial figure over the trials of one cell and controller that report it.

    Attributes:
        n: the trials with a (finite) value.
        median: their median (None without any).
        p5: their 5th percentile (None without any).
        min: their smallest value (None without any).
    """

    n: int = 0
    median: float | None = None
    p5: float | None = None
    min: float | None = None

    @classmethod
    def of(cls, values: Sequence[float]) -> Distribution:
        """The distribution of ``values`` (:func:`percentile`)."""
        if not values:
            return cls()
        return cls(len(values), percentile(values, 50.0), percentile(values, 5.0), min(values))


@dataclass
class ControllerStats:
    """One controller in one cell.

    Attributes:
        controller: controller name.
        n: trials with status "ok".
        falls: of those, trials that fell.
        errors: trials with status "error".
        task_time_s: mean task time over the trials with one (None if none has one).
        n_task_time: trials with a task time.
        task_error_mm: mean task error over the trials with one.
        task_error_sd_mm: sample standard deviation of the task error (None for fewer than 2).
        n_task_error: trials with a task error.
        qp_failures: sum of ``qp_failures`` over the trials that report it (None: none does).
        qp_relaxed: sum of ``qp_relaxed`` likewise.
        cp_margin_real: ``min_cp_margin_real_mm`` over the trials that have one (rows written before it
            existed have none).
        cp_margin_est: ``min_cp_margin_est_mm`` likewise (a controller reporting no estimate has none).
    """

    controller: str
    n: int = 0
    falls: int = 0
    errors: int = 0
    task_time_s: float | None = None
    n_task_time: int = 0
    task_error_mm: float | None = None
    task_error_sd_mm: float | None = None
    n_task_error: int = 0
    qp_failures: int | None = None
    qp_relaxed: int | None = None
    cp_margin_real: Distribution = field(default_factory=Distribution)
    cp_margin_est: Distribution = field(default_factory=Distribution)

    @property
    def fall_pct(self) -> float:
        """Falls [%] (nan without trials)."""
        return 100.0 * self.falls / self.n if self.n else math.nan

    @property
    def fall_ci_pct(self) -> tuple[float, float]:
        """95 % Wilson interval of the fall rate [%]."""
        lo, hi = wilson_interval(self.falls, self.n)
        return 100.0 * lo, 100.0 * hi

    @property
    def qp_fallbacks(self) -> int | None:
        """QP fallbacks: ``qp_failures + qp_relaxed`` (None: no trial reports either)."""
        if self.qp_failures is None and self.qp_relaxed is None:
            return None
        return (self.qp_failures or 0) + (self.qp_relaxed or 0)


@dataclass
class PairedStats:
    """Paired comparison of two controllers over the trials (same seed) where both ran without error.

    Attributes:
        a: first controller (e.g. "classic").
        b: second controller (e.g. "robust").
        n_pairs: trials where both have status "ok".
        a_only: trials where ``a`` fell and ``b`` did not.
        b_only: trials where ``b`` fell and ``a`` did not.
        both: trials where both fell.
        p_value: exact two-sided McNemar p-value of ``a_only`` vs ``b_only``.
    """

    a: str
    b: str
    n_pairs: int = 0
    a_only: int = 0
    b_only: int = 0
    both: int = 0
    p_value: float = 1.0


@dataclass
class CellSummary:
    """One grid cell.

    Attributes:
        cell: cell index in the scenario grid.
        label: cell label (``m10_c20``).
        mass_error_pct: max mass error [%].
        com_error_mm: max CoM error [mm].
        stats: per controller.
        paired: first two controllers compared (None with fewer than two).
        error_messages: ``(controller, trial, last line of the traceback)`` of each errored trial.
        pairs: every pair of controllers compared, in controller order (``paired`` is the first).
    """

    cell: int
    label: str
    mass_error_pct: float
    com_error_mm: float
    stats: dict[str, ControllerStats]
    paired: PairedStats | None
    error_messages: list[tuple[str, int, str]] = field(default_factory=list)
    pairs: list[PairedStats] = field(default_factory=list)


def paired_stats(pairs: Iterable[tuple[dict[str, Any], dict[str, Any]]], a: str, b: str) -> PairedStats:
    """Count the falls of paired rows (the same true robot under ``a`` and ``b``) and McNemar's exact p.

    Args:
        pairs: ``(row_a, row_b)`` pairs, both rows with status "ok".
        a: the first side's name (a controller, or a batch).
        b: the second side's.
    """
    paired = PairedStats(a, b)
    for ra, rb in pairs:
        fa, fb = ra.get("fell") is True, rb.get("fell") is True
        paired.n_pairs += 1
        paired.a_only += fa and not fb
        paired.b_only += fb and not fa
        paired.both += fa and fb
    paired.p_value = mcnemar_exact_p(paired.a_only, paired.b_only)
    return paired


def _paired(crow: Sequence[dict[str, Any]], a: str, b: str) -> PairedStats:
    """Falls of controllers ``a`` and ``b`` on the same true robots (same trial and seed) of one cell."""
    ra = {int(r["trial"]): r for r in crow if r["controller"] == a and r["status"] == "ok"}
    rb = {int(r["trial"]): r for r in crow if r["controller"] == b and r["status"] == "ok"}
    # a differing seed is not a pair (cannot happen for rows written by one batch)
    keys = [k for k in sorted(set(ra) & set(rb)) if ra[k].get("seed") == rb[k].get("seed")]
    return paired_stats(((ra[k], rb[k]) for k in keys), a, b)


def _num(v: Any) -> float | None:
    if v is None or isinstance(v, bool) or not isinstance(v, int | float):
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def _values(rows: Sequence[dict[str, Any]], key: str) -> list[float]:
    """The finite values of a number field over the rows that have one."""
    return [v for r in rows if (v := _num(r.get(key))) is not None]


def _count_sum(rows: Sequence[dict[str, Any]], key: str) -> int | None:
    """Sum of an integer field over the rows that report it (None: none does)."""
    vals = [int(v) for r in rows if isinstance(v := r.get(key), int) and not isinstance(v, bool)]
    return sum(vals) if vals else None


def _mean_sd(vals: Sequence[float]) -> tuple[float | None, float | None]:
    if not vals:
        return None, None
    m = sum(vals) / len(vals)
    if len(vals) < 2:
        return m, None
    return m, math.sqrt(sum((x - m) ** 2 for x in vals) / (len(vals) - 1))


def _last_line(text: Any) -> str:
    lines = [ln for ln in str(text or "").strip().splitlines() if ln.strip()]
    return lines[-1].strip() if lines else "(no message)"


def summarize(rows: Iterable[dict[str, Any]], controllers: Sequence[str] | None = None) -> list[CellSummary]:
    """Per-cell, per-controller statistics of result rows.

    Args:
        rows: result rows (one per (cell, trial, controller)).
        controllers: controller order (e.g. the scenario's); controllers found only in the rows follow.

    Returns:
        One summary per cell that has rows, by cell index (the scenario's mass-major order).
    """
    rows = list(rows)
    order = list(controllers or [])
    for r in rows:
        if r["controller"] not in order:
            order.append(r["controller"])
    by_cell: dict[int, list[dict[str, Any]]] = {}
    for r in rows:
        by_cell.setdefault(int(r["cell"]), []).append(r)
    out = []
    for cell in sorted(by_cell):
        crow = by_cell[cell]
        first = crow[0]
        stats = {c: ControllerStats(c) for c in order if any(r["controller"] == c for r in crow)}
        errors: list[tuple[str, int, str]] = []
        for c, st in stats.items():
            mine = [r for r in crow if r["controller"] == c]
            ok = [r for r in mine if r["status"] == "ok"]
            st.n = len(ok)
            st.falls = sum(1 for r in ok if r.get("fell") is True)
            st.errors = len(mine) - len(ok)
            times = [t for r in ok if (t := _num(r.get("task_time_s"))) is not None]
            errs = [e for r in ok if (e := _num(r.get("task_error_mm"))) is not None]
            st.task_time_s, _ = _mean_sd(times)
            st.n_task_time = len(times)
            st.task_error_mm, st.task_error_sd_mm = _mean_sd(errs)
            st.n_task_error = len(errs)
            st.qp_failures = _count_sum(ok, "qp_failures")
            st.qp_relaxed = _count_sum(ok, "qp_relaxed")
            st.cp_margin_real = Distribution.of(_values(ok, "min_cp_margin_real_mm"))
            st.cp_margin_est = Distribution.of(_values(ok, "min_cp_margin_est_mm"))
            errors.extend(
                (c, int(r["trial"]), _last_line(r.get("error"))) for r in mine if r["status"] == "error"
            )
        names = list(stats)
        pairs = [_paired(crow, a, b) for i, a in enumerate(names) for b in names[i + 1 :]]
        paired = pairs[0] if pairs else None
        out.append(
            CellSummary(
                cell=cell,
                label=str(first.get("cell_label") or f"cell{cell}"),
                mass_error_pct=float(first["mass_error_pct"]),
                com_error_mm=float(first["com_error_mm"]),
                stats=stats,
                paired=paired,
                error_messages=sorted(errors, key=lambda e: (e[1], e[0])),
                pairs=pairs,
            )
        )
    return out


def _controllers(summaries: Sequence[CellSummary]) -> list[str]:
    out: list[str] = []
    for s in summaries:
        out += [c for c in s.stats if c not in out]
    return out
