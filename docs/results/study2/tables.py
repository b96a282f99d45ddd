"""Study 2's tables, computed from its batch directories: the numbers summary.md reads.

Writes ``docs/results/study2/tables.md``: the grid with 95 % Wilson intervals and the paper's robust beside
ours (Fisher's exact test, ours against the paper's 100 trials), the two new controllers' goals with their
intervals, the power cells, sensors and actuators, G1's reach cell, the push curves' J50 and the study's
time. The task-error goal's interval is a paired bootstrap over the robots (2000 resamples, seed 0): each
resample draws the cell's robots with replacement and takes each controller's mean task error over the
drawn robots that stood. Run from the repository root: ``.venv/bin/python docs/results/study2/tables.py``.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from balance_harness.analysis.paper_tables import PAPER_TABLES
from balance_harness.analysis.summary import mcnemar_exact_p, wilson_interval

HERE = Path(__file__).resolve().parent
FIVE = ["classic", "robust", "robust_plus", "robust_chance", "estimated"]
NEW = ["robust_chance", "estimated"]
TESTS = {"reach_far": "Test 1", "reach_fast": "Test 2"}
CELLS = ["m10_c10", "m10_c20", "m10_c40", "m20_c10", "m20_c20", "m20_c40"]
BOOT = 2000

Rows = list[dict[str, Any]]


def load(d: Path) -> Rows:
    """A batch directory's finished rows (status ok)."""
    rows = [json.loads(line) for line in (d / "results.jsonl").read_text().splitlines() if line.strip()]
    return [r for r in rows if r.get("status", "ok") == "ok"]


def by_cell(rows: Rows) -> dict[str, dict[str, dict[int, dict[str, Any]]]]:
    """``cell label → controller → trial index → row``."""
    out: dict[str, dict[str, dict[int, dict[str, Any]]]] = defaultdict(lambda: defaultdict(dict))
    for r in rows:
        out[r["cell_label"]][r["controller"]][int(r["trial"])] = r
    return out


def falls(k: int, n: int) -> str:
    """``k/n (lo–hi %)``, the 95 % Wilson interval."""
    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} ({100 * lo:.1f}–{100 * hi:.1f})"


def stood_mean(trials: dict[int, dict[str, Any]], keep: list[int] | None = None) -> float:
    """Mean task error [mm] of the trials that stood (of ``keep``, default all)."""
    ks = keep if keep is not None else list(trials)
    v = [
        trials[k]["task_error_mm"]
        for k in ks
        if not trials[k]["fell"] and trials[k]["task_error_mm"] is not None
    ]
    return float(np.mean(v)) if v else math.nan


def mm(x: float) -> str:
    """A length [mm] to 0.1 mm; — for none (every trial fell)."""
    return "—" if math.isnan(x) else f"{x:.1f}"


def fisher_p(a: int, n1: int, b: int, n2: int) -> float:
    """Two-sided Fisher exact p of ``a/n1`` against ``b/n2`` (tables as likely as the observed or less)."""
    k, n = a + b, n1 + n2

    def pmf(x: int) -> float:
        return math.comb(n1, x) * math.comb(n2, k - x) / math.comb(n, k)

    p0 = pmf(a)
    xs = range(max(0, k - n2), min(k, n1) + 1)
    return min(1.0, sum(pmf(x) for x in xs if pmf(x) <= p0 * (1 + 1e-9)))


def goal_gap(
    cell: dict[str, dict[int, dict[str, Any]]], ctrl: str, rng: np.random.Generator
) -> tuple[float, ...]:
    """Halfway(classic, robust) − ``ctrl``'s task error [mm], and its 95 % paired-bootstrap interval."""
    ks = sorted(set(cell["classic"]) & set(cell["robust"]) & set(cell[ctrl]))

    def gap(keep: list[int]) -> float:
        half = (stood_mean(cell["classic"], keep) + stood_mean(cell["robust"], keep)) / 2
        return half - stood_mean(cell[ctrl], keep)

    boots = [gap([ks[i] for i in rng.integers(0, len(ks), len(ks))]) for _ in range(BOOT)]
    lo, hi = np.nanpercentile(boots, [2.5, 97.5])
    half = (stood_mean(cell["classic"], ks) + stood_mean(cell["robust"], ks)) / 2
    return half, stood_mean(cell[ctrl], ks), gap(ks), float(lo), float(hi)


def grid_section(lines: list[str]) -> None:
    """The grid: falls with intervals and task errors, the paper's robust beside ours, the goals."""
    rng = np.random.default_rng(0)
    goals: dict[str, list[str]] = {c: [] for c in NEW}
    for test, title in TESTS.items():
        cells = by_cell(load(HERE / "grid" / test))
        paper = PAPER_TABLES[test]
        lines += [f"## The grid, {title} (`{test}`)", ""]
        lines += [
            "Falls/n (95 % Wilson interval, %) and the mean task error of the trials that stood [mm].",
            "",
        ]
        lines += ["| cell | " + " | ".join(FIVE) + " |", "|---|" + "---:|" * len(FIVE)]
        for c in CELLS:
            cell = cells[c]
            vals = []
            for ctrl in FIVE:
                t = cell[ctrl]
                k = sum(bool(r["fell"]) for r in t.values())
                vals.append(f"{falls(k, len(t))}; {mm(stood_mean(t))}")
            lines.append(f"| {c} | " + " | ".join(vals) + " |")
        lines += [
            "",
            f"Robust's falls against the paper's robust (HRP-2, 100 trials, Table {paper.number}):",
            "",
        ]
        lines += ["| cell | paper robust [%] | ours robust | Fisher p | paper classic [%] | ours classic |"]
        lines += ["|---|---:|---:|---:|---:|---:|"]
        for c in CELLS:
            m, e = float(c[1:3]), float(c[5:])
            prow = paper.row(m, e)
            assert prow is not None
            pr, pc = prow.results["robust"].falls_pct, prow.results["classic"].falls_pct
            rb, cl = cells[c]["robust"], cells[c]["classic"]
            kr, kc = sum(bool(r["fell"]) for r in rb.values()), sum(bool(r["fell"]) for r in cl.values())
            p = fisher_p(kr, len(rb), round(pr), 100)
            lines.append(f"| {c} | {pr:g} | {falls(kr, len(rb))} | {p:.2g} | {pc:g} | {falls(kc, len(cl))} |")
        lines.append("")
        for ctrl in NEW:
            for c in CELLS:
                cell = cells[c]
                t = cell[ctrl]
                k = sum(bool(r["fell"]) for r in t.values())
                entry = f"{title} {c}: falls {falls(k, len(t))}"
                if test == "reach_far":
                    half, mine, g, lo, hi = goal_gap(cell, ctrl, rng)
                    verdict = "within" if g >= 0 else "beyond"
                    entry += (
                        f"; task error {mine:.1f} mm, halfway {half:.1f} mm: {verdict} by {abs(g):.1f} mm "
                        f"(95 % interval of halfway − it: {lo:+.1f} to {hi:+.1f} mm)"
                    )
                goals[ctrl].append(entry)
    lines += ["## The new controllers' goals, cell by cell", ""]
    lines += [
        "0 falls in every cell; in Test 1, a task error at most halfway between classic's and robust's.",
        "",
    ]
    for ctrl in NEW:
        lines += [f"**{ctrl}**", ""] + [f"- {e}" for e in goals[ctrl]] + [""]


def pairs_section(lines: list[str]) -> None:
    """The power cells (20 %/40 mm): every controller against robust and classic, on the same robots."""
    lines += ["## Power: 20 %/40 mm, every robot of the cell", ""]
    lines += [
        "| test | controller | falls (95 %) | vs classic: it fell, classic not / classic fell, it not, p |"
    ]
    lines += ["|---|---|---:|---|"]
    for test, title in TESTS.items():
        cell = by_cell(load(HERE / "grid" / test))["m20_c40"]
        for ctrl in FIVE:
            t = cell[ctrl]
            k = sum(bool(r["fell"]) for r in t.values())
            ks = sorted(set(t) & set(cell["classic"]))
            b = sum(bool(t[i]["fell"]) and not cell["classic"][i]["fell"] for i in ks)
            c = sum(bool(cell["classic"][i]["fell"]) and not t[i]["fell"] for i in ks)
            vs = "—" if ctrl == "classic" else f"{b} / {c}, p = {mcnemar_exact_p(b, c):.2g}"
            lines.append(f"| {title} | {ctrl} | {falls(k, len(t))} | {vs} |")
    lines.append("")


def batch_table(lines: list[str], title: str, dirs: dict[str, Path]) -> None:
    """Falls with intervals and task errors of named batches, cell by cell."""
    lines += [f"## {title}", "", "| set-up, cell | " + " | ".join(FIVE) + " |", "|---|" + "---:|" * len(FIVE)]
    for name, d in dirs.items():
        if not (d / "results.jsonl").exists():
            lines.append(f"| {name} | not run |" + " |" * (len(FIVE) - 1))
            continue
        for c, cell in sorted(by_cell(load(d)).items()):
            vals = []
            for ctrl in FIVE:
                t = cell.get(ctrl, {})
                k = sum(bool(r["fell"]) for r in t.values())
                vals.append(f"{falls(k, len(t))}; {mm(stood_mean(t))}" if t else "—")
            lines.append(f"| {name}, {c} | " + " | ".join(vals) + " |")
    lines.append("")


def time_section(lines: list[str]) -> None:
    """The study's compute: trials, their summed wall time, trials per minute per worker, the throughput."""
    files = sorted(HERE.rglob("results.jsonl"))
    rows = [r for f in files for r in load(f.parent)]
    total = sum(float(r["wall_time_s"]) for r in rows)
    lines += ["## Time", ""]
    lines += [
        f"{len(rows)} trials in {len(files)} batches; their own wall times sum to {total / 3600:.2f} "
        "worker-hours,",
        f"{60 * len(rows) / total:.1f} trials per minute per worker, about {total / 7200:.2f} h on 2 workers",
        "(the batches' start-up and pool overhead not counted).",
        "",
    ]
    tp = HERE / "throughput" / "throughput.json"
    if tp.exists():
        t = json.loads(tp.read_text())
        lines.append(
            "Five controllers against three, per trial (throughput/throughput.md): median "
            f"{t['median_ratio']:.3f} "
            f"over {len(t['pairs'])} interleaved pairs of whole batches (target ≤ {t['target']}); "
            f"the trials' own wall times: {t['median_rows_ratio']:.3f}."
        )
    bench = HERE / "throughput" / "bench.json"
    if bench.exists():
        b = json.loads(bench.read_text())
        ref = b["reference_us"]
        lines.append(
            "The bench's reference_us in the same sitting (`throughput/bench.json`): "
            f"median {ref['median']:.1f} µs (p90 {ref['p90']:.1f} µs)."
        )
    lines.append("")


def main() -> None:
    """Write tables.md beside this script."""
    lines = ["# Study 2: the tables (written by tables.py from the batch directories)", ""]
    grid_section(lines)
    pairs_section(lines)
    batch_table(
        lines,
        "Sensors and actuators, Test 1 (falls; task error of those that stood [mm])",
        {"measured": HERE / "hardware" / "measured", "tracking": HERE / "hardware" / "tracking"},
    )
    batch_table(
        lines, "G1's reach (falls; task error of those that stood [mm])", {"g1_reach": HERE / "g1_reach"}
    )
    for robot in ("talos", "g1"):
        md = HERE / "push" / robot / "push_curves.md"
        lines += [f"## Pushes, {robot}: see push/{robot}/push_curves.md", ""]
        if not md.exists():
            lines += ["not run", ""]
    time_section(lines)
    (HERE / "tables.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
