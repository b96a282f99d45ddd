"""The ``balance_harness.Step`` protobuf message: everything one control step computed and measured.

The message is defined by the table :data:`STEP_FIELDS` (name, field number, type, unit, shape, meaning)
and its descriptor is built from that table with ``descriptor_pb2.FileDescriptorProto`` at import time
(no ``protoc``, no generated code). The same table drives the writer, the reader's reshaping of the
flattened arrays and ``docs/log-format.md``.

Equivalent ``.proto`` text (proto3)::

    syntax = "proto3";
    package balance_harness;
    message Step {
      enum QPStatus { SOLVED = 0; RELAXED = 1; HELD = 2; }
      double t = 1;
      uint32 step = 2;
      repeated double q = 3;
      ...                      // see STEP_FIELDS
      QPStatus qp_status = 24;
      ...
    }

(``polygon_normals``/``polygon_offsets`` are ``ControlOutput.polygon_B``/``polygon_b``: proto3 forbids
two fields whose JSON names differ only by case.) All repeated fields are packed doubles; matrices are
flattened row-major. Their length is implicit (the repeated field's length); the logical shapes are
given in :attr:`StepField.shape`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

PACKAGE = "balance_harness"
FILE_NAME = "balance_harness/step.proto"

#: names of the ``Step.QPStatus`` enum values, indexed by value (same as ``controllers.base.QPStatus``)
QP_STATUS_NAMES = ("SOLVED", "RELAXED", "HELD")


@dataclass(frozen=True)
class StepField:
    """One field of the ``Step`` message.

    Attributes:
        name: field name.
        number: protobuf field number (never reused).
        kind: ``"double"``, ``"uint32"``, ``"enum"`` (``Step.QPStatus``) or ``"repeated"`` (packed doubles).
        unit: physical unit, for the documentation.
        shape: logical shape of a repeated field (symbols: ``nq``, ``nv``, ``na``, ``nc`` contact points,
            ``ns`` polygon rows, ``k`` polytope vertices); ``()`` for a scalar.
        doc: meaning.
    """

    name: str
    number: int
    kind: str
    unit: str
    shape: tuple[str | int, ...]
    doc: str


def _r(name: str, number: int, unit: str, shape: tuple[str | int, ...], doc: str) -> StepField:
    return StepField(name, number, "repeated", unit, shape, doc)


#: the fields of ``balance_harness.Step``, in field-number order
STEP_FIELDS: tuple[StepField, ...] = (
    StepField("t", 1, "double", "s", (), "simulation time of the control step"),
    StepField("step", 2, "uint32", "-", (), "control step index, from 0"),
    _r("q", 3, "m, -, rad", ("nq",), "measured configuration, Pinocchio order [p_base, quat_xyzw, joints]"),
    _r("v", 4, "m/s, rad/s", ("nv",), "measured velocity [v_base (base frame), ω_base (base frame), joints]"),
    _r("dv", 5, "m/s², rad/s²", ("nv",), "base + joint accelerations of the QP solution"),
    _r("tau", 6, "N·m", ("na",), "actuated joint torques, Pinocchio order"),
    _r("contact_points", 7, "m", ("nc", 3), "contact point positions, world frame"),
    _r("contact_forces", 8, "N", ("nc", 3), "contact point forces of the QP, world frame"),
    _r("com_est", 9, "m", (3,), "estimated (nominal-model) CoM, world frame"),
    _r("com_vel_est", 10, "m/s", (3,), "estimated CoM velocity"),
    _r("cp_est", 11, "m", (2,), "estimated capture point c + ċ/ω (xy)"),
    _r("com_real", 12, "m", (3,), "real (true-model) CoM"),
    _r("com_vel_real", 13, "m/s", (3,), "real CoM velocity"),
    _r("cp_real", 14, "m", (2,), "real capture point (xy)"),
    _r("hand_pos", 15, "m", (3,), "hand frame position from the measured q (the kinematics are exact)"),
    _r("hand_target", 16, "m", (3,), "hand target position"),
    _r("polygon_normals", 17, "-", ("ns", 2), "support polygon half-planes B x ≤ b: B, unit outward normals"),
    _r("polygon_offsets", 18, "m", ("ns",), "support polygon half-planes: b"),
    _r(
        "cp_rows_A",
        19,
        "m/(unit of v̇)",
        ("ns", "nv"),
        "imposed capture-point rows A v̇ ≤ u: matrix (A v̇ in m)",
    ),
    _r("cp_rows_u", 20, "m", ("ns",), "imposed capture-point rows: right-hand side u"),
    _r("robust_offset", 21, "m", ("ns",), "per polygon row, max_U B_j F φ − B_j F φ̂ (zeros for classic)"),
    _r("cp_polytope", 22, "m", ("k", 2), "capture-point polytope vertices (robust only; at most 64 kept)"),
    StepField(
        "cp_polytope_count",
        23,
        "uint32",
        "-",
        (),
        "number of polytope vertices the controller computed (> len(cp_polytope)/2 if some were dropped)",
    ),
    StepField("qp_status", 24, "enum", "-", (), "QP outcome: SOLVED, RELAXED (slack on CP rows), HELD"),
    StepField("qp_iterations", 25, "uint32", "-", (), "solver iterations, summed over the attempts"),
    StepField("qp_solve_time", 26, "double", "s", (), "solver wall time"),
    StepField("slack", 27, "double", "m", (), "largest capture-point slack of the relaxed QP (0 if SOLVED)"),
    StepField(
        "cp_margin_real",
        28,
        "double",
        "m",
        (),
        "min_j (b_j − B_j ξ_real): > 0 inside the support polygon, < 0 outside (NaN if ns = 0)",
    ),
    StepField("cp_margin_est", 29, "double", "m", (), "min_j (b_j − B_j ξ_est), same convention"),
)

_TYPES = {
    "double": descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
    "repeated": descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
    "uint32": descriptor_pb2.FieldDescriptorProto.TYPE_UINT32,
    "enum": descriptor_pb2.FieldDescriptorProto.TYPE_ENUM,
}


def step_file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    """The ``FileDescriptorProto`` of ``balance_harness/step.proto``, built from :data:`STEP_FIELDS`."""
    fdp = descriptor_pb2.FileDescriptorProto(name=FILE_NAME, package=PACKAGE, syntax="proto3")
    msg = fdp.message_type.add(name="Step")
    enum = msg.enum_type.add(name="QPStatus")
    for value, name in enumerate(QP_STATUS_NAMES):
        enum.value.add(name=name, number=value)
    for f in STEP_FIELDS:
        fp = msg.field.add(name=f.name, number=f.number, type=_TYPES[f.kind], json_name=_json_name(f.name))
        if f.kind == "repeated":
            fp.label = descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED
        else:
            fp.label = descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL
        if f.kind == "enum":
            fp.type_name = f".{PACKAGE}.Step.QPStatus"
    return fdp


def _json_name(name: str) -> str:
    head, *rest = name.split("_")
    return head + "".join(p[:1].upper() + p[1:] for p in rest)


def _build_class() -> Any:
    pool = descriptor_pool.Default()
    try:
        fd = pool.FindFileByName(FILE_NAME)
    except KeyError:
        fd = pool.AddSerializedFile(step_file_descriptor().SerializeToString())
    return message_factory.GetMessageClass(fd.message_types_by_name["Step"])


#: the generated message class ``balance_harness.Step``
Step: Any = _build_class()
