"""A batch's ``results.jsonl`` read back (:func:`read_results`), a truncated last line tolerated.

One JSON object per finished trial (``cell``, ``trial``, ``controller``, ``status`` in :data:`STATUSES`,
and the trial's result fields), appended by :mod:`balance_harness.batches.batch` as trials finish;
:func:`row_key` is a row's identity. See docs/batches.md.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

RESULTS_FILE = "results.jsonl"
#: values of ``status`` in a result row
STATUSES = ("ok", "error")


class ResultsError(ValueError):
    """A results file is missing or corrupt (other than a truncated last line)."""


@dataclass
class ResultsFile:
    """The parsed content of a ``results.jsonl``.

    Attributes:
        rows: the valid rows, in file order, duplicates of a key dropped (first kept).
        keep_bytes: length of the file prefix holding every valid line (a truncated tail excluded).
        needs_newline: the last kept line lacks its trailing newline (must be added before appending).
        dropped_tail: a truncated or unparsable last line was found (and is not in ``rows``).
        duplicates: rows dropped because their key was already present.
    """

    rows: list[dict[str, Any]] = field(default_factory=list)
    keep_bytes: int = 0
    needs_newline: bool = False
    dropped_tail: bool = False
    duplicates: int = 0


def row_key(row: dict[str, Any]) -> tuple[int, int, str]:
    """The identity of a result row: ``(cell, trial, controller)``."""
    return int(row["cell"]), int(row["trial"]), str(row["controller"])


def _valid_row(obj: Any) -> bool:
    return (
        isinstance(obj, dict)
        and isinstance(obj.get("cell"), int)
        and isinstance(obj.get("trial"), int)
        and isinstance(obj.get("controller"), str)
        and obj.get("status") in STATUSES
    )


def read_results(path: str | Path) -> ResultsFile:
    """Read a ``results.jsonl``, tolerating a truncated last line (a batch killed mid-write).

    Args:
        path: the file; a missing file reads as empty.

    Raises:
        ResultsError: a line other than the last is not a valid result row.
    """
    p = Path(path)
    out = ResultsFile()
    if not p.exists():
        return out
    data = p.read_bytes()
    seen: set[tuple[int, int, str]] = set()
    pos = 0
    lineno = 0
    while pos < len(data):
        nl = data.find(b"\n", pos)
        end = len(data) if nl < 0 else nl + 1
        raw = data[pos:end]
        lineno += 1
        is_last = not data[end:].strip()
        if raw.strip():
            try:
                obj = json.loads(raw.decode())
            except (UnicodeDecodeError, json.JSONDecodeError):
                obj = None
            if not _valid_row(obj):
                if is_last:
                    out.dropped_tail = True
                    break
                raise ResultsError(
                    f"{p}:{lineno}: not a valid result row (expected one JSON object with cell, trial, "
                    f"controller and status in {STATUSES}); the file is corrupt before its last line, so it "
                    "was not written by an interrupted batch: fix or remove that line"
                )
            key = row_key(obj)
            if key in seen:
                out.duplicates += 1
            else:
                seen.add(key)
                out.rows.append(obj)
        out.keep_bytes = end
        out.needs_newline = nl < 0 and bool(raw.strip())
        pos = end
    return out
