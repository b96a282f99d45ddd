"""A batch's ``results.jsonl`` read back and validated (:func:`read_results`).

One JSON object per finished trial, appended by :mod:`balance_harness.batches.batch` as trials finish, each
line written whole with its newline. Every complete line must be a row of the result schema
(:mod:`balance_harness.trial.schema`) that agrees with the batch's scenario; :func:`row_key` is a row's
identity. The one line that may be bad is the last one without its newline, a write that was interrupted:
it is left out, and its line number reported (``ResultsFile.dropped_line``). See docs/batches.md.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from balance_harness.trial.schema import ROW_SCHEMA, RowContext, row_problems

RESULTS_FILE = "results.jsonl"
#: the batch's resolved scenario, beside its rows
SCENARIO_FILE = "scenario.toml"
#: values of ``status`` in a result row
STATUSES = ROW_SCHEMA["status"].choices


class ResultsError(ValueError):
    """A results file is missing, or one of its complete lines is not a valid row (the message names it)."""


@dataclass
class ResultsFile:
    """The parsed content of a ``results.jsonl``.

    Attributes:
        rows: the rows, in file order.
        keep_bytes: length of the file prefix holding every complete line (a last line without its newline
            excluded).
        dropped_line: the line number of a last line without its newline (an interrupted write), left out of
            ``rows``; None: the file ends with a newline.
        context: the scenario the rows were checked against (None: the schema only).
    """

    rows: list[dict[str, Any]] = field(default_factory=list)
    keep_bytes: int = 0
    dropped_line: int | None = None
    context: RowContext | None = None

    @property
    def dropped_tail(self) -> bool:
        """A last line without its newline was left out."""
        return self.dropped_line is not None

    def dropped_note(self, path: str | Path) -> str:
        """One sentence on the line left out ("" if none)."""
        if self.dropped_line is None:
            return ""
        return (
            f"{path}:{self.dropped_line}: the last line has no newline (a write that was interrupted): "
            "left out"
        )


def row_key(row: dict[str, Any]) -> tuple[int, int, str]:
    """The identity of a result row: ``(cell, trial, controller)``."""
    return int(row["cell"]), int(row["trial"]), str(row["controller"])


def directory_context(directory: str | Path) -> RowContext | None:
    """The row context of a batch directory's stored ``scenario.toml`` (None: none, or unreadable)."""
    p = Path(directory) / SCENARIO_FILE
    if not p.is_file():
        return None
    from balance_harness.trial.scenario import ScenarioError, loads

    try:
        return RowContext.of(loads(p.read_text(), resolve_controllers=False))
    except (ScenarioError, OSError, UnicodeDecodeError):
        return None


def read_results(path: str | Path, context: RowContext | None = None, *, stored: bool = True) -> ResultsFile:
    """Read and validate a ``results.jsonl``.

    Every line that ends with a newline must be a result row
    (:func:`balance_harness.trial.schema.row_problems`) whose key ``(cell, trial, controller)`` no earlier
    line has. A last line without its newline is left
    out, whatever it holds (``dropped_line``). Blank lines are skipped.

    Args:
        path: the file; a missing file reads as empty.
        context: the batch's scenario the rows must agree with; None: the ``scenario.toml`` beside the file
            when ``stored`` and readable (:func:`directory_context`), else the schema only.
        stored: look for the stored scenario when no ``context`` is given.

    Raises:
        ResultsError: a complete line is not JSON, not a valid row, or repeats a key; the message names
            the file, the line and the field.
    """
    p = Path(path)
    if context is None and stored:
        context = directory_context(p.parent)
    out = ResultsFile(context=context)
    if not p.exists():
        return out
    data = p.read_bytes()
    seen: dict[tuple[int, int, str], int] = {}
    pos = 0
    lineno = 0
    while pos < len(data):
        nl = data.find(b"\n", pos)
        lineno += 1
        if nl < 0:  # the last line, without its newline: a write that did not finish
            if data[pos:].strip():
                out.dropped_line = lineno
            break
        raw = data[pos:nl]
        pos = nl + 1
        out.keep_bytes = pos
        if not raw.strip():
            continue
        where = f"{p}:{lineno}"
        try:
            obj = json.loads(raw.decode())
        except UnicodeDecodeError as exc:
            raise ResultsError(f"{where}: not UTF-8 ({exc.reason} at byte {exc.start}); {_FIX}") from exc
        except json.JSONDecodeError as exc:
            raise ResultsError(
                f"{where}: not a JSON object ({exc.msg} at column {exc.colno}); {_FIX}"
            ) from exc
        problems = row_problems(obj, context)
        if problems:
            more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
            raise ResultsError(f"{where}: not a valid result row: {problems[0]}{more}; {_FIX}")
        key = row_key(obj)
        if key in seen:
            raise ResultsError(
                f"{where}: repeats the row of cell {key[0]}, trial {key[1]}, controller {key[2]!r} of line "
                f"{seen[key]}; {_FIX}"
            )
        seen[key] = lineno
        out.rows.append(obj)
    return out


_FIX = "fix or remove that line (docs/batches.md, 'results.jsonl fields')"
