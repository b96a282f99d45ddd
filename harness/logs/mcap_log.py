"""MCAP trial logs: :class:`TrialRecorder` writes one trial, :func:`read_trial` reads it back.

A log (format :data:`FORMAT`) is a chunked, indexed MCAP file (zstd-compressed chunks) with one channel,
``/steps`` (``balance_harness.StepBlock``, protobuf, :mod:`balance_harness.logs.proto.step`): one message
per flush holding what its control steps computed and measured, field by field. It records, it does not draw:
the body poses, support polygon, capture-point polytope and robust polygon are derived from it at
replay or export time (:mod:`balance_harness.pictures.derive`; ``balance-harness replay``, ``balance-harness
export-foxglove``). A message's ``log_time`` is the simulation time of its first step in nanoseconds.
See ``docs/log-format.md``.

Metadata records: ``trial`` (the recorder's ``metadata`` argument: scenario TOML, controller, cell, trial,
seed, bounds, errors JSON, robot), ``versions`` (package versions), ``layout`` (format, sizes and joint
names, written with the first chunk) and ``result`` (the trial's result row, JSON-encoded values, written
by :meth:`TrialRecorder.close`). Attachments: whatever the caller passes (the trial loop passes
``true_robot.xml``, the full-precision MJCF the trial simulated, and ``errors.json``).

Encoding: every message is a ``StepBlock`` built with the protobuf runtime's message class and
``SerializeToString()``; nothing here writes wire bytes by hand. :meth:`TrialRecorder.record` only copies
the step into numpy buffers; :meth:`TrialRecorder.flush` builds the buffered steps' message and writes
it as one chunk. :func:`step_messages` cuts a log back into one ``Step`` per control step (the Foxglove
export's ``/step``, for plots over time).

Logs of the second format (``balance-harness-trial/2``: the same fields, one ``Step`` message per control
step on ``/step``) are read into the same arrays.

Crash safety: :meth:`TrialRecorder.flush` closes the current chunk and flushes the file, so a trial that
crashes or is killed leaves a file readable up to its last flush; :func:`read_trial` reads such a file
linearly and sets ``truncated``.

Logs of the first format (``balance-harness-trial/1``: per-step ``Step`` messages of another schema,
plus ``/tf``, ``/joint_states`` and ``/scene``) are still read: their ``/step`` fields are mapped onto
this format's (:func:`read_trial`); their other channels are ignored, as this format derives them.
"""

from __future__ import annotations

import functools
import importlib.metadata
import io
import itertools
import json
import math
import struct
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType, Writer
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.schema import build_file_descriptor_set

from balance_harness.logs.proto.step import STEP_FIELDS, Step, StepBlock, StepField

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
#: default number of control steps per flush (one chunk each: 0.5 s of simulation at 500 Hz)
FLUSH_EVERY = 250
#: largest number of rows of an ``ns`` field (the hull of 8 sole corners has at most 8 edges)
MAX_ROWS = 8
#: upper bound of a chunk [bytes]; chunks are normally closed by flush()
CHUNK_SIZE = 16 * 1024 * 1024
MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_FOOTER = 0x02
_OP_METADATA = 0x0C
_FOOTER_RECORD = 9 + 20  # opcode, length, summary_start, summary_offset_start, summary_crc [bytes]

#: the harness arrays, in table order: the order :meth:`TrialRecorder.record` receives them (``q, v``,
#: ``out.tau``, ``com, com_vel, cp, target, hand, disturbance``)
_HARNESS_ARGS = tuple(f.name for f in STEP_FIELDS if f.group == "harness" and f.kind == "floats")
if _HARNESS_ARGS != (
    "q",
    "v",
    "tau",
    "com_real",
    "com_vel_real",
    "cp_real",
    "hand_target",
    "hand_pos",
    "disturbance_forces",
):
    raise ImportError(
        f"balance_harness.logs.mcap_log: record()'s arguments are not the harness fields {_HARNESS_ARGS}"
    )


class LogError(ValueError):
    """A trial log that cannot be written or read: not an MCAP file, not a trial log, corrupt, bad input."""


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


# ---------------------------------------------------------------------------------------------------------
# writer


class _Column:
    """The buffered values of one controller field of ``Step`` over a flush block.

    A ``floats`` field is a (cap, width) float64 array (``width`` = the product of its shape; for an
    ``ns`` field, :data:`MAX_ROWS` rows of the rest) with the number of values of each step in ``count``
    (0: absent); ``view`` is the same memory in the field's logical shape, (cap, *shape) or (cap,
    MAX_ROWS, *rest). A scalar is a (cap,) float64 array, NaN where absent. A controller field's width
    is fixed by its first present value.
    """

    def __init__(self, f: StepField, cap: int, shape: tuple[int, ...] | None) -> None:
        self.f = f
        self.name = f.name
        self.repeated = f.kind == "floats"
        self.variable = f.variable
        self.read = f.reader()
        self.shape: tuple[int, ...] | None = None
        self.width = self.row_width = 0
        self._set_shape(shape)
        self.count = np.zeros(cap, dtype=np.int64)
        self.data, self.view = self._alloc(cap)

    def _set_shape(self, shape: tuple[int, ...] | None) -> None:
        """One step's logical shape (:data:`MAX_ROWS` rows for an ``ns`` field); None: not yet known."""
        self.shape = shape
        self.width = math.prod(shape) if shape is not None else 0  # values per step
        self.row_width = (math.prod(shape[1:]) if self.variable else self.width) if shape is not None else 0

    def _alloc(self, cap: int) -> tuple[np.ndarray, np.ndarray]:
        if not self.repeated:
            a = np.full(cap, np.nan)
            return a, a
        a = np.zeros((cap, self.width))
        return a, a.reshape(cap, *(self.shape or (0,)))

    def grow(self, cap: int) -> None:
        old, oldc = self.data, self.count
        self.data, self.view = self._alloc(cap)
        self.data[: len(old)] = old
        self.count = np.zeros(cap, dtype=np.int64)
        self.count[: len(oldc)] = oldc

    def present(self, n: int) -> np.ndarray:
        """The values of the first ``n`` steps laid end to end, the absent ones left out.

        A step's values are the first ``count`` of its row (row-major); integer kinds as int64.
        """
        if not self.repeated:
            vals = self.data[:n][self.count[:n] > 0]
            return vals if self.f.kind == "float" else vals.astype(np.int64)
        return self.data[:n][np.arange(self.width) < self.count[:n, None]]

    def put(self, i: int, value: Any) -> None:
        """Store ``value`` (None: absent) as step ``i`` of the block.

        Raises:
            ValueError: the value's shape differs from the first one's (more than :data:`MAX_ROWS` rows).
        """
        if value is None:
            self.count[i] = 0
            if not self.repeated:
                self.data[i] = np.nan
            return
        if not self.repeated:
            self.data[i] = value
            self.count[i] = 1
            return
        if self.shape is None:
            first = np.shape(value)
            self._set_shape((MAX_ROWS, *first[1:]) if self.variable else first)
            self.data, self.view = self._alloc(len(self.count))
        if self.variable:
            n = len(value)
            if n > MAX_ROWS:
                raise ValueError(f"{self.name}: {n} rows, more than {MAX_ROWS}")
            self.view[i, :n] = value
            self.count[i] = n * self.row_width
        else:
            self.view[i] = value
            self.count[i] = self.width


class TrialRecorder:
    """Writes one trial's MCAP log (implements :class:`balance_harness.logs.recorder.StepRecorder`).

    Args:
        path: output ``.mcap`` file (parent directories are created).
        metadata: the ``trial`` metadata record (string values), see :data:`TRIAL_KEYS`.
        attachments: ``{name: bytes}`` written right after the header (e.g. ``true_robot.xml``).
        joint_names: actuated joint names, Pinocchio order (``layout["joint_names"]``; default
            ``joint_<k>``).
        n_steps_hint: planned number of steps (sizes the first buffers; ``layout["n_steps_hint"]``).
        flush_every: steps per flush, i.e. per chunk (the trial loop flushes at this period).

    Raises:
        LogError: the file cannot be created.
    """

    def __init__(
        self,
        path: Path | str,
        *,
        metadata: Mapping[str, str],
        attachments: Mapping[str, bytes] | None = None,
        joint_names: list[str] | None = None,
        n_steps_hint: int = 0,
        flush_every: int = FLUSH_EVERY,
    ) -> None:
        t0 = time.perf_counter()
        self.path = Path(path)
        self.flush_every = max(1, int(flush_every))
        self.n_steps_hint = int(n_steps_hint)
        self._meta = {str(k): str(v) for k, v in metadata.items()}
        self._joint_names = list(joint_names) if joint_names is not None else None
        self._cap = max(
            1, min(self.flush_every, self.n_steps_hint) if self.n_steps_hint > 0 else self.flush_every
        )
        self._n = 0  # steps in the current block
        self._total = 0  # steps flushed before the current block
        self._closed = False
        self._layout_written = False
        #: the harness values of each buffered step in one row, [t, q, v, tau, ...] (the _HARNESS_ARGS
        #: laid end to end, at _slices), allocated at the first step
        self._hbuf = np.zeros((self._cap, 0))
        self._slices: list[tuple[str, int, int]] | None = None
        self._ctrl = [_Column(f, self._cap, None) for f in STEP_FIELDS if f.optional]
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: BinaryIO = open(self.path, "wb")  # noqa: SIM115 (closed by close())
        except OSError as exc:
            raise LogError(f"cannot create log '{self.path}': {exc.strerror}") from exc
        self._writer = Writer(
            self._file,
            chunk_size=CHUNK_SIZE,
            compression=chunk_compression(),
            index_types=IndexType.ALL,
            use_chunking=True,
        )
        version = distribution_version("balance-harness")
        self._writer.start(profile="", library=f"balance-harness/{version} {LIBRARY_IDENTIFIER}")
        self._writer.add_metadata(MD_TRIAL, self._meta)
        self._writer.add_metadata(MD_VERSIONS, package_versions())
        for name, data in (attachments or {}).items():
            self._writer.add_attachment(
                create_time=0, log_time=0, name=name, media_type=attachment_media_type(name), data=bytes(data)
            )
        sid = self._writer.register_schema(
            name=StepBlock.DESCRIPTOR.full_name,
            encoding=SchemaEncoding.Protobuf,
            data=build_file_descriptor_set(StepBlock).SerializeToString(),
        )
        self._channel = self._writer.register_channel(
            topic=TOPIC_STEPS, message_encoding=MessageEncoding.Protobuf, schema_id=sid
        )
        self._file.flush()
        #: wall time spent in the recorder so far: creating it (with its metadata and attachments), in
        #: record() and in flush() [s]
        self.busy_s = {"init": time.perf_counter() - t0, "record": 0.0, "flush": 0.0}

    @property
    def steps_recorded(self) -> int:
        """Steps recorded so far (flushed or buffered)."""
        return self._total + self._n

    # -- hot path ------------------------------------------------------------------------------------------

    def record(
        self,
        t: float,
        q: np.ndarray,
        v: np.ndarray,
        out: Any,
        com: np.ndarray,
        com_vel: np.ndarray,
        cp: np.ndarray,
        target: np.ndarray,
        hand: np.ndarray,
        disturbance: np.ndarray,
        /,
    ) -> None:
        """Copy one control step into the buffers (no encoding, no I/O).

        Args:
            t: simulation time [s].
            q: measured configuration, Pinocchio conventions.  # (nq,)
            v: measured velocity, Pinocchio conventions.  # (nv,)
            out: the controller's output: ``out.tau`` [N·m] (na,) is required, the diagnostics of
                :data:`balance_harness.logs.proto.step.STEP_FIELDS` are read from it when present.
            com: true CoM [m].  # (3,)
            com_vel: true CoM velocity [m/s].  # (3,)
            cp: true capture point [m].  # (2,)
            target: hand target [m].  # (3,)
            hand: true hand position [m].  # (3,)
            disturbance: the force of each disturbance applied, world frame [N], flattened.  # (3 nd,)

        Raises:
            LogError: the recorder is closed, or an array's size differs from the first step's (or an
                ``ns`` field has more than :data:`MAX_ROWS` rows).
        """
        t0 = time.perf_counter()
        if self._closed:
            raise LogError(f"record() on the closed log '{self.path}'")
        i = self._n
        if i == self._cap:
            self._grow()
        values = (q, v, out.tau, com, com_vel, cp, target, hand, disturbance)
        if self._slices is None:
            self._allocate(values)
        name = "t"
        try:
            row = self._hbuf[i]
            row[0] = t
            row[1:] = np.concatenate(values)
            for c in self._ctrl:
                name = c.name
                c.put(i, c.read(out))
        except (ValueError, IndexError, TypeError) as exc:
            if name == "t":  # which harness array does not fit?
                assert self._slices is not None
                bad = [n for (n, a, b), x in zip(self._slices, values, strict=True) if np.size(x) != b - a]
                name = bad[0] if bad else ", ".join(_HARNESS_ARGS)
            raise LogError(
                f"record() at t={t}: {name} does not fit the log's fixed sizes (those of the first step; "
                f"≤ {MAX_ROWS} rows): {exc}"
            ) from exc
        self._n = i + 1
        self.busy_s["record"] += time.perf_counter() - t0

    def _allocate(self, values: tuple[np.ndarray, ...]) -> None:
        """Lay the harness arrays out at the first step (their sizes are the log's)."""
        slices, a = [], 1
        for name, val in zip(_HARNESS_ARGS, values, strict=True):
            slices.append((name, a, a + int(np.size(val))))
            a += int(np.size(val))
        self._slices = slices
        self._hbuf = np.zeros((self._cap, a))

    def _grow(self) -> None:
        """Double the buffers (the caller flushes later than ``flush_every``)."""
        cap = 2 * self._cap
        h = np.zeros((cap, self._hbuf.shape[1]))
        h[: self._cap] = self._hbuf
        self._hbuf = h
        for c in self._ctrl:
            c.grow(cap)
        self._cap = cap

    # -- encoding and I/O ----------------------------------------------------------------------------------

    def flush(self) -> None:
        """Build the buffered steps' ``StepBlock`` message, write it as one chunk and flush the file.

        Raises:
            LogError: the recorder is closed, or an integer field is out of its protobuf range.
        """
        t0 = time.perf_counter()
        try:
            self._flush()
        finally:
            self.busy_s["flush"] += time.perf_counter() - t0

    def _flush(self) -> None:
        if self._closed:
            raise LogError(f"flush() on the closed log '{self.path}'")
        n, slices = self._n, self._slices
        if n == 0 or slices is None:
            self._writer.flush()
            return
        if not self._layout_written:
            self._write_layout(slices)
        h = self._hbuf[:n]
        try:
            block = StepBlock(t=h[:, 0].tolist(), step=range(self._total, self._total + n))
            for name, a, b in slices:
                getattr(block, name).extend(h[:, a:b].ravel().tolist())
            for c in self._ctrl:
                count = c.count[:n]
                getattr(block, c.name).extend(c.present(n).tolist())
                getattr(block, f"{c.name}_count").extend(count.tolist())
        except ValueError as exc:  # e.g. a negative or huge uint32
            raise LogError(
                f"flush() of '{self.path}': a value does not fit its protobuf field: {exc}"
            ) from exc
        lt = round(h[0, 0] * 1e9)
        self._writer.add_message(self._channel, lt, block.SerializeToString(), lt, sequence=self._total)
        self._writer.flush()  # closes the chunk, writes it with its message index, flushes the file
        self._total += n
        self._n = 0

    def _write_layout(self, slices: list[tuple[str, int, int]]) -> None:
        w = {name: b - a for name, a, b in slices}
        na = w["tau"]
        joints = self._joint_names if self._joint_names and len(self._joint_names) == na else None
        forces = next(c for c in self._ctrl if c.name == "contact_forces")
        layout = {
            "format": FORMAT,
            "joint_names": json.dumps(joints or [f"joint_{j}" for j in range(na)]),
            "nq": str(w["q"]),
            "nv": str(w["v"]),
            "na": str(na),
            "nc": str(forces.width // 3),
            "nd": str(w["disturbance_forces"] // 3),
            "max_rows": str(MAX_ROWS),
            "n_steps_hint": str(self.n_steps_hint),
            "flush_every": str(self.flush_every),
        }
        self._writer.add_metadata(MD_LAYOUT, layout)
        self._layout_written = True

    def close(self, summary: Mapping[str, Any] | None = None, /) -> None:
        """Flush the last steps, write the ``result`` metadata (if ``summary``), finish and close the file.

        A second call does nothing. Never raises from the file's finishing once the data is flushed
        (the loop calls it while handling the trial's own exception).

        Args:
            summary: the trial's result row; each value is JSON-encoded (numpy scalars allowed).
        """
        if self._closed:
            return
        try:
            self.flush()
            if summary is not None:
                self._writer.add_metadata(MD_RESULT, encode_result(summary))
            cost = {k: repr(v) for k, v in self.busy_s.items()}
            cost["steps"] = str(self.steps_recorded)
            self._writer.add_metadata(MD_RECORDER, cost)
            self._writer.finish()
        finally:
            self._closed = True
            self._file.close()

    def __enter__(self) -> TrialRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def chunk_compression() -> CompressionType:
    """Chunk compression of the logs: zstd, else lz4, else none (whichever is installed)."""
    try:
        import zstandard  # noqa: F401

        return CompressionType.ZSTD
    except ImportError:
        try:
            import lz4.frame  # noqa: F401

            return CompressionType.LZ4
        except ImportError:
            return CompressionType.NONE


def attachment_media_type(name: str) -> str:
    """Media type of an attachment from its file name's extension."""
    ext = name.rsplit(".", 1)[-1].lower()
    return {"xml": "application/xml", "json": "application/json", "toml": "application/toml"}.get(
        ext, "application/octet-stream"
    )


# ---------------------------------------------------------------------------------------------------------
# reader


@dataclass
class TrialLog:
    """A trial log read back.

    Attributes:
        path: the file.
        metadata: ``{record name: {key: value}}``: ``trial``, ``versions``, ``layout``, ``result``.
        attachments: ``{name: bytes}``.
        steps: per-step arrays from ``/steps`` (or ``/step``), keyed by
            :data:`balance_harness.logs.proto.step.STEP_FIELDS` name, first axis = step (T), float64 (the
            ``floats`` fields hold the logged float32 values exactly).
            Matrices have their logical shape (``contact_forces`` (T, nc, 3), ``cp_rows_slack``
            (T, ns_max)); rows beyond a step's count, and the steps where an optional field is absent,
            are NaN. Optional scalars (``qp_status``, ``qp_iterations``, ...) are float64, NaN where
            absent. A controller field absent at every step is not a key.
        counts: values per step of the ``ns`` fields (rows).  # (T,) each
        truncated: the file has no valid footer (the trial crashed or was killed): the arrays hold the
            steps of its complete chunks.
        truncation: why it is considered truncated ("" if not).
        joint_names: actuated joints (``layout``), Pinocchio order.
        format: the log's format (:data:`FORMAT`, :data:`FORMAT_V2` or :data:`FORMAT_V1`; "" if no layout
            was written).
    """

    path: Path
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    steps: dict[str, np.ndarray]
    counts: dict[str, np.ndarray]
    truncated: bool
    truncation: str = ""
    joint_names: list[str] = field(default_factory=list)
    format: str = ""

    @property
    def n_steps(self) -> int:
        """Number of control steps read."""
        return int(len(self.steps["t"]))

    @property
    def t(self) -> np.ndarray:
        """Simulation time of each step [s], shape (T,)."""
        return self.steps["t"]

    @property
    def trial(self) -> dict[str, str]:
        """The ``trial`` metadata record (empty if absent)."""
        return self.metadata.get(MD_TRIAL, {})

    @property
    def layout(self) -> dict[str, str]:
        """The ``layout`` metadata record (empty if absent)."""
        return self.metadata.get(MD_LAYOUT, {})

    @property
    def result(self) -> dict[str, Any] | None:
        """The decoded ``result`` record, None if the trial did not finish."""
        md = self.metadata.get(MD_RESULT)
        return None if md is None else decode_result(md)

    @property
    def controller(self) -> str:
        """The controller's name (``trial`` metadata; "" if absent)."""
        return self.trial.get("controller", "")

    def has(self, name: str) -> bool:
        """Whether the field ``name`` was logged at some step (controller diagnostics may be absent)."""
        return name in self.steps


class _Collector:
    """Accumulates the decoded records of either read path."""

    def __init__(self) -> None:
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        #: decoded ``StepBlock`` (format 3) or ``Step`` (formats 1, 2; exports) messages, and their times
        self.blocks: list[Any] = []
        self.block_times: list[int] = []
        self.steps: list[Any] = []
        self.step_times: list[int] = []
        self.topics: set[str] = set()
        self.library = ""
        self._decoders: dict[int, Any] = {}
        self._factory = DecoderFactory()

    @property
    def n_steps(self) -> int:
        """Control steps decoded so far."""
        return len(self.steps) + sum(len(b.t) for b in self.blocks)

    def metadata_record(self, rec: Metadata) -> None:
        self.metadata[rec.name] = dict(rec.metadata)

    def attachment(self, rec: Attachment) -> None:
        self.attachments[rec.name] = bytes(rec.data)

    def message(self, schema: Schema | None, channel: Channel, msg: Message) -> None:
        self.topics.add(channel.topic)
        expect = _SCHEMAS.get(channel.topic)
        if expect is None:
            return
        dec = self._decoders.get(channel.id)
        if dec is None:
            if schema is None or schema.name != expect:
                raise LogError(
                    f"channel {channel.topic} has schema {schema.name if schema else None!r}, not {expect}"
                )
            dec = self._factory.decoder_for(channel.message_encoding, schema)
            if dec is None:
                raise LogError(f"channel {channel.topic}: no protobuf decoder for its encoding")
            self._decoders[channel.id] = dec
        if channel.topic == TOPIC_STEPS:
            self.blocks.append(dec(bytes(msg.data)))
            self.block_times.append(msg.log_time)
        else:
            self.steps.append(dec(bytes(msg.data)))
            self.step_times.append(msg.log_time)


#: the channels holding control steps, and their schemas
_SCHEMAS = {TOPIC_STEPS: "balance_harness.StepBlock", TOPIC_STEP: "balance_harness.Step"}


def read_trial(path: Path | str) -> TrialLog:
    """Read a trial log: via the summary and indexes if the file is complete, else linearly.

    Args:
        path: an ``.mcap`` file written by :class:`TrialRecorder` (format :data:`FORMAT`, or
            :data:`FORMAT_V2`, :data:`FORMAT_V1` by an earlier version), or its Foxglove export.

    Returns:
        The log; ``truncated`` is True when the file lacks its footer (the steps of its complete
        chunks are returned).

    Raises:
        LogError: unreadable, not an MCAP file, not a balance-harness trial log, of a format this version
            does not read, or corrupt before its first control step.
    """
    p = Path(path)
    col, truncated, reason = _collect(p)
    return _assemble(p, col, truncated, reason)


def step_messages(log: TrialLog) -> Iterator[tuple[int, int, bytes]]:
    """The log's control steps as ``Step`` messages, one per step (what the Foxglove export writes).

    Each is built with the protobuf runtime's class from the arrays :func:`read_trial` returned: the
    logged single-precision values exactly, an absent controller field (NaN at that step) unset.

    Yields:
        ``(log_time [ns], step index, the serialized Step)``, in step order.

    Raises:
        LogError: an integer field is out of its protobuf range.
    """
    n = log.n_steps
    rep: list[tuple[str, list[list[float]], list[int]]] = []
    scal: list[tuple[str, bool, list[float]]] = []
    for f in STEP_FIELDS:
        a = log.steps.get(f.name)
        if a is None or f.name in ("t", "step"):
            continue
        if f.kind != "floats":
            scal.append((f.name, f.kind != "float", a.tolist()))
            continue
        flat = a.reshape(n, -1)
        if f.variable:
            k = (log.counts[f.name] * (flat.shape[1] // max(1, a.shape[1]))).tolist()
        elif f.optional:
            k = np.where(np.isnan(flat).all(axis=1), 0, flat.shape[1]).tolist()
        else:
            k = [flat.shape[1]] * n
        rep.append((f.name, flat.tolist(), k))
    t, index = log.t.tolist(), log.steps["step"].tolist()
    try:
        for j in range(n):
            msg = Step(t=t[j], step=index[j])
            for name, rows, counts in rep:
                if counts[j]:
                    getattr(msg, name).extend(rows[j][: counts[j]])
            for name, integer, vals in scal:
                x = vals[j]
                if x == x:  # not NaN: present
                    setattr(msg, name, int(x) if integer else x)
            yield round(t[j] * 1e9), index[j], msg.SerializeToString()
    except ValueError as exc:
        raise LogError(f"'{log.path}': a value does not fit its protobuf field: {exc}") from exc


def _collect(p: Path) -> tuple[_Collector, bool, str]:
    """Read the records of a log; return them, whether the file is truncated, and why."""
    complete = _check_file(p)
    col: _Collector | None = None
    reason = ""
    if complete:
        try:
            col = _read_indexed(p)
        except LogError:
            raise
        except Exception as exc:  # noqa: BLE001 (any failure of the indexed path: fall back)
            reason = f"index unreadable ({exc}); read linearly"
            col = None
    truncated = False
    if col is None:
        col, truncated, why = _read_linear(p)
        reason = why if truncated else reason
    return col, truncated, reason


def _check_file(p: Path) -> bool:
    """Check the magic bytes; return whether the file ends with a footer record and the closing magic.

    Raises:
        LogError: unreadable, empty, or not an MCAP file.
    """
    try:
        with open(p, "rb") as fh:
            head = fh.read(len(MCAP_MAGIC))
            size = fh.seek(0, io.SEEK_END)
            tail = b""
            if size >= 2 * len(MCAP_MAGIC) + _FOOTER_RECORD:
                fh.seek(size - _FOOTER_RECORD - len(MCAP_MAGIC))
                tail = fh.read(_FOOTER_RECORD + len(MCAP_MAGIC))
    except OSError as exc:
        raise LogError(f"cannot read '{p}': {exc.strerror or exc}") from exc
    if head != MCAP_MAGIC:
        what = "an empty file" if size == 0 else "not an MCAP file (bad magic bytes)"
        raise LogError(f"'{p}' is {what}")
    return (
        len(tail) == _FOOTER_RECORD + len(MCAP_MAGIC)
        and tail[-len(MCAP_MAGIC) :] == MCAP_MAGIC
        and tail[0] == _OP_FOOTER
        and struct.unpack_from("<Q", tail, 1)[0] == _FOOTER_RECORD - 9
    )


def _read_indexed(p: Path) -> _Collector:
    col = _Collector()
    with open(p, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None:
            raise McapError("no summary section")
        col.library = reader.get_header().library
        for md in reader.iter_metadata():
            col.metadata_record(md)
        for att in reader.iter_attachments():
            col.attachment(att)
        col.topics = {c.topic for c in summary.channels.values()}
        for schema, channel, msg in reader.iter_messages(topics=list(_SCHEMAS), log_time_order=False):
            col.message(schema, channel, msg)
    return col


def _record_spans(data: bytes) -> tuple[int, bool, str]:
    """End of the complete records after the magic, whether footer + magic close the file, and why not."""
    pos, n = len(MCAP_MAGIC), len(data)
    while True:
        if pos == n:
            return pos, False, f"ends after {pos} bytes without a footer"
        if pos + 9 > n:
            return pos, False, f"incomplete record header at byte {pos}"
        opcode, length = struct.unpack_from("<BQ", data, pos)
        end = pos + 9 + length
        if end > n:
            return pos, False, f"incomplete record (opcode 0x{opcode:02x}, {length} bytes) at byte {pos}"
        if opcode == _OP_FOOTER:
            if data[end : end + len(MCAP_MAGIC)] == MCAP_MAGIC:
                return end + len(MCAP_MAGIC), True, ""
            return end, False, f"footer at byte {pos} not followed by the closing magic"
        pos = end


def _read_linear(p: Path) -> tuple[_Collector, bool, str]:
    """Read records in file order, stopping at the first incomplete (or corrupt) record."""
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise LogError(f"cannot read '{p}': {exc.strerror or exc}") from exc
    end, complete, why = _record_spans(data)
    col = _Collector()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    reader = StreamReader(io.BytesIO(memoryview(data)[:end]), skip_magic=False, validate_crcs=True)
    records: Iterator[Any] = iter(reader.records)
    try:
        for rec in records:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    raise McapError(f"message on unknown channel {rec.channel_id}")
                col.message(schemas.get(ch.schema_id), ch, rec)
            elif isinstance(rec, Metadata):
                col.metadata_record(rec)
            elif isinstance(rec, Attachment):
                col.attachment(rec)
            elif isinstance(rec, Header):
                col.library = rec.library
            elif isinstance(rec, Footer):
                break
    except LogError:
        raise
    except Exception as exc:  # noqa: BLE001 (EndOfFile at the cut, or corruption)
        if isinstance(exc, EndOfFile) and not complete:
            pass  # the expected end of the complete records
        elif col.n_steps:
            return col, True, f"corrupt record after step {col.n_steps}: {exc}"
        else:
            raise LogError(f"'{p}' is corrupt: {type(exc).__name__}: {exc}") from exc
    return col, not complete, why


def _assemble(p: Path, col: _Collector, truncated: bool, reason: str) -> TrialLog:
    layout = col.metadata.get(MD_LAYOUT, {})
    ours = col.library.startswith("balance-harness")
    stepped = col.topics & set(_SCHEMAS)
    if not col.n_steps and MD_TRIAL not in col.metadata and not stepped and not ours:
        raise LogError(
            f"'{p}' is an MCAP file but not a balance-harness trial log (no '{MD_TRIAL}' metadata, "
            f"no {TOPIC_STEPS} or {TOPIC_STEP} channel)"
        )
    fmt = layout.get("format", "")
    if fmt and fmt not in READABLE_FORMATS:
        writer = col.metadata.get(MD_VERSIONS, {}).get("balance-harness", "?")
        raise LogError(
            f"'{p}' is a log of format {fmt!r}, written by balance-harness {writer}; this balance-harness "
            f"({distribution_version('balance-harness')}) reads {', '.join(READABLE_FORMATS)}: "
            f"read it with balance-harness {writer} or newer"
        )
    if col.n_steps and not fmt:
        raise LogError(f"'{p}': control steps but no '{MD_LAYOUT}' metadata record (format unknown)")
    if col.blocks:
        order = np.argsort(np.asarray(col.block_times, dtype=np.int64), kind="stable")
        steps, counts = _blocks_to_arrays(p, [col.blocks[i] for i in order], layout)
    else:  # per-step messages: a log of format 1 or 2, or an export
        order = np.argsort(np.asarray(col.step_times, dtype=np.int64), kind="stable")
        steps, counts = _steps_to_arrays([col.steps[i] for i in order], layout, v1=fmt == FORMAT_V1)
    return TrialLog(
        path=p,
        metadata=col.metadata,
        attachments=col.attachments,
        steps=steps,
        counts=counts,
        truncated=truncated,
        truncation=reason if truncated else "",
        joint_names=_json_list(layout.get("joint_names")),
        format=fmt,
    )


def _json_list(text: str | None) -> list[str]:
    if not text:
        return []
    try:
        v = json.loads(text)
    except json.JSONDecodeError:
        return []
    return [str(x) for x in v] if isinstance(v, list) else []


def _sizes(layout: Mapping[str, str]) -> dict[str, int]:
    """The size symbols of the ``layout`` record (``nq``, ``nv``, ``na``, ``nc``, ``nd``) it has."""
    sizes: dict[str, int] = {}
    for key in ("nq", "nv", "na", "nc", "nd"):
        try:
            sizes[key] = int(layout[key])
        except (KeyError, ValueError):
            pass
    return sizes


def _blocks_to_arrays(
    p: Path, blocks: list[Any], layout: Mapping[str, str]
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The ``StepBlock`` messages' fields as arrays of their logical shapes (see :class:`TrialLog`).

    Raises:
        LogError: a block's values do not match its counts (or a harness field its width).
    """
    sizes = _sizes(layout)
    nt = sum(len(b.t) for b in blocks)
    steps: dict[str, np.ndarray] = {"t": np.zeros(0)}
    counts: dict[str, np.ndarray] = {}
    if nt == 0:
        return steps, counts

    def cat(name: str, dtype: type = np.float64) -> np.ndarray:
        return np.concatenate([np.array(getattr(b, name), dtype=dtype) for b in blocks])

    for f in STEP_FIELDS:
        if f.kind != "floats" and not f.optional:  # t, step
            steps[f.name] = cat(f.name, np.float64 if f.kind == "double" else np.int64)
            continue
        vals = cat(f.name)
        if not f.optional:
            width = _width(f, sizes) or len(vals) // nt
            if len(vals) != nt * width:
                raise LogError(f"'{p}': {f.name} has {len(vals)} values for {nt} steps of {width}")
            steps[f.name] = vals.reshape(nt, *_logical(f, sizes, width))
            continue
        count = cat(f"{f.name}_count", np.int64)
        if len(count) == len(vals) == 0:  # no counts, no values: absent at every step
            continue
        if len(count) != nt or count.sum() != len(vals):
            raise LogError(f"'{p}': {f.name} has {len(vals)} values, its counts {int(count.sum())}")
        if not count.any():
            continue
        if f.kind != "floats":
            out = np.full(nt, np.nan)
            out[count > 0] = vals
            steps[f.name] = out
            continue
        row = _width(f, sizes) or (1 if f.variable else int(count.max()))  # values per row (per step)
        if f.variable:  # (T, most rows, *rest), NaN beyond a step's rows
            rows = count // row
            shape: tuple[int, ...] = (int(rows.max()), *_logical(f, sizes, row)[1:])
            counts[f.name] = rows
        else:
            if np.any((count != 0) & (count != row)):
                raise LogError(f"'{p}': {f.name} has a step with other than {row} values")
            shape = _logical(f, sizes, row)
        grid = np.full((nt, math.prod(shape)), np.nan)
        grid[np.arange(grid.shape[1]) < count[:, None]] = vals  # each step's values, row-major
        steps[f.name] = grid.reshape(nt, *shape)
    return steps, counts


def _steps_to_arrays(
    msgs: list[Any], layout: Mapping[str, str], v1: bool = False
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Stack the Step messages into arrays of the fields' logical shapes (see :class:`TrialLog`).

    Works on the messages of either format: the fields are looked up by name in each file's own schema
    (a :data:`FORMAT_V1` message has the same names for the same quantities, as doubles); a first-format
    log's ``cp_rows_slack`` is computed from its ``cp_rows_u − cp_rows_A · dv``.
    """
    nt = len(msgs)
    sizes = _sizes(layout)
    steps: dict[str, np.ndarray] = {}
    counts: dict[str, np.ndarray] = {}
    if nt == 0:
        steps["t"] = np.zeros(0)
        return steps, counts
    desc = msgs[0].DESCRIPTOR.fields_by_name
    for f in STEP_FIELDS:
        fd = desc.get(f.name)
        if fd is None:
            continue
        if f.kind != "floats":
            if fd.has_presence:
                vals = [getattr(m, f.name) if m.HasField(f.name) else math.nan for m in msgs]
                if all(x != x for x in vals):
                    continue
            else:
                vals = [getattr(m, f.name) for m in msgs]
            dtype = np.float64 if (f.optional or f.kind == "double") else np.int64
            steps[f.name] = np.array(vals, dtype=dtype)
            continue
        arr, rows = _stack(f, [getattr(m, f.name) for m in msgs], sizes)
        if arr is None:
            continue
        steps[f.name] = arr
        if f.variable:
            counts[f.name] = rows
    if v1 and "cp_rows_u" in desc:
        arr, rows = _v1_cp_rows_slack(msgs, sizes)
        steps["cp_rows_slack"], counts["cp_rows_slack"] = arr, rows
    return steps, counts


def _width(f: StepField, sizes: Mapping[str, int]) -> int:
    """Values per row of a ``floats`` field (per step for a fixed one); 0 when a size symbol is unknown."""
    dims = f.shape[1:] if f.variable else f.shape
    w = 1
    for s in dims:
        w *= sizes.get(s, 0) if isinstance(s, str) else int(s)
    return w


def _stack(f: StepField, vals: list[Any], sizes: Mapping[str, int]) -> tuple[np.ndarray | None, np.ndarray]:
    """One ``floats`` field over the steps: (T, *shape) with NaN where absent; None if never present."""
    nt = len(vals)
    lens = np.array([len(v) for v in vals], dtype=np.int64)
    if f.optional and not lens.any():
        return None, lens
    flat = np.array(list(itertools.chain.from_iterable(vals)), dtype=np.float64)
    width = _width(f, sizes) or int(lens.max())
    if f.variable:
        rows = lens // max(width, 1)
        first = int(rows.max())
        shape: tuple[int, ...] = (nt, first) + tuple(
            sizes.get(s, 0) if isinstance(s, str) else int(s) for s in f.shape[1:]
        )
        total = first * width
    else:
        rows = lens
        shape = (nt, *_logical(f, sizes, width))
        total = width
    if np.all(lens == total):
        return flat.reshape(shape), rows
    out = np.full((nt, total), np.nan)
    ok = (lens <= total) if f.variable else (lens == total)
    starts = np.concatenate([[0], np.cumsum(lens)[:-1]])
    for i in np.flatnonzero(ok & (lens > 0)).tolist():
        out[i, : lens[i]] = flat[starts[i] : starts[i] + lens[i]]
    return out.reshape(shape), rows


def _logical(f: StepField, sizes: Mapping[str, int], width: int) -> tuple[int, ...]:
    """The logical shape of a fixed ``floats`` field (an unknown symbol takes what the width leaves)."""
    dims = [sizes.get(s, 0) if isinstance(s, str) else int(s) for s in f.shape]
    if 0 in dims:
        known = math.prod(d for d in dims if d)
        dims = [d or width // max(known, 1) for d in dims]
    return tuple(dims)


def _v1_cp_rows_slack(msgs: list[Any], sizes: Mapping[str, int]) -> tuple[np.ndarray, np.ndarray]:
    """``u − A v̇`` per step from a first-format log's ``cp_rows_A`` (ns, nv), ``cp_rows_u``, ``dv``."""
    nv = sizes.get("nv") or len(msgs[0].v)
    out: list[np.ndarray] = []
    for m in msgs:
        u = np.array(m.cp_rows_u, dtype=float)
        a = np.array(m.cp_rows_A, dtype=float).reshape(len(u), nv)
        out.append(u - a @ np.array(m.dv, dtype=float))
    rows = np.array([len(x) for x in out], dtype=np.int64)
    arr = np.full((len(out), int(rows.max()) if len(out) else 0), np.nan)
    for i, x in enumerate(out):
        arr[i, : len(x)] = x
    return arr, rows


def read_metadata(path: Path | str) -> tuple[dict[str, dict[str, str]], bool]:
    """Only the metadata records of a log (cheap for complete files: via the metadata index).

    Args:
        path: the ``.mcap`` file.

    Returns:
        ``({record name: {key: value}}, truncated)``.

    Raises:
        LogError: unreadable or not an MCAP file.
    """
    p = Path(path)
    complete = _check_file(p)
    if complete:
        try:
            with open(p, "rb") as fh:
                reader = make_reader(fh)
                if reader.get_summary() is not None:
                    return {m.name: dict(m.metadata) for m in reader.iter_metadata()}, False
        except Exception:  # noqa: BLE001 (unreadable index: linear scan below)
            pass
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise LogError(f"cannot read '{p}': {exc.strerror or exc}") from exc
    end, complete, _ = _record_spans(data)
    out: dict[str, dict[str, str]] = {}
    pos = len(MCAP_MAGIC)
    while pos < end:
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if opcode == _OP_METADATA:
            try:
                rec = next(StreamReader(io.BytesIO(data[pos : pos + 9 + length]), skip_magic=True).records)
            except Exception:  # noqa: BLE001 (a corrupt record ends the scan)
                break
            if isinstance(rec, Metadata):
                out[rec.name] = dict(rec.metadata)
        elif opcode == _OP_FOOTER:
            break
        pos += 9 + length
    return out, not complete


__all__ = [
    "FORMAT",
    "FORMAT_V1",
    "FORMAT_V2",
    "LogError",
    "MD_RECORDER",
    "READABLE_FORMATS",
    "TOPIC_STEP",
    "TOPIC_STEPS",
    "TrialLog",
    "TrialRecorder",
    "decode_result",
    "distribution_version",
    "encode_result",
    "package_versions",
    "read_metadata",
    "read_trial",
    "step_messages",
]
