"""``balance-harness compare DIR_A DIR_B``: two batches of the same grid side by side, cell by cell.

For every cell and controller both batches have: falls ``k/n`` with their 95 % Wilson interval, and the
mean task error. The two batches need not share their true robots (e.g. before and after a change of the
robot model), so nothing is paired: read the intervals, not the difference of two counts.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from harness import report


def side_by_side_markdown(
    a: Sequence[report.CellSummary], b: Sequence[report.CellSummary], label_a: str, label_b: str
) -> str:
    """The Markdown table of two batches' summaries (cells and controllers present in both).

    Args:
        a: the first batch's cell summaries (:func:`harness.report.summarize`).
        b: the second batch's.
        label_a: the first batch's column label.
        label_b: the second's.

    Returns:
        One row per (cell, controller).
    """
    by_cell = {(s.mass_error_pct, s.com_error_mm): s for s in b}
    header = [
        "Max Mass Error [%]",
        "Max CoM Error [mm]",
        "controller",
        f"{label_a} falls/n (95% CI [%])",
        f"{label_b} falls/n (95% CI [%])",
        f"{label_a} task error [mm]",
        f"{label_b} task error [mm]",
    ]
    body = []
    for sa in a:
        sb = by_cell.get((sa.mass_error_pct, sa.com_error_mm))
        if sb is None:
            continue
        for ctrl, ca in sa.stats.items():
            cb = sb.stats.get(ctrl)
            if cb is None:
                continue
            body.append(
                [
                    f"{sa.mass_error_pct:g}",
                    f"{sa.com_error_mm:g}",
                    ctrl,
                    _falls(ca),
                    _falls(cb),
                    _err(ca.task_error_mm),
                    _err(cb.task_error_mm),
                ]
            )
    lines = ["| " + " | ".join(header) + " |", "|" + "---:|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    return "\n".join(lines) + "\n"


def _falls(c: report.ControllerStats) -> str:
    lo, hi = report.wilson_interval(c.falls, c.n)
    return f"{c.falls}/{c.n} ({100 * lo:.1f}–{100 * hi:.1f})"


def _err(x: float | None) -> str:
    return "–" if x is None else f"{x:.1f}"


def cmd_compare(args: argparse.Namespace) -> int:
    """Print (and optionally write) the side-by-side table of two batch directories."""
    from harness.errors import UsageError

    sums = []
    for d in (args.dir_a, args.dir_b):
        path = Path(d) / report.RESULTS_FILE
        if not path.exists():
            raise UsageError(f"no {report.RESULTS_FILE} in '{d}'")
        try:
            rf = report.read_results(path)
        except report.ResultsError as exc:
            raise UsageError(str(exc)) from exc
        if not rf.rows:
            raise UsageError(f"'{path}' has no result rows")
        sums.append(report.summarize(rf.rows))
    label_a, label_b = args.labels or (Path(args.dir_a).name, Path(args.dir_b).name)
    md = side_by_side_markdown(sums[0], sums[1], label_a, label_b)
    print(md)
    if args.out:
        Path(args.out).write_text(md)
        print(f"wrote {args.out}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Register ``compare``."""
    p = sub.add_parser("compare", help="two batches of one grid side by side (falls with CIs, task error)")
    p.add_argument("dir_a", help="first batch directory")
    p.add_argument("dir_b", help="second batch directory")
    p.add_argument(
        "--labels", nargs=2, metavar=("A", "B"), help="column labels (default: the directory names)"
    )
    p.add_argument("--out", help="also write the Markdown table to this file")
    p.set_defaults(func=cmd_compare)
