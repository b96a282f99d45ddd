"""Batch reports: read ``results.jsonl``, tabulate per cell and controller, plot.

``balance-harness report DIR`` prints and writes ``DIR/summary.md``, ``DIR/summary.csv``,
``DIR/fall_rates.png``, ``DIR/task_error.png`` and ``DIR/falls_vs_com_shift.png``. The first Markdown
table has the layout of the paper's Tables 2-3 (Falls [%], Task Time [s], Task Error [mm] per controller
and cell); the second has what the paper lacks: the number of trials, a 95 % Wilson score interval on
each fall rate, the paired comparison of the first two controllers (trials where one fell and the other
did not, with an exact McNemar p-value), QP fallbacks and trial errors. A third table pools the cells by
the true robot's whole-body CoM shift (re-derived from each row's seed and bounds). See docs/batches.md
for every definition.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from balance_harness.analysis.paper_tables import PAPER_TABLES, PaperTable

RESULTS_FILE = "results.jsonl"
SCENARIO_FILE = "scenario.toml"
#: two-sided 95 % standard normal quantile
Z95 = 1.959963984540054
#: values of ``status`` in a result row
STATUSES = ("ok", "error")


class ResultsError(ValueError):
    """A results file is missing or corrupt (other than a truncated last line)."""


# ---------------------------------------------------------------------------------------------------------
# results.jsonl


@dataclass
class ResultsFile:
    """The parsed content of a ``results.jsonl``.

    Attributes:
        rows: the valid rows, in file order, duplicates of a key dropped (first kept).
        keep_bytes: length of the file prefix holding every valid line (a truncated tail excluded).
        needs_newline: the last kept line lacks its trailing newline (must be added before appending).
        dropped_tail: a truncated or unparsable last line was found (and is not in ``rows``).
        duplicates: rows dropped because their key was already present.
    """

    rows: list[dict[str, Any]] = field(default_factory=list)
    keep_bytes: int = 0
    needs_newline: bool = False
    dropped_tail: bool = False
    duplicates: int = 0


def row_key(row: dict[str, Any]) -> tuple[int, int, str]:
    """The identity of a result row: ``(cell, trial, controller)``."""
    return int(row["cell"]), int(row["trial"]), str(row["controller"])


def _valid_row(obj: Any) -> bool:
    return (
        isinstance(obj, dict)
        and isinstance(obj.get("cell"), int)
        and isinstance(obj.get("trial"), int)
        and isinstance(obj.get("controller"), str)
        and obj.get("status") in STATUSES
    )


def read_results(path: str | Path) -> ResultsFile:
    """Read a ``results.jsonl``, tolerating a truncated last line (a batch killed mid-write).

    Args:
        path: the file; a missing file reads as empty.

    Raises:
        ResultsError: a line other than the last is not a valid result row.
    """
    p = Path(path)
    out = ResultsFile()
    if not p.exists():
        return out
    data = p.read_bytes()
    seen: set[tuple[int, int, str]] = set()
    pos = 0
    lineno = 0
    while pos < len(data):
        nl = data.find(b"\n", pos)
        end = len(data) if nl < 0 else nl + 1
        raw = data[pos:end]
        lineno += 1
        is_last = not data[end:].strip()
        if raw.strip():
            try:
                obj = json.loads(raw.decode())
            except (UnicodeDecodeError, json.JSONDecodeError):
                obj = None
            if not _valid_row(obj):
                if is_last:
                    out.dropped_tail = True
                    break
                raise ResultsError(
                    f"{p}:{lineno}: not a valid result row (expected one JSON object with cell, trial, "
                    f"controller and status in {STATUSES}); the file is corrupt before its last line, so it "
                    "was not written by an interrupted batch: fix or remove that line"
                )
            key = row_key(obj)
            if key in seen:
                out.duplicates += 1
            else:
                seen.add(key)
                out.rows.append(obj)
        out.keep_bytes = end
        out.needs_newline = nl < 0 and bool(raw.strip())
        pos = end
    return out


# ---------------------------------------------------------------------------------------------------------
# statistics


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
        qp_failures: sum of ``qp_failures``.
        qp_relaxed: sum of ``qp_relaxed``.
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
    qp_failures: int = 0
    qp_relaxed: int = 0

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
    def qp_fallbacks(self) -> int:
        """QP fallbacks: ``qp_failures + qp_relaxed``."""
        return self.qp_failures + self.qp_relaxed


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
            st.qp_failures = sum(int(r.get("qp_failures") or 0) for r in ok)
            st.qp_relaxed = sum(int(r.get("qp_relaxed") or 0) for r in ok)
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


# ---------------------------------------------------------------------------------------------------------
# tables


def _fmt(v: float | None, digits: int) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return f"{v:.{digits}f}"


def _paper_fmt(v: float | None) -> str:
    return "–" if v is None else f"{v:g}"


def _md_table(header: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---:" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines) + "\n"


def _controllers(summaries: Sequence[CellSummary]) -> list[str]:
    out: list[str] = []
    for s in summaries:
        out += [c for c in s.stats if c not in out]
    return out


def paper_layout_markdown(summaries: Sequence[CellSummary], paper: PaperTable | None = None) -> str:
    """The paper's layout: per cell, per controller, Falls [%], Task Time [s], Task Error [mm].

    Args:
        summaries: from :func:`summarize`.
        paper: if given, each value is followed by the paper's value in parentheses, ``12.0 (31)``
            (``(–)`` where the paper has no such cell or controller).
    """
    ctrls = _controllers(summaries)
    header = ["Max Mass Error [%]", "Max CoM Error [mm]"]
    for c in ctrls:
        header += [f"{c} Falls [%]", f"{c} Task Time [s]", f"{c} Task Error [mm]"]
    body = []
    for s in summaries:
        prow = paper.row(s.mass_error_pct, s.com_error_mm) if paper else None
        cells = [f"{s.mass_error_pct:g}", f"{s.com_error_mm:g}"]
        for c in ctrls:
            st = s.stats.get(c)
            ours = (
                [_fmt(st.fall_pct, 1), _fmt(st.task_time_s, 2), _fmt(st.task_error_mm, 1)]
                if st
                else ["–"] * 3
            )
            if paper is not None:
                pr = prow.results.get(c) if prow else None
                theirs = [pr.falls_pct, pr.task_time_s, pr.task_error_mm] if pr else [None] * 3
                ours = [f"{o} ({_paper_fmt(t)})" for o, t in zip(ours, theirs, strict=True)]
            cells += ours
        body.append(cells)
    return _md_table(header, body)


def stats_markdown(summaries: Sequence[CellSummary]) -> str:
    """What the paper lacks: n, Wilson intervals, paired differences, QP fallbacks, errors, per cell."""
    ctrls = _controllers(summaries)
    header = ["Max Mass Error [%]", "Max CoM Error [mm]"]
    for c in ctrls:
        header += [
            f"{c} falls/n",
            f"{c} falls 95% CI [%]",
            f"{c} reached",
            f"{c} QP fallbacks",
            f"{c} errors",
        ]
    pair = next((s.paired for s in summaries if s.paired), None)
    if pair:
        header += [f"{pair.a} fell, {pair.b} not", f"{pair.b} fell, {pair.a} not", "McNemar p"]
    body = []
    for s in summaries:
        cells = [f"{s.mass_error_pct:g}", f"{s.com_error_mm:g}"]
        for c in ctrls:
            st = s.stats.get(c)
            if st is None:
                cells += ["–"] * 5
                continue
            lo, hi = st.fall_ci_pct
            ci = "–" if math.isnan(lo) else f"{lo:.1f}–{hi:.1f}"
            cells += [
                f"{st.falls}/{st.n}",
                ci,
                f"{st.n_task_time}/{st.n}",
                str(st.qp_fallbacks),
                str(st.errors),
            ]
        if pair:
            p = s.paired
            cells += (
                [f"{p.a_only}/{p.n_pairs}", f"{p.b_only}/{p.n_pairs}", f"{p.p_value:.3g}"] if p else ["–"] * 3
            )
        body.append(cells)
    return _md_table(header, body)


def pairs_markdown(summaries: Sequence[CellSummary]) -> str:
    """Every pair of controllers on the same true robots, per cell: who fell alone, and McNemar's p."""
    header = ["Max Mass Error [%]", "Max CoM Error [mm]", "a", "b", "pairs", "a fell, b not", "b fell, a not"]
    header += ["both fell", "McNemar p"]
    body = [
        [
            f"{s.mass_error_pct:g}",
            f"{s.com_error_mm:g}",
            p.a,
            p.b,
            str(p.n_pairs),
            str(p.a_only),
            str(p.b_only),
            str(p.both),
            f"{p.p_value:.3g}",
        ]
        for s in summaries
        for p in s.pairs
    ]
    return _md_table(header, body)


def summary_csv(summaries: Sequence[CellSummary]) -> str:
    """Every statistic, one row per cell, flat columns (``<controller>_<statistic>``)."""
    ctrls = _controllers(summaries)
    cols = ["cell", "cell_label", "mass_error_pct", "com_error_mm"]
    stat_cols = [
        "n",
        "falls",
        "falls_pct",
        "falls_ci_lo_pct",
        "falls_ci_hi_pct",
        "task_time_s",
        "n_task_time",
        "task_error_mm",
        "task_error_sd_mm",
        "n_task_error",
        "qp_failures",
        "qp_relaxed",
        "errors",
    ]
    for c in ctrls:
        cols += [f"{c}_{k}" for k in stat_cols]
    pair = next((s.paired for s in summaries if s.paired), None)
    if pair:
        cols += ["n_pairs", f"{pair.a}_only_fell", f"{pair.b}_only_fell", "both_fell", "mcnemar_p"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)

    def cell(v: Any) -> Any:
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return ""
        return repr(v) if isinstance(v, float) else v

    for s in summaries:
        row: list[Any] = [s.cell, s.label, s.mass_error_pct, s.com_error_mm]
        for c in ctrls:
            st = s.stats.get(c)
            if st is None:
                row += [None] * len(stat_cols)
                continue
            lo, hi = st.fall_ci_pct
            row += [
                st.n,
                st.falls,
                st.fall_pct,
                lo,
                hi,
                st.task_time_s,
                st.n_task_time,
                st.task_error_mm,
                st.task_error_sd_mm,
                st.n_task_error,
                st.qp_failures,
                st.qp_relaxed,
                st.errors,
            ]
        if pair:
            p = s.paired
            row += [p.n_pairs, p.a_only, p.b_only, p.both, p.p_value] if p else [None] * 5
        w.writerow([cell(v) for v in row])
    return buf.getvalue()


def errors_markdown(summaries: Sequence[CellSummary], limit: int = 20) -> str:
    """A list of the errored trials (last line of each traceback), or "" if none."""
    items = [(s.label, c, k, msg) for s in summaries for c, k, msg in s.error_messages]
    if not items:
        return ""
    lines = [f"- `{lab}` {c} trial {k}: {msg}" for lab, c, k, msg in items[:limit]]
    if len(items) > limit:
        lines.append(f'- … and {len(items) - limit} more (see `status` = "error" rows in {RESULTS_FILE})')
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------------------
# plots


def _plot_fall_bars(
    path: str | Path,
    labels: Sequence[str],
    controllers: Sequence[str],
    counts: Callable[[int, str], tuple[int, int] | None],
    xlabel: str,
    title: str,
    slot: float = 1.2,
    marker: Callable[[int, str], float | None] | None = None,
) -> None:
    """Grouped bars of fall rates [%] with 95 % Wilson intervals: one group per label, one bar per controller.

    Args:
        path: the PNG to write.
        labels: x tick labels, one per group.
        controllers: bar order within a group.
        counts: ``(falls, n)`` of group ``i`` and a controller; None (or ``n = 0``): no bar.
        xlabel: x axis label.
        title: plot title.
        slot: figure width per group [in].
        marker: a reference rate [%] drawn as a black marker on the bar (e.g. the paper's); None: none.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(5.0, slot * len(labels) + 2), 3.8))
    width = 0.8 / max(1, len(controllers))
    for j, c in enumerate(controllers):
        offset = (j - (len(controllers) - 1) / 2) * width
        xs, ys, lo, hi, mx, my = [], [], [], [], [], []
        for i in range(len(labels)):
            kn = counts(i, c)
            if kn is not None and kn[1] > 0:
                k, n = kn
                a, z = wilson_interval(k, n)
                p = 100.0 * k / n
                xs.append(i + offset)
                ys.append(p)
                lo.append(p - 100.0 * a)
                hi.append(100.0 * z - p)
            ref = marker(i, c) if marker is not None else None
            if ref is not None:
                mx.append(i + offset)
                my.append(ref)
        ax.bar(xs, ys, width, yerr=[lo, hi], capsize=3, label=c)
        if marker is not None:
            label = "paper (HRP-2)" if j == 0 else None
            ax.plot(mx, my, "k_", markersize=14, markeredgewidth=2.5, label=label)
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("falls [%] (95 % Wilson interval)")
    ax.set_ylim(0, 100)
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_fall_rates(
    summaries: Sequence[CellSummary], path: str | Path, title: str = "", paper: PaperTable | None = None
) -> None:
    """Bar chart of the fall rate per cell and controller with 95 % Wilson intervals.

    With ``paper``, the paper's fall rate of each cell and controller is drawn as a black marker on its bar.
    """

    def counts(i: int, c: str) -> tuple[int, int] | None:
        st = summaries[i].stats.get(c)
        return None if st is None else (st.falls, st.n)

    def paper_rate(i: int, c: str) -> float | None:
        s = summaries[i]
        prow = paper.row(s.mass_error_pct, s.com_error_mm) if paper is not None else None
        return prow.results[c].falls_pct if prow is not None and c in prow.results else None

    _plot_fall_bars(
        path,
        [f"{s.mass_error_pct:g} %\n{s.com_error_mm:g} mm" for s in summaries],
        _controllers(summaries),
        counts,
        "max mass error / max CoM error",
        title or "Fall rate",
        marker=paper_rate if paper is not None else None,
    )


def plot_task_error(summaries: Sequence[CellSummary], path: str | Path, title: str = "") -> None:
    """Bar chart of the mean task error per cell and controller (whiskers: ± one standard deviation)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ctrls = _controllers(summaries)
    fig, ax = plt.subplots(figsize=(max(5.0, 1.2 * len(summaries) + 2), 3.8))
    width = 0.8 / max(1, len(ctrls))
    for j, c in enumerate(ctrls):
        xs, ys, sd = [], [], []
        for i, s in enumerate(summaries):
            st = s.stats.get(c)
            if st is None or st.task_error_mm is None:
                continue
            xs.append(i + (j - (len(ctrls) - 1) / 2) * width)
            ys.append(st.task_error_mm)
            sd.append(st.task_error_sd_mm or 0.0)
        ax.bar(xs, ys, width, yerr=sd, capsize=3, label=c)
    ax.set_xticks(range(len(summaries)))
    ax.set_xticklabels([f"{s.mass_error_pct:g} %\n{s.com_error_mm:g} mm" for s in summaries])
    ax.set_xlabel("max mass error / max CoM error")
    ax.set_ylabel("task error [mm] (mean ± SD)")
    ax.set_title(title or "Task error")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------------------
# falls against the true robot's CoM shift (not in the paper)

#: bin edges of the true-minus-nominal CoM shift along x at the reference posture [mm]
SHIFT_EDGES_MM = (-math.inf, -5.0, -2.5, 0.0, 2.5, 5.0, 10.0, math.inf)


@dataclass
class ShiftBin:
    """Trials whose true CoM lies ``lo ≤ Δc_x < hi`` [mm] from the nominal one, and their falls."""

    lo: float
    hi: float
    n: dict[str, int] = field(default_factory=dict)
    falls: dict[str, int] = field(default_factory=dict)


def shift_bins(
    rows: Iterable[dict[str, Any]], robot: str, controllers: Sequence[str], exact_com: Sequence[str] = ()
) -> tuple[list[ShiftBin], int]:
    """Pool the ok rows of every cell into bins of the true robot's CoM shift ``Δc_x``, per controller.

    ``Δc`` is the true-minus-nominal whole-body CoM at the reference posture
    (``balance_harness.models.nominal.com_shift``) [mm]. The errors are re-derived from the row's seed and
    bounds (as the batch samples them) and checked against the row's ``errors_hash``; rows whose errors cannot
    be re-derived are counted, not used.

    Args:
        rows: result rows.
        robot: the robot's registry key.
        controllers: the controllers to count.
        exact_com: the scenario's ``uncertainty.exact_com_links`` patterns.

    Returns:
        The non-empty bins of :data:`SHIFT_EDGES_MM`, and the number of rows left out.
    """
    from balance_harness.models.inertial import InertialErrors, match_links
    from balance_harness.models.nominal import com_shift, nominal

    nom = nominal(robot)
    exact = match_links(nom.links, exact_com)
    bins = [ShiftBin(a, b) for a, b in zip(SHIFT_EDGES_MM[:-1], SHIFT_EDGES_MM[1:], strict=True)]
    cache: dict[tuple[int, float, float], tuple[str, float]] = {}  # both controllers share a true robot
    skipped = 0
    for r in rows:
        if r.get("status") != "ok" or r.get("controller") not in controllers:
            continue
        try:
            key = (int(r["seed"]), float(r["mass_error_pct"]), float(r["com_error_mm"]))
        except (KeyError, TypeError, ValueError):
            skipped += 1
            continue
        if key not in cache:
            e = InertialErrors.sample(nom.links, key[1], key[2], key[0], exact)
            cache[key] = (e.digest(), 1000.0 * float(com_shift(nom, e)[0]))
        digest, dx = cache[key]
        if r.get("errors_hash") != digest:
            skipped += 1
            continue
        b = next(b for b in bins if b.lo <= dx < b.hi)
        c = r["controller"]
        b.n[c] = b.n.get(c, 0) + 1
        b.falls[c] = b.falls.get(c, 0) + int(bool(r.get("fell")))
    return [b for b in bins if b.n], skipped


def _bin_label(b: ShiftBin) -> str:
    if math.isinf(b.lo):
        return f"< {b.hi:g}"
    if math.isinf(b.hi):
        return f"≥ {b.lo:g}"
    return f"{b.lo:g} to {b.hi:g}"


def shift_markdown(bins: Sequence[ShiftBin], controllers: Sequence[str], skipped: int) -> str:
    """The falls-against-CoM-shift table (all cells pooled)."""
    header = ["true − nominal CoM x [mm]"] + [f"{c} falls/n (95% CI [%])" for c in controllers]
    body = []
    for b in bins:
        cells = [_bin_label(b)]
        for c in controllers:
            n, k = b.n.get(c, 0), b.falls.get(c, 0)
            lo, hi = wilson_interval(k, n)
            cells.append(f"{k}/{n} ({100 * lo:.0f}–{100 * hi:.0f})" if n else "–")
        body.append(cells)
    note = (
        "\nFalls against the true robot's whole-body CoM shift along x (forward), at the reference posture, "
        "all cells pooled: the CoM error the controllers actually face, whatever the per-link bounds."
    )
    if skipped:
        note += f" {skipped} rows were left out (their errors could not be re-derived from seed and bounds)."
    return note + "\n\n" + _md_table(header, body)


def plot_falls_vs_shift(
    bins: Sequence[ShiftBin], controllers: Sequence[str], path: str | Path, title: str = ""
) -> None:
    """Fall rate per bin of the true CoM shift along x, per controller, with 95 % Wilson intervals."""
    _plot_fall_bars(
        path,
        [_bin_label(b) for b in bins],
        controllers,
        lambda i, c: (bins[i].falls.get(c, 0), bins[i].n.get(c, 0)),
        "true − nominal whole-body CoM, x [mm] (reference posture)",
        title or "Fall rate against the true CoM shift",
        slot=0.9,
    )


# ---------------------------------------------------------------------------------------------------------
# the report


@dataclass
class Report:
    """A rendered report of one batch directory.

    Attributes:
        directory: the batch directory.
        title: the scenario name (or the directory name).
        summaries: per cell.
        markdown: the content of ``summary.md``.
        csv: the content of ``summary.csv``.
        n_rows: result rows read.
        dropped_tail: a truncated last line was ignored.
        shift_bins: falls per bin of the true CoM shift (empty without a stored scenario).
        shift_markdown: their table ("" without a stored scenario).
    """

    directory: Path
    title: str
    summaries: list[CellSummary]
    markdown: str
    csv: str
    n_rows: int
    dropped_tail: bool
    shift_bins: list[ShiftBin] = field(default_factory=list)
    shift_markdown: str = ""


def _scenario_info(directory: Path) -> tuple[str, list[str] | None, str | None, list[str]]:
    """The stored scenario's name, controllers, robot and exact-CoM link patterns.

    Without a stored scenario: the directory's name, None, None, [].
    """
    p = directory / SCENARIO_FILE
    if p.exists():
        from balance_harness.trial.scenario import ScenarioError, loads

        try:
            s = loads(p.read_text(), resolve_controllers=False)  # the report needs no controller
            return s.name, list(s.controllers), s.robot, list(s.uncertainty.exact_com_links)
        except ScenarioError:
            pass
    return directory.name, None, None, []


def tables_markdown(summaries: Sequence[CellSummary], paper: PaperTable | None = None) -> str:
    """Both tables (paper layout, then statistics) and the error list, as Markdown."""
    parts = []
    if paper is not None:
        parts.append(
            f"Ours, with the paper's Table {paper.number} ({paper.test}, HRP-2, "
            f"{paper.trials_per_cell} trials per cell) in parentheses:\n"
        )
    parts.append(paper_layout_markdown(summaries, paper))
    parts.append("\nStatistics (not in the paper):\n")
    parts.append(stats_markdown(summaries))
    if any(len(s.pairs) > 1 for s in summaries):
        parts.append("\nEvery pair of controllers on the same true robots:\n")
        parts.append(pairs_markdown(summaries))
    errs = errors_markdown(summaries)
    if errs:
        parts.append("\nTrials that raised an error (not counted above):\n\n" + errs)
    return "\n".join(parts)


DEFINITIONS = """\
Falls [%]: trials that fell / trials without error. Task Time [s]: mean over the trials with a task time.
Task Error [mm]: mean over the trials with a task error. 95% CI: Wilson score interval. reached: trials
with a task time. QP fallbacks: sum of qp_failures and qp_relaxed over the trials. Paired columns: trials
(same seed, same true robot) where one controller fell and the other did not; McNemar p: exact two-sided
binomial test of those two counts. See docs/batches.md.
"""


def build_report(directory: str | Path, paper: PaperTable | None = None) -> Report:
    """Read ``DIR/results.jsonl`` and render the report (writes nothing).

    Raises:
        ResultsError: no results file, no rows, or a corrupt line.
    """
    d = Path(directory)
    path = d / RESULTS_FILE
    if not path.exists():
        raise ResultsError(f"no {RESULTS_FILE} in '{d}': run `balance-harness batch` with --out {d} first")
    rf = read_results(path)
    if not rf.rows:
        raise ResultsError(f"'{path}' has no result rows yet")
    title, controllers, robot, exact = _scenario_info(d)
    summaries = summarize(rf.rows, controllers)
    bins: list[ShiftBin] = []
    shift_md = ""
    if robot is not None:
        ctrls = _controllers(summaries)
        bins, skipped = shift_bins(rf.rows, robot, ctrls, exact)
        if bins:
            shift_md = shift_markdown(bins, ctrls, skipped)
    n_err = sum(1 for r in rf.rows if r["status"] == "error")
    md = [f"# {title}\n", f'{len(rf.rows)} trial rows from `{path}` ({n_err} with status "error").\n']
    if rf.dropped_tail:
        md.append("A truncated last line (batch interrupted mid-write) was ignored.\n")
    md.append(tables_markdown(summaries, paper))
    if shift_md:
        md.append(shift_md)
    md.append("\n" + DEFINITIONS)
    md.append("\n![fall rates](fall_rates.png)\n\n![task error](task_error.png)\n")
    if shift_md:
        md.append("![falls against the true CoM shift](falls_vs_com_shift.png)\n")
    text, table = "\n".join(md), summary_csv(summaries)
    return Report(d, title, summaries, text, table, len(rf.rows), rf.dropped_tail, bins, shift_md)


def write_report(directory: str | Path, paper: PaperTable | None = None, plots: bool = True) -> Report:
    """Build the report and write ``summary.md``, ``summary.csv`` and (optionally) the two PNG plots."""
    rep = build_report(directory, paper)
    (rep.directory / "summary.md").write_text(rep.markdown)
    (rep.directory / "summary.csv").write_text(rep.csv)
    if plots:
        paper_note = f" (black: paper's Table {paper.number}, HRP-2)" if paper is not None else ""
        plot_fall_rates(
            rep.summaries, rep.directory / "fall_rates.png", f"{rep.title}: fall rate{paper_note}", paper
        )
        plot_task_error(rep.summaries, rep.directory / "task_error.png", f"{rep.title}: task error")
        if rep.shift_bins:
            plot_falls_vs_shift(
                rep.shift_bins,
                _controllers(rep.summaries),
                rep.directory / "falls_vs_com_shift.png",
                f"{rep.title}: falls against the true CoM shift",
            )
    return rep


def cmd_report(args: argparse.Namespace) -> int:
    """``balance-harness report DIR``."""
    from balance_harness.errors import UsageError

    paper = None
    if args.paper is not None:
        paper = next(t for t in PAPER_TABLES.values() if t.number == args.paper)
    try:
        rep = write_report(args.dir, paper, plots=not args.no_plots)
    except ResultsError as exc:
        raise UsageError(str(exc)) from exc
    print(f"# {rep.title}\n")
    print(tables_markdown(rep.summaries, paper))
    if rep.shift_markdown:
        print(rep.shift_markdown)
    plots = ["fall_rates.png", "task_error.png"] + (["falls_vs_com_shift.png"] if rep.shift_bins else [])
    written = ["summary.md", "summary.csv"] + ([] if args.no_plots else plots)
    print(f"wrote {', '.join(str(rep.directory / w) for w in written)}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Register ``report`` (called by :func:`balance_harness.batches.batch.register`)."""
    p = sub.add_parser("report", help="tabulate and plot a batch directory's results.jsonl")
    p.add_argument("dir", help="batch directory (holding results.jsonl)")
    p.add_argument(
        "--paper",
        type=int,
        choices=sorted(t.number for t in PAPER_TABLES.values()),
        help="show the paper's Table N values beside ours",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.set_defaults(func=cmd_report)


def plot_capture_points(log: Any, path: str | Path, title: str = "") -> None:
    """One trial's real and estimated capture points over the support polygon (the paper's Fig. 1, top view).

    The support polygons (first and last step) and the capture-point polytope (last step, robust
    controllers) are derived from the log (:mod:`balance_harness.pictures.derive`); the estimated capture
    point is drawn when the controller logged it.

    Args:
        log: a :class:`balance_harness.logs.mcap_log.TrialLog`.
        path: output PNG.
        title: figure title (default: the log's file name).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from balance_harness.logs.mcap_log import LogError
    from balance_harness.pictures import derive

    if log.n_steps == 0:
        raise LogError(f"'{log.path}' holds no control step (the trial stopped before its first flush)")
    st = log.steps
    last = log.n_steps - 1
    pics = derive.pictures(log, [0, last] if last > 0 else [0], polytope_stride=1)
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    styles: list[tuple[int, dict[str, Any]]] = [
        (0, {"color": "0.6", "ls": "--", "label": "support polygon (start)"}),
        (len(pics.steps) - 1, {"color": "k", "ls": "-", "label": "support polygon (end)"}),
    ]
    for i, style in styles:
        poly = pics.polygons.vertices[i]
        if len(poly):
            closed = np.vstack([poly, poly[:1]])
            ax.plot(closed[:, 0], closed[:, 1], **style)
    pt = pics.polytopes[-1] if pics.polytopes else None
    if pt is not None and len(pt) >= 3:
        ax.fill(pt[:, 0], pt[:, 1], color="tab:green", alpha=0.25, label="capture-point polytope (end)")
    cp_real = np.asarray(st["cp_real"])
    if log.has("cp_est"):
        cp_est = np.asarray(st["cp_est"])
        ax.plot(cp_est[:, 0], cp_est[:, 1], color="tab:blue", lw=1.2, label="estimated capture point")
        ax.plot(*cp_est[-1], "o", color="tab:blue")
    ax.plot(cp_real[:, 0], cp_real[:, 1], color="tab:red", lw=1.2, label="real capture point")
    ax.plot(*cp_real[-1], "o", color="tab:red")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or Path(str(getattr(log, "path", "trial"))).name)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
