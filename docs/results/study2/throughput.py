"""Study 2's throughput: the five-controller grid's wall time per trial against the three-controller one.

One cell of each test (``--cell``, default 20 %/40 mm) is run as a batch of ``--robots`` paired robots,
with the paper's three controllers and with all five, in turn: per test and repeat, a three-controller run
and a five-controller run, the order alternating between repeats so that a drift of the machine's speed
weighs on both alike. Each run is a fresh batch directory (``balance-harness batch``, ``--no-log``), timed as
a whole process [s]. The wall time per trial is the run's wall time over its trials; the ratio is the
five-controller run's over the three-controller run's of the same pair. The rows' own ``wall_time_s``
(the trials alone, without start-up) give a second ratio.

Writes ``OUT/throughput.json`` and ``OUT/throughput.md``. Usage, from the repository root::

    .venv/bin/python docs/results/study2/throughput.py --out docs/results/study2/throughput
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

THREE = ["classic", "robust", "robust_plus"]
FIVE = [*THREE, "robust_chance", "estimated"]
#: the two new controllers get the scenarios' 5 mm capture-point margin (run.sh's FIVE)
MARGINS = ["controllers.robust_chance.cp_margin=0.005", "controllers.estimated.cp_margin=0.005"]
TESTS = ["reach_far", "reach_fast"]
TARGET = 1.10  # issue 38: at most 1.10x per trial


def run(test: str, controllers: list[str], cell: str, robots: int, workers: int) -> dict[str, float]:
    """One batch in a fresh directory: its wall time [s], trials and summed row wall times [s]."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [str(Path(sys.executable).with_name("balance-harness")), "batch", f"scenarios/{test}.toml"]
        cmd += ["--cells", cell, "--trials", str(robots), "--workers", str(workers), "--no-log", "--out", tmp]
        for c in controllers:
            cmd += ["--controller", c]
        for s in MARGINS if "robust_chance" in controllers else []:  # a table of its own adds a controller
            cmd += ["--set", s]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        rows = [json.loads(line) for line in (Path(tmp) / "results.jsonl").read_text().splitlines()]
    if len(rows) != robots * len(controllers) or any(r.get("status", "ok") != "ok" for r in rows):
        raise SystemExit(f"{test} ({len(controllers)} controllers): {len(rows)} rows, or a failed trial")
    return {
        "wall_s": wall,
        "trials": len(rows),
        "rows_wall_s": sum(r["wall_time_s"] for r in rows),
        "per_trial_s": wall / len(rows),
        "rows_per_trial_s": sum(r["wall_time_s"] for r in rows) / len(rows),
    }


def main() -> None:
    """Run the pairs, then write throughput.json and throughput.md."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="directory for throughput.json and .md")
    ap.add_argument("--cell", default="m20_c40", help="grid cell of each test (default m20_c40)")
    ap.add_argument("--robots", type=int, default=20, help="paired robots per run (default 20)")
    ap.add_argument("--repeats", type=int, default=3, help="pairs of runs per test (default 3)")
    ap.add_argument("--workers", type=int, default=2, help="batch workers (default 2)")
    a = ap.parse_args()
    pairs: list[dict[str, object]] = []
    for rep in range(a.repeats):
        for test in TESTS:
            order = [THREE, FIVE] if rep % 2 == 0 else [FIVE, THREE]
            got = {len(c): run(test, c, a.cell, a.robots, a.workers) for c in order}
            pair = {
                "test": test,
                "repeat": rep,
                "three": got[3],
                "five": got[5],
                "ratio": got[5]["per_trial_s"] / got[3]["per_trial_s"],
                "rows_ratio": got[5]["rows_per_trial_s"] / got[3]["rows_per_trial_s"],
            }
            pairs.append(pair)
            print(f"{test} repeat {rep}: five/three per trial {pair['ratio']:.3f}", flush=True)
    ratios = [float(p["ratio"]) for p in pairs]  # type: ignore[arg-type]
    rows_ratios = [float(p["rows_ratio"]) for p in pairs]  # type: ignore[arg-type]
    result = {
        "cell": a.cell,
        "robots": a.robots,
        "repeats": a.repeats,
        "workers": a.workers,
        "target": TARGET,
        "median_ratio": statistics.median(ratios),
        "median_rows_ratio": statistics.median(rows_ratios),
        "per_test_median_ratio": {
            t: statistics.median(float(p["ratio"]) for p in pairs if p["test"] == t)  # type: ignore[arg-type]
            for t in TESTS
        },
        "pairs": pairs,
    }
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "throughput.json").write_text(json.dumps(result, indent=1) + "\n")
    lines = [
        "# Throughput: five controllers against three, per trial",
        "",
        f"Cell {a.cell} of each test, {a.robots} paired robots per run, {a.workers} workers, "
        f"{a.repeats} pairs of runs per test in turn (order alternating).",
        "Wall time of the whole batch process over its trials; 'rows only': the trials' own wall times.",
        "",
        "| test | repeat | three [s/trial] | five [s/trial] | five/three | rows only |",
        "|---|---|---|---|---|---|",
    ]
    for p in pairs:
        three, five = p["three"], p["five"]
        assert isinstance(three, dict) and isinstance(five, dict)
        lines.append(
            f"| {p['test']} | {p['repeat']} | {three['per_trial_s']:.3f} | {five['per_trial_s']:.3f} "
            f"| {p['ratio']:.3f} | {p['rows_ratio']:.3f} |"
        )
    verdict = "met" if result["median_ratio"] <= TARGET else "not met"
    lines += [
        "",
        f"Median five/three per trial: **{result['median_ratio']:.3f}** (target ≤ {TARGET}: {verdict}); "
        f"rows' own wall times: {result['median_rows_ratio']:.3f}.",
        "",
    ]
    (a.out / "throughput.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
