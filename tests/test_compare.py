"""The side-by-side table of two batches, and every controller pair of a report."""

import json

from balance_harness.analysis import summary, tables
from balance_harness.analysis.compare import side_by_side_markdown
from balance_harness.cli.main import main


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
    md = side_by_side_markdown(summary.summarize(a), summary.summarize(b), "old", "new")
    lines = [ln for ln in md.splitlines() if ln.startswith("| 10 |")]
    assert len(lines) == 2  # robust_plus is only in b
    assert "| classic | 3/10 (10.8–60.3) | 1/20 (0.9–23.6) | 14.5 | 19.5 |" in lines[0]
    for d, rows in (("a", a), ("b", b)):
        (tmp_path / d).mkdir()
        (tmp_path / d / "results.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "c.md")]) == 0
    assert (tmp_path / "c.md").read_text() == side_by_side_markdown(
        summary.summarize(a), summary.summarize(b), "a", "b"
    )
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "nope")]) == 2
    assert "no results.jsonl" in capsys.readouterr().err


def test_every_pair_of_controllers_is_counted():
    rows = _rows({"classic": 4, "robust": 1, "robust_plus": 0}, 10)
    (s,) = summary.summarize(rows)
    assert [(p.a, p.b) for p in s.pairs] == [
        ("classic", "robust"),
        ("classic", "robust_plus"),
        ("robust", "robust_plus"),
    ]
    p = s.pairs[0]
    assert (p.n_pairs, p.a_only, p.b_only, p.both) == (10, 3, 0, 1)
    assert s.paired is s.pairs[0]
    md = tables.pairs_markdown([s])
    assert "| 10 | 20 | robust | robust_plus | 10 | 1 | 0 | 0 | 1 |" in md


def test_paired_keeps_the_shared_trials_and_counts_discordant_pairs(tmp_path, capsys):
    from balance_harness.analysis.compare import discordant_pairs, pair_rows

    base = _rows({"classic": 2, "robust": 0}, 10)  # trials 0, 1 fall (classic)
    abl = _rows({"classic": 5, "robust": 0}, 6)  # 6 of the 10 trials; 0–4 fall
    abl[7]["seed"] = 999  # robust trial 1: another true robot, so not a pair
    a, b = pair_rows(base, abl)
    assert len(a) == len(b) == 11
    assert all(
        (x["trial"], x["controller"], x["seed"]) == (y["trial"], y["controller"], y["seed"])
        for x, y in zip(a, b, strict=True)
    )
    pairs = discordant_pairs(a, b)
    c = pairs[(10.0, 20.0, "classic")]
    assert (c.n_pairs, c.a_only, c.b_only, c.both) == (6, 0, 3, 2)
    assert c.p_value == summary.mcnemar_exact_p(0, 3) == 0.25
    assert pairs[(10.0, 20.0, "robust")].n_pairs == 5
    for d, rows in (("base", base), ("abl", abl)):
        (tmp_path / d).mkdir()
        (tmp_path / d / "results.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    assert main(["compare", str(tmp_path / "base"), str(tmp_path / "abl"), "--paired"]) == 0
    out = capsys.readouterr().out
    assert "| classic | 2/6 (9.7–70.0) | 5/6 (43.6–97.0) | 12.5 | 12.5 | 0 | 3 | 0.25 |" in out
    assert "All 11 pairs have the same sampled errors" in out
    from balance_harness.analysis.compare import errors_note

    b[0] = dict(b[0], errors_hash="other")
    assert errors_note(a, b).startswith("1 of 11 pairs have different sampled errors")
    other = _rows({"classic": 0}, 3)
    for r in other:
        r["seed"] += 1000
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "results.jsonl").write_text("\n".join(json.dumps(r) for r in other) + "\n")
    assert main(["compare", str(tmp_path / "base"), str(tmp_path / "other"), "--paired"]) == 2
    assert "share no trial" in capsys.readouterr().err
