"""MCAP trial logs: :class:`TrialRecorder` writes one trial, :func:`read_trial` reads it back.

A log is a chunked, indexed MCAP file (zstd-compressed chunks) whose messages are protobuf-encoded, so
that Foxglove and rerun decode it without this package. Message ``log_time`` is the simulation time in
nanoseconds. Channels (see ``docs/log-format.md`` for every field and unit):

- ``/step`` ``balance_harness.Step``: everything one control step computed and measured
  (:mod:`harness.proto.step`);
- ``/tf`` ``foxglove.FrameTransforms``: every body pose, parent ``world``, child = body name;
- ``/joint_states`` ``foxglove.JointStates``: actuated joint positions, velocities, accelerations, torques;
- ``/scene`` ``foxglove.SceneUpdate``: support polygon, robust polygon, capture points (real, estimated),
  capture-point polytope, CoM (real, estimated), contact forces (arrows), hand and hand target.

Metadata records: ``trial`` (the recorder's ``metadata`` argument: scenario TOML, controller, cell, trial,
seed, bounds, errors JSON, ...), ``versions`` (package versions), ``layout`` (sizes and names, written
with the first chunk) and ``result`` (the trial's result row, JSON-encoded values, written by
:meth:`TrialRecorder.close`). Attachments: whatever the caller passes (the trial loop passes
``true_robot.xml``, the full-precision MJCF the trial simulated, and ``errors.json``).

Encoding: ``/step`` is built with the protobuf runtime; ``/tf``, ``/joint_states`` and ``/scene`` have
fixed layouts and are written as protobuf wire bytes directly (doubles packed with numpy or
``struct``), which is several times faster; the standard decoders read them (tested).

Crash safety: :meth:`TrialRecorder.flush` closes the current chunk and flushes the file, so a trial that
crashes or is killed leaves a file readable up to its last flush; :func:`read_trial` reads such a file
linearly and sets ``truncated``.
"""

from __future__ import annotations

import functools
import importlib.metadata
import io
import json
import math
import struct
import tomllib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType, Writer
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.schema import build_file_descriptor_set

from controllers.base import ControlOutput
from harness.proto.step import STEP_FIELDS, Step

#: value of ``layout["format"]``; bumped when a field changes meaning
FORMAT = "balance-harness-trial/1"
TOPIC_STEP = "/step"
TOPIC_TF = "/tf"
TOPIC_JOINTS = "/joint_states"
TOPIC_SCENE = "/scene"
WORLD_FRAME = "world"
#: metadata record names
MD_TRIAL, MD_VERSIONS, MD_LAYOUT, MD_RESULT = "trial", "versions", "layout", "result"
#: keys the trial loop is expected to put into the ``trial`` metadata record
TRIAL_KEYS = ("scenario", "controller", "cell", "trial", "seed", "mass_error_pct", "com_error_mm", "errors")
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
MAX_POLYGON_ROWS = 8
MAX_POLYTOPE_VERTICES = 64
#: length of a contact-force arrow per newton [m/N]
FORCE_ARROW_SCALE = 1e-3
#: upper bound of a chunk [bytes]; chunks are normally closed by flush()
CHUNK_SIZE = 16 * 1024 * 1024
MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_FOOTER = 0x02
_OP_METADATA = 0x0C
_FOOTER_RECORD = 9 + 20  # opcode, length, summary_start, summary_offset_start, summary_crc [bytes]


class LogError(ValueError):
    """A trial log that cannot be written or read: not an MCAP file, not a trial log, corrupt, bad input."""


# ---------------------------------------------------------------------------------------------------------
# geometry helpers (shared with harness.replay)


def halfplane_polygon(B: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Vertices of the bounded convex polygon ``{x : B x ≤ b}``, counter-clockwise.

    Fast path: with the rows sorted by normal angle, the vertices are the intersections of consecutive
    rows, valid when each satisfies every inequality (no redundant row). Otherwise every pair of lines is
    intersected and the feasible intersections are kept (ns ≤ 8: at most 28 pairs).

    Args:
        B: row normals.  # (ns, 2)
        b: offsets [m].  # (ns,)
        tol: feasibility tolerance [m].

    Returns:
        Vertices [m], counter-clockwise, without repetition; empty if the set is empty or has fewer
        than three rows (the set is assumed bounded).  # (k, 2)
    """
    B = np.asarray(B, dtype=float).reshape(-1, 2)
    b = np.asarray(b, dtype=float).reshape(-1)
    n = len(b)
    if n < 3:
        return np.zeros((0, 2))
    fast = _consecutive_vertices(B.tolist(), b.tolist(), tol)
    if fast is not None:
        return np.array(fast) if len(fast) >= 3 else np.zeros((0, 2))
    i, j = np.triu_indices(n, 1)
    det = B[i, 0] * B[j, 1] - B[i, 1] * B[j, 0]
    ok = np.abs(det) > 1e-12
    i, j, det = i[ok], j[ok], det[ok]
    pts = np.column_stack([(b[i] * B[j, 1] - B[i, 1] * b[j]) / det, (B[i, 0] * b[j] - b[i] * B[j, 0]) / det])
    pts = pts[np.all(pts @ B.T <= b + tol, axis=1)]
    if len(pts) < 3:
        return np.zeros((0, 2))
    pts = np.unique(np.round(pts, 9), axis=0)
    return angular_order(pts) if len(pts) >= 3 else np.zeros((0, 2))


def _consecutive_vertices(
    B: list[list[float]], b: list[float], tol: float
) -> list[tuple[float, float]] | None:
    """Fast path of :func:`halfplane_polygon` in plain Python (ns ≤ 8); None if a row is redundant."""
    rows = sorted(zip(B, b, strict=True), key=lambda r: math.atan2(r[0][1], r[0][0]))
    n = len(rows)
    pts: list[tuple[float, float]] = []
    for k in range(n):
        (a1, a2), c1 = rows[k]
        (d1, d2), c2 = rows[(k + 1) % n]
        det = a1 * d2 - a2 * d1
        if det <= 1e-12:
            return None
        x, y = (c1 * d2 - a2 * c2) / det, (a1 * c2 - c1 * d1) / det
        for (e1, e2), c in rows:
            if e1 * x + e2 * y > c + tol:
                return None
        if not pts or abs(x - pts[-1][0]) > 1e-12 or abs(y - pts[-1][1]) > 1e-12:
            pts.append((x, y))
    if len(pts) > 1 and abs(pts[-1][0] - pts[0][0]) <= 1e-12 and abs(pts[-1][1] - pts[0][1]) <= 1e-12:
        pts.pop()
    return pts


def angular_order(points: np.ndarray) -> np.ndarray:
    """Points sorted counter-clockwise by angle around their centroid (a convex polygon's vertex order).

    Args:
        points: points [m].  # (k, 2)

    Returns:
        The same points, reordered.  # (k, 2)
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(p) < 3:
        return p
    c = p.mean(axis=0)
    return p[np.argsort(np.arctan2(p[:, 1] - c[1], p[:, 0] - c[0]), kind="stable")]


def capture_point_margin(B: np.ndarray, b: np.ndarray, rows: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """Margin of capture points in their support polygons: ``min_j (b_j − B_j ξ)``, per step.

    Args:
        B: row normals, rows beyond ``rows[k]`` ignored.  # (T, R, 2)
        b: offsets [m].  # (T, R)
        rows: valid rows per step.  # (T,)
        xi: capture points [m].  # (T, 2)

    Returns:
        Margin [m]: > 0 inside, < 0 outside; NaN for a step without rows.  # (T,)
    """
    r = np.einsum("trk,tk->tr", B, xi)
    slack = b - r
    valid = np.arange(B.shape[1])[None, :] < np.asarray(rows)[:, None]
    slack = np.where(valid, slack, np.inf)
    m = slack.min(axis=1) if slack.shape[1] else np.full(len(rows), np.inf)
    return np.where(np.isfinite(m), m, np.nan)


def arrow_quaternions(d: np.ndarray) -> np.ndarray:
    """Quaternions ``(x, y, z, w)`` rotating the +x axis onto each direction.

    Args:
        d: directions (need not be unit; zero gives identity).  # (n, 3)

    Returns:
        Unit quaternions, xyzw.  # (n, 4)
    """
    d = np.asarray(d, dtype=float).reshape(-1, 3)
    nrm = np.linalg.norm(d, axis=1, keepdims=True)
    u = np.divide(d, nrm, out=np.zeros_like(d), where=nrm > 0)
    u[nrm[:, 0] == 0] = (1.0, 0.0, 0.0)
    q = np.column_stack([np.zeros(len(u)), -u[:, 2], u[:, 1], 1.0 + u[:, 0]])
    back = q[:, 3] < 1e-9  # d ≈ −x: half-turn about z
    q[back] = (0.0, 0.0, 1.0, 0.0)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def distribution_version(name: str) -> str:
    """Installed version of the distribution ``name`` (``"not installed"`` when it is missing)."""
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


_SMALL_VARINTS = [bytes((i,)) for i in range(128)]


def _varint(n: int) -> bytes:
    """Protobuf base-128 varint of a non-negative integer."""
    if n < 128:
        return _SMALL_VARINTS[n]
    out = bytearray()
    while True:
        byte = n & 0x7F
        n >>= 7
        if n:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _len_field(number: int, payload: bytes) -> bytes:
    """A length-delimited protobuf field (wire type 2)."""
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


def _timestamp(ns: int) -> bytes:
    """A ``google.protobuf.Timestamp`` message body (zero fields omitted)."""
    sec, nanos = divmod(ns, 1_000_000_000)
    return (b"\x08" + _varint(sec) if sec else b"") + (b"\x10" + _varint(nanos) if nanos else b"")


def _tagged_doubles(values: np.ndarray, tags: tuple[bytes | None, ...]) -> np.ndarray:
    """Interleave constant tag bytes with doubles: the wire form of fixed-layout protobuf messages.

    Args:
        values: doubles; the last axis has one entry per ``None`` in ``tags``.  # (..., m)
        tags: byte strings and ``None`` (a placeholder for the next double).

    Returns:
        A packed structured array, one record per leading index (``.tobytes()`` gives the wire bytes).
    """
    dtype, template, names = _record_layout(tags)
    rec = np.empty(values.shape[:-1], dtype=dtype)
    rec[...] = template
    for k, name in enumerate(names):
        rec[name] = values[..., k]
    return rec


@functools.lru_cache(maxsize=32)
def _record_layout(tags: tuple[bytes | None, ...]) -> tuple[np.dtype, np.ndarray, list[str]]:
    fields: list[tuple[str, str]] = []
    consts: list[tuple[str, int]] = []
    names: list[str] = []
    for tag in tags:
        if tag is None:
            names.append(f"v{len(names)}")
            fields.append((names[-1], "<f8"))
        else:
            for byte in tag:
                consts.append((f"c{len(consts)}", byte))
                fields.append((consts[-1][0], "u1"))
    dtype = np.dtype(fields)
    template = np.zeros((), dtype=dtype)
    for name, byte in consts:
        template[name] = byte
    return dtype, template, names


#: FrameTransform numeric tail: translation {x, y, z}, rotation {x, y, z, w} (65 bytes)
_TF_TAGS: tuple[bytes | None, ...] = (b"\x09", None, b"\x11", None, b"\x19", None, b"\x2a\x24")
_TF_TAGS += (b"\x09", None, b"\x11", None, b"\x19", None, b"\x21", None)
_TF_TAIL = 65
#: JointState numeric tail: position, velocity, acceleration, effort (36 bytes)
_JS_TAGS = (b"\x11", None, b"\x19", None, b"\x21", None, b"\x29", None)
_JS_TAIL = 36


class _TfEncoder:
    """Encodes ``FrameTransforms`` of fixed child names: per-body bytes precomputed, doubles vectorized."""

    def __init__(self, names: list[str]) -> None:
        self.children = [_len_field(3, n.encode()) + b"\x22\x1b" for n in names]
        self._leads: dict[int, list[bytes]] = {}

    def encode(self, ns: int, rec: np.ndarray) -> bytes:
        """One message from the packed numeric records of its transforms (``_TF_TAGS`` layout)."""
        head = _len_field(1, _timestamp(ns)) + _len_field(2, WORLD_FRAME.encode())
        leads = self._leads.get(len(head))
        if leads is None:
            leads = [b"\x0a" + _varint(len(head) + len(c) + _TF_TAIL) for c in self.children]
            self._leads[len(head)] = leads
        blob = rec.tobytes()
        parts: list[bytes] = []
        for j, (lead, child) in enumerate(zip(leads, self.children, strict=True)):
            parts += (lead, head, child, blob[j * _TF_TAIL : (j + 1) * _TF_TAIL])
        return b"".join(parts)


def _joint_prefixes(names: list[str]) -> list[bytes]:
    out = []
    for name in names:
        nm = _len_field(1, name.encode())
        out.append(b"\x12" + _varint(len(nm) + _JS_TAIL) + nm)
    return out


def _joint_states(ns: int, prefixes: list[bytes], rec: np.ndarray) -> bytes:
    blob = rec.tobytes()
    parts = [_len_field(1, _timestamp(ns))]
    parts += [pre + blob[j * _JS_TAIL : (j + 1) * _JS_TAIL] for j, pre in enumerate(prefixes)]
    return b"".join(parts)


_VEC3 = struct.Struct("<BdBdBd")  # Vector3 / Point3 body, fields 1-3: 27 bytes
_VEC4 = struct.Struct("<BdBdBdBd")  # Quaternion (x, y, z, w) / Color (r, g, b, a) body: 36 bytes
_ARROW_DIMS = struct.Struct("<BdBdBdBd")  # ArrowPrimitive fields 2-5


def _color(r: float, g: float, b: float, a: float = 1.0) -> bytes:
    """Wire bytes of a ``foxglove.Color`` body."""
    return _VEC4.pack(0x09, r, 0x11, g, 0x19, b, 0x21, a)


def _pose(x: float, y: float, z: float, q: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)) -> bytes:
    """Wire bytes of a ``foxglove.Pose`` body (position, orientation xyzw): 67 bytes."""
    return (
        b"\x0a\x1b"
        + _VEC3.pack(0x09, x, 0x11, y, 0x19, z)
        + b"\x12\x24"
        + _VEC4.pack(0x09, q[0], 0x11, q[1], 0x19, q[2], 0x21, q[3])
    )


_C_SUPPORT = _color(0.10, 0.75, 0.25)
_C_ROBUST = _color(1.00, 0.55, 0.00)
_C_POLYTOPE = _color(0.60, 0.20, 0.85)
_C_CP_REAL = _color(0.90, 0.10, 0.10)
_C_CP_EST = _color(0.10, 0.35, 0.95)
_C_COM_REAL = _color(0.90, 0.40, 0.40)
_C_COM_EST = _color(0.40, 0.55, 0.95)
_C_FORCE = _color(0.95, 0.85, 0.10)
_C_TARGET = _color(1.00, 0.75, 0.00, 0.8)
_C_HAND = _color(0.00, 0.80, 0.80)
_POSE_IDENTITY = _pose(0.0, 0.0, 0.0)
#: a LinePrimitive point: field 5 (Point3, 27 bytes)
_POINT = struct.Struct("<BBBdBdBd")
#: SceneEntity field numbers of the primitives used
_F_ARROWS, _F_SPHERES, _F_LINES = 7, 9, 11


def _sphere(x: float, y: float, z: float, diameter: float, color: bytes) -> tuple[int, bytes]:
    """A ``SpherePrimitive`` as (SceneEntity field, wire bytes)."""
    d = diameter
    return _F_SPHERES, (
        b"\x0a\x43"
        + _pose(x, y, z)
        + b"\x12\x1b"
        + _VEC3.pack(0x09, d, 0x11, d, 0x19, d)
        + b"\x1a\x24"
        + color
    )


def _loop(xy: np.ndarray, z: float, color: bytes, thickness: float = 0.006) -> list[tuple[int, bytes]]:
    """A ``LinePrimitive`` LINE_LOOP through ``xy`` at height ``z`` [m]; none if < 2 points."""
    if len(xy) < 2:
        return []
    pts = b"".join([_POINT.pack(0x2A, 0x1B, 0x09, x, 0x11, y, 0x19, z) for x, y in xy.tolist()])
    body = (
        b"\x08\x01\x12\x43"
        + _POSE_IDENTITY
        + b"\x19"
        + struct.pack("<d", thickness)
        + pts
        + b"\x32\x24"
        + color
    )
    return [(_F_LINES, body)]


def _arrow(p: Iterable[float], q: Iterable[float], length: float, color: bytes) -> tuple[int, bytes]:
    """An ``ArrowPrimitive`` from ``p`` along the x axis of quaternion ``q`` (xyzw), ``length`` [m]."""
    x, y, z = p
    qx, qy, qz, qw = q
    head = min(0.02, 0.3 * length)
    dims = _ARROW_DIMS.pack(0x11, length - head, 0x19, 0.004, 0x21, head, 0x29, 0.012)
    return _F_ARROWS, b"\x0a\x43" + _pose(x, y, z, (qx, qy, qz, qw)) + dims + b"\x32\x24" + color


def _entity(head: bytes, entity_id: str, prims: Iterable[tuple[int, bytes]]) -> bytes:
    """A ``SceneEntity`` field of a ``SceneUpdate`` (field 2); ``head`` = timestamp + frame_id fields."""
    body = head + _len_field(3, entity_id.encode()) + b"".join(_len_field(f, pb) for f, pb in prims)
    return _len_field(2, body)


class _Buffers:
    """Preallocated per-step arrays of one flush block (capacity ``cap`` steps)."""

    def __init__(self, cap: int, nq: int, nv: int, na: int, nc: int, nb: int, rows: int, kmax: int) -> None:
        self.cap = cap
        z = np.zeros
        self.t = z(cap)
        self.q, self.v, self.dv, self.tau = z((cap, nq)), z((cap, nv)), z((cap, nv)), z((cap, na))
        self.cpts, self.cfrc = z((cap, nc, 3)), z((cap, nc, 3))
        self.com, self.comv, self.cp = z((cap, 3)), z((cap, 3)), z((cap, 2))
        self.com_r, self.comv_r, self.cp_r = z((cap, 3)), z((cap, 3)), z((cap, 2))
        self.hand, self.target = z((cap, 3)), z((cap, 3))
        self.B, self.b = z((cap, rows, 2)), z((cap, rows))
        self.A, self.u, self.off = z((cap, rows, nv)), z((cap, rows)), z((cap, rows))
        #: valid rows of B, b, A, u, robust_offset
        self.rows = z((cap, 5), dtype=np.int64)
        self.poly = z((cap, kmax, 2))
        self.npoly = z(cap, dtype=np.int64)
        self.status = z(cap, dtype=np.int64)
        self.iters = z(cap, dtype=np.int64)
        self.solve, self.slack = z(cap), z(cap)
        self.bpos, self.bquat = z((cap, nb, 3)), z((cap, nb, 4))

    def grown(self) -> _Buffers:
        """A copy with twice the capacity."""
        new = object.__new__(_Buffers)
        for k, a in vars(self).items():
            if isinstance(a, np.ndarray):
                g = np.zeros((2 * self.cap, *a.shape[1:]), dtype=a.dtype)
                g[: self.cap] = a
                setattr(new, k, g)
        new.cap = 2 * self.cap
        return new


class TrialRecorder:
    """Records one trial to an MCAP file: cheap :meth:`record` every step, :meth:`flush` every block.

    Usage (the 500 Hz loop)::

        rec = TrialRecorder(path, body_names=..., n_steps_hint=n, metadata=md, attachments=att)
        for k in range(n):
            ...
            rec.record(t, q, v, out, com_real, com_vel_real, cp_real, target, xpos, xquat)
            if (k + 1) % rec.flush_every == 0:
                rec.flush()  # outside the timed part
        rec.close(result_row)

    The header, the ``trial`` and ``versions`` metadata and the attachments are written (and flushed)
    by the constructor. Array sizes (nq, nv, na, nc, nbody) are fixed by the first :meth:`record`.

    Args:
        path: output ``.mcap`` file (parent directories are created; an existing file is replaced).
        body_names: simulator body names, in the order of ``body_pos`` rows (a body named ``world`` is
            skipped in ``/tf``).
        n_steps_hint: planned number of control steps (stored in ``layout``; sizes the first block).
        metadata: the ``trial`` metadata record (values must be strings; see :data:`TRIAL_KEYS`).
        attachments: ``{name: bytes}`` (``true_robot.xml``, ``errors.json``).
        flush_every: steps per flush block (the loop reads this attribute).
        joint_names: actuated joint names for ``/joint_states``; None: from ``metadata["robot"]`` (or the
            scenario's robot) via the nominal model, else ``joint_<i>``.
        max_polygon_rows: capacity of the polygon rows per step (``ns`` above it is an error).
        max_polytope_vertices: polytope vertices kept per step (extra ones are dropped and counted).

    Raises:
        LogError: the file cannot be created, or a bad argument.
    """

    def __init__(
        self,
        path: Path | str,
        *,
        body_names: list[str],
        n_steps_hint: int,
        metadata: dict[str, str],
        attachments: dict[str, bytes],
        flush_every: int = 250,
        joint_names: list[str] | None = None,
        max_polygon_rows: int = MAX_POLYGON_ROWS,
        max_polytope_vertices: int = MAX_POLYTOPE_VERTICES,
    ) -> None:
        if flush_every < 1:
            raise LogError(f"flush_every={flush_every} must be ≥ 1")
        self.path = Path(path)
        self.flush_every = int(flush_every)
        self.body_names = [str(n) for n in body_names]
        self.n_steps_hint = int(n_steps_hint)
        self._meta = {str(k): str(v) for k, v in metadata.items()}
        self._joint_names = list(joint_names) if joint_names is not None else None
        self._rows = int(max_polygon_rows)
        self._kmax = int(max_polytope_vertices)
        self._buf: _Buffers | None = None
        self._n = 0  # steps in the current block
        self._total = 0  # steps flushed before the current block
        self._closed = False
        self._layout_written = False
        self._polygon_cache: tuple[bytes, np.ndarray] | None = None
        self._tf: _TfEncoder | None = None
        self._js_pre: list[bytes] | None = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: BinaryIO = open(self.path, "wb")  # noqa: SIM115 (closed by close())
        except OSError as exc:
            raise LogError(f"cannot create log '{self.path}': {exc.strerror}") from exc
        self._writer = Writer(
            self._file,
            chunk_size=CHUNK_SIZE,
            compression=_compression(),
            index_types=IndexType.ALL,
            use_chunking=True,
        )
        version = package_versions()["balance-harness"]
        self._writer.start(profile="", library=f"balance-harness/{version} {LIBRARY_IDENTIFIER}")
        self._writer.add_metadata(MD_TRIAL, self._meta)
        self._writer.add_metadata(MD_VERSIONS, package_versions())
        for name, data in attachments.items():
            self._writer.add_attachment(
                create_time=0, log_time=0, name=name, media_type=_media_type(name), data=bytes(data)
            )
        self._ch: dict[str, int] = {}
        for topic, cls in (
            (TOPIC_STEP, Step),
            (TOPIC_TF, FrameTransforms),
            (TOPIC_JOINTS, JointStates),
            (TOPIC_SCENE, SceneUpdate),
        ):
            sid = self._writer.register_schema(
                name=cls.DESCRIPTOR.full_name,
                encoding=SchemaEncoding.Protobuf,
                data=build_file_descriptor_set(cls).SerializeToString(),
            )
            self._ch[topic] = self._writer.register_channel(
                topic=topic, message_encoding=MessageEncoding.Protobuf, schema_id=sid
            )
        self._file.flush()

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
        out: ControlOutput,
        com_real: np.ndarray,
        com_vel_real: np.ndarray,
        cp_real: np.ndarray,
        target: np.ndarray,
        body_pos: np.ndarray,
        body_quat_wxyz: np.ndarray,
    ) -> None:
        """Copy one control step into the buffers (no encoding, no I/O).

        Args:
            t: simulation time [s].
            q: measured configuration, Pinocchio conventions.  # (nq,)
            v: measured velocity, Pinocchio conventions.  # (nv,)
            out: the controller's output of this step.
            com_real: true CoM [m].  # (3,)
            com_vel_real: true CoM velocity [m/s].  # (3,)
            cp_real: true capture point [m].  # (2,)
            target: hand target [m].  # (3,)
            body_pos: body positions, world frame [m].  # (nbody, 3)
            body_quat_wxyz: body orientations, world frame, (w, x, y, z).  # (nbody, 4)

        Raises:
            LogError: the recorder is closed, or an array's size differs from the first step's (or
                ``ns`` exceeds ``max_polygon_rows``).
        """
        if self._closed:
            raise LogError(f"record() on the closed log '{self.path}'")
        i = self._n
        b = self._buf
        if b is None or i == b.cap:
            b = self._allocate(q, v, out, body_pos) if b is None else b.grown()
            self._buf = b
        try:
            b.t[i] = t
            b.q[i] = q
            b.v[i] = v
            b.dv[i] = out.dv
            b.tau[i] = out.tau
            b.cpts[i] = out.contact_points
            b.cfrc[i] = out.contact_forces
            b.com[i] = out.com
            b.comv[i] = out.com_vel
            b.cp[i] = out.capture_point
            b.com_r[i] = com_real
            b.comv_r[i] = com_vel_real
            b.cp_r[i] = cp_real
            b.hand[i] = out.hand_pos
            b.target[i] = target
            rows = b.rows[i]
            n = rows[0] = len(out.polygon_B)
            b.B[i, :n] = out.polygon_B
            n = rows[1] = len(out.polygon_b)
            b.b[i, :n] = out.polygon_b
            n = rows[2] = len(out.cp_rows_A)
            b.A[i, :n] = out.cp_rows_A
            n = rows[3] = len(out.cp_rows_u)
            b.u[i, :n] = out.cp_rows_u
            n = rows[4] = len(out.robust_offset)
            b.off[i, :n] = out.robust_offset
            k = len(out.cp_polytope)
            b.npoly[i] = k
            if k:
                kk = min(k, self._kmax)
                b.poly[i, :kk] = out.cp_polytope[:kk]
            b.status[i] = int(out.qp_status)
            b.iters[i] = out.qp_iterations
            b.solve[i] = out.qp_solve_time
            b.slack[i] = out.slack
            b.bpos[i] = body_pos
            b.bquat[i] = body_quat_wxyz
        except (ValueError, IndexError, TypeError) as exc:
            raise LogError(
                f"record() at t={t}: an array does not fit the log's fixed sizes (those of the first step; "
                f"≤ {self._rows} polygon rows): {exc}"
            ) from exc
        self._n = i + 1

    def _allocate(self, q: np.ndarray, v: np.ndarray, out: ControlOutput, body_pos: np.ndarray) -> _Buffers:
        cap = max(1, min(self.flush_every, self.n_steps_hint) if self.n_steps_hint > 0 else self.flush_every)
        nb = len(body_pos)
        if nb != len(self.body_names):
            raise LogError(f"body_pos has {nb} rows but {len(self.body_names)} body names were given")
        return _Buffers(
            cap,
            nq=len(q),
            nv=len(v),
            na=len(out.tau),
            nc=len(out.contact_points),
            nb=nb,
            rows=self._rows,
            kmax=self._kmax,
        )

    # -- encoding and I/O ----------------------------------------------------------------------------------

    def flush(self) -> None:
        """Encode the buffered steps, write them as one chunk and flush the file.

        Raises:
            LogError: the recorder is closed.
        """
        if self._closed:
            raise LogError(f"flush() on the closed log '{self.path}'")
        n, b = self._n, self._buf
        if n == 0 or b is None:
            self._writer.flush()
            return
        if not self._layout_written:
            self._write_layout(b)
        step0 = self._total
        ns = np.rint(b.t[:n] * 1e9).astype(np.int64)
        ns = np.maximum(ns, 0)
        m_real = capture_point_margin(b.B[:n], b.b[:n], np.minimum(b.rows[:n, 0], b.rows[:n, 1]), b.cp_r[:n])
        m_est = capture_point_margin(b.B[:n], b.b[:n], np.minimum(b.rows[:n, 0], b.rows[:n, 1]), b.cp[:n])
        ln = {
            k: getattr(b, k)[:n].reshape(n, -1).tolist()
            for k in ("q", "v", "dv", "tau", "cpts", "cfrc", "com", "comv", "cp", "com_r", "comv_r", "cp_r")
            + ("hand", "target")
        }
        # contact-force arrows, vectorized over the block
        f = b.cfrc[:n]
        fn = np.linalg.norm(f, axis=2)
        fq = arrow_quaternions(f.reshape(-1, 3)).reshape(n, -1, 4)
        wr = self._writer
        c_step, c_tf, c_js, c_sc = (self._ch[t] for t in (TOPIC_STEP, TOPIC_TF, TOPIC_JOINTS, TOPIC_SCENE))
        nq, nv, na = b.q.shape[1], b.v.shape[1], b.tau.shape[1]
        joint_names = self._resolve_joint_names(na) if (nq - 7 == na and nv - 6 == na) else None
        tf_idx = [j for j, name in enumerate(self.body_names) if name != WORLD_FRAME]
        if self._tf is None:
            self._tf = _TfEncoder([self.body_names[j] for j in tf_idx])
        tf_enc = self._tf
        wxyz = b.bquat[:n, tf_idx]
        tf_vals = np.concatenate([b.bpos[:n, tf_idx], wxyz[..., 1:], wxyz[..., :1]], axis=2)
        tf_rec = _tagged_doubles(tf_vals, _TF_TAGS)  # (n, nb) records
        js_rec: np.ndarray | None = None
        js_pre: list[bytes] = []
        if joint_names is not None:
            if self._js_pre is None:
                self._js_pre = _joint_prefixes(joint_names)
            js_pre = self._js_pre
            js_vals = np.stack([b.q[:n, 7:], b.v[:n, 6:], b.dv[:n, 6:], b.tau[:n]], axis=2)
            js_rec = _tagged_doubles(js_vals, _JS_TAGS)
        for i in range(n):
            lt = int(ns[i])
            ts = _timestamp(lt)
            rows = b.rows[i]
            k = int(b.npoly[i])
            kk = min(k, self._kmax)
            step = Step(
                t=float(b.t[i]),
                step=step0 + i,
                q=ln["q"][i],
                v=ln["v"][i],
                dv=ln["dv"][i],
                tau=ln["tau"][i],
                contact_points=ln["cpts"][i],
                contact_forces=ln["cfrc"][i],
                com_est=ln["com"][i],
                com_vel_est=ln["comv"][i],
                cp_est=ln["cp"][i],
                com_real=ln["com_r"][i],
                com_vel_real=ln["comv_r"][i],
                cp_real=ln["cp_r"][i],
                hand_pos=ln["hand"][i],
                hand_target=ln["target"][i],
                polygon_normals=b.B[i, : rows[0]].ravel().tolist(),
                polygon_offsets=b.b[i, : rows[1]].tolist(),
                cp_rows_A=b.A[i, : rows[2]].ravel().tolist(),
                cp_rows_u=b.u[i, : rows[3]].tolist(),
                robust_offset=b.off[i, : rows[4]].tolist(),
                cp_polytope=b.poly[i, :kk].ravel().tolist(),
                cp_polytope_count=k,
                qp_status=int(b.status[i]),
                qp_iterations=max(0, int(b.iters[i])),
                qp_solve_time=float(b.solve[i]),
                slack=float(b.slack[i]),
                cp_margin_real=float(m_real[i]),
                cp_margin_est=float(m_est[i]),
            )
            wr.add_message(c_step, lt, step.SerializeToString(), lt, sequence=step0 + i)

            wr.add_message(c_tf, lt, tf_enc.encode(lt, tf_rec[i]), lt, sequence=step0 + i)
            if js_rec is not None:
                wr.add_message(c_js, lt, _joint_states(lt, js_pre, js_rec[i]), lt, sequence=step0 + i)
            wr.add_message(c_sc, lt, self._scene(b, i, ts, ln, fn[i], fq[i]), lt, sequence=step0 + i)
        wr.flush()  # closes the chunk, writes it with its message indexes, flushes the file
        self._total += n
        self._n = 0

    def _scene(
        self,
        b: _Buffers,
        i: int,
        ts: bytes,
        ln: dict[str, list[Any]],
        fnorm: np.ndarray,
        fquat: np.ndarray,
    ) -> bytes:
        """Wire bytes of the step's ``foxglove.SceneUpdate`` (see ``docs/log-format.md``)."""
        head = _len_field(1, ts) + _len_field(2, WORLD_FRAME.encode())
        rows = b.rows[i]
        nr = int(min(rows[0], rows[1]))
        B, bb = b.B[i, :nr], b.b[i, :nr]
        key = B.tobytes() + bb.tobytes()
        if self._polygon_cache is not None and self._polygon_cache[0] == key:
            poly = self._polygon_cache[1]
        else:
            poly = halfplane_polygon(B, bb)
            self._polygon_cache = (key, poly)
        ents = [_entity(head, "support_polygon", _loop(poly, 0.0, _C_SUPPORT))]
        # robust polygon and polytope: always sent (empty when absent), so a stale one never lingers
        off = b.off[i, : min(nr, int(rows[4]))]
        robust = (
            halfplane_polygon(B, bb - off)
            if len(off) == nr and nr and np.any(off != 0.0)
            else np.zeros((0, 2))
        )
        ents.append(_entity(head, "robust_polygon", _loop(robust, 0.001, _C_ROBUST)))
        k = min(int(b.npoly[i]), self._kmax)
        pts = angular_order(b.poly[i, :k])
        if k >= 3:
            prims = _loop(pts, 0.002, _C_POLYTOPE)
        else:
            prims = [_sphere(x, y, 0.002, 0.01, _C_POLYTOPE) for x, y in pts.tolist()]
        ents.append(_entity(head, "cp_polytope", prims))
        cpr, cpe = ln["cp_r"][i], ln["cp"][i]
        ents.append(_entity(head, "capture_point_real", [_sphere(cpr[0], cpr[1], 0.0, 0.03, _C_CP_REAL)]))
        ents.append(_entity(head, "capture_point_estimated", [_sphere(cpe[0], cpe[1], 0.0, 0.03, _C_CP_EST)]))
        cr, ce = ln["com_r"][i], ln["com"][i]
        ents.append(
            _entity(
                head,
                "com",
                [
                    _sphere(cr[0], cr[1], cr[2], 0.04, _C_COM_REAL),
                    _sphere(ce[0], ce[1], ce[2], 0.04, _C_COM_EST),
                ],
            )
        )
        arrows = [
            _arrow(p, q, f * FORCE_ARROW_SCALE, _C_FORCE)
            for p, f, q in zip(b.cpts[i].tolist(), fnorm.tolist(), fquat.tolist(), strict=True)
            if f > 1e-9
        ]
        ents.append(_entity(head, "contact_forces", arrows))
        tg, hd = ln["target"][i], ln["hand"][i]
        ents.append(
            _entity(
                head,
                "hand",
                [_sphere(tg[0], tg[1], tg[2], 0.05, _C_TARGET), _sphere(hd[0], hd[1], hd[2], 0.025, _C_HAND)],
            )
        )
        return b"".join(ents)

    def _resolve_joint_names(self, na: int) -> list[str]:
        if self._joint_names is not None and len(self._joint_names) == na:
            return self._joint_names
        names: list[str] | None = None
        robot = self._meta.get("robot") or _scenario_robot(self._meta.get("scenario", ""))
        if robot:
            try:
                from models.nominal import nominal

                cand = list(nominal(robot).actuated_joints)
                names = cand if len(cand) == na else None
            except Exception:  # noqa: BLE001 (an unknown robot must not kill the trial's log)
                names = None
        self._joint_names = names or [f"joint_{j}" for j in range(na)]
        return self._joint_names

    def _write_layout(self, b: _Buffers) -> None:
        na = b.tau.shape[1]
        layout = {
            "format": FORMAT,
            "body_names": json.dumps(self.body_names),
            "joint_names": json.dumps(self._resolve_joint_names(na)),
            "nq": str(b.q.shape[1]),
            "nv": str(b.v.shape[1]),
            "na": str(na),
            "nc": str(b.cpts.shape[1]),
            "nbody": str(len(self.body_names)),
            "max_polygon_rows": str(self._rows),
            "max_polytope_vertices": str(self._kmax),
            "n_steps_hint": str(self.n_steps_hint),
            "flush_every": str(self.flush_every),
            "force_arrow_scale_m_per_N": repr(FORCE_ARROW_SCALE),
        }
        self._writer.add_metadata(MD_LAYOUT, layout)
        self._layout_written = True

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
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
            self._writer.finish()
        finally:
            self._closed = True
            self._file.close()

    def __enter__(self) -> TrialRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _compression() -> CompressionType:
    try:
        import zstandard  # noqa: F401

        return CompressionType.ZSTD
    except ImportError:
        try:
            import lz4.frame  # noqa: F401

            return CompressionType.LZ4
        except ImportError:
            return CompressionType.NONE


def _media_type(name: str) -> str:
    ext = name.rsplit(".", 1)[-1].lower()
    return {"xml": "application/xml", "json": "application/json", "toml": "application/toml"}.get(
        ext, "application/octet-stream"
    )


def _scenario_robot(toml_text: str) -> str | None:
    try:
        robot = tomllib.loads(toml_text).get("robot") if toml_text else None
    except tomllib.TOMLDecodeError:
        return None
    return robot if isinstance(robot, str) else None


# ---------------------------------------------------------------------------------------------------------
# reader


@dataclass
class TrialLog:
    """A trial log read back.

    Attributes:
        path: the file.
        metadata: ``{record name: {key: value}}``: ``trial``, ``versions``, ``layout``, ``result``.
        attachments: ``{name: bytes}``.
        steps: per-step arrays from ``/step``, keyed by :data:`harness.proto.step.STEP_FIELDS` name, first
            axis = step (T). Matrices have their logical shape (``contact_points`` (T, nc, 3),
            ``polygon_normals`` (T, ns_max, 2), ``cp_rows_A`` (T, ns_max, nv), ``cp_polytope``
            (T, k_max, 2), ...); rows beyond a step's count are NaN. ``qp_status`` etc. are integers.
        counts: rows per step of the variable-size fields (those of shape ``ns``/``k``).  # (T,) each
        body_names: bodies of ``body_pos`` (the ``world`` body excluded).
        body_pos: body positions from ``/tf``, aligned with the steps (NaN where missing) [m].  # (T, nb, 3)
        body_quat_wxyz: body orientations (w, x, y, z).  # (T, nb, 4)
        truncated: the file has no valid footer (the trial crashed or was killed): the arrays hold the
            steps of its complete chunks.
        truncation: why it is considered truncated ("" if not).
    """

    path: Path
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    steps: dict[str, np.ndarray]
    counts: dict[str, np.ndarray]
    body_names: list[str]
    body_pos: np.ndarray
    body_quat_wxyz: np.ndarray
    truncated: bool
    truncation: str = ""
    joint_names: list[str] = field(default_factory=list)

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


class _Collector:
    """Accumulates decoded records of either read path."""

    def __init__(self) -> None:
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self.steps: list[Any] = []
        self.step_times: list[int] = []
        self.tf: list[tuple[int, Any]] = []
        self.topics: set[str] = set()
        self.library = ""
        self._decoders: dict[int, Any] = {}
        self._factory = DecoderFactory()

    def metadata_record(self, rec: Metadata) -> None:
        self.metadata[rec.name] = dict(rec.metadata)

    def attachment(self, rec: Attachment) -> None:
        self.attachments[rec.name] = bytes(rec.data)

    def message(self, schema: Schema | None, channel: Channel, msg: Message) -> None:
        self.topics.add(channel.topic)
        if channel.topic not in (TOPIC_STEP, TOPIC_TF):
            return
        dec = self._decoders.get(channel.id)
        if dec is None:
            expected = "balance_harness.Step" if channel.topic == TOPIC_STEP else "foxglove.FrameTransforms"
            if schema is None or schema.name != expected:
                raise LogError(
                    f"channel {channel.topic} has schema {schema.name if schema else None!r}, not {expected}"
                )
            dec = self._factory.decoder_for(channel.message_encoding, schema)
            if dec is None:
                raise LogError(f"channel {channel.topic}: no protobuf decoder for its encoding")
            self._decoders[channel.id] = dec
        m = dec(bytes(msg.data))
        if channel.topic == TOPIC_STEP:
            self.steps.append(m)
            self.step_times.append(msg.log_time)
        else:
            self.tf.append((msg.log_time, m))


def read_trial(path: Path | str) -> TrialLog:
    """Read a trial log: via the summary and indexes if the file is complete, else linearly.

    Args:
        path: an ``.mcap`` file written by :class:`TrialRecorder`.

    Returns:
        The log; ``truncated`` is True when the file lacks its footer (the steps of its complete
        chunks are returned).

    Raises:
        LogError: unreadable, not an MCAP file, not a balance-harness trial log, or corrupt before its
            first control step.
    """
    p = Path(path)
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
    return _assemble(p, col, truncated, reason)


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
        for schema, channel, msg in reader.iter_messages(topics=[TOPIC_STEP, TOPIC_TF], log_time_order=True):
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
        elif col.steps:
            return col, True, f"corrupt record after step {len(col.steps)}: {exc}"
        else:
            raise LogError(f"'{p}' is corrupt: {type(exc).__name__}: {exc}") from exc
    return col, not complete, why


def _assemble(p: Path, col: _Collector, truncated: bool, reason: str) -> TrialLog:
    layout = col.metadata.get(MD_LAYOUT, {})
    ours = col.library.startswith("balance-harness/")
    if not col.steps and MD_TRIAL not in col.metadata and TOPIC_STEP not in col.topics and not ours:
        raise LogError(
            f"'{p}' is an MCAP file but not a balance-harness trial log (no '{MD_TRIAL}' metadata, "
            f"no {TOPIC_STEP} channel)"
        )
    if layout.get("format", FORMAT).split("/")[0] != FORMAT.split("/")[0]:
        raise LogError(f"'{p}': unknown log format {layout.get('format')!r} (this reader reads {FORMAT})")
    order = np.argsort(np.asarray(col.step_times, dtype=np.int64), kind="stable")
    msgs = [col.steps[i] for i in order]
    times = np.asarray(col.step_times, dtype=np.int64)[order]
    steps, counts = _steps_to_arrays(msgs, layout)
    body_names = _json_list(layout.get("body_names"))
    joint_names = _json_list(layout.get("joint_names"))
    body_names = [n for n in body_names if n != WORLD_FRAME]
    if not body_names and col.tf:
        body_names = [tr.child_frame_id for tr in col.tf[0][1].transforms]
    nb, nt = len(body_names), len(msgs)
    pos = np.full((nt, nb, 3), np.nan)
    quat = np.full((nt, nb, 4), np.nan)
    if col.tf and nt:
        row_of = {int(t): i for i, t in enumerate(times.tolist())}
        col_of = {n: j for j, n in enumerate(body_names)}
        for lt, m in col.tf:
            i = row_of.get(int(lt))
            if i is None:
                continue
            vals = [(col_of.get(tr.child_frame_id, -1), tr.translation, tr.rotation) for tr in m.transforms]
            js = [j for j, _, _ in vals]
            if -1 in js:
                keep = [k for k, j in enumerate(js) if j >= 0]
                vals = [vals[k] for k in keep]
                js = [js[k] for k in keep]
            pos[i, js] = [(a.x, a.y, a.z) for _, a, _ in vals]
            quat[i, js] = [(r.w, r.x, r.y, r.z) for _, _, r in vals]
    return TrialLog(
        path=p,
        metadata=col.metadata,
        attachments=col.attachments,
        steps=steps,
        counts=counts,
        body_names=body_names,
        body_pos=pos,
        body_quat_wxyz=quat,
        truncated=truncated,
        truncation=reason if truncated else "",
        joint_names=joint_names,
    )


def _json_list(text: str | None) -> list[str]:
    if not text:
        return []
    try:
        v = json.loads(text)
    except json.JSONDecodeError:
        return []
    return [str(x) for x in v] if isinstance(v, list) else []


def _steps_to_arrays(
    msgs: list[Any], layout: Mapping[str, str]
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Stack the Step messages into arrays of the fields' logical shapes (see :class:`TrialLog`)."""
    nt = len(msgs)
    sizes: dict[str, int] = {}
    for key in ("nq", "nv", "na", "nc"):
        try:
            sizes[key] = int(layout[key])
        except (KeyError, ValueError):
            pass
    if "nv" not in sizes and nt:
        sizes["nv"] = len(msgs[0].v)
    steps: dict[str, np.ndarray] = {}
    counts: dict[str, np.ndarray] = {}
    for f in STEP_FIELDS:
        vals = [getattr(m, f.name) for m in msgs]
        if f.kind != "repeated":
            steps[f.name] = np.array(vals, dtype=np.float64 if f.kind == "double" else np.int64).reshape(nt)
            continue
        lists = [list(v) for v in vals]
        lens = np.array([len(x) for x in lists], dtype=np.int64)
        head, tail = f.shape[0], f.shape[1:]
        width = 1
        for s in tail:
            width *= sizes.get(s, 0) if isinstance(s, str) else int(s)
        width = max(width, 1)
        rows = lens // width
        longest = int(rows.max()) if nt else 0
        variable = head in ("ns", "k")
        if isinstance(head, int):
            first = head
        elif variable:
            first = longest
        else:
            first = sizes.get(head, longest)
        shape = (nt, first, width) if tail else (nt, first)
        if nt and not variable and np.all(lens == first * width):
            arr = np.array(lists, dtype=np.float64).reshape(shape)
        else:
            first = max(first, longest)
            shape = (nt, first, width) if tail else (nt, first)
            flat = np.full((nt, first * width), np.nan)
            for i, x in enumerate(lists):
                flat[i, : len(x)] = x
            arr = flat.reshape(shape)
        steps[f.name] = arr
        if variable:
            counts[f.name] = rows
    return steps, counts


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
    "LogError",
    "TOPIC_JOINTS",
    "TOPIC_SCENE",
    "TOPIC_STEP",
    "TOPIC_TF",
    "TrialLog",
    "TrialRecorder",
    "angular_order",
    "capture_point_margin",
    "decode_result",
    "encode_result",
    "halfplane_polygon",
    "package_versions",
    "read_metadata",
    "read_trial",
]
