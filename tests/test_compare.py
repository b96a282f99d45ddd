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
                    qp_relaxed=0, cell_label=f"m{m:g}_c{c:g}",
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
    c = tmp_path / "c.md"
    for out, msg in (
        (c / "x.md", f"--out '{c / 'x.md'}': '{c}' is a file, not a directory, so it cannot hold 'x.md'"),
        (tmp_path, f"--out '{tmp_path}' is a directory: give a file path"),
    ):
        assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(out)]) == 2
        err = capsys.readouterr()
        assert err.err == f"error: {msg}\n" and not err.out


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
    c = pairs[(10.0, 20.0, "classic", "classic")]
    assert (c.n_pairs, c.a_only, c.b_only, c.both) == (6, 0, 3, 2)
    assert c.p_value == summary.mcnemar_exact_p(0, 3) == 0.25
    assert pairs[(10.0, 20.0, "robust", "robust")].n_pairs == 5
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
    err = capsys.readouterr().err
    assert (
        "--paired: no trial to pair: the trials both ran have other seeds (e.g. m10_c20 trial 0: seed 100 in"
        in err
        and "not the same true robots" in err
    )


def _write(d, rows, scenario=None):
    d.mkdir()
    (d / "results.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    if scenario is not None:
        (d / "scenario.toml").write_text(scenario)
    return d.name  # the tests run in tmp_path: the messages name it so


def test_two_controllers_of_two_batches_pair_by_trial_and_seed(tmp_path, capsys, monkeypatch):
    """A lab's controller in one batch, classic in another, the same true robots: paired by cell, trial and
    seed once --controllers names the two; without it, a clear error instead of an empty table."""
    monkeypatch.chdir(tmp_path)
    mine = _rows({"mine:make": 6}, 10)  # trials 0–5 fall
    classic = _rows({"classic": 1, "robust": 0}, 10)  # trial 0 falls
    a, b = _write(tmp_path / "A", mine), _write(tmp_path / "B", classic)
    for extra in ([], ["--paired"]):
        assert main(["compare", a, b, *extra]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: no controller in common to compare: 'A' has mine:make and 'B' has " \
            "classic, robust. Name the two to pair with --controllers A_NAME B_NAME (e.g. --controllers " \
            "mine:make classic)")  # fmt: skip
    assert main(["compare", a, b, "--paired", "--controllers", "mine:make", "classic"]) == 0
    out = capsys.readouterr().out
    assert "| 10 | 20 | mine:make vs classic | 6/10 (31.3–83.2) | 1/10 (1.8–40.4) | 14.5 | 14.5 | 5 | 0 | " \
        "0.0625 |" in out  # fmt: skip
    assert "McNemar p" in out and "All 10 pairs have the same sampled errors" in out
    # the pairs are the same trials and seeds, the controllers those named
    from balance_harness.analysis.compare import controller_pairs, pair_rows

    pa, pb = pair_rows(mine, classic, controller_pairs(mine, classic, [("mine:make", "classic")]))
    assert [(x["trial"], x["seed"], y["controller"]) for x, y in zip(pa, pb, strict=True)] == [
        (k, 100 + k, "classic") for k in range(10)
    ]
    # two pairs at once, and the unpaired table
    assert main(["compare", a, b, "--controllers", "mine:make", "classic", "--controllers", "mine:make",
                 "robust"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "| mine:make vs classic |" in out and "| mine:make vs robust | 6/10" in out
    assert main(["compare", a, b, "--controllers", "classic", "classic"]) == 2
    assert (
        "--controllers classic classic: 'A' has no controller 'classic' (A_NAME;" in capsys.readouterr().err
    )
    assert main(["compare", a, b, "--controllers", "mine:make", "mpc"]) == 2
    assert "'B' has no controller 'mpc' (B_NAME; 'A' has mine:make and 'B' has classic, robust)" in (
        capsys.readouterr().err
    )


def test_what_cannot_pair_says_why(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    base = _rows({"classic": 2}, 4, cell=1)  # cell 1 of the default grid: m10_c20
    a = _write(tmp_path / "a", base, 'robot = "talos"\n[uncertainty]\nseed = 0\n')
    # another robot: the same seeds are other true robots
    romeo = _write(tmp_path / "romeo", base, 'robot = "romeo"\n[uncertainty]\nseed = 0\n')
    assert main(["compare", a, romeo, "--paired"]) == 2
    assert "ran robot 'talos' and " in capsys.readouterr().err
    assert main(["compare", a, romeo]) == 0  # side by side, unpaired: allowed
    capsys.readouterr()
    # another scenario seed
    other = _rows({"classic": 2}, 4, cell=1)
    for r in other:
        r["seed"] += 7
    s7 = _write(tmp_path / "s7", other, 'robot = "talos"\n[uncertainty]\nseed = 7\n')
    assert main(["compare", a, s7, "--paired"]) == 2
    err = capsys.readouterr().err
    assert "other seeds" in err and "(uncertainty.seed 0 and 7; a batch with --set uncertainty.seed=0" in err
    # no cell in common, paired or not
    far = _write(tmp_path / "far", _rows({"classic": 0}, 4, cell=5, m=20.0, c=40.0))
    for extra in ([], ["--paired"]):
        assert main(["compare", a, far, *extra]) == 2
        assert "'a' and 'far' ran no cell in common (a: m10_c20; far: m20_c40)" in capsys.readouterr().err
    # other trial indices of the same cell
    later = _rows({"classic": 0}, 8, cell=1)[4:]
    lt = _write(tmp_path / "later", later)
    assert main(["compare", a, lt, "--paired"]) == 2
    assert "ran no trial index in common in the cells both ran" in capsys.readouterr().err
