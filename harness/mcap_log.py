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

Encoding: every message is written as protobuf wire bytes directly, a flush block at a time
(:class:`_BlockEncoder`): the fixed-structure parts as numpy byte templates filled for all the block's
steps, the variable parts (polygons, polytope, arrows, ``/step``'s row fields and proto3 scalars) joined
per step. The bytes are those of ``Step.SerializeToString()`` for ``/step`` and of the per-step wire
encoding of ``docs/log-format.md`` for the others (tested byte for byte); the standard decoders read
them (tested).

Crash safety: :meth:`TrialRecorder.flush` closes the current chunk and flushes the file, so a trial that
crashes or is killed leaves a file readable up to its last flush; :func:`read_trial` reads such a file
linearly and sets ``truncated``.
"""

from __future__ import annotations

import importlib.metadata
import io
import json
import math
import struct
import tomllib
from collections.abc import Callable, Iterator, Mapping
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
# writer: protobuf wire primitives


def _varint_of(n: int) -> bytes:
    """Protobuf base-128 varint of a non-negative integer (computed)."""
    out = bytearray()
    while True:
        byte = n & 0x7F
        n >>= 7
        if n:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


#: varints of 0 ... 4095 (one or two bytes): the length prefixes within a step's messages
_VARINTS = [bytes((i,)) for i in range(128)] + [bytes((i & 0x7F | 0x80, i >> 7)) for i in range(128, 4096)]


def _varint(n: int) -> bytes:
    """Protobuf base-128 varint of a non-negative integer."""
    return _VARINTS[n] if n < 4096 else _varint_of(n)


def _len_field(number: int, payload: bytes) -> bytes:
    """A length-delimited protobuf field (wire type 2)."""
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


def _timestamp(ns: int) -> bytes:
    """A ``google.protobuf.Timestamp`` message body (zero fields omitted)."""
    sec, nanos = divmod(ns, 1_000_000_000)
    return (b"\x08" + _varint(sec) if sec else b"") + (b"\x10" + _varint(nanos) if nanos else b"")


_F64 = struct.Struct("<d")
_VEC3 = struct.Struct("<BdBdBd")  # Vector3 / Point3 body, fields 1-3: 27 bytes
_VEC4 = struct.Struct("<BdBdBdBd")  # Quaternion (x, y, z, w) / Color (r, g, b, a) body: 36 bytes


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
#: ``frame_id = "world"``: field 2 of every stamped message and entity
_WORLD_FIELD = _len_field(2, WORLD_FRAME.encode())


def _sphere(x: float, y: float, z: float, diameter: float, color: bytes) -> bytes:
    """A ``SpherePrimitive`` as its SceneEntity field (wire bytes)."""
    d = diameter
    body = (
        b"\x0a\x43"
        + _pose(x, y, z)
        + b"\x12\x1b"
        + _VEC3.pack(0x09, d, 0x11, d, 0x19, d)
        + b"\x1a\x24"
        + color
    )
    return _len_field(_F_SPHERES, body)


# ---------------------------------------------------------------------------------------------------------
# writer: block encoding
#
# A flush encodes its whole block at once. A message of fixed structure (a /tf, /joint_states message, the
# capture-point, CoM and hand entities of /scene, one polygon point, one force arrow, the fixed-size part
# of /step) is a :class:`_Layout`: constant bytes, the step's timestamp body and doubles at fixed
# offsets, filled for every step of the block with a few numpy copies and then sliced per step. The
# variable parts (polygons, polytope, arrows present, /step's variable-length fields and its proto3
# scalars, omitted when zero) are joined per step from precomputed pieces.

#: a :class:`_Layout` segment: the step's ``google.protobuf.Timestamp`` body (its length varies)
_TS = -1
#: segments of a :class:`_Layout`: constant bytes, :data:`_TS`, or an int m > 0 (m little-endian doubles)
_Segments = list[bytes | int]


def _size(segments: _Segments, tl: int) -> int:
    """Byte length of ``segments`` for a timestamp body of ``tl`` bytes."""
    return sum(len(s) if isinstance(s, bytes) else (tl if s == _TS else 8 * s) for s in segments)


def _stamped_head(tl: int) -> _Segments:
    """``timestamp`` (field 1) and ``frame_id = "world"`` (field 2): the head of a stamped message/entity."""
    return [b"\x0a" + _varint(tl), _TS, _WORLD_FIELD]


def _entity_segments(tl: int, entity_id: str, prims: _Segments) -> _Segments:
    """A ``SceneEntity`` (field 2 of ``SceneUpdate``): head, ``id`` (field 3), primitive fields."""
    body = [*_stamped_head(tl), _len_field(3, entity_id.encode()), *prims]
    return [b"\x12" + _varint(_size(body, tl)), *body]


def _sphere_segments(z: float | None, diameter: float, color: bytes) -> _Segments:
    """A ``SpherePrimitive`` field at doubles ``x, y`` (and ``z`` if None, else the constant ``z``) [m]."""
    d = diameter
    body: _Segments = [b"\x0a\x43\x0a\x1b\x09", 1, b"\x11", 1, b"\x19"]
    body += [1] if z is None else [_F64.pack(z)]
    body += [b"\x12\x24" + _VEC4.pack(0x09, 0.0, 0x11, 0.0, 0x19, 0.0, 0x21, 1.0)]
    body += [b"\x12\x1b" + _VEC3.pack(0x09, d, 0x11, d, 0x19, d) + b"\x1a\x24" + color]
    return [_varint(_F_SPHERES << 3 | 2) + _varint(_size(body, 0)), *body]


class _Layout:
    """Wire bytes of a message of fixed structure, for many steps at once.

    Args:
        segments: ``segments(tl)``: the message for a timestamp body of ``tl`` bytes (length prefixes
            depend on it); compiled once per ``tl`` into a template row and the byte offsets of the
            timestamp bodies and of the doubles.
    """

    def __init__(self, segments: Callable[[int], _Segments]) -> None:
        self._segments = segments
        self._compiled: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def _compile(self, tl: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        template = bytearray()
        ts_at: list[int] = []
        dbl_at: list[int] = []
        for seg in self._segments(tl):
            if isinstance(seg, bytes):
                template += seg
                continue
            width = tl if seg == _TS else 8 * seg
            (ts_at if seg == _TS else dbl_at).extend(range(len(template), len(template) + width))
            template += bytes(width)
        ts_pos = np.array(ts_at, dtype=np.intp).reshape(-1, tl) if tl else np.zeros((0, 0), dtype=np.intp)
        compiled = (np.frombuffer(bytes(template), dtype=np.uint8), ts_pos, np.array(dbl_at, dtype=np.intp))
        self._compiled[tl] = compiled
        return compiled

    def size(self, tl: int) -> int:
        """Byte length of the message for a timestamp body of ``tl`` bytes."""
        return len((self._compiled.get(tl) or self._compile(tl))[0])

    def encode(self, ts: np.ndarray, values: np.ndarray) -> tuple[bytes, int]:
        """The messages of ``g`` steps, concatenated.

        Args:
            ts: the steps' timestamp bodies, all ``tl`` bytes long.  # (g, tl) uint8
            values: the doubles, in segment order.  # (g, m)

        Returns:
            ``(blob, size)``: message ``r`` is ``blob[r * size : (r + 1) * size]``.
        """
        g, tl = ts.shape
        template, ts_pos, dbl_pos = self._compiled.get(tl) or self._compile(tl)
        out = np.empty((g, len(template)), dtype=np.uint8)
        out[:] = template
        if ts_pos.size:
            out[:, ts_pos] = ts[:, None, :]
        if dbl_pos.size:
            out[:, dbl_pos] = np.ascontiguousarray(values, dtype="<f8").reshape(g, -1).view(np.uint8)
        return out.tobytes(), len(template)


def _slices(blob: bytes, size: int, g: int) -> list[bytes]:
    """``blob`` cut into ``g`` pieces of ``size`` bytes."""
    return [blob[r * size : (r + 1) * size] for r in range(g)]


def _line_prim(points: bytes, head: bytes, tail: bytes) -> bytes:
    """A ``LinePrimitive`` field: ``head`` (type, pose, thickness), the points, ``tail`` (color)."""
    return b"\x5a" + _varint(len(head) + len(points) + len(tail)) + head + points + tail


def _line_head(thickness: float = 0.006) -> bytes:
    """LINE_LOOP type, identity pose and thickness [m] of a ``LinePrimitive``."""
    return b"\x08\x01\x12\x43" + _POSE_IDENTITY + b"\x19" + _F64.pack(thickness)


def _polygon_points(xy: list[Any], z: float) -> bytes:
    """The LinePrimitive points of a polygon at height ``z`` [m]."""
    return b"".join([_POINT.pack(0x2A, 0x1B, 0x09, x, 0x11, y, 0x19, z) for x, y in xy])


def _polygon_rows(B: np.ndarray, c: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """The fast path of :func:`halfplane_polygon` for many steps, with the per-step code's arithmetic.

    Rows sorted by normal angle; vertex ``k`` = intersection of rows ``k`` and ``k + 1`` (cyclically).
    A step's result is valid (``ok``) only where the per-step code would return exactly these vertices:
    finite rows, normal angles apart by more than 1e-9 rad (so that ``math.atan2`` and ``numpy.arctan2``
    sort them alike), every ``det > 1e-12``, every vertex feasible within ``tol`` and consecutive
    vertices apart by more than 1e-12 m; elsewhere the caller runs the per-step code.

    Args:
        B: row normals, the same for the ``h`` offset sets.  # (g, m, 2), m ≥ 3
        c: offsets [m].  # (h, g, m)
        tol: feasibility tolerance [m].

    Returns:
        ``(vertices [m], ok)``.  # (h, g, m, 2), (h, g)
    """
    key = np.arctan2(B[..., 1], B[..., 0])  # (g, m)
    order = np.argsort(key, axis=1, kind="stable")
    key = np.take_along_axis(key, order, axis=1)
    Bs = np.take_along_axis(B, order[:, :, None], axis=1)
    cs = np.take_along_axis(c, order[None], axis=2)
    a1, a2 = Bs[..., 0], Bs[..., 1]
    d1, d2 = np.roll(a1, -1, axis=1), np.roll(a2, -1, axis=1)
    c1, c2 = cs, np.roll(cs, -1, axis=2)
    det = a1 * d2 - a2 * d1
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        x = (c1 * d2 - a2 * c2) / det
        y = (a1 * c2 - c1 * d1) / det
        lhs = a1[None, :, None, :] * x[..., None] + a2[None, :, None, :] * y[..., None]  # (h, g, vertex, row)
        feasible = ~np.any(lhs > (cs + tol)[:, :, None, :], axis=(2, 3))
        distinct = np.all(
            (np.abs(x - np.roll(x, 1, axis=2)) > 1e-12) | (np.abs(y - np.roll(y, 1, axis=2)) > 1e-12), axis=2
        )
    regular = (
        np.all(np.isfinite(B), axis=(1, 2))
        & np.all(np.diff(key, axis=1) > 1e-9, axis=1)
        & np.all(det > 1e-12, axis=1)
    )
    ok = regular[None] & np.all(np.isfinite(c), axis=2) & feasible & distinct
    return np.stack([x, y], axis=-1), ok


def _angular_order_rows(poly: np.ndarray, k: np.ndarray) -> np.ndarray:
    """:func:`angular_order` of the first ``k[r]`` points of every row, with the same arithmetic.

    The centroid is summed point by point from ``+0.0`` (as ``ndarray.mean`` does), the angles are
    ``arctan2`` of the offsets, and the stable sort leaves the unused slots (angle ``+inf``) at the end.

    Args:
        poly: points [m], finite in the used slots.  # (g, kmax, 2)
        k: used points per row, each ``≥ 1``.  # (g,)

    Returns:
        The rows' points reordered (unused slots last).  # (g, kmax, 2)
    """
    g, kmax = poly.shape[:2]
    used = np.arange(kmax)[None, :] < k[:, None]  # (g, kmax)
    s = np.zeros((g, 2))
    for j in range(kmax):
        np.add(s, poly[:, j], out=s, where=used[:, j : j + 1])
    c = s / k[:, None]
    with np.errstate(invalid="ignore"):  # unused slots may hold anything
        ang = np.arctan2(poly[:, :, 1] - c[:, 1:2], poly[:, :, 0] - c[:, 0:1])
    ang[~used] = np.inf
    order = np.argsort(ang, axis=1, kind="stable")
    return np.take_along_axis(poly, order[:, :, None], axis=1)


def _tag(name: str) -> bytes:
    """The key (field number and wire type) of a ``Step`` field."""
    f = next(f for f in STEP_FIELDS if f.name == name)
    wire = {"double": 1, "repeated": 2}.get(f.kind, 0)
    return _varint(f.number << 3 | wire)


#: /step fields 3-16: fixed sizes per trial (packed doubles), in field order, with their buffer names
_STEP_FIXED = (
    ("q", "q"),
    ("v", "v"),
    ("dv", "dv"),
    ("tau", "tau"),
    ("contact_points", "cpts"),
    ("contact_forces", "cfrc"),
    ("com_est", "com"),
    ("com_vel_est", "comv"),
    ("cp_est", "cp"),
    ("com_real", "com_r"),
    ("com_vel_real", "comv_r"),
    ("cp_real", "cp_r"),
    ("hand_pos", "hand"),
    ("hand_target", "target"),
)
#: /step fields 17-21, ``ns`` rows each: field name, buffer name, index in ``_Buffers.rows``
_STEP_ROWS = (
    ("polygon_normals", "B", 0),
    ("polygon_offsets", "b", 1),
    ("cp_rows_A", "A", 2),
    ("cp_rows_u", "u", 3),
    ("robust_offset", "off", 4),
)
_UINT32_MAX = 2**32 - 1
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1


class _BlockEncoder:
    """Encodes a flush block's ``/step``, ``/tf``, ``/joint_states`` and ``/scene`` messages.

    The bytes are those of the per-step encoders they replace (``/step``: ``Step.SerializeToString()``;
    the others: the hand-written wire encoding of ``docs/log-format.md``), tested byte for byte.

    Args:
        b: the recorder's buffers (their sizes are fixed by the first step).
        body_names: simulator body names (``world`` is skipped in ``/tf``).
        joint_names: actuated joint names, or None when ``/joint_states`` is not written.
        kmax: polytope vertices kept per step.
    """

    def __init__(self, b: _Buffers, body_names: list[str], joint_names: list[str] | None, kmax: int) -> None:
        self.kmax = kmax
        tf_idx = [j for j, name in enumerate(body_names) if name != WORLD_FRAME]
        #: the bodies of /tf: a slice when they are consecutive (world first: a view, not a copy)
        self.tf_bodies: slice | list[int] = tf_idx
        if tf_idx and tf_idx == list(range(tf_idx[0], tf_idx[-1] + 1)):
            self.tf_bodies = slice(tf_idx[0], tf_idx[-1] + 1)
        children = [_len_field(3, body_names[j].encode()) + b"\x22\x1b" for j in tf_idx]
        tf_tail: _Segments = [b"\x09", 1, b"\x11", 1, b"\x19", 1, b"\x2a\x24\x09", 1, b"\x11", 1, b"\x19", 1]
        tf_tail += [b"\x21", 1]  # translation {x, y, z}, rotation {x, y, z, w}: 65 bytes

        def tf(tl: int) -> _Segments:
            head = _stamped_head(tl)
            segs: _Segments = []
            for child in children:
                body = [*head, child, *tf_tail]
                segs += [b"\x0a" + _varint(_size(body, tl)), *body]
            return segs

        self.tf = _Layout(tf)
        self.js: _Layout | None = None
        if joint_names is not None:
            names = [_len_field(1, name.encode()) for name in joint_names]
            js_tail: _Segments = [b"\x11", 1, b"\x19", 1, b"\x21", 1, b"\x29", 1]  # pos, vel, acc, effort

            def js(tl: int) -> _Segments:
                segs: _Segments = [b"\x0a" + _varint(tl), _TS]
                for nm in names:
                    segs += [b"\x12" + _varint(len(nm) + _size(js_tail, 0)) + nm, *js_tail]
                return segs

            self.js = _Layout(js)
        # /scene: capture points, CoM (fixed part A) and hand (fixed part B) entities
        self.scene_a = _Layout(
            lambda tl: [
                *_entity_segments(tl, "capture_point_real", _sphere_segments(0.0, 0.03, _C_CP_REAL)),
                *_entity_segments(tl, "capture_point_estimated", _sphere_segments(0.0, 0.03, _C_CP_EST)),
                *_entity_segments(
                    tl,
                    "com",
                    [*_sphere_segments(None, 0.04, _C_COM_REAL), *_sphere_segments(None, 0.04, _C_COM_EST)],
                ),
            ]
        )
        self.scene_b = _Layout(
            lambda tl: _entity_segments(
                tl,
                "hand",
                [*_sphere_segments(None, 0.05, _C_TARGET), *_sphere_segments(None, 0.025, _C_HAND)],
            )
        )
        # LinePrimitive points (field 5) of the support polygon, robust polygon and polytope: x, y doubles
        self.support_point = _Layout(lambda tl: [b"\x2a\x1b\x09", 1, b"\x11", 1, b"\x19" + _F64.pack(0.0)])
        self.robust_point = _Layout(lambda tl: [b"\x2a\x1b\x09", 1, b"\x11", 1, b"\x19" + _F64.pack(0.001)])
        self.point = _Layout(lambda tl: [b"\x2a\x1b\x09", 1, b"\x11", 1, b"\x19" + _F64.pack(0.002)])
        # an ArrowPrimitive field: pose (position, orientation xyzw), shaft length, head length (doubles)
        arrow: _Segments = [b"\x0a\x43\x0a\x1b\x09", 1, b"\x11", 1, b"\x19", 1]
        arrow += [b"\x12\x24\x09", 1, b"\x11", 1, b"\x19", 1, b"\x21", 1]
        arrow += [b"\x11", 1, b"\x19" + _F64.pack(0.004) + b"\x21", 1]
        arrow += [b"\x29" + _F64.pack(0.012) + b"\x32\x24" + _C_FORCE]
        self.arrow = _Layout(lambda tl: [_varint(_F_ARROWS << 3 | 2) + _varint(_size(arrow, 0)), *arrow])
        self.ids = {
            name: _len_field(3, name.encode())
            for name in ("support_polygon", "robust_polygon", "cp_polytope", "contact_forces")
        }
        self.line_head = _line_head()  # LINE_LOOP, identity pose, 6 mm: every polygon
        self.support_tail, self.robust_tail = b"\x32\x24" + _C_SUPPORT, b"\x32\x24" + _C_ROBUST
        self.poly_tail = b"\x32\x24" + _C_POLYTOPE
        # /step: fields 3-16 as one layout (an empty field is omitted)
        fixed: _Segments = []
        for name, buf in _STEP_FIXED:
            m = int(np.prod(getattr(b, buf).shape[1:]))
            if m:
                fixed += [_tag(name) + _varint(8 * m), m]
        self.step_fixed = _Layout(lambda tl: fixed)
        self.row_tags = [_tag(name) for name, _, _ in _STEP_ROWS]
        self.row_widths = [int(np.prod(getattr(b, buf).shape[2:])) for _, buf, _ in _STEP_ROWS]
        self.t_tag, self.step_tag, self.poly_tag = _tag("t"), _tag("step"), _tag("cp_polytope")
        self.count_tag, self.status_tag, self.iters_tag = (
            _tag("cp_polytope_count"),
            _tag("qp_status"),
            _tag("qp_iterations"),
        )
        self.scalar_tags = [_tag(n) for n in ("qp_solve_time", "slack", "cp_margin_real", "cp_margin_est")]

    def encode(
        self, b: _Buffers, n: int, step0: int
    ) -> tuple[list[int], list[bytes], list[bytes], list[bytes] | None, list[bytes]]:
        """Encode the first ``n`` buffered steps.

        Args:
            b: the buffers.
            n: steps in the block, ``≥ 1``.
            step0: index of the block's first step.

        Returns:
            ``(log_times [ns], /step, /tf, /joint_states or None, /scene)``, one entry per step.

        Raises:
            LogError: an integer field out of its protobuf range (the protobuf runtime refuses it too).
        """
        lts: list[int] = np.maximum(np.rint(b.t[:n] * 1e9).astype(np.int64), 0).tolist()
        tss = [_timestamp(lt) for lt in lts]
        groups: dict[int, list[int]] = {}
        for i, ts in enumerate(tss):
            groups.setdefault(len(ts), []).append(i)
        ts_rows = {
            tl: np.frombuffer(b"".join([tss[i] for i in rows]), dtype=np.uint8).reshape(len(rows), tl)
            for tl, rows in groups.items()
        }

        def stamped(layout: _Layout, values: np.ndarray) -> list[bytes]:
            """The layout's message of every step, each with its own timestamp."""
            if len(groups) == 1:
                return _slices(*layout.encode(ts_rows[len(tss[0])], values), n)
            out = [b""] * n
            for tl, rows in groups.items():
                msgs = _slices(*layout.encode(ts_rows[tl], values[rows]), len(rows))
                for i, msg in zip(rows, msgs, strict=True):
                    out[i] = msg
            return out

        wxyz = b.bquat[:n, self.tf_bodies]
        tf_vals = np.concatenate([b.bpos[:n, self.tf_bodies], wxyz[..., 1:], wxyz[..., :1]], axis=2)
        tf = stamped(self.tf, tf_vals.reshape(n, -1))
        js = None
        if self.js is not None:
            js_vals = np.stack([b.q[:n, 7:], b.v[:n, 6:], b.dv[:n, 6:], b.tau[:n]], axis=2)
            js = stamped(self.js, js_vals.reshape(n, -1))
        fixed_a = stamped(
            self.scene_a, np.concatenate([b.cp_r[:n], b.cp[:n], b.com_r[:n], b.com[:n]], axis=1)
        )
        fixed_b = stamped(self.scene_b, np.concatenate([b.target[:n], b.hand[:n]], axis=1))
        steps = self._steps(b, n, step0)
        scenes = self._scenes(b, n, tss, fixed_a, fixed_b)
        return lts, steps, tf, js, scenes

    def _steps(self, b: _Buffers, n: int, step0: int) -> list[bytes]:
        """The ``/step`` messages, as ``Step(...).SerializeToString()`` writes them.

        Fields in number order; proto3: a scalar equal to zero (all bits: ``-0.0`` is written) and an
        empty repeated field are omitted; repeated doubles are packed; the enum is a varint of its
        64-bit two's complement.
        """
        iters = np.maximum(b.iters[:n], 0)
        status = b.status[:n]
        npoly = b.npoly[:n]
        if (
            step0 + n - 1 > _UINT32_MAX
            or int(iters.max()) > _UINT32_MAX
            or int(npoly.max()) > _UINT32_MAX
            or int(status.min()) < _INT32_MIN
            or int(status.max()) > _INT32_MAX
        ):
            raise LogError(
                "flush(): a step index, polytope count, QP iteration count or QP status is out of the range "
                "of its protobuf field"
            )
        fixed_vals = np.concatenate([getattr(b, buf)[:n].reshape(n, -1) for _, buf in _STEP_FIXED], axis=1)
        fixed = _slices(*self.step_fixed.encode(np.zeros((n, 0), dtype=np.uint8), fixed_vals), n)
        t_nz = (b.t[:n].view(np.uint64) != 0).tolist()
        t_blob = b.t[:n].tobytes()
        nr = np.minimum(b.rows[:n, 0], b.rows[:n, 1])
        scalars = np.stack(
            [
                b.solve[:n],
                b.slack[:n],
                capture_point_margin(b.B[:n], b.b[:n], nr, b.cp_r[:n]),
                capture_point_margin(b.B[:n], b.b[:n], nr, b.cp[:n]),
            ],
            axis=1,
        )
        s_nz = (scalars.view(np.uint64) != 0).tolist()
        s_blob = scalars.tobytes()
        rows = b.rows[:n].tolist()
        blobs = [getattr(b, buf)[:n].tobytes() for _, buf, _ in _STEP_ROWS]
        strides = [len(blob) // n for blob in blobs]
        poly_blob, poly_stride = b.poly[:n].tobytes(), 16 * self.kmax
        kk = np.minimum(npoly, self.kmax).tolist()
        counts, stats, its = npoly.tolist(), status.tolist(), iters.tolist()
        row_tags, widths, scalar_tags = self.row_tags, self.row_widths, self.scalar_tags
        out: list[bytes] = []
        for i in range(n):
            parts: list[bytes] = []
            if t_nz[i]:
                parts += (self.t_tag, t_blob[8 * i : 8 * i + 8])
            if step0 + i:
                parts += (self.step_tag, _varint(step0 + i))
            parts.append(fixed[i])
            r = rows[i]
            for j in range(5):
                m = 8 * widths[j] * r[j]
                if m:
                    at = strides[j] * i
                    parts += (row_tags[j], _varint(m), blobs[j][at : at + m])
            if kk[i]:
                at = poly_stride * i
                parts += (self.poly_tag, _varint(16 * kk[i]), poly_blob[at : at + 16 * kk[i]])
            if counts[i]:
                parts += (self.count_tag, _varint(counts[i]))
            if stats[i]:
                parts += (self.status_tag, _varint(stats[i] % 2**64))
            if its[i]:
                parts += (self.iters_tag, _varint(its[i]))
            nz = s_nz[i]
            for j in range(4):
                if nz[j]:
                    at = 32 * i + 8 * j
                    parts += (scalar_tags[j], s_blob[at : at + 8])
            out.append(b"".join(parts))
        return out

    def _scenes(
        self, b: _Buffers, n: int, tss: list[bytes], fixed_a: list[bytes], fixed_b: list[bytes]
    ) -> list[bytes]:
        """The ``/scene`` messages (see ``docs/log-format.md``)."""
        kmax = self.kmax
        # support and robust polygons: vertices and points for the block at once, per step where the
        # vectorized fast path does not apply (see _polygon_rows)
        nr = np.minimum(b.rows[:n, 0], b.rows[:n, 1])
        cols = np.arange(b.off.shape[1])[None, :]
        robust_on = (
            (b.rows[:n, 4] >= nr) & (nr > 0) & np.any((b.off[:n] != 0.0) & (cols < nr[:, None]), axis=1)
        ).tolist()
        nrs = nr.tolist()
        rb = b.b[:n] - b.off[:n]
        sup_pts: list[bytes | None] = [None if m >= 3 else b"" for m in nrs]
        rob_pts: list[bytes | None] = [
            None if m >= 3 and on else b"" for m, on in zip(nrs, robust_on, strict=True)
        ]
        for m in set(nrs):
            if m < 3:
                continue
            sel = np.flatnonzero(nr == m)
            g = len(sel)
            verts, ok = _polygon_rows(b.B[sel, :m], np.stack([b.b[sel, :m], rb[sel, :m]]))
            for h, (layout, dest) in enumerate(((self.support_point, sup_pts), (self.robust_point, rob_pts))):
                blob, _ = layout.encode(np.zeros((g * m, 0), dtype=np.uint8), verts[h].reshape(g * m, 2))
                size = layout.size(0) * m
                for r, (i, good) in enumerate(zip(sel.tolist(), ok[h].tolist(), strict=True)):
                    if good and dest[i] is None:
                        dest[i] = blob[r * size : (r + 1) * size]
        # polytope: reordered by angle for the block at once, points encoded for the block at once
        k_all = np.minimum(b.npoly[:n], kmax)
        ks = k_all.tolist()
        kmu = int(k_all.max())
        poly = b.poly[:n, :kmu]
        drawn_rows = (k_all >= 3) & np.all(
            np.isfinite(poly) | (np.arange(kmu)[None, :, None] >= k_all[:, None, None]), axis=(1, 2)
        )
        if kmu >= 3 and np.any(drawn_rows):
            poly = poly.copy()
            poly[drawn_rows] = _angular_order_rows(poly[drawn_rows], k_all[drawn_rows])
        drawn = drawn_rows.tolist()
        pt_blob = b""
        if kmu:
            pt_blob, _ = self.point.encode(np.zeros((n * kmu, 0), dtype=np.uint8), poly.reshape(n * kmu, 2))
        pt_size = self.point.size(0)
        # contact-force arrows, for the block at once
        f = b.cfrc[:n]
        nc = f.shape[1]
        fn = np.linalg.norm(f, axis=2)
        fq = arrow_quaternions(f.reshape(-1, 3)).reshape(n, nc, 4)
        length = fn * FORCE_ARROW_SCALE
        head3 = 0.3 * length
        arrow_head = np.where(head3 < 0.02, head3, 0.02)  # min(0.02, 0.3 length), as the old per-step code
        arrow_vals = np.concatenate(
            [b.cpts[:n], fq, (length - arrow_head)[..., None], arrow_head[..., None]], axis=2
        )
        a_size = self.arrow.size(0)
        a_blob = b""
        if nc:
            a_blob, _ = self.arrow.encode(
                np.zeros((n * nc, 0), dtype=np.uint8), arrow_vals.reshape(n * nc, 9)
            )
        shown = fn > 1e-9
        all_shown = np.all(shown, axis=1).tolist()
        shown_rows = shown.tolist()
        ids = self.ids
        out: list[bytes] = []
        for i in range(n):
            ts = tss[i]
            head = b"\x0a" + _varint(len(ts)) + ts + _WORLD_FIELD
            parts: list[bytes] = []
            # support polygon; robust polygon: always sent (empty when absent), so a stale one never lingers
            for pts, idf, lh, lt, z, rows_c in (
                (sup_pts[i], ids["support_polygon"], self.line_head, self.support_tail, 0.0, b.b),
                (rob_pts[i], ids["robust_polygon"], self.line_head, self.robust_tail, 0.001, rb),
            ):
                if pts is None:  # the per-step path
                    m = nrs[i]
                    vl = halfplane_polygon(b.B[i, :m], rows_c[i, :m]).tolist()
                    pts = _polygon_points(vl, z) if len(vl) >= 2 else b""
                prim = _line_prim(pts, lh, lt) if pts else b""
                parts += (b"\x12", _varint(len(head) + len(idf) + len(prim)), head, idf, prim)
            # capture-point polytope: a loop, or spheres below 3 vertices
            k = ks[i]
            if k >= 3:
                if drawn[i]:
                    at = pt_size * kmu * i
                    pts = pt_blob[at : at + pt_size * k]
                else:  # a non-finite vertex: the per-step path
                    pts = _polygon_points(angular_order(b.poly[i, :k]).tolist(), 0.002)
                prim = _line_prim(pts, self.line_head, self.poly_tail)
            else:
                prim = b"".join([_sphere(x, y, 0.002, 0.01, _C_POLYTOPE) for x, y in b.poly[i, :k].tolist()])
            idf = ids["cp_polytope"]
            parts += (b"\x12", _varint(len(head) + len(idf) + len(prim)), head, idf, prim)
            parts.append(fixed_a[i])
            # contact forces: an arrow per contact with a force
            at = a_size * nc * i
            if all_shown[i]:
                prim = a_blob[at : at + a_size * nc]
            else:
                sh = shown_rows[i]
                prim = b"".join([a_blob[at + a_size * j : at + a_size * (j + 1)] for j in range(nc) if sh[j]])
            idf = ids["contact_forces"]
            parts += (b"\x12", _varint(len(head) + len(idf) + len(prim)), head, idf, prim)
            parts.append(fixed_b[i])
            out.append(b"".join(parts))
        return out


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
        self._enc: _BlockEncoder | None = None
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
            LogError: the recorder is closed, or an integer field is out of its protobuf range.
        """
        if self._closed:
            raise LogError(f"flush() on the closed log '{self.path}'")
        n, b = self._n, self._buf
        if n == 0 or b is None:
            self._writer.flush()
            return
        if not self._layout_written:
            self._write_layout(b)
        if self._enc is None:
            nq, nv, na = b.q.shape[1], b.v.shape[1], b.tau.shape[1]
            joint_names = self._resolve_joint_names(na) if (nq - 7 == na and nv - 6 == na) else None
            self._enc = _BlockEncoder(b, self.body_names, joint_names, self._kmax)
        step0 = self._total
        lts, steps, tf, js, scenes = self._enc.encode(b, n, step0)
        wr = self._writer
        c_step, c_tf, c_js, c_sc = (self._ch[t] for t in (TOPIC_STEP, TOPIC_TF, TOPIC_JOINTS, TOPIC_SCENE))
        for i, lt in enumerate(lts):
            seq = step0 + i
            wr.add_message(c_step, lt, steps[i], lt, sequence=seq)
            wr.add_message(c_tf, lt, tf[i], lt, sequence=seq)
            if js is not None:
                wr.add_message(c_js, lt, js[i], lt, sequence=seq)
            wr.add_message(c_sc, lt, scenes[i], lt, sequence=seq)
        wr.flush()  # closes the chunk, writes it with its message indexes, flushes the file
        self._total += n
        self._n = 0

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
