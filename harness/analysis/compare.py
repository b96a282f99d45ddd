"""``balance-harness compare DIR_A DIR_B``: two batches of the same grid side by side, cell by cell.

For every cell and controller both batches have: falls ``k/n`` with their 95 % Wilson interval, and the
mean task error. The two batches need not share their true robots (e.g. before and after a change of the
robot model), so by default nothing is paired: read the intervals, not the difference of two counts.

With ``--paired`` (an ablation against its baseline: the same scenario grid and seed, one change), only
the trials both batches ran on the same true-robot seed are kept, and each row adds the discordant pairs
(fell in A only, in B only) and McNemar's exact p.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from balance_harness.analysis import results, summary


def pair_rows(
    rows_a: Sequence[dict[str, Any]], rows_b: Sequence[dict[str, Any]]
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The rows of two batches restricted to the trials both ran: same cell, trial, controller and seed.

    Args:
        rows_a: the first batch's result rows.
        rows_b: the second's.

    Returns:
        ``(a, b)``: the matching rows, in the same order.
    """

    def key(r: dict[str, Any]) -> tuple[float, float, int, str, int]:
        return (r["mass_error_pct"], r["com_error_mm"], r["trial"], r["controller"], r["seed"])

    by_key = {key(r): r for r in rows_b}
    a = [r for r in rows_a if key(r) in by_key]
    return a, [by_key[key(r)] for r in a]


def discordant_pairs(
    a: Sequence[dict[str, Any]], b: Sequence[dict[str, Any]]
) -> dict[tuple, summary.PairedStats]:
    """Per (mass, CoM, controller): how often a trial fell in one batch only, and McNemar's exact p.

    Args:
        a: paired rows of the first batch (:func:`pair_rows`); trials that errored are skipped.
        b: the second batch's, in the same order.
    """
    groups: dict[tuple, list[tuple[dict[str, Any], dict[str, Any]]]] = {}
    for ra, rb in zip(a, b, strict=True):
        if ra.get("status") == "ok" and rb.get("status") == "ok":
            k = (ra["mass_error_pct"], ra["com_error_mm"], ra["controller"])
            groups.setdefault(k, []).append((ra, rb))
    return {k: summary.paired_stats(g, "A", "B") for k, g in groups.items()}


def errors_note(a: Sequence[dict[str, Any]], b: Sequence[dict[str, Any]]) -> str:
    """How many paired rows drew other errors from their shared seed (their ``errors_hash`` differs).

    Expected for an ablation that changes the errors (``uncertainty.exact_com_links``) or the robot's
    link set; then the pairs are the same seeds, not the same true robots.
    """
    differ = sum(ra.get("errors_hash") != rb.get("errors_hash") for ra, rb in zip(a, b, strict=True))
    if not differ:
        return f"All {len(a)} pairs have the same sampled errors (errors_hash): the same true robots."
    return (
        f"{differ} of {len(a)} pairs have different sampled errors (errors_hash) from the same seed: "
        "the same draws of another error model or link set, not the same true robots."
    )


def side_by_side_markdown(
    a: Sequence[summary.CellSummary],
    b: Sequence[summary.CellSummary],
    label_a: str,
    label_b: str,
    pairs: dict[tuple, summary.PairedStats] | None = None,
) -> str:
    """The Markdown table of two batches' summaries (cells and controllers present in both).

    Args:
        a: the first batch's cell summaries (:func:`balance_harness.analysis.summary.summarize`).
        b: the second batch's.
        label_a: the first batch's column label.
        label_b: the second's.
        pairs: the discordant pairs of paired batches (:func:`discordant_pairs`), added as columns.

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
    if pairs is not None:
        header += [f"fell with {label_a} only", f"fell with {label_b} only", "McNemar p"]
    body = []
    for sa in a:
        sb = by_cell.get((sa.mass_error_pct, sa.com_error_mm))
        if sb is None:
            continue
        for ctrl, ca in sa.stats.items():
            cb = sb.stats.get(ctrl)
            if cb is None:
                continue
            row = [
                f"{sa.mass_error_pct:g}",
                f"{sa.com_error_mm:g}",
                ctrl,
                _falls(ca),
                _falls(cb),
                _err(ca.task_error_mm),
                _err(cb.task_error_mm),
            ]
            if pairs is not None:
                ps = pairs.get((sa.mass_error_pct, sa.com_error_mm, ctrl))
                row += ["–"] * 3 if ps is None else [str(ps.a_only), str(ps.b_only), f"{ps.p_value:.3g}"]
            body.append(row)
    lines = ["| " + " | ".join(header) + " |", "|" + "---:|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    return "\n".join(lines) + "\n"


def _falls(c: summary.ControllerStats) -> str:
    lo, hi = summary.wilson_interval(c.falls, c.n)
    return f"{c.falls}/{c.n} ({100 * lo:.1f}–{100 * hi:.1f})"


def _err(x: float | None) -> str:
    return "–" if x is None else f"{x:.1f}"


def cmd_compare(args: argparse.Namespace) -> int:
    """Print (and optionally write) the side-by-side table of two batch directories."""
    from balance_harness.errors import UsageError

    rows = []
    for d in (args.dir_a, args.dir_b):
        path = Path(d) / results.RESULTS_FILE
        if not path.exists():
            raise UsageError(f"no {results.RESULTS_FILE} in '{d}'")
        try:
            rf = results.read_results(path)
        except results.ResultsError as exc:
            raise UsageError(str(exc)) from exc
        if not rf.rows:
            raise UsageError(f"'{path}' has no result rows")
        rows.append(rf.rows)
    pairs = None
    if args.paired:
        rows[0], rows[1] = pair_rows(rows[0], rows[1])
        if not rows[0]:
            raise UsageError(
                f"--paired: '{args.dir_a}' and '{args.dir_b}' share no trial (same cell, trial, controller "
                "and seed)"
            )
        pairs = discordant_pairs(rows[0], rows[1])
    label_a, label_b = args.labels or (Path(args.dir_a).name, Path(args.dir_b).name)
    md = side_by_side_markdown(
        summary.summarize(rows[0]), summary.summarize(rows[1]), label_a, label_b, pairs
    )
    if args.paired:
        md += "\n" + errors_note(rows[0], rows[1]) + "\n"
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
    p.add_argument(
        "--paired",
        action="store_true",
        help="keep only the trials both batches ran on the same true robot (cell, trial, controller, seed) "
        "and add the discordant pairs with McNemar's p (an ablation against its baseline)",
    )
    p.add_argument("--out", help="also write the Markdown table to this file")
    p.set_defaults(func=cmd_compare)
