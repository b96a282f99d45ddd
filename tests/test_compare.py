"""The side-by-side table of two batches, and every controller pair of a report."""

import json

from harness import report
from harness.cli import main
from harness.compare import side_by_side_markdown


def _rows(falls_by_ctrl, n, cell=0, m=10.0, c=20.0):
    out = []
    for ctrl, falls in falls_by_ctrl.items():
        for k in range(n):
            out.append(
                dict(
                    controller=ctrl, cell=cell, trial=k, seed=100 + k, mass_error_pct=m, com_error_mm=c,
                    fell=k < falls, status="ok", task_error_mm=10.0 + k, task_time_s=None, qp_failures=0,
                    qp_relaxed=0, cell_label="m10_c20",
                )
            )  # fmt: skip
    return out


def test_side_by_side_has_both_counts_and_intervals(tmp_path, capsys):
    a = _rows({"classic": 3, "robust": 0}, 10)
    b = _rows({"classic": 1, "robust": 0, "robust_plus": 0}, 20)
    md = side_by_side_markdown(report.summarize(a), report.summarize(b), "old", "new")
    lines = [ln for ln in md.splitlines() if ln.startswith("| 10 |")]
    assert len(lines) == 2  # robust_plus is only in b
    assert "| classic | 3/10 (10.8–60.3) | 1/20 (0.9–23.6) | 14.5 | 19.5 |" in lines[0]
    for d, rows in (("a", a), ("b", b)):
        (tmp_path / d).mkdir()
        (tmp_path / d / "results.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "c.md")]) == 0
    assert (tmp_path / "c.md").read_text() == side_by_side_markdown(
        report.summarize(a), report.summarize(b), "a", "b"
    )
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "nope")]) == 2
    assert "no results.jsonl" in capsys.readouterr().err


def test_every_pair_of_controllers_is_counted():
    rows = _rows({"classic": 4, "robust": 1, "robust_plus": 0}, 10)
    (s,) = report.summarize(rows)
    assert [(p.a, p.b) for p in s.pairs] == [
        ("classic", "robust"),
        ("classic", "robust_plus"),
        ("robust", "robust_plus"),
    ]
    p = s.pairs[0]
    assert (p.n_pairs, p.a_only, p.b_only, p.both) == (10, 3, 0, 1)
    assert s.paired is s.pairs[0]
    md = report.pairs_markdown([s])
    assert "| 10 | 20 | robust | robust_plus | 10 | 1 | 0 | 0 | 1 |" in md
