"""Protobuf schemas of the project's own MCAP messages (built at import, no generated code)."""

from harness.proto.step import QP_STATUS_NAMES, STEP_FIELDS, Step, StepField, step_file_descriptor

__all__ = ["QP_STATUS_NAMES", "STEP_FIELDS", "Step", "StepField", "step_file_descriptor"]
