"""The ``balance_harness.Step`` and ``StepBlock`` protobuf messages: what control steps computed and measured.

``Step`` is one control step (the logs of format 2, the Foxglove export's ``/step``); ``StepBlock`` the
steps of one flush, field by field (the logs of format 3, :func:`block_file_descriptor`). One table,
:data:`STEP_FIELDS`, defines both: the descriptor is built from it at import time with
``descriptor_pb2.FileDescriptorProto`` (no ``protoc``; the class comes from ``message_factory``, the
protobuf runtime's generated class), the recorder fills the fields it lists, the reader turns them back
into arrays of their logical shapes, and ``docs/log-format.md`` documents each of them (a test checks
that it does). A new logged signal is one entry here plus the code that produces it: for a controller
diagnostic, the attribute (or function) of the controller's output the entry names.

Two groups of fields:

- ``harness``: owned by the trial loop, present at every step (time, measured state, the torques
  applied, the true CoM and capture point, the hand and its target, the pushes applied);
- ``controller``: optional diagnostics read from the controller's output (``out.diagnostics``, a
  ``balance_harness.controllers.base.Diagnostics``). A controller that does not provide one (no
  diagnostics, no such attribute, or ``None``) leaves it absent at that step: empty on the wire for a
  repeated field, unset for a scalar (proto3 ``optional``, so that absence differs from zero). The reader
  returns NaN for an absent step and leaves a field out when no step has it.

Equivalent ``.proto`` text (proto3)::

    syntax = "proto3";
    package balance_harness;
    message Step {
      enum QPStatus { SOLVED = 0; RELAXED = 1; HELD = 2; }
      double t = 1;
      uint32 step = 2;
      repeated float q = 3;
      ...                                   // STEP_FIELDS
      optional QPStatus qp_status = 16;
      ...
    }

Arrays are ``repeated float`` (IEEE single precision, packed), matrices flattened row-major, their
length implicit; the logical shapes are :attr:`StepField.shape`.
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

PACKAGE = "balance_harness"
#: the descriptor's file name (``/2``: the second log format; the first was ``balance_harness/step.proto``)
FILE_NAME = "balance_harness/step_v2.proto"
#: the file of ``StepBlock``, the message of the third log format (it imports :data:`FILE_NAME`'s enum)
BLOCK_FILE_NAME = "balance_harness/step_block_v3.proto"
#: ``StepBlock``'s ``<name>_count`` fields are numbered this plus their field's number
COUNT_OFFSET = 100

#: names of the ``Step.QPStatus`` enum values, indexed by value (as
#: ``balance_harness.controllers.base.QPStatus``)
QP_STATUS_NAMES = ("SOLVED", "RELAXED", "HELD")

Kind = Literal["double", "uint32", "float", "enum", "floats"]
Group = Literal["harness", "controller"]


@dataclass(frozen=True)
class StepField:
    """One field of the ``Step`` message.

    Attributes:
        name: field name (also the key of ``TrialLog.steps``).
        number: protobuf field number (never reused within a format).
        kind: ``"double"``, ``"uint32"``, ``"float"`` (scalars), ``"enum"`` (``Step.QPStatus``) or
            ``"floats"`` (``repeated float``, packed).
        group: ``"harness"`` (always present) or ``"controller"`` (optional diagnostic).
        unit: physical unit.
        shape: logical shape of a ``floats`` field: symbols ``nq``, ``nv``, ``na``, ``nc`` (contact
            points), ``nw`` (contact wrenches), ``nd`` (disturbances) fixed for a trial, ``ns``
            (support-polygon rows) varying per step, or integers; ``()`` for a scalar.
        doc: meaning.
        source: controller fields: the attribute path in the controller's output holding the value
            (default: ``diagnostics.<name>``), or a function of the output; the value may be missing or
            None (absent).
    """

    name: str
    number: int
    kind: Kind
    group: Group
    unit: str
    shape: tuple[str | int, ...]
    doc: str
    source: str | Callable[[Any], Any] = ""

    @property
    def optional(self) -> bool:
        """Whether the field may be absent (a controller diagnostic)."""
        return self.group == "controller"

    @property
    def variable(self) -> bool:
        """Whether the first dimension varies per step (``ns`` rows)."""
        return bool(self.shape) and self.shape[0] == "ns"

    def reader(self) -> Callable[[Any], Any]:
        """``output -> value or None`` for a controller field (missing attributes give None)."""
        src = self.source or f"diagnostics.{self.name}"
        get = operator.attrgetter(src) if isinstance(src, str) else src

        def read(out: Any) -> Any:
            try:
                return get(out)
            except (AttributeError, TypeError, ValueError):
                return None

        return read


def _cp_rows_slack(out: Any) -> np.ndarray | None:
    """``u − A v̇`` of the capture-point rows ``A v̇ ≤ u`` the QP was given (None if not provided)."""
    d = out.diagnostics
    a, u, dv = d.cp_rows_A, d.cp_rows_u, d.dv
    if a is None or u is None or dv is None:
        return None
    return u - a @ dv


def _h(name: str, number: int, kind: Kind, unit: str, shape: tuple[str | int, ...], doc: str) -> StepField:
    return StepField(name, number, kind, "harness", unit, shape, doc)


def _c(
    name: str,
    number: int,
    kind: Kind,
    unit: str,
    shape: tuple[str | int, ...],
    doc: str,
    source: str | Callable[[Any], Any] = "",
) -> StepField:
    return StepField(name, number, kind, "controller", unit, shape, doc, source)


#: the fields of ``balance_harness.Step``, in field-number order
STEP_FIELDS: tuple[StepField, ...] = (
    _h("t", 1, "double", "s", (), "simulation time of the control step"),
    _h("step", 2, "uint32", "-", (), "control step index, from 0"),
    _h(
        "q",
        3,
        "floats",
        "m, -, rad",
        ("nq",),
        "measured configuration, Pinocchio order [p_base, quat_xyzw, joints]",
    ),
    _h("v", 4, "floats", "m/s, rad/s", ("nv",), "measured velocity [v_base, ω_base (base frame), joints]"),
    _h("tau", 5, "floats", "N·m", ("na",), "joint torques applied during the step, Pinocchio order"),
    _h("com_real", 6, "floats", "m", (3,), "true CoM (simulator), world frame"),
    _h("com_vel_real", 7, "floats", "m/s", (3,), "true CoM velocity"),
    _h("cp_real", 8, "floats", "m", (2,), "true capture point c + ċ/ω, ω = √(g/c_z) (xy)"),
    _h("hand_target", 9, "floats", "m", (3,), "hand target position"),
    _h("hand_pos", 10, "floats", "m", (3,), "true hand frame position (simulator)"),
    _c(
        "contact_forces",
        11,
        "floats",
        "N",
        ("nc", 3),
        "contact forces of the QP at the sole corners (4 per sole, RobotDescription order), world frame",
    ),
    _c("com_est", 12, "floats", "m", (3,), "estimated (nominal-model) CoM, world frame", "diagnostics.com"),
    _c("com_vel_est", 13, "floats", "m/s", (3,), "estimated CoM velocity", "diagnostics.com_vel"),
    _c("cp_est", 14, "floats", "m", (2,), "estimated capture point (xy)", "diagnostics.capture_point"),
    _c(
        "cp_rows_slack",
        15,
        "floats",
        "m",
        ("ns",),
        "u − A v̇ of each capture-point row A v̇ ≤ u given to the QP (< 0: violated, relaxed QP)",
        _cp_rows_slack,
    ),
    _c("qp_status", 16, "enum", "-", (), "QP outcome: SOLVED, RELAXED (slack on CP rows), HELD"),
    _c("qp_iterations", 17, "uint32", "-", (), "solver iterations, summed over the attempts"),
    _c("qp_solve_time", 18, "float", "s", (), "solver wall time"),
    _c("slack", 19, "float", "m", (), "largest capture-point slack of the relaxed QP (0 if SOLVED)"),
    _c(
        "contact_wrenches",
        20,
        "floats",
        "N, N·m",
        ("nw", 6),
        "contact wrenches of the QP (f, τ) per foot, sole axes at the sole rectangle's centre",
    ),
    _h(
        "disturbance_forces",
        21,
        "floats",
        "N",
        ("nd", 3),
        "force of each [[disturbance]] applied during the step (0 when inactive), world frame, at its body's "
        "frame origin",
    ),
)

FIELDS_BY_NAME: dict[str, StepField] = {f.name: f for f in STEP_FIELDS}

_TYPES = {
    "double": descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
    "float": descriptor_pb2.FieldDescriptorProto.TYPE_FLOAT,
    "floats": descriptor_pb2.FieldDescriptorProto.TYPE_FLOAT,
    "uint32": descriptor_pb2.FieldDescriptorProto.TYPE_UINT32,
    "enum": descriptor_pb2.FieldDescriptorProto.TYPE_ENUM,
}


def step_file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    """The ``FileDescriptorProto`` of :data:`FILE_NAME`, built from :data:`STEP_FIELDS`."""
    fdp = descriptor_pb2.FileDescriptorProto(name=FILE_NAME, package=PACKAGE, syntax="proto3")
    msg = fdp.message_type.add(name="Step")
    enum = msg.enum_type.add(name="QPStatus")
    for value, name in enumerate(QP_STATUS_NAMES):
        enum.value.add(name=name, number=value)
    label = descriptor_pb2.FieldDescriptorProto
    scalars = [f for f in STEP_FIELDS if f.kind != "floats"]
    # proto3 ``optional``: one synthetic oneof per optional scalar, declared after the real ones (none)
    oneof_of = {f.name: i for i, f in enumerate(s for s in scalars if s.optional)}
    for f in STEP_FIELDS:
        fp = msg.field.add(name=f.name, number=f.number, type=_TYPES[f.kind])
        fp.label = label.LABEL_REPEATED if f.kind == "floats" else label.LABEL_OPTIONAL
        if f.kind == "enum":
            fp.type_name = f".{PACKAGE}.Step.QPStatus"
        if f.name in oneof_of:
            fp.proto3_optional = True
            fp.oneof_index = oneof_of[f.name]
    for f in scalars:
        if f.name in oneof_of:
            msg.oneof_decl.add(name=f"_{f.name}")
    return fdp


def count_number(f: StepField) -> int:
    """Field number of ``<name>_count`` in ``StepBlock`` (controller fields only)."""
    return COUNT_OFFSET + f.number


def block_file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    """The ``FileDescriptorProto`` of :data:`BLOCK_FILE_NAME`, built from :data:`STEP_FIELDS`.

    ``StepBlock`` holds the steps of one flush, field by field: for each field of ``Step`` a repeated
    field of the same name, number and type with the values of every step laid end to end (a step's
    values in ``Step``'s order, matrices row-major); for each controller field also ``<name>_count``
    (number :data:`COUNT_OFFSET` + its number): how many of the values belong to each step, 0 where the
    field is absent (1 for a present scalar). A harness field has its fixed width at every step.
    """
    fdp = descriptor_pb2.FileDescriptorProto(name=BLOCK_FILE_NAME, package=PACKAGE, syntax="proto3")
    fdp.dependency.append(FILE_NAME)  # for Step.QPStatus
    msg = fdp.message_type.add(name="StepBlock")
    label = descriptor_pb2.FieldDescriptorProto
    for f in STEP_FIELDS:
        fp = msg.field.add(name=f.name, number=f.number, type=_TYPES[f.kind], label=label.LABEL_REPEATED)
        if f.kind == "enum":
            fp.type_name = f".{PACKAGE}.Step.QPStatus"
    for f in STEP_FIELDS:
        if f.optional:
            count = msg.field.add(name=f"{f.name}_count", number=count_number(f), type=_TYPES["uint32"])
            count.label = label.LABEL_REPEATED
    return fdp


def _build_class(file_name: str, build: Callable[[], descriptor_pb2.FileDescriptorProto], name: str) -> Any:
    pool = descriptor_pool.Default()
    try:
        fd = pool.FindFileByName(file_name)
    except KeyError:
        fd = pool.AddSerializedFile(build().SerializeToString())
    return message_factory.GetMessageClass(fd.message_types_by_name[name])


#: the generated message class ``balance_harness.Step`` (one control step)
Step: Any = _build_class(FILE_NAME, step_file_descriptor, "Step")
#: the generated message class ``balance_harness.StepBlock`` (the steps of one flush, field by field)
StepBlock: Any = _build_class(BLOCK_FILE_NAME, block_file_descriptor, "StepBlock")
