"""Batch reports: read ``results.jsonl``, tabulate per cell and controller, plot.

``balance-harness report DIR`` prints and writes ``DIR/summary.md``, ``DIR/summary.csv``,
``DIR/fall_rates.png``, ``DIR/task_error.png`` and ``DIR/falls_vs_com_shift.png``. The first Markdown
table has the layout of the paper's Tables 2-3 (Falls [%], Task Time [s], Task Error [mm] per controller
and cell); the second has what the paper lacks: the number of trials, a 95 % Wilson score interval on
each fall rate, the paired comparison of the first two controllers (trials where one fell and the other
did not, with an exact McNemar p-value), QP fallbacks and trial errors. A third table pools the cells by
the true robot's whole-body CoM shift (re-derived from each row's seed and bounds). See docs/batches.md
for every definition.

The parts: the rows (:mod:`balance_harness.analysis.results`), their statistics
(:mod:`balance_harness.analysis.summary`, :mod:`balance_harness.analysis.com_shift`), the text
(:mod:`balance_harness.analysis.tables`) and the plots (:mod:`balance_harness.analysis.plots`); this
module builds and writes the report of a batch directory and registers ``report``.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

from balance_harness.analysis.com_shift import ShiftBin, shift_bins
from balance_harness.analysis.paper_tables import PAPER_TABLES, PaperTable
from balance_harness.analysis.plots import plot_fall_rates, plot_falls_vs_shift, plot_task_error
from balance_harness.analysis.results import RESULTS_FILE, SCENARIO_FILE, ResultsError, read_results
from balance_harness.analysis.summary import CellSummary, _controllers, summarize
from balance_harness.analysis.tables import DEFINITIONS, shift_markdown, summary_csv, tables_markdown

__all__ = ["SCENARIO_FILE", "Report", "build_report", "write_report"]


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
        dropped_note: the sentence on a last line without its newline, left out ("" if none).
        shift_bins: falls per bin of the true CoM shift (empty without a stored scenario).
        shift_markdown: their table ("" without a stored scenario).
    """

    directory: Path
    title: str
    summaries: list[CellSummary]
    markdown: str
    csv: str
    n_rows: int
    dropped_note: str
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


def build_report(directory: str | Path, paper: PaperTable | None = None) -> Report:
    """Read ``DIR/results.jsonl`` and render the report (writes nothing).

    The rows are validated against the result schema and the stored scenario
    (:func:`balance_harness.analysis.results.read_results`).

    Raises:
        ResultsError: no results file, no rows, or a complete line that is not a valid row (naming the line
            and the field).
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
    note = rf.dropped_note(path)
    if note:
        md.append(f"Note: {note}.\n")
    md.append(tables_markdown(summaries, paper))
    if shift_md:
        md.append(shift_md)
    md.append("\n" + DEFINITIONS)
    md.append("\n![fall rates](fall_rates.png)\n\n![task error](task_error.png)\n")
    if shift_md:
        md.append("![falls against the true CoM shift](falls_vs_com_shift.png)\n")
    text, table = "\n".join(md), summary_csv(summaries)
    return Report(d, title, summaries, text, table, len(rf.rows), note, bins, shift_md)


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

    if Path(args.dir).exists() and not Path(args.dir).is_dir():
        raise UsageError(f"report '{args.dir}': a file, not a batch directory (one holding {RESULTS_FILE})")
    paper = None
    if args.paper is not None:
        paper = next(t for t in PAPER_TABLES.values() if t.number == args.paper)
    try:
        rep = write_report(args.dir, paper, plots=not args.no_plots)
    except ResultsError as exc:
        raise UsageError(str(exc)) from exc
    if rep.dropped_note:
        print(f"note: {rep.dropped_note}", file=sys.stderr)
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
