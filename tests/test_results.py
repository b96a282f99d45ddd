"""A batch's results.jsonl read back and validated: the result schema, the scenario, the one line let go."""

import json
import math
import re
from pathlib import Path

import pytest

from balance_harness.analysis import results
from balance_harness.analysis.results import read_results
from balance_harness.trial import schema
from balance_harness.trial.scenario import loads
from balance_harness.trial.schema import ROW_FIELDS, RowContext, RowField, row_problems

REPO = Path(__file__).resolve().parents[1]
#: a grid of two cells (m10_c10, m10_c40), 3 trials, two controllers
CONTEXT = RowContext(((10.0, 10.0), (10.0, 40.0)), 3, ("classic", "robust"))


def row(**kw):
    """A valid "ok" row of :data:`CONTEXT` (cell 1, trial 2, classic), fields overridden by ``kw``."""
    r = {
        "controller": "classic", "seed": 12345, "mass_error_pct": 10.0, "com_error_mm": 40.0, "fell": False,
        "fall_time_s": None, "fall_reason": "", "tip_time_s": None, "task_time_s": 0.4, "task_error_mm": 1.5,
        "max_cp_violation_real_mm": 0.0, "max_cp_violation_est_mm": None, "min_cp_margin_real_mm": 7.4,
        "min_cp_margin_est_mm": None, "max_base_tilt_deg": 6.9, "qp_failures": 0, "qp_relaxed": None,
        "steps": 2500, "control_step_median_us": 240.0, "control_time_s": 0.7, "wall_time_s": 1.9,
        "errors_hash": "62137ded7d6ff780", "cell": 1, "trial": 2, "cell_label": "m10_c40", "log_path": None,
        "status": "ok", "error": None,
    }  # fmt: skip
    r.update(kw)
    return r


def write(path, rows, tail=b""):
    path.write_bytes(b"".join(json.dumps(r).encode() + b"\n" for r in rows) + tail)
    return path


# --- the schema ------------------------------------------------------------------------------------------


def test_a_valid_row_and_rows_without_the_optional_fields():
    assert row_problems(row(), CONTEXT) == []
    old = {k: v for k, v in row().items() if not k.startswith("min_cp_margin") and k != "control_time_s"}
    assert row_problems(old, CONTEXT) == []  # rows written before those fields existed
    minimal = {k: row()[k] for k in ("controller", "seed", "mass_error_pct", "com_error_mm", "fell")}
    minimal.update(cell=0, trial=0, status="ok", mass_error_pct=10, com_error_mm=10)  # ints for floats
    assert row_problems(minimal, CONTEXT) == []
    assert row_problems(row(task_error_mm=math.nan, max_cp_violation_real_mm=math.inf), CONTEXT) == []
    # an error row: the identity is checked, the metrics are whatever the failed trial left
    err = row(status="error", error="Traceback …", fell=None, steps="?", qp_failures=-1)
    assert row_problems(err, CONTEXT) == []
    assert row_problems(row(status="error", error="x", controller=None)) == [
        "controller: null is not allowed"
    ]


@pytest.mark.parametrize(
    "change,problem",
    [
        ({"fell": "maybe"}, "fell: str 'maybe' is not a bool"),
        ({"fell": None}, "fell: null is not allowed"),
        ({"fell": 1}, "fell: int 1 is not a bool"),
        ({"steps": True}, "steps: bool True is not an int"),
        ({"steps": 2.5}, "steps: float 2.5 is not an int"),
        ({"qp_failures": -1}, "qp_failures: -1 is out of range [0, inf]"),
        ({"max_base_tilt_deg": 181.0}, "max_base_tilt_deg: 181.0 is out of range [0, 180]"),
        ({"mass_error_pct": math.nan}, "mass_error_pct: nan is not finite"),
        ({"seed": -1}, "seed: -1 is out of range"),
        ({"seed": 2**63}, "seed: 9223372036854775808 is out of range"),
        ({"status": "done"}, "status: 'done' is not one of 'ok', 'error'"),
        ({"controller": 3}, "controller: int 3 is not a str"),
        ({"min_cp_margin_real_mm": "close"}, "min_cp_margin_real_mm: str 'close' is not a float or null"),
        ({"trial": -2}, "trial: -2 is out of range [0, inf]"),
        ({"fell": True}, "fall_time_s: None contradicts fell = True"),
        ({"error": "boom"}, 'error: not null in a row with status "ok"'),
        ({"trial": 3}, "trial: 3 is beyond the batch's 3 trials per cell (uncertainty.trials)"),
        ({"cell": 2}, "cell: 2 is beyond the scenario's grid (cells 0..1)"),
        ({"cell_label": "m10_c10"}, "cell_label: 'm10_c10' is not cell 1's label 'm10_c40'"),
        ({"com_error_mm": 10.0}, "are not cell 1's bounds (10.0, 40.0)"),
        ({"controller": "mpc"}, "controller: 'mpc' is not among the scenario's ['classic', 'robust']"),
    ],
)
def test_a_bad_row_names_its_field(change, problem):
    r = row(**change)
    got = row_problems(r, CONTEXT)
    assert got and problem in got[0], got
    for f in ("controller", "seed", "cell", "trial", "status"):
        bad = dict(row())
        del bad[f]
        assert row_problems(bad) == [f"{f}: missing"]
    assert row_problems([1, 2]) == ["not a JSON object but list"]


def test_another_issue_extends_the_schema_with_an_optional_field(monkeypatch):
    """One entry in ROW_FIELDS: the rows without it still validate, the rows with it are checked."""
    extra = RowField("sensor_noise_seed", "int", nullable=True, low=0)
    monkeypatch.setattr(schema, "ROW_FIELDS", (*ROW_FIELDS, extra))
    assert row_problems(row(), CONTEXT) == []
    assert row_problems(row(sensor_noise_seed=4), CONTEXT) == []
    assert row_problems(row(sensor_noise_seed=-4), CONTEXT) == [
        "sensor_noise_seed: -4 is out of range [0, inf]"
    ]


def _docs_table():
    """``{field: type}`` of the results.jsonl table of docs/batches.md."""
    text = (REPO / "docs" / "batches.md").read_text()
    section = text.split("### `results.jsonl` fields", 1)[1].split("\n#", 1)[0]
    out = {}
    for line in section.splitlines():
        m = re.match(r"\| `(\w+)` \| ([\w ]+) \|", line)
        if m:
            out[m.group(1)] = m.group(2).strip()
    return out


def test_the_schema_is_the_docs_table():
    want = {f.name: f.kind + (" or null" if f.nullable else "") for f in ROW_FIELDS}
    assert _docs_table() == want


# --- reading a file --------------------------------------------------------------------------------------


def test_a_last_line_without_its_newline_is_left_out_with_its_line_number(tmp_path):
    good = [row(trial=k) for k in range(3)]
    full = b"".join(json.dumps(r).encode() + b"\n" for r in good)
    p = write(tmp_path / "results.jsonl", good, b'{"cell": 1, "trial": 3, "contr')
    rf = read_results(p, CONTEXT)
    assert rf.rows == good and rf.dropped_line == 4 and rf.keep_bytes == len(full)
    assert (
        rf.dropped_note(p) == f"{p}:4: the last line has no newline (a write that was interrupted): left out"
    )
    # a complete row that lost only its newline is an unfinished write too
    p.write_bytes(full.rstrip(b"\n"))
    rf = read_results(p, CONTEXT)
    assert rf.rows == good[:2] and rf.dropped_line == 3
    p.write_bytes(full + b"\n  \n")  # blank lines hold no row
    rf = read_results(p, CONTEXT)
    assert rf.rows == good and rf.dropped_line is None and rf.dropped_note(p) == ""
    assert read_results(tmp_path / "missing.jsonl").rows == []


@pytest.mark.parametrize(
    "bad,message",
    [
        (b"garbage\n", r":2: not a JSON object \(Expecting value at column 1\)"),
        (b'{"cell": 0, "tri\n', r":2: not a JSON object"),
        (b"\xff\xfe\n", r":2: not UTF-8"),
        (b"[1]\n", r":2: not a valid result row: not a JSON object but list"),
        (json.dumps(row(fell="maybe")).encode() + b"\n", r":2: not a valid result row: fell: str 'maybe'"),
        (json.dumps(row(trial=7)).encode() + b"\n", r":2: not a valid result row: trial: 7 is beyond the"),
        (json.dumps(row(trial=0)).encode() + b"\n", r":2: repeats the row of cell 1, trial 0, controller "),
    ],
)
@pytest.mark.parametrize("where", ["middle", "last"])
def test_a_complete_bad_line_is_an_error_naming_it(tmp_path, bad, message, where):
    """Before the last line or as the last one: a line that ends with its newline was written whole."""
    first, last = json.dumps(row(trial=0)).encode() + b"\n", json.dumps(row(trial=1)).encode() + b"\n"
    p = tmp_path / "results.jsonl"
    p.write_bytes(first + bad + (last if where == "middle" else b""))
    with pytest.raises(results.ResultsError, match=message + r".*fix or remove that line"):
        read_results(p, CONTEXT)


def test_the_stored_scenario_is_the_context(tmp_path):
    s = loads('name = "x"\n[uncertainty]\nmass_error_pct = [10.0]\ncom_error_mm = [10.0, 40.0]\ntrials = 3\n')
    (tmp_path / "scenario.toml").write_text(s.to_toml())
    p = write(tmp_path / "results.jsonl", [row(controller="robust_plus")])
    rf = read_results(p)
    assert rf.context == RowContext.of(s) == RowContext(((10.0, 10.0), (10.0, 40.0)), 3, tuple(s.controllers))
    write(p, [row(trial=3)])
    with pytest.raises(results.ResultsError, match=r":1: .*trial: 3 is beyond the batch's 3 trials per cell"):
        read_results(p)
    assert read_results(p, stored=False).rows == [row(trial=3)]  # the schema only


def test_every_committed_results_file_validates():
    files = sorted((REPO / "docs" / "results").glob("**/results.jsonl"))
    assert len(files) >= 10
    for f in files:
        rf = read_results(f)
        assert rf.context is not None, f"{f}: no readable scenario.toml beside it"
        n_lines = sum(1 for line in f.read_bytes().splitlines() if line.strip())
        assert len(rf.rows) == n_lines and rf.dropped_line is None, f
