"""A report's text: the Markdown tables and the CSV of the cell summaries.

From the cell summaries (:mod:`balance_harness.analysis.summary`): the paper's layout (Falls [%], Task
Time [s], Task Error [mm] per controller and cell), with the paper's values beside ours when asked
(:mod:`balance_harness.analysis.paper_tables`); the statistics the paper lacks (n, Wilson intervals, the
paired comparison, QP fallbacks, errors); how close the trials came to falling (the capture point's
smallest margin in the support polygon, its median and 5th percentile, beside the falls); every pair of
controllers; the errored trials; the falls against
the true CoM shift (:mod:`balance_harness.analysis.com_shift`); ``summary.csv``; and the definitions
printed under the tables.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from typing import Any

from balance_harness.analysis.com_shift import ShiftBin, _bin_label
from balance_harness.analysis.paper_tables import PaperTable
from balance_harness.analysis.results import RESULTS_FILE
from balance_harness.analysis.summary import CellSummary, Distribution, _controllers, wilson_interval

#: a table's mark of a value that is absent: not reported, not defined, or no trial to compute it from
ABSENT = "—"


def _fmt(v: float | None, digits: int) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ABSENT
    return f"{v:.{digits}f}"


def _paper_fmt(v: float | None) -> str:
    return ABSENT if v is None else f"{v:g}"


def _dist_fmt(d: Distribution, digits: int = 1) -> str:
    """``median (5th percentile)`` of a distribution, or the absent mark."""
    if d.n == 0:
        return ABSENT
    return f"{_fmt(d.median, digits)} ({_fmt(d.p5, digits)})"


def _md_table(header: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---:" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines) + "\n"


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
                else [ABSENT] * 3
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
                cells += [ABSENT] * 5
                continue
            lo, hi = st.fall_ci_pct
            ci = ABSENT if math.isnan(lo) else f"{lo:.1f}–{hi:.1f}"
            qp = st.qp_fallbacks
            cells += [
                f"{st.falls}/{st.n}",
                ci,
                f"{st.n_task_time}/{st.n}",
                ABSENT if qp is None else str(qp),
                str(st.errors),
            ]
        if pair:
            p = s.paired
            cells += (
                [f"{p.a_only}/{p.n_pairs}", f"{p.b_only}/{p.n_pairs}", f"{p.p_value:.3g}"]
                if p
                else [ABSENT] * 3
            )
        body.append(cells)
    return _md_table(header, body)


def margin_markdown(summaries: Sequence[CellSummary]) -> str:
    """How close the trials came, beside the falls: the capture point's smallest margin, per cell.

    Per controller: falls/n, then the median and, in parentheses, the 5th percentile of
    ``min_cp_margin_real_mm`` (the true capture point) and of ``min_cp_margin_est_mm`` (the controller's
    estimate, against the same true polygon) over the trials without error; the absent mark where no trial
    has the figure (rows written before it existed, a controller reporting no estimate).
    """
    ctrls = _controllers(summaries)
    header = ["Max Mass Error [%]", "Max CoM Error [mm]"]
    for c in ctrls:
        header += [f"{c} falls/n", f"{c} true CP margin [mm]", f"{c} est. CP margin [mm]"]
    body = []
    for s in summaries:
        cells = [f"{s.mass_error_pct:g}", f"{s.com_error_mm:g}"]
        for c in ctrls:
            st = s.stats.get(c)
            cells += (
                [ABSENT] * 3
                if st is None
                else [f"{st.falls}/{st.n}", _dist_fmt(st.cp_margin_real), _dist_fmt(st.cp_margin_est)]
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
        "n_cp_margin_real",
        "cp_margin_real_median_mm",
        "cp_margin_real_p5_mm",
        "n_cp_margin_est",
        "cp_margin_est_median_mm",
        "cp_margin_est_p5_mm",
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
                st.cp_margin_real.n,
                st.cp_margin_real.median,
                st.cp_margin_real.p5,
                st.cp_margin_est.n,
                st.cp_margin_est.median,
                st.cp_margin_est.p5,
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


def shift_markdown(bins: Sequence[ShiftBin], controllers: Sequence[str], skipped: int) -> str:
    """The falls-against-CoM-shift table (all cells pooled)."""
    header = ["true − nominal CoM x [mm]"] + [f"{c} falls/n (95% CI [%])" for c in controllers]
    body = []
    for b in bins:
        cells = [_bin_label(b)]
        for c in controllers:
            n, k = b.n.get(c, 0), b.falls.get(c, 0)
            lo, hi = wilson_interval(k, n)
            cells.append(f"{k}/{n} ({100 * lo:.0f}–{100 * hi:.0f})" if n else ABSENT)
        body.append(cells)
    note = (
        "\nFalls against the true robot's whole-body CoM shift along x (forward), at the reference posture, "
        "all cells pooled: the CoM error the controllers actually face, whatever the per-link bounds."
    )
    if skipped:
        note += f" {skipped} rows were left out (their errors could not be re-derived from seed and bounds)."
    return note + "\n\n" + _md_table(header, body)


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
    parts.append(
        "\nHow close it came: the capture point's smallest margin in the true support polygon over each "
        "trial (until its fall), median (5th percentile):\n"
    )
    parts.append(margin_markdown(summaries))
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
with a task time. QP fallbacks: sum of qp_failures and qp_relaxed over the trials (— for a controller that
reports no QP status). Paired columns: trials (same seed, same true robot) where one controller fell and
the other did not; McNemar p: exact two-sided binomial test of those two counts. CP margin: each trial's
smallest signed distance of the capture point inside the true support polygon until its fall (negative:
outside; true: the simulated robot's, est.: the controller's estimate), median and 5th percentile over
the trials (— where no trial has it). See docs/batches.md.
"""
