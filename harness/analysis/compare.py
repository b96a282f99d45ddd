"""``balance-harness compare DIR_A DIR_B``: two batches of the same grid side by side, cell by cell.

For every cell both batches ran and every pair of controllers compared: falls ``k/n`` with their 95 %
Wilson interval, and the mean task error. Controllers are paired by name where both batches have it, or
as ``--controllers A_NAME B_NAME`` says (a lab's ``mine:make`` in A against ``classic`` in B). The two
batches need not share their true robots (e.g. before and after a change of the robot model), so by
default nothing is paired: read the intervals, not the difference of two counts.

With ``--paired`` (the same scenario grid and seed: an ablation against its baseline, or two controllers
run in two batches), only the trials both batches ran with the same cell, trial and seed (the same true
robot) are kept, and each row adds the discordant pairs (fell in A only, in B only) and McNemar's exact p.
Where nothing can be paired (no controller in common and no ``--controllers``, no common cell, other
seeds, another robot), it says why (:class:`balance_harness.errors.UsageError`, exit 2).
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from balance_harness.analysis import results, summary

#: a compared pair of controllers: (its name in batch A, its name in batch B)
ControllerPair = tuple[str, str]


def _names(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The controllers of some rows, in their first appearance's order."""
    return list(dict.fromkeys(str(r["controller"]) for r in rows))


def controller_pairs(
    rows_a: Sequence[dict[str, Any]],
    rows_b: Sequence[dict[str, Any]],
    given: Sequence[Sequence[str]] | None = None,
    dirs: tuple[str, str] = ("A", "B"),
) -> list[ControllerPair]:
    """The controllers compared: the ``given`` pairs (``--controllers``), else every name both batches have.

    Args:
        rows_a: the first batch's rows.
        rows_b: the second's.
        given: ``(name in A, name in B)`` pairs; None or empty: the names in common, A's order.
        dirs: the two batches' names in messages.

    Raises:
        UsageError: a given name that its batch does not have, a pair given twice, or no name in common
            (and none given); the message lists each batch's controllers.
    """
    from balance_harness.errors import UsageError

    names = (_names(rows_a), _names(rows_b))
    has = " and ".join(f"'{d}' has {', '.join(n)}" for d, n in zip(dirs, names, strict=True))
    if given:
        pairs = [(str(x), str(y)) for x, y in given]
        for pair in pairs:
            for side, (name, d, known) in enumerate(zip(pair, dirs, names, strict=True)):
                if name not in known:
                    raise UsageError(
                        f"--controllers {pair[0]} {pair[1]}: '{d}' has no controller {name!r} "
                        f"({'A' if side == 0 else 'B'}_NAME; {has})"
                    )
        dup = [p for i, p in enumerate(pairs) if p in pairs[:i]]
        if dup:
            raise UsageError(f"--controllers {dup[0][0]} {dup[0][1]} is given twice")
        return pairs
    common = [n for n in names[0] if n in names[1]]
    if not common:
        raise UsageError(
            f"no controller in common to compare: {has}. Name the two to pair with --controllers A_NAME "
            f"B_NAME (e.g. --controllers {names[0][0]} {names[1][0]})"
        )
    return [(n, n) for n in common]


def _trial_key(r: dict[str, Any]) -> tuple[float, float, int, int]:
    """A row's true robot: its cell (bounds), trial and seed."""
    return (float(r["mass_error_pct"]), float(r["com_error_mm"]), int(r["trial"]), int(r["seed"]))


def pair_rows(
    rows_a: Sequence[dict[str, Any]],
    rows_b: Sequence[dict[str, Any]],
    controllers: Sequence[ControllerPair] | None = None,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The rows of two batches restricted to the trials both ran: same cell, trial and seed (true robot).

    Args:
        rows_a: the first batch's result rows.
        rows_b: the second's.
        controllers: the compared pairs (:func:`controller_pairs`); None: the same name in both.

    Returns:
        ``(a, b)``: the matching rows, in the same order (A's), ``b[i]`` the trial of ``a[i]`` run by the
        controller paired with ``a[i]``'s.
    """
    if controllers is None:
        controllers = [(n, n) for n in _names(rows_a) if n in set(_names(rows_b))]
    partners: dict[str, list[str]] = {}
    for na, nb in controllers:
        partners.setdefault(na, []).append(nb)
    by_key = {(_trial_key(r), str(r["controller"])): r for r in rows_b}
    a: list[dict[str, Any]] = []
    b: list[dict[str, Any]] = []
    for r in rows_a:
        for nb in partners.get(str(r["controller"]), []):
            rb = by_key.get((_trial_key(r), nb))
            if rb is not None:
                a.append(r)
                b.append(rb)
    return a, b


def discordant_pairs(
    a: Sequence[dict[str, Any]], b: Sequence[dict[str, Any]]
) -> dict[tuple[float, float, str, str], summary.PairedStats]:
    """How often a trial fell in one batch only, and McNemar's exact p.

    Keyed by (mass, CoM, controller in A, controller in B).

    Args:
        a: paired rows of the first batch (:func:`pair_rows`); trials that errored are skipped.
        b: the second batch's, in the same order.
    """
    groups: dict[tuple[float, float, str, str], list[tuple[dict[str, Any], dict[str, Any]]]] = {}
    for ra, rb in zip(a, b, strict=True):
        if ra.get("status") == "ok" and rb.get("status") == "ok":
            k = (float(ra["mass_error_pct"]), float(ra["com_error_mm"]), ra["controller"], rb["controller"])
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


def _cell(r: dict[str, Any]) -> str:
    return str(r.get("cell_label") or f"m{float(r['mass_error_pct']):g}_c{float(r['com_error_mm']):g}")


def unpaired_reason(
    rows_a: Sequence[dict[str, Any]],
    rows_b: Sequence[dict[str, Any]],
    controllers: Sequence[ControllerPair],
    dirs: tuple[str, str] = ("A", "B"),
    seeds: tuple[Any, Any] = (None, None),
    paired: bool = True,
) -> str:
    """Why :func:`pair_rows` pairs nothing: no common cell, no common trial, or other seeds.

    With ``paired`` False: why the side-by-side table is empty.

    Args:
        rows_a: the first batch's rows.
        rows_b: the second's.
        controllers: the compared pairs.
        dirs: the batches' names in the message.
        seeds: their scenarios' ``uncertainty.seed`` (None: unknown).
        paired: the reason trials do not pair; False: the reason no cell has a compared pair.
    """
    ra = [r for r in rows_a if str(r["controller"]) in {x for x, _ in controllers}]
    rb = [r for r in rows_b if str(r["controller"]) in {y for _, y in controllers}]
    cells_a = {(float(r["mass_error_pct"]), float(r["com_error_mm"])): _cell(r) for r in ra}
    cells_b = {(float(r["mass_error_pct"]), float(r["com_error_mm"])): _cell(r) for r in rb}
    common = set(cells_a) & set(cells_b)
    if not common:
        la, lb = (", ".join(sorted(set(c.values()))) for c in (cells_a, cells_b))
        return f"'{dirs[0]}' and '{dirs[1]}' ran no cell in common ({dirs[0]}: {la}; {dirs[1]}: {lb})"
    if not paired:
        return f"no cell of '{dirs[0]}' and '{dirs[1]}' has both controllers of a compared pair"
    trials_b = {_trial_key(r)[:3]: r for r in rb}
    shared = [(r, trials_b[_trial_key(r)[:3]]) for r in ra if _trial_key(r)[:3] in trials_b]
    if not shared:
        return f"'{dirs[0]}' and '{dirs[1]}' ran no trial index in common in the cells both ran"
    x, y = shared[0]
    why = (
        f"the trials both ran have other seeds (e.g. {_cell(x)} trial {x['trial']}: seed {x['seed']} in "
        f"'{dirs[0]}', {y['seed']} in '{dirs[1]}'): not the same true robots"
    )
    if seeds[0] is not None and seeds[1] is not None and seeds[0] != seeds[1]:
        why += (
            f" (uncertainty.seed {seeds[0]} and {seeds[1]}; a batch with --set uncertainty.seed="
            f"{seeds[0]} would pair with '{dirs[0]}')"
        )
    return why


def side_by_side_markdown(
    a: Sequence[summary.CellSummary],
    b: Sequence[summary.CellSummary],
    label_a: str,
    label_b: str,
    pairs: dict[tuple[float, float, str, str], summary.PairedStats] | None = None,
    controllers: Sequence[ControllerPair] | None = None,
) -> str:
    """The Markdown table of two batches' summaries (the cells both have, the controllers compared).

    Args:
        a: the first batch's cell summaries (:func:`balance_harness.analysis.summary.summarize`).
        b: the second batch's.
        label_a: the first batch's column label.
        label_b: the second's.
        pairs: the discordant pairs of paired batches (:func:`discordant_pairs`), added as columns.
        controllers: the compared pairs (name in A, name in B); None: each cell's names both have. A pair
            of two names is labelled ``A_NAME vs B_NAME``.

    Returns:
        One row per (cell, compared pair).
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
        compared = controllers if controllers is not None else [(n, n) for n in sa.stats if n in sb.stats]
        for na, nb in compared:
            ca, cb = sa.stats.get(na), sb.stats.get(nb)
            if ca is None or cb is None:
                continue
            row = [
                f"{sa.mass_error_pct:g}",
                f"{sa.com_error_mm:g}",
                na if na == nb else f"{na} vs {nb}",
                _falls(ca),
                _falls(cb),
                _err(ca.task_error_mm),
                _err(cb.task_error_mm),
            ]
            if pairs is not None:
                ps = pairs.get((sa.mass_error_pct, sa.com_error_mm, na, nb))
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


def _stored_scenario(d: str) -> dict[str, Any]:
    """The batch's stored ``scenario.toml`` as plain TOML ({} when absent or unreadable).

    Its controllers are not imported: a lab's controller need not be importable to be compared.
    """
    try:
        data = tomllib.loads((Path(d) / "scenario.toml").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def _stored_seed(scenario: dict[str, Any]) -> Any:
    """A stored scenario's ``uncertainty.seed`` (None: not stored)."""
    unc = scenario.get("uncertainty")
    return unc.get("seed") if isinstance(unc, dict) else None


def cmd_compare(args: argparse.Namespace) -> int:
    """Print (and optionally write) the side-by-side table of two batch directories."""
    from balance_harness.errors import UsageError, check_out_file

    out = check_out_file(args.out) if args.out is not None else None
    dirs = (str(args.dir_a), str(args.dir_b))
    rows = []
    for d in dirs:
        path = Path(d) / results.RESULTS_FILE
        if not path.exists():
            raise UsageError(f"no {results.RESULTS_FILE} in '{d}'")
        try:
            rf = results.read_results(path)
        except results.ResultsError as exc:
            raise UsageError(str(exc)) from exc
        if not rf.rows:
            raise UsageError(f"'{path}' has no result rows")
        if rf.dropped_line is not None:
            print(f"note: {rf.dropped_note(path)}", file=sys.stderr)
        rows.append(rf.rows)
    compared = controller_pairs(rows[0], rows[1], args.controllers, dirs)
    pairs = None
    if args.paired:
        stored = [_stored_scenario(d) for d in dirs]
        robots = [s.get("robot", "talos") if s else None for s in stored]
        if None not in robots and robots[0] != robots[1]:
            raise UsageError(
                f"--paired: '{dirs[0]}' ran robot {robots[0]!r} and '{dirs[1]}' {robots[1]!r}: a seed draws "
                "another robot's errors, so no trial is the same true robot in both; compare without --paired"
            )
        a, b = pair_rows(rows[0], rows[1], compared)
        if not a:
            seeds = (_stored_seed(stored[0]), _stored_seed(stored[1]))
            raise UsageError(
                "--paired: no trial to pair: " + unpaired_reason(rows[0], rows[1], compared, dirs, seeds)
            )
        rows[0], rows[1] = a, b
        pairs = discordant_pairs(a, b)
    label_a, label_b = args.labels or (Path(args.dir_a).name, Path(args.dir_b).name)
    md = side_by_side_markdown(
        summary.summarize(rows[0]), summary.summarize(rows[1]), label_a, label_b, pairs, compared
    )
    if md.count("\n") <= 2:  # the header alone
        raise UsageError(unpaired_reason(rows[0], rows[1], compared, dirs, paired=False))
    if args.paired:
        md += "\n" + errors_note(rows[0], rows[1]) + "\n"
    print(md)
    if out is not None:
        out.write_text(md)
        print(f"wrote {out}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Register ``compare``."""
    p = sub.add_parser(
        "compare",
        help="two batches of one grid side by side (falls with CIs, task error; --paired: McNemar)",
        description="Two batch directories side by side, per cell and controller. Controllers are matched "
        "by name, or with --controllers A_NAME B_NAME. --paired keeps the trials both ran on the same true "
        "robot (cell, trial, seed) and adds the discordant pairs with McNemar's exact p.",
    )
    p.add_argument("dir_a", help="first batch directory")
    p.add_argument("dir_b", help="second batch directory")
    p.add_argument(
        "--labels", nargs=2, metavar=("A", "B"), help="column labels (default: the directory names)"
    )
    p.add_argument(
        "--controllers",
        nargs=2,
        action="append",
        metavar=("A_NAME", "B_NAME"),
        help="compare controller A_NAME of DIR_A with B_NAME of DIR_B (repeatable; default: every name both "
        "directories have), e.g. --controllers mine:make classic",
    )
    p.add_argument(
        "--paired",
        action="store_true",
        help="keep only the trials both batches ran on the same true robot (cell, trial, seed) and add the "
        "discordant pairs with McNemar's p (an ablation against its baseline, or two controllers' batches)",
    )
    p.add_argument("--out", help="also write the Markdown table to this file")
    p.set_defaults(func=cmd_compare)
