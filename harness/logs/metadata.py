"""What a trial log holds besides its steps, shared by its writer and its reader.

The format identifiers (:data:`FORMAT`, and the earlier ones still read), the channel names, the metadata
records and their encoding, the attachments' media types, the installed package versions a log records,
and :class:`LogError`, which the writer (:mod:`balance_harness.logs.writer`) and the reader
(:mod:`balance_harness.logs.reader`) raise (:class:`LogCorruptError`: a log whose bytes fail their CRCs).
See ``docs/log-format.md``.

Metadata records: ``trial`` (the recorder's ``metadata`` argument: scenario TOML, controller, cell, trial,
seed, bounds, errors JSON, robot), ``versions`` (package versions), ``layout`` (format, sizes and joint
names, written with the first chunk) and ``result`` (the trial's result row, JSON-encoded values, written
by :meth:`balance_harness.logs.writer.TrialRecorder.close`). Attachments: whatever the caller passes (the
trial loop passes ``true_robot.xml``, the full-precision MJCF the trial simulated, and ``errors.json``).
"""

from __future__ import annotations

import functools
import importlib.metadata
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from balance_harness.errors import OutputError

#: value of ``layout["format"]``; bumped when a field or the layout changes meaning
FORMAT = "balance-harness-trial/3"
#: the second format (one ``Step`` message per control step on ``/step``), still read
FORMAT_V2 = "balance-harness-trial/2"
#: the first format (per-step Step with 29 fields, /tf, /joint_states, /scene), still read
FORMAT_V1 = "balance-harness-trial/1"
#: formats :func:`read_trial` reads
READABLE_FORMATS = (FORMAT_V1, FORMAT_V2, FORMAT)
#: the log's channel: one ``StepBlock`` message per flush (format 3)
TOPIC_STEPS = "/steps"
#: one ``Step`` message per control step: the logs of formats 1 and 2, and the Foxglove export
TOPIC_STEP = "/step"
#: metadata record names
MD_TRIAL, MD_VERSIONS, MD_LAYOUT, MD_RESULT = "trial", "versions", "layout", "result"
#: the trial loop's attachments: the true robot's full-precision MJCF and its inertial errors (JSON)
ATTACHMENT_MJCF, ATTACHMENT_ERRORS = "true_robot.xml", "errors.json"
#: metadata record of the recorder's own cost, written by close()
MD_RECORDER = "recorder"
#: keys the trial loop is expected to put into the ``trial`` metadata record
TRIAL_KEYS = (
    "scenario",
    "controller",
    "cell",
    "trial",
    "seed",
    "mass_error_pct",
    "com_error_mm",
    "errors",
    "robot",
)
#: distributions whose versions go into the ``versions`` metadata record
VERSION_PACKAGES = (
    "balance-harness",
    "mujoco",
    "pin",
    "proxsuite",
    "numpy",
    "example-robot-data",
    "rerun-sdk",
    "mcap",
    "mcap-protobuf-support",
    "foxglove-schemas-protobuf",
    "protobuf",
)


class LogError(ValueError):
    """A trial log that cannot be written or read: not an MCAP file, not a trial log, corrupt, bad input."""


class LogCorruptError(LogError):
    """A trial log whose bytes are not those written: a record fails its CRC, or its records break off.

    Its message names the file and the record (an attachment by its name, a chunk by the time of its first
    message and its byte offset). A file cut short (a killed trial) is truncated, not corrupt.
    """


class LogWriteError(LogError, OutputError):
    """A trial log that could not be written: the file system refused a write (full disk, read-only).

    Its message names the file and the reason (``cannot write 'DIR/m10_c10/classic-0.mcap': No space left
    on device (ENOSPC)``). A batch stops on it and re-runs the trial when resumed, instead of recording an
    error row (docs/batches.md).
    """

    def __init__(self, path: str | Path, reason: OSError | str, note: str = "") -> None:
        OutputError.__init__(self, path, reason, note)


@functools.cache
def distribution_version(name: str) -> str:
    """Installed version of the distribution ``name`` (``"not installed"`` when it is missing).

    Read once per process: each reading parses the distribution's metadata file (about 0.7 ms, 14 ms of
    a log's creation before), and a process reports the versions of the code it imported.
    """
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def package_versions() -> dict[str, str]:
    """Installed versions of :data:`VERSION_PACKAGES` (``"not installed"`` for a missing one)."""
    return {name: distribution_version(name) for name in VERSION_PACKAGES}


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    return repr(o)


def encode_result(summary: Mapping[str, Any]) -> dict[str, str]:
    """A result row as MCAP metadata: each value JSON-encoded (numpy scalars as Python numbers)."""
    return {str(k): json.dumps(v, default=_json_default) for k, v in summary.items()}


def decode_result(md: Mapping[str, str]) -> dict[str, Any]:
    """Inverse of :func:`encode_result` (a value that is not JSON is kept as its text)."""
    out: dict[str, Any] = {}
    for k, v in md.items():
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def attachment_media_type(name: str) -> str:
    """Media type of an attachment from its file name's extension."""
    ext = name.rsplit(".", 1)[-1].lower()
    return {"xml": "application/xml", "json": "application/json", "toml": "application/toml"}.get(
        ext, "application/octet-stream"
    )


__all__ = [
    "ATTACHMENT_ERRORS",
    "ATTACHMENT_MJCF",
    "FORMAT",
    "FORMAT_V1",
    "FORMAT_V2",
    "LogCorruptError",
    "LogError",
    "LogWriteError",
    "MD_RECORDER",
    "READABLE_FORMATS",
    "TOPIC_STEP",
    "TOPIC_STEPS",
    "decode_result",
    "distribution_version",
    "encode_result",
    "package_versions",
]
