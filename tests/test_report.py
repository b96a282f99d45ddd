import csv
import io
import json
from pathlib import Path

import pytest

from balance_harness.analysis import com_shift, report
from balance_harness.analysis.paper_tables import PAPER_TABLES, TABLE_2, TABLE_3
from balance_harness.analysis.summary import mcnemar_exact_p
from balance_harness.batches import batch
from balance_harness.batches.batch import run_batch, serial_executor
from balance_harness.cli.main import main
from balance_harness.trial.scenario import loads
from tests.fake_trial import fake_trial
from tests.test_summary import hand_wilson

SCENARIO_TOML = """\
name = "fake-report"
duration = 1.0
[uncertainty]
mass_error_pct = [10.0, 20.0]
com_error_mm = [10.0, 40.0]
trials = 25
seed = 3
"""


def test_paper_tables_are_the_papers():
    assert PAPER_TABLES == {"reach_far": TABLE_2, "reach_fast": TABLE_3}
    assert [(r.mass_error_pct, r.com_error_mm) for r in TABLE_2.rows] == [
        (10, 10),
        (10, 20),
        (10, 40),
        (20, 10),
        (20, 20),
        (20, 40),
    ]
    r = TABLE_2.row(20, 20)
    assert r is not None
    assert (r.results["classic"].falls_pct, r.results["robust"].task_time_s) == (49, 4.55)
    assert TABLE_2.row(20, 40).results["robust"].task_error_mm == 122
    assert TABLE_3.row(10, 10).results["classic"].task_time_s == 3.94
    assert [r.results["robust"].falls_pct for r in TABLE_3.rows] == [0, 2, 0, 0, 0, 0]
    assert TABLE_3.row(30, 10) is None


@pytest.fixture(scope="module")
def batch_dir(tmp_path_factory):
    import os

    d = tmp_path_factory.mktemp("rep")
    s = loads(SCENARIO_TOML)
    old = os.environ.get("FAKE_TRIAL_FAIL")
    os.environ["FAKE_TRIAL_FAIL"] = "1:4:robust,2:0:classic"
    try:
        run_batch(s, d, trial_fn=fake_trial, executor=serial_executor, progress=False, log=False)
    finally:
        if old is None:
            del os.environ["FAKE_TRIAL_FAIL"]
        else:
            os.environ["FAKE_TRIAL_FAIL"] = old
    return d


def _recompute(rows, cell, ctrl):
    """Statistics of one cell and controller straight from the JSON rows."""
    mine = [r for r in rows if r["cell"] == cell and r["controller"] == ctrl]
    ok = [r for r in mine if r["status"] == "ok"]
    times = [r["task_time_s"] for r in ok if r["task_time_s"] is not None]
    errs = [r["task_error_mm"] for r in ok if r["task_error_mm"] is not None]
    return {
        "n": len(ok),
        "falls": sum(r["fell"] for r in ok),
        "task_time_s": sum(times) / len(times),
        "n_task_time": len(times),
        "task_error_mm": sum(errs) / len(errs),
        "qp_failures": sum(r["qp_failures"] for r in ok),
        "qp_relaxed": sum(r["qp_relaxed"] for r in ok),
        "errors": len(mine) - len(ok),
    }


def test_report_numbers_recomputed_from_results(batch_dir, capsys):
    assert main(["report", str(batch_dir)]) == 0
    printed = capsys.readouterr().out
    rows = [json.loads(line) for line in (batch_dir / "results.jsonl").read_text().splitlines()]
    table = list(csv.DictReader(io.StringIO((batch_dir / "summary.csv").read_text())))
    assert [int(t["cell"]) for t in table] == [0, 1, 2, 3]
    for t in table:
        cell = int(t["cell"])
        for ctrl in ("classic", "robust"):
            exp = _recompute(rows, cell, ctrl)
            assert int(t[f"{ctrl}_n"]) == exp["n"]
            assert int(t[f"{ctrl}_falls"]) == exp["falls"]
            assert float(t[f"{ctrl}_falls_pct"]) == pytest.approx(100 * exp["falls"] / exp["n"])
            lo, hi = hand_wilson(exp["falls"], exp["n"], z=1.959963984540054)
            assert float(t[f"{ctrl}_falls_ci_lo_pct"]) == pytest.approx(100 * max(0.0, lo))
            assert float(t[f"{ctrl}_falls_ci_hi_pct"]) == pytest.approx(100 * min(1.0, hi))
            assert float(t[f"{ctrl}_task_time_s"]) == pytest.approx(exp["task_time_s"])
            assert int(t[f"{ctrl}_n_task_time"]) == exp["n_task_time"]
            assert float(t[f"{ctrl}_task_error_mm"]) == pytest.approx(exp["task_error_mm"])
            assert int(t[f"{ctrl}_qp_failures"]) == exp["qp_failures"]
            assert int(t[f"{ctrl}_qp_relaxed"]) == exp["qp_relaxed"]
            assert int(t[f"{ctrl}_errors"]) == exp["errors"]
        # the paired counts over trials where both controllers ran without error
        ok = {
            (r["trial"], r["controller"]): r["fell"]
            for r in rows
            if r["cell"] == cell and r["status"] == "ok"
        }
        trials = {k for k, c in ok if c == "classic"} & {k for k, c in ok if c == "robust"}
        b = sum(ok[(k, "classic")] and not ok[(k, "robust")] for k in trials)
        c = sum(ok[(k, "robust")] and not ok[(k, "classic")] for k in trials)
        assert (int(t["n_pairs"]), int(t["classic_only_fell"]), int(t["robust_only_fell"])) == (
            len(trials),
            b,
            c,
        )
        assert float(t["mcnemar_p"]) == pytest.approx(mcnemar_exact_p(b, c))
    assert {t["classic_errors"] for t in table} == {"0", "1"}  # cell 2 trial 0 classic
    assert table[1]["robust_errors"] == "1" and table[1]["n_pairs"] == "24"
    # the Markdown: paper layout first, the statistics, the errors
    md = (batch_dir / "summary.md").read_text()
    t0 = table[0]
    first = (
        f"| 10 | 10 | {float(t0['classic_falls_pct']):.1f} | {float(t0['classic_task_time_s']):.2f} | "
        f"{float(t0['classic_task_error_mm']):.1f} | {float(t0['robust_falls_pct']):.1f} |"
    )
    assert first in md and first in printed
    assert "| classic falls/n | classic falls 95% CI [%] |" in md
    assert f"| {t0['classic_falls']}/{t0['classic_n']} |" in md
    assert "`m10_c40` robust trial 4: RuntimeError: fake failure of 1:4:robust" in md
    for png in ("fall_rates.png", "task_error.png"):
        assert (batch_dir / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_with_the_papers_numbers_beside(batch_dir, capsys):
    assert main(["report", str(batch_dir), "--paper", "2", "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert "Table 2" in out
    line = next(ln for ln in out.splitlines() if ln.startswith("| 10 | 10 |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[2].endswith("(31)") and cells[3].endswith("(4.4)") and cells[7].endswith("(60)")
    line40 = next(ln for ln in out.splitlines() if ln.startswith("| 10 | 40 |"))
    assert line40.split("|")[3].strip().endswith("(45)")


def test_report_bad_dir(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "no results.jsonl in" in capsys.readouterr().err
    (tmp_path / "results.jsonl").write_text("")
    assert main(["report", str(tmp_path)]) == 2
    assert "has no result rows yet" in capsys.readouterr().err
    f = tmp_path / "results.jsonl"
    assert main(["report", str(f)]) == 2
    assert capsys.readouterr().err == (
        f"error: report '{f}': a file, not a batch directory (one holding results.jsonl)\n"
    )


def test_reproduce_runs_both_tests_and_compares_with_the_paper(tmp_path, monkeypatch, capsys):
    sdir = tmp_path / "scenarios"
    sdir.mkdir()
    for stem, m in (("reach_far", "[10.0, 20.0]"), ("reach_fast", "[10.0]")):
        (sdir / f"{stem}.toml").write_text(
            f'name = "{stem}"\nduration = 1.0\n'
            f"[uncertainty]\nmass_error_pct = {m}\ncom_error_mm = [10.0, 40.0]\n"
        )
    import balance_harness.trial.scenario

    monkeypatch.setattr(
        balance_harness.trial.scenario, "shipped_scenarios", lambda: {p.stem: p for p in sdir.glob("*.toml")}
    )
    monkeypatch.setenv(batch.FAKE_TRIAL_ENV, "tests.fake_trial:fake_trial")
    monkeypatch.delenv("FAKE_TRIAL_FAIL", raising=False)
    out = tmp_path / "repro"
    rc = main(["reproduce", "--trials", "4", "--out", str(out), "--no-log", "--workers", "2"])
    assert rc == 0
    md = (out / "summary.md").read_text()
    assert "Test 1" in md and "paper Table 2" in md and "Test 2" in md and "paper Table 3" in md
    far = [json.loads(x) for x in (out / "reach_far" / "results.jsonl").read_text().splitlines()]
    fast = [json.loads(x) for x in (out / "reach_fast" / "results.jsonl").read_text().splitlines()]
    n_ctrl = 3  # the default controllers: classic, robust, robust_plus
    assert len(far) == 4 * 4 * n_ctrl and len(fast) == 2 * 4 * n_ctrl
    sec1, sec2 = md.split("## Test 2")
    assert "(29)" in sec2 and "(42)" in sec2  # Table 3, classic falls of the 10 % cells
    assert "(31)" in sec1 and "(29)" not in sec1  # Table 2, classic falls of cell 10 %/10 mm
    assert (out / "reach_far" / "summary.md").exists() and (out / "reach_fast" / "fall_rates.png").exists()
    assert "wrote" in capsys.readouterr().out


def test_reproduce_without_scenario_files(tmp_path, monkeypatch, capsys):
    import balance_harness.trial.scenario

    monkeypatch.setattr(balance_harness.trial.scenario, "shipped_scenarios", lambda: {})
    assert main(["reproduce", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "needs the shipped scenario(s) reach_far, reach_fast, which this installation lacks" in err


def test_the_shipped_scenarios_are_the_repositorys_files():
    from balance_harness.trial.scenario import shipped_scenarios

    repo = Path(__file__).resolve().parents[1] / "scenarios"
    shipped = shipped_scenarios()
    assert sorted(shipped) == sorted(p.stem for p in repo.glob("*.toml"))
    assert all(p.read_bytes() == (repo / p.name).read_bytes() for p in shipped.values())


def test_falls_against_com_shift_recomputed_with_independent_models(batch_dir):
    """The pooled CoM-shift table: each row's true CoM from a perturbed Pinocchio model built in the test."""
    import numpy as np
    import pinocchio as pin

    from balance_harness.models.inertial import InertialErrors
    from balance_harness.models.nominal import build_nominal, nominal

    rep = report.write_report(batch_dir)
    rows = [json.loads(line) for line in (batch_dir / "results.jsonl").read_text().splitlines()]
    nom = nominal("talos")
    c0 = pin.centerOfMass(nom.model, nom.model.createData(), nom.q_ref).copy()
    want: dict[tuple[float, float, str], list[int]] = {}
    edges = com_shift.SHIFT_EDGES_MM
    shift_of_seed: dict[int, float] = {}
    for r in rows:
        if r["status"] != "ok":
            continue
        if r["seed"] not in shift_of_seed:
            e = InertialErrors.sample(nom.links, r["mass_error_pct"], r["com_error_mm"], r["seed"])
            assert e.digest() == r["errors_hash"]
            true = build_nominal(nom.robot, e)
            c = pin.centerOfMass(true.model, true.model.createData(), nom.q_ref)
            shift_of_seed[r["seed"]] = 1000.0 * float(c[0] - c0[0])
        dx = shift_of_seed[r["seed"]]
        i = next(i for i in range(len(edges) - 1) if edges[i] <= dx < edges[i + 1])
        n_falls = want.setdefault((edges[i], edges[i + 1], r["controller"]), [0, 0])
        n_falls[0] += 1
        n_falls[1] += int(r["fell"])
    got = {(b.lo, b.hi, c): [b.n[c], b.falls[c]] for b in rep.shift_bins for c in b.n}
    assert got == want
    assert sum(n for n, _ in want.values()) == sum(r["status"] == "ok" for r in rows)
    assert len(rep.shift_bins) >= 3 and np.isfinite(list(shift_of_seed.values())).all()
    assert "Falls against the true robot's whole-body CoM shift" in (batch_dir / "summary.md").read_text()
    assert (batch_dir / "falls_vs_com_shift.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --- how close it came, absent figures, the validated journal ----------------------------------------------


def fake_trial_margins(spec):
    """The fake trial with CP margins; robust_plus reports no QP status, classic no estimated CP."""
    import random

    from tests.fake_trial import outcome

    row = fake_trial(spec)
    fell, u = outcome(spec.seed, spec.controller)
    rng = random.Random(f"{spec.seed}/{spec.controller}/margin")
    row["min_cp_margin_real_mm"] = -80.0 * u if fell else 60.0 * rng.random() - 5.0
    row["min_cp_margin_est_mm"] = None if spec.controller == "classic" else 70.0 * rng.random()
    if spec.controller == "robust_plus":
        row["qp_failures"] = row["qp_relaxed"] = None
    return row


def test_the_report_shows_the_cp_margins_beside_the_falls(tmp_path, capsys):
    import numpy as np

    s = loads(SCENARIO_TOML, ["uncertainty.trials=12", "uncertainty.mass_error_pct=[10.0]"])
    run_batch(s, tmp_path, trial_fn=fake_trial_margins, executor=serial_executor, progress=False, log=False)
    assert main(["report", str(tmp_path), "--no-plots"]) == 0
    printed = capsys.readouterr().out
    rows = [json.loads(line) for line in (tmp_path / "results.jsonl").read_text().splitlines()]
    table = {int(t["cell"]): t for t in csv.DictReader(io.StringIO((tmp_path / "summary.csv").read_text()))}
    md = (tmp_path / "summary.md").read_text()
    for cell, (m, c) in enumerate(s.cells):
        want = [f"{m:g}", f"{c:g}"]
        for ctrl in s.controllers:
            mine = [r for r in rows if r["cell"] == cell and r["controller"] == ctrl]
            falls = sum(r["fell"] for r in mine)
            real = [r["min_cp_margin_real_mm"] for r in mine]
            est = [r["min_cp_margin_est_mm"] for r in mine if r["min_cp_margin_est_mm"] is not None]
            t = table[cell]
            assert int(t[f"{ctrl}_n_cp_margin_real"]) == len(real) == 12
            assert float(t[f"{ctrl}_cp_margin_real_median_mm"]) == pytest.approx(np.median(real), abs=1e-9)
            assert float(t[f"{ctrl}_cp_margin_real_p5_mm"]) == pytest.approx(np.percentile(real, 5), abs=1e-9)
            cells = [f"{falls}/12", f"{np.median(real):.1f} ({np.percentile(real, 5):.1f})"]
            if ctrl == "classic":  # no estimate reported
                assert t["classic_n_cp_margin_est"] == "0" and t["classic_cp_margin_est_median_mm"] == ""
                cells.append("—")
            else:
                assert float(t[f"{ctrl}_cp_margin_est_p5_mm"]) == pytest.approx(
                    np.percentile(est, 5), abs=1e-9
                )
                cells.append(f"{np.median(est):.1f} ({np.percentile(est, 5):.1f})")
            want += cells
        line = "| " + " | ".join(want) + " |"
        assert line in md and line in printed
        # no QP status reported by robust_plus: "—", not 0; empty in the CSV
        assert table[cell]["robust_plus_qp_failures"] == "" and table[cell]["robust_plus_qp_relaxed"] == ""
        assert table[cell]["classic_qp_failures"] != ""
    stats = [ln for ln in md.splitlines() if ln.startswith("| 10 | 10 |")]
    assert len(stats) == 6  # the paper layout, the statistics, the margins, the three pairs
    qp_col = 2 + 5 * list(s.controllers).index("robust_plus") + 3
    assert [c.strip() for c in stats[1].strip("|").split("|")][qp_col] == "—"
    assert "true CP margin [mm]" in md and "est. CP margin [mm]" in md


def test_committed_rows_without_the_new_fields_report_absent_margins(tmp_path):
    """Rows written before the CP margins (every committed row) load, and the margins read "—"."""
    src = Path(__file__).resolve().parents[1] / "docs" / "results" / "study" / "grid" / "reach_far"
    (tmp_path / "scenario.toml").write_bytes((src / "scenario.toml").read_bytes())
    lines = (src / "results.jsonl").read_bytes().splitlines(keepends=True)
    (tmp_path / "results.jsonl").write_bytes(b"".join(lines[:45]))
    rep = report.build_report(tmp_path)
    assert rep.n_rows == 45
    margins = rep.markdown.split("How close it came")[1]
    line = next(ln for ln in margins.splitlines() if ln.startswith("| 10 | 10 |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert len(cells) == 2 + 3 * 3  # falls/n, true and est. margins of three controllers
    assert all(c == "—" for i, c in enumerate(cells[2:]) if i % 3 != 0)  # both margins of each controller
    assert all("/" in c for i, c in enumerate(cells[2:]) if i % 3 == 0)  # the falls beside them
    stats = rep.markdown.split("Statistics (not in the paper)")[1]
    line = next(ln for ln in stats.splitlines() if ln.startswith("| 10 | 10 |"))
    qp = [c.strip() for c in line.strip("|").split("|")][5:17:5]  # QP fallbacks of each controller
    assert len(qp) == 3 and all(c.isdigit() for c in qp)  # reported (0 or more): a number, not "—"


@pytest.mark.parametrize(
    "edit,message",
    [
        ({"fell": "maybe"}, r"results.jsonl:5: not a valid result row: fell: str 'maybe' is not a bool"),
        (
            {"trial": 25},
            r"results.jsonl:5: not a valid result row: trial: 25 is beyond the batch's 25 trials",
        ),
    ],
)
def test_report_refuses_a_row_that_breaks_the_schema(tmp_path, batch_dir, capsys, edit, message):
    import re
    import shutil

    d = tmp_path / "b"
    shutil.copytree(batch_dir, d)
    lines = (d / "results.jsonl").read_text().splitlines(keepends=True)
    r = json.loads(lines[4])
    r.update(edit)
    lines[4] = json.dumps(r) + "\n"
    (d / "results.jsonl").write_text("".join(lines))
    assert main(["report", str(d), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and err.count("\n") == 1 and "Traceback" not in err


def test_report_names_the_last_line_it_leaves_out(tmp_path, batch_dir, capsys):
    import shutil

    d = tmp_path / "b"
    shutil.copytree(batch_dir, d)
    data = (d / "results.jsonl").read_bytes()
    n = data.count(b"\n")
    (d / "results.jsonl").write_bytes(data + b'{"cell": 0, "trial": 3')
    assert main(["report", str(d), "--no-plots"]) == 0
    captured = capsys.readouterr()
    path = d / "results.jsonl"
    note = f"{path}:{n + 1}: the last line has no newline (a write that was interrupted): left out"
    assert f"note: {note}" in captured.err
    assert note in (d / "summary.md").read_text() and f"{n} trial rows" in (d / "summary.md").read_text()


def test_compare_reads_the_journal_as_report_does(tmp_path, batch_dir, capsys):
    """compare validates both journals with the same reader: a bad row is exit 2 naming its line, a last
    line without its newline is left out with a note."""
    import shutil

    a, b = tmp_path / "a", tmp_path / "b"
    shutil.copytree(batch_dir, a)
    shutil.copytree(batch_dir, b)
    data = (b / "results.jsonl").read_bytes()
    (b / "results.jsonl").write_bytes(data[:-10])
    n = data.count(b"\n")
    assert main(["compare", str(a), str(b)]) == 0
    assert f"note: {b / 'results.jsonl'}:{n}: the last line has no newline" in capsys.readouterr().err
    lines = (a / "results.jsonl").read_text().splitlines(keepends=True)
    r = json.loads(lines[2])
    r["trial"] = 99
    lines[2] = json.dumps(r) + "\n"
    (a / "results.jsonl").write_text("".join(lines))
    assert main(["compare", str(a), str(b), "--paired"]) == 2
    err = capsys.readouterr().err
    assert (
        f"{a / 'results.jsonl'}:3: not a valid result row: trial: 99 is beyond the batch's 25 trials" in err
    )
