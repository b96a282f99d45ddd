"""A batch's results.jsonl read back: a truncated last line tolerated, nothing else."""

import json

import pytest

from balance_harness.analysis import results
from balance_harness.analysis.results import read_results


def test_read_results_tolerates_only_a_truncated_tail(tmp_path):
    p = tmp_path / "results.jsonl"
    good = [{"cell": 0, "trial": k, "controller": "classic", "status": "ok"} for k in range(3)]
    text = "".join(json.dumps(r) + "\n" for r in good)
    p.write_text(text + json.dumps(good[0]) + "\n" + '{"cell": 0, "trial": 3, "contr')
    rf = read_results(p)
    assert rf.rows == good and rf.duplicates == 1 and rf.dropped_tail
    assert rf.keep_bytes == len((text + json.dumps(good[0]) + "\n").encode()) and not rf.needs_newline
    p.write_text(text.rstrip("\n"))
    rf = read_results(p)
    assert rf.rows == good and rf.needs_newline and not rf.dropped_tail
    p.write_text('{"cell": 0}\n' + text)
    with pytest.raises(results.ResultsError, match=r":1: not a valid result row"):
        read_results(p)
    assert read_results(tmp_path / "missing.jsonl").rows == []
