"""Are the first study's ablations and harder cell still the final numerics? Re-run a few robots and compare.

For each batch directory of ``docs/results/study/ablations`` and ``docs/results/study/hard``, the batch's
own ``scenario.toml`` is run again for the first ``--robots`` trials of each of its cells, into a temporary
directory, and each new row is compared with the committed row of the same cell, trial and controller on
the fields that decide the reading: fell, fall time, task error, steps, the errors' hash, the smallest true
capture-point margin and the largest violation (a field the committed row does not have is not compared).
Writes ``OUT/spot_check.md``. Run from the repository root::

    .venv/bin/python docs/results/study2/spot_check.py --out docs/results/study2/earlier
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

FIELDS = [
    "fell",
    "fall_time_s",
    "task_error_mm",
    "steps",
    "errors_hash",
    "min_cp_margin_real_mm",
    "max_cp_violation_real_mm",
]
STUDY = Path("docs/results/study")


def rows(path: Path) -> list[dict[str, object]]:
    """The rows of a results.jsonl."""
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def check(batch: Path, robots: int, workers: int) -> tuple[int, list[str]]:
    """Re-run ``batch``'s first robots; the rows compared and the differences found."""
    old = {(r["cell_label"], r["trial"], r["controller"]): r for r in rows(batch / "results.jsonl")}
    cells = ",".join(sorted({str(k[0]) for k in old}))
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [str(Path(sys.executable).with_name("balance-harness")), "batch", str(batch / "scenario.toml")]
        cmd += [
            "--cells",
            cells,
            "--trials",
            str(robots),
            "--workers",
            str(workers),
            "--no-log",
            "--out",
            tmp,
        ]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        new = rows(Path(tmp) / "results.jsonl")
    diffs = []
    for r in new:
        o = old[(r["cell_label"], r["trial"], r["controller"])]
        for f in FIELDS:
            if f in o and o[f] != r.get(f):
                diffs.append(
                    f"{r['cell_label']} trial {r['trial']} {r['controller']}: {f} {o[f]} → {r.get(f)}"
                )
    return len(new), diffs


def main() -> None:
    """Check every ablation and harder-cell batch; write spot_check.md."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="directory for spot_check.md")
    ap.add_argument("--robots", type=int, default=3, help="trials per cell re-run (default 3)")
    ap.add_argument("--workers", type=int, default=2, help="batch workers (default 2)")
    a = ap.parse_args()
    batches = sorted((STUDY / "ablations").iterdir()) + sorted((STUDY / "hard").iterdir())
    lines = [
        "# The first study's ablations and harder cell, re-run on study 2's numerics",
        "",
        f"The first {a.robots} robots of every cell of each batch, re-run from its own scenario.toml and",
        f"compared with its committed rows on {', '.join(FIELDS)} (spot_check.py).",
        "",
        "| batch | rows | differing fields |",
        "|---|---:|---|",
    ]
    total = bad = 0
    for b in batches:
        n, diffs = check(b, a.robots, a.workers)
        total, bad = total + n, bad + len(diffs)
        lines.append(f"| {b.relative_to(STUDY)} | {n} | {'; '.join(diffs) or 'none'} |")
        print(lines[-1], flush=True)
    lines += ["", f"{total} rows re-run, {bad} differing fields.", ""]
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "spot_check.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
