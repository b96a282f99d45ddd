"""Protobuf schemas of the project's own MCAP messages (built at import from a table, no ``protoc``)."""

from balance_harness.logs.proto.step import (
    FIELDS_BY_NAME,
    QP_STATUS_NAMES,
    STEP_FIELDS,
    Step,
    StepBlock,
    StepField,
    block_file_descriptor,
    step_file_descriptor,
)

__all__ = [
    "FIELDS_BY_NAME",
    "QP_STATUS_NAMES",
    "STEP_FIELDS",
    "Step",
    "StepBlock",
    "StepField",
    "block_file_descriptor",
    "step_file_descriptor",
]
