"""MCAP trial logs read back (read_trial, read_metadata, check_log, step_messages): every format, truncated,
corrupt (every CRC checked)."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from balance_harness.logs.metadata import (
    FORMAT,
    FORMAT_V1,
    FORMAT_V2,
    MD_LAYOUT,
    MD_TRIAL,
    MD_VERSIONS,
    TOPIC_STEP,
    TOPIC_STEPS,
    LogCorruptError,
    LogError,
)
from balance_harness.logs.proto.step import STEP_FIELDS, Step
from balance_harness.logs.reader import (
    check_log,
    read_metadata,
    read_trial,
    require_steps,
    rerun_missing,
    step_messages,
)
from balance_harness.models.nominal import nominal
from tests import test_writer
from tests.test_writer import f32, synthetic_trial

#: the writer's fixtures, shared: a synthetic trial and its log
trial = test_writer.trial
log_path = test_writer.log_path


def test_read_trial_returns_the_recorded_arrays(log_path: Path, trial: dict[str, Any]) -> None:
    log = read_trial(log_path)
    steps = trial["steps"]
    n = len(steps)
    assert not log.truncated and log.truncation == "" and log.format == FORMAT
    assert log.n_steps == n and log.controller == "robust"
    np.testing.assert_array_equal(log.t, [s["t"] for s in steps])  # double: exact
    np.testing.assert_array_equal(log.steps["step"], np.arange(n))
    np.testing.assert_array_equal(log.steps["q"], f32([s["q"] for s in steps]))
    np.testing.assert_array_equal(log.steps["tau"], f32([s["out"].tau for s in steps]))
    np.testing.assert_array_equal(log.steps["hand_pos"], f32([s["hand"] for s in steps]))
    assert log.steps["disturbance_forces"].shape == (n, 1, 3)  # (steps, nd, 3)
    np.testing.assert_array_equal(log.steps["disturbance_forces"][:, 0], f32([s["pushes"] for s in steps]))
    assert log.steps["contact_forces"].shape == (n, 8, 3)
    np.testing.assert_array_equal(log.steps["contact_forces"], f32([s["out"].contact_forces for s in steps]))
    # rows: 4 then 6 per step, NaN beyond a step's count
    assert log.steps["cp_rows_slack"].shape == (n, 6)
    np.testing.assert_array_equal(log.counts["cp_rows_slack"][: n // 2], 4)
    np.testing.assert_array_equal(log.counts["cp_rows_slack"][n // 2 :], 6)
    assert np.all(np.isnan(log.steps["cp_rows_slack"][0, 4:]))
    last = steps[-1]["out"]
    np.testing.assert_array_equal(
        log.steps["cp_rows_slack"][-1], f32(last.cp_rows_u - last.cp_rows_A @ last.dv)
    )
    # an optional field absent at some steps: NaN there, the values elsewhere
    missing = np.array([s["out"].capture_point is None for s in steps])
    assert missing.any() and not missing.all()
    assert np.all(np.isnan(log.steps["cp_est"][missing]))
    np.testing.assert_array_equal(
        log.steps["cp_est"][~missing],
        f32([s["out"].capture_point for s in steps if s["out"].capture_point is not None]),
    )
    status = np.array([np.nan if s["out"].qp_status is None else s["out"].qp_status for s in steps])
    np.testing.assert_array_equal(log.steps["qp_status"], status)  # NaN where absent
    assert log.steps["qp_iterations"].dtype == np.float64
    assert log.has("cp_est") and not log.has("dv")  # dv is not a logged field
    assert log.trial["controller"] == "robust"
    assert log.result == {"fell": False, "steps": n, "fall_time_s": None}
    assert log.attachments["true_robot.xml"] == trial["attachments"]["true_robot.xml"]
    assert log.joint_names == list(nominal("talos").actuated_joints)
    md, truncated = read_metadata(log_path)
    assert not truncated and md[MD_TRIAL]["trial"] == "7"


def test_step_messages_are_the_second_formats_and_read_back_the_same(log_path: Path, tmp_path: Path) -> None:
    """``step_messages`` (the export's ``/step``): a ``Step`` a step; a format-2 log of it reads the same."""
    log = read_trial(log_path)
    msgs = list(step_messages(log))
    assert [seq for _, seq, _ in msgs] == list(range(log.n_steps))
    assert [lt for lt, _, _ in msgs] == [round(t * 1e9) for t in log.t]
    step4 = Step.FromString(msgs[4][2])  # step 4 has no estimated capture point: absent, not zeros
    assert len(step4.cp_est) == 0 and len(step4.cp_rows_slack) == 4 and step4.HasField("qp_status")
    assert not Step.FromString(msgs[5][2]).HasField("qp_status")  # every 13th from 5: no QP status
    p = tmp_path / "v2.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(library="balance-harness/0.2.0 (v2)")
        for name in (MD_TRIAL, MD_VERSIONS):
            w.add_metadata(name, log.metadata[name])
        w.add_metadata(MD_LAYOUT, dict(log.layout, format=FORMAT_V2))
        sid = w.register_schema(
            "balance_harness.Step", "protobuf", build_file_descriptor_set(Step).SerializeToString()
        )
        ch = w.register_channel(TOPIC_STEP, "protobuf", sid)
        for lt, seq, data in msgs:
            w.add_message(ch, lt, data, lt, sequence=seq)
        w.finish()
    v2 = read_trial(p)
    assert v2.format == FORMAT_V2 and v2.n_steps == log.n_steps
    assert set(v2.steps) == set(log.steps)
    for name, arr in log.steps.items():
        np.testing.assert_array_equal(v2.steps[name], arr, err_msg=name)
    np.testing.assert_array_equal(v2.counts["cp_rows_slack"], log.counts["cp_rows_slack"])


def test_truncated_file_reads_the_steps_before_the_cut(
    log_path: Path, trial: dict[str, Any], tmp_path: Path
) -> None:
    data = log_path.read_bytes()
    full = read_trial(log_path)
    with open(log_path, "rb") as fh:
        chunks = sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) == 3  # 120 steps, a flush every 50
    for ci, expect_steps in ((0, 0), (1, 50), (2, 100)):
        c = chunks[ci]
        for cut_at in (c.chunk_start_offset + c.chunk_length // 2, c.chunk_start_offset + 3):
            cut = tmp_path / f"cut-{cut_at}.mcap"
            cut.write_bytes(data[:cut_at])
            log = read_trial(cut)
            assert log.truncated and "incomplete" in log.truncation
            assert log.n_steps == expect_steps
            for name, arr in log.steps.items():
                ref = full.steps[name][: log.n_steps]
                ref = ref[:, : arr.shape[1]] if arr.ndim > 1 else ref
                np.testing.assert_array_equal(arr, ref, err_msg=name)
            assert log.result is None
            assert log.attachments["true_robot.xml"] == trial["attachments"]["true_robot.xml"]
            assert log.trial == full.trial
            md, truncated = read_metadata(cut)
            assert truncated and md[MD_TRIAL] == full.trial
    # cut inside the summary section (after the data end): every step is there, but no footer
    cut = tmp_path / "cut-summary.mcap"
    cut.write_bytes(data[:-60])
    log = read_trial(cut)
    assert log.truncated and log.n_steps == 120 and log.result == full.result


def test_garbage_and_foreign_files_raise_log_error(tmp_path: Path) -> None:
    g = tmp_path / "garbage.mcap"
    g.write_bytes(np.random.default_rng(0).bytes(5000))
    with pytest.raises(LogError, match="not an MCAP file"):
        read_trial(g)
    e = tmp_path / "empty.mcap"
    e.write_bytes(b"")
    with pytest.raises(LogError, match="empty"):
        read_trial(e)
    with pytest.raises(LogError, match="cannot read"):
        read_trial(tmp_path / "missing.mcap")
    f = tmp_path / "foreign.mcap"
    with open(f, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        ch = w.register_channel("/other", "json", sid)
        w.add_message(ch, 0, b"{}", 0)
        w.finish()
    with pytest.raises(LogError, match="not a balance-harness trial log"):
        read_trial(f)
    assert issubclass(LogError, ValueError)


def test_a_later_format_is_refused_naming_the_formats_read(tmp_path: Path, trial: dict[str, Any]) -> None:
    p = tmp_path / "future.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start(library="balance-harness/9.0.0")
        w.add_metadata(MD_TRIAL, {"controller": "robust"})
        w.add_metadata(MD_VERSIONS, {"balance-harness": "9.0.0"})
        w.add_metadata(MD_LAYOUT, {"format": "balance-harness-trial/4"})
        w.finish()
    with pytest.raises(LogError) as exc:
        read_trial(p)
    msg = str(exc.value)
    assert "balance-harness-trial/4" in msg and "9.0.0" in msg
    assert all(f in msg for f in (FORMAT_V1, FORMAT_V2, FORMAT))


# ---------------------------------------------------------------------------------------------------------
# integrity: the CRCs of the data section, of each attachment and of each chunk


def records(data: bytes) -> list[tuple[int, int, int]]:
    """``(opcode, offset, length)`` of a log's records up to its footer."""
    out, pos = [], 8
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        out.append((op, pos, length))
        if op == 0x02:
            break
        pos += 9 + length
    return out


def attachment_data_offset(data: bytes, name: str) -> tuple[int, int]:
    """Where the data of the attachment ``name`` lies in a log's bytes: (offset, size)."""
    for op, pos, _ in records(data):
        if op != 0x09:
            continue
        at = pos + 9 + 16
        (k,) = struct.unpack_from("<I", data, at)
        if data[at + 4 : at + 4 + k].decode() == name:
            at += 4 + k
            (k,) = struct.unpack_from("<I", data, at)
            at += 4 + k
            (size,) = struct.unpack_from("<Q", data, at)
            return at + 8, size
    raise KeyError(name)


def flipped(data: bytes, at: int, bit: int = 0) -> bytes:
    """``data`` with one bit of byte ``at`` flipped."""
    b = bytearray(data)
    b[at] ^= 1 << bit
    return bytes(b)


def without_data_crc(data: bytes) -> bytes:
    """A log as the versions before the CRC check wrote it: its DataEnd record's CRC 0 (not available)."""
    (pos,) = [pos for op, pos, _ in records(data) if op == 0x0F]
    b = bytearray(data)
    b[pos + 9 : pos + 13] = bytes(4)
    return bytes(b)


def chunk_offsets(data: bytes) -> list[int]:
    return [pos for op, pos, _ in records(data) if op == 0x06]


def test_the_writer_writes_the_data_sections_crc(log_path: Path) -> None:
    data = log_path.read_bytes()
    (pos,) = [pos for op, pos, _ in records(data) if op == 0x0F]
    (stored,) = struct.unpack_from("<I", data, pos + 9)
    assert stored != 0 and stored == zlib.crc32(data[:pos])
    check = check_log(log_path)
    assert check.faults == [] and not check.truncated and check.metadata[MD_TRIAL]["trial"] == "7"


@pytest.mark.parametrize("data_crc", [True, False], ids=["data-crc", "earlier-log"])
@pytest.mark.parametrize("name", ["true_robot.xml", "errors.json"])
def test_a_flipped_bit_in_an_attachment_is_refused_naming_it(
    log_path: Path, tmp_path: Path, name: str, data_crc: bool
) -> None:
    data = log_path.read_bytes() if data_crc else without_data_crc(log_path.read_bytes())
    at, size = attachment_data_offset(data, name)
    assert read_trial(_write(tmp_path / "intact.mcap", data)).attachments[name] == data[at : at + size]
    bad = _write(tmp_path / "bad.mcap", flipped(data, at + size // 2, bit=3))
    with pytest.raises(LogCorruptError) as exc:
        read_trial(bad)
    msg = str(exc.value)
    assert str(bad) in msg and f"attachment '{name}' fails its CRC" in msg and "\n" not in msg
    assert isinstance(exc.value, LogError)  # the CLI's exit 2
    check = check_log(bad)
    assert len(check.faults) == 1 and name in check.faults[0] and not check.truncated


@pytest.mark.parametrize("data_crc", [True, False], ids=["data-crc", "earlier-log"])
def test_a_flipped_bit_in_a_chunk_is_refused_naming_it(
    log_path: Path, tmp_path: Path, data_crc: bool
) -> None:
    data = log_path.read_bytes() if data_crc else without_data_crc(log_path.read_bytes())
    second = chunk_offsets(data)[1]  # the steps 50-99, from t = 0.100 s
    bad = _write(tmp_path / "bad.mcap", flipped(data, second + 400))
    with pytest.raises(LogCorruptError, match=r"chunk of the messages from t = 0\.100 s") as exc:
        read_trial(bad)
    assert str(bad) in str(exc.value)
    # zeroed bytes in the middle of the file (inside a chunk): refused, not read as truncated
    mid = bytearray(data)
    mid[len(mid) // 2 : len(mid) // 2 + 64] = bytes(64)
    with pytest.raises(LogCorruptError, match="chunk"):
        read_trial(_write(tmp_path / "zeroed.mcap", bytes(mid)))


def test_a_damaged_record_length_or_metadata_record_is_refused(log_path: Path, tmp_path: Path) -> None:
    data = log_path.read_bytes()
    second = chunk_offsets(data)[1]
    bad = _write(tmp_path / "length.mcap", flipped(data, second + 4, bit=7))  # its length, by 2^31+
    with pytest.raises(LogCorruptError, match="records break off"):
        read_trial(bad)
    # a metadata record has no CRC of its own: the data section's catches it
    (meta,) = [pos for op, pos, _ in records(data) if op == 0x0C][:1]
    bad = _write(tmp_path / "meta.mcap", flipped(data, meta + 40))
    with pytest.raises(LogCorruptError, match="data section fails its CRC"):
        read_trial(bad)
    # ... which an earlier log does not have: read as it was (nothing checks a metadata record there)
    assert read_trial(_write(tmp_path / "meta-old.mcap", without_data_crc(flipped(data, meta + 40)))).n_steps


def test_a_damaged_summary_reads_linearly(log_path: Path, tmp_path: Path) -> None:
    """The summary (indexes) only speeds the read up: a damaged one is passed over, nothing is lost."""
    data = log_path.read_bytes()
    (end,) = [pos for op, pos, _ in records(data) if op == 0x0F]
    bad = _write(tmp_path / "summary.mcap", flipped(data, end + 13 + 20))
    log, full = read_trial(bad), read_trial(log_path)
    assert not log.truncated and log.n_steps == full.n_steps and log.result == full.result
    for name, arr in full.steps.items():
        np.testing.assert_array_equal(log.steps[name], arr, err_msg=name)


def test_a_truncated_log_is_not_corrupt(log_path: Path, tmp_path: Path) -> None:
    data = log_path.read_bytes()
    first = chunk_offsets(data)[0]
    cut = _write(tmp_path / "cut.mcap", data[: first + 100])  # inside the first chunk
    check = check_log(cut)
    assert check.truncated and check.faults == [] and "incomplete record" in check.truncation
    log = read_trial(cut)
    assert log.n_steps == 0 and rerun_missing(log) == ""  # its trial is defined: run --from-log works
    with pytest.raises(LogError, match="holds no control step, which replay needs") as exc:
        require_steps(log, "replay")
    assert "run --from-log" in str(exc.value) and "cut before its first chunk" in str(exc.value)
    # cut inside the header's metadata: nothing to re-run from, and it says no more
    head = read_trial(_write(tmp_path / "head.mcap", data[:200]))
    assert "trial" in rerun_missing(head)
    with pytest.raises(LogError) as exc:
        require_steps(head, "plot-cp")
    assert "run --from-log" not in str(exc.value)
    # a corrupt record before the cut is refused all the same
    at, size = attachment_data_offset(data, "true_robot.xml")
    with pytest.raises(LogCorruptError, match="true_robot.xml"):
        read_trial(_write(tmp_path / "cut-bad.mcap", flipped(data, at + 7)[: first + 100]))


def _write(p: Path, data: bytes) -> Path:
    p.write_bytes(data)
    return p


def test_a_block_whose_values_do_not_match_its_counts_is_refused(log_path: Path, tmp_path: Path) -> None:
    from balance_harness.logs.proto.step import StepBlock

    log = read_trial(log_path)
    p = tmp_path / "bad-counts.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start(library="balance-harness/test")
        for name in (MD_TRIAL, MD_LAYOUT):
            w.add_metadata(name, log.metadata[name])
        sid = w.register_schema(
            "balance_harness.StepBlock", "protobuf", build_file_descriptor_set(StepBlock).SerializeToString()
        )
        ch = w.register_channel(TOPIC_STEPS, "protobuf", sid)
        block = StepBlock(t=log.t[:2].tolist(), step=[0, 1])
        for f in STEP_FIELDS:
            if f.group == "harness" and f.kind == "floats":
                getattr(block, f.name).extend(log.steps[f.name][:2].ravel().tolist())
        block.cp_est.extend([0.1, 0.2, 0.3])  # three values
        block.cp_est_count.extend([2, 2])  # for two steps of two
        w.add_message(ch, 0, block.SerializeToString(), 0)
        w.finish()
    with pytest.raises(LogError, match="cp_est has 3 values, its counts 4"):
        read_trial(p)


# ---------------------------------------------------------------------------------------------------------
# logs of the first format: per-step Step messages of its 29-field schema (rebuilt here from its table)

#: the first format's Step fields: (name, number, kind), kind "d" double, "u" uint32, "e" enum, "r" repeated
V1_FIELDS = (
    ("t", 1, "d"),
    ("step", 2, "u"),
    ("q", 3, "r"),
    ("v", 4, "r"),
    ("dv", 5, "r"),
    ("tau", 6, "r"),
    ("contact_points", 7, "r"),
    ("contact_forces", 8, "r"),
    ("com_est", 9, "r"),
    ("com_vel_est", 10, "r"),
    ("cp_est", 11, "r"),
    ("com_real", 12, "r"),
    ("com_vel_real", 13, "r"),
    ("cp_real", 14, "r"),
    ("hand_pos", 15, "r"),
    ("hand_target", 16, "r"),
    ("polygon_normals", 17, "r"),
    ("polygon_offsets", 18, "r"),
    ("cp_rows_A", 19, "r"),
    ("cp_rows_u", 20, "r"),
    ("robust_offset", 21, "r"),
    ("cp_polytope", 22, "r"),
    ("cp_polytope_count", 23, "u"),
    ("qp_status", 24, "e"),
    ("qp_iterations", 25, "u"),
    ("qp_solve_time", 26, "d"),
    ("slack", 27, "d"),
    ("cp_margin_real", 28, "d"),
    ("cp_margin_est", 29, "d"),
)


def v1_step_class() -> Any:
    """The first format's ``balance_harness.Step`` (proto3, repeated doubles), in a pool of its own."""
    t = descriptor_pb2.FieldDescriptorProto
    fdp = descriptor_pb2.FileDescriptorProto(name="balance_harness/step.proto", package="balance_harness")
    fdp.syntax = "proto3"
    msg = fdp.message_type.add(name="Step")
    enum = msg.enum_type.add(name="QPStatus")
    for i, name in enumerate(("SOLVED", "RELAXED", "HELD")):
        enum.value.add(name=name, number=i)
    kinds = {"d": t.TYPE_DOUBLE, "u": t.TYPE_UINT32, "e": t.TYPE_ENUM, "r": t.TYPE_DOUBLE}
    for name, number, kind in V1_FIELDS:
        fp = msg.field.add(name=name, number=number, type=kinds[kind])
        fp.label = t.LABEL_REPEATED if kind == "r" else t.LABEL_OPTIONAL
        if kind == "e":
            fp.type_name = ".balance_harness.Step.QPStatus"
    pool = descriptor_pool.DescriptorPool()
    fd = pool.AddSerializedFile(fdp.SerializeToString())
    return message_factory.GetMessageClass(fd.message_types_by_name["Step"])


def write_v1_log(path: Path, trial: dict[str, Any]) -> None:
    """A log as the first format wrote it: layout ``/1``, per-step v1 ``Step`` messages, a ``/tf`` channel."""
    cls = v1_step_class()
    with open(path, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(library="balance-harness/0.1.0 (v1)")
        w.add_metadata(MD_TRIAL, trial["metadata"])
        for name, data in trial["attachments"].items():
            w.add_attachment(0, 0, name, "application/octet-stream", data)
        sid = w.register_schema(
            "balance_harness.Step", "protobuf", build_file_descriptor_set(cls).SerializeToString()
        )
        ch = w.register_channel(TOPIC_STEP, "protobuf", sid)
        tf_sid = w.register_schema("foxglove.FrameTransforms", "protobuf", b"")
        w.register_channel("/tf", "protobuf", tf_sid)  # ignored by the reader
        nom = nominal("talos")
        joints = list(nom.actuated_joints)
        layout = {
            "format": FORMAT_V1,
            "nq": str(nom.nq),
            "nv": str(nom.nv),
            "na": str(nom.na),
            "nc": "8",
            "joint_names": json.dumps(joints),
        }
        w.add_metadata(MD_LAYOUT, layout)
        for k, s in enumerate(trial["steps"]):
            o = s["out"]
            ns = len(o.cp_rows_u)
            m = cls(t=s["t"], step=k, qp_status=o.qp_status or 0, qp_iterations=o.qp_iterations)
            m.qp_solve_time, m.slack = o.qp_solve_time, o.slack
            for name, val in (
                ("q", s["q"]),
                ("v", s["v"]),
                ("dv", o.dv),
                ("tau", o.tau),
                ("contact_forces", o.contact_forces),
                ("com_est", o.com),
                ("com_vel_est", o.com_vel),
                ("cp_est", o.capture_point if o.capture_point is not None else s["cp"]),
                ("com_real", s["com"]),
                ("com_vel_real", s["com_vel"]),
                ("cp_real", s["cp"]),
                ("hand_pos", s["hand"]),
                ("hand_target", s["target"]),
                ("cp_rows_A", o.cp_rows_A),
                ("cp_rows_u", o.cp_rows_u),
                ("robust_offset", np.zeros(ns)),
            ):
                getattr(m, name).extend(np.ravel(val).tolist())
            lt = round(s["t"] * 1e9)
            w.add_message(ch, lt, m.SerializeToString(), lt, sequence=k)
        w.finish()


def test_first_format_logs_are_read_into_this_format(tmp_path: Path) -> None:
    trial = synthetic_trial(40, seed=2)
    p = tmp_path / "v1.mcap"
    write_v1_log(p, trial)
    log = read_trial(p)
    steps = trial["steps"]
    assert log.format == FORMAT_V1 and log.n_steps == 40 and not log.truncated
    np.testing.assert_array_equal(log.steps["q"], [s["q"] for s in steps])  # doubles, exact
    np.testing.assert_array_equal(log.steps["hand_pos"], [s["hand"] for s in steps])
    assert log.steps["contact_forces"].shape == (40, 8, 3)
    o = steps[-1]["out"]
    np.testing.assert_allclose(log.steps["cp_rows_slack"][-1], o.cp_rows_u - o.cp_rows_A @ o.dv, atol=1e-12)
    assert log.counts["cp_rows_slack"][0] == 4 and log.counts["cp_rows_slack"][-1] == 6
    assert not np.isnan(log.steps["qp_status"]).any()  # proto3 scalars of the first format are always set
    assert log.joint_names == list(nominal("talos").actuated_joints)
