"""MCAP trial logs: TrialRecorder writes, the plain mcap reader and read_trial read back."""

from __future__ import annotations

import copy
import json
import math
import struct
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pytest
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from controllers.base import ControlOutput, QPStatus
from harness.mcap_log import (
    MD_LAYOUT,
    MD_RESULT,
    MD_TRIAL,
    MD_VERSIONS,
    TOPIC_JOINTS,
    TOPIC_SCENE,
    TOPIC_STEP,
    TOPIC_TF,
    LogError,
    TrialRecorder,
    angular_order,
    arrow_quaternions,
    capture_point_margin,
    halfplane_polygon,
    read_metadata,
    read_trial,
)
from harness.proto.step import STEP_FIELDS, Step
from harness.scenario import Scenario
from models.bridge import StateBridge
from models.inertial import InertialErrors
from models.mjcf import build_true_model
from models.nominal import nominal

DOCS = Path(__file__).resolve().parents[1] / "docs" / "log-format.md"


def _rect_halfplanes(x0: float, x1: float, y0: float, y1: float) -> tuple[np.ndarray, np.ndarray]:
    B = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    return B, np.array([x1, y1, -x0, -y0])


def _hexagon_halfplanes(r: float) -> tuple[np.ndarray, np.ndarray]:
    ang = np.arange(6) * (np.pi / 3.0)
    return np.column_stack([np.cos(ang), np.sin(ang)]), np.full(6, r)


def synthetic_trial(n_steps: int, seed: int = 0, robust: bool = True) -> dict[str, Any]:
    """A seeded synthetic trial of the real Talos sizes: per-step recorder arguments and the log inputs.

    The robot sways (base x/y sinusoid, joints wiggle); body poses come from MuJoCo forward kinematics
    of the true model, so the replay shows a moving robot. The support polygon has 4 rows for the
    first half and 6 for the second; the robust polytope's vertex count varies (0 to 70, > 64 once).
    """
    rng = np.random.default_rng(seed)
    nom = nominal("talos")
    errors = InertialErrors.sample(nom.links, 10.0, 20.0, seed)
    true = build_true_model(nom.robot, errors)
    m = true.model
    d = mujoco.MjData(m)
    bridge = StateBridge(m, nom)
    body_names = [m.body(i).name for i in range(m.nbody)]
    scenario = Scenario(duration=n_steps * 0.002)
    metadata = {
        "scenario": scenario.to_toml(),
        "controller": "robust" if robust else "classic",
        "cell": "3",
        "trial": "7",
        "seed": str(seed),
        "mass_error_pct": "10.0",
        "com_error_mm": "20.0",
        "errors": errors.to_json(),
        "robot": "talos",
    }
    attachments = {"true_robot.xml": true.xml.encode(), "errors.json": errors.to_json().encode()}
    nc, nv, na = 8, nom.nv, nom.na
    steps = []
    for k in range(n_steps):
        t = k * 0.002
        q = nom.q_ref.copy()
        q[0] += 0.02 * math.sin(2.0 * t)
        q[1] += 0.01 * math.sin(3.0 * t)
        q[nom.idx_q] += 0.05 * np.sin(t + np.arange(na))
        v = rng.normal(size=nv) * 0.1
        if k < n_steps // 2:
            B, b = _rect_halfplanes(-0.11, 0.10, -0.16, 0.16)
        else:
            B, b = _hexagon_halfplanes(0.12 + 0.001 * (k % 5))
        ns = len(b)
        com = np.array([0.01 * math.sin(2.0 * t), 0.005 * math.cos(3.0 * t), 0.87])
        com_vel = rng.normal(size=3) * 0.01
        cp = com[:2] + com_vel[:2] / 3.35
        kpoly = 70 if k == 4 else ((k % 41) if robust else 0)
        ang = np.linspace(0.0, 2 * np.pi, kpoly, endpoint=False)
        poly = cp + 0.01 * np.column_stack([np.cos(ang), np.sin(ang)])
        points = np.zeros((nc, 3))
        points[:4, :2] = [[-0.11, 0.03], [0.10, 0.03], [0.10, 0.16], [-0.11, 0.16]]
        points[4:, :2] = [[-0.11, -0.16], [0.10, -0.16], [0.10, -0.03], [-0.11, -0.03]]
        forces = np.zeros((nc, 3))
        forces[:, 2] = 110.0 + rng.normal(size=nc)
        forces[:, :2] = rng.normal(size=(nc, 2))
        if k % 7 == 0:
            forces[3] = 0.0  # a contact without force: no arrow
        out = ControlOutput(
            tau=rng.normal(size=na) * 10.0,
            dv=rng.normal(size=nv),
            contact_points=points,
            contact_forces=forces,
            com=com,
            com_vel=com_vel,
            capture_point=cp,
            polygon_B=B,
            polygon_b=b,
            cp_rows_A=rng.normal(size=(ns, nv)),
            cp_rows_u=rng.normal(size=ns),
            robust_offset=np.abs(rng.normal(size=ns)) * 0.01 if robust else np.zeros(ns),
            hand_pos=np.array([0.3, -0.3, 0.9]) + 0.01 * math.sin(t),
            qp_status=QPStatus(k % 3 if k % 50 == 0 else 0),
            qp_iterations=int(rng.integers(5, 40)),
            qp_solve_time=float(rng.uniform(1e-4, 1e-3)),
            slack=0.001 if k % 50 == 0 else 0.0,
            cp_polytope=poly,
        )
        bridge.to_mujoco(q, v, d.qpos, d.qvel)
        mujoco.mj_kinematics(m, d)
        com_real = com + np.array([0.003, -0.002, 0.001])
        steps.append(
            dict(
                t=t,
                q=q,
                v=v,
                out=out,
                com_real=com_real,
                com_vel_real=com_vel * 1.01,
                cp_real=cp + 0.004,
                target=np.array([0.6, -0.3, 0.9]),
                body_pos=d.xpos.copy(),
                body_quat_wxyz=d.xquat.copy(),
            )
        )
    return {"body_names": body_names, "metadata": metadata, "attachments": attachments, "steps": steps}


def write_log(path: Path, trial: dict[str, Any], flush_every: int = 50, close: bool = True) -> TrialRecorder:
    rec = TrialRecorder(
        path,
        body_names=trial["body_names"],
        n_steps_hint=len(trial["steps"]),
        metadata=trial["metadata"],
        attachments=trial["attachments"],
        flush_every=flush_every,
    )
    for k, s in enumerate(trial["steps"]):
        rec.record(**s)
        if (k + 1) % rec.flush_every == 0:
            rec.flush()
    if close:
        rec.close({"fell": np.bool_(False), "steps": np.int64(len(trial["steps"])), "fall_time_s": None})
    return rec


@pytest.fixture(scope="module")
def trial() -> dict[str, Any]:
    return synthetic_trial(120, seed=3)


@pytest.fixture(scope="module")
def log_path(tmp_path_factory: pytest.TempPathFactory, trial: dict[str, Any]) -> Path:
    p = tmp_path_factory.mktemp("mcap") / "robust-7.mcap"
    write_log(p, trial)
    return p


def _plain_read(path: Path) -> tuple[Any, dict[str, list[tuple[int, Any]]], dict[str, dict[str, str]], dict]:
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        msgs: dict[str, list[tuple[int, Any]]] = {}
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            msgs.setdefault(channel.topic, []).append((message.log_time, decoded))
        md = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        att = {a.name: bytes(a.data) for a in reader.iter_attachments()}
    return summary, msgs, md, att


def test_plain_mcap_reader_sees_every_channel_field_and_value(log_path: Path, trial: dict[str, Any]) -> None:
    summary, msgs, md, att = _plain_read(log_path)
    n = len(trial["steps"])
    schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert schemas == {
        TOPIC_STEP: "balance_harness.Step",
        TOPIC_TF: "foxglove.FrameTransforms",
        TOPIC_JOINTS: "foxglove.JointStates",
        TOPIC_SCENE: "foxglove.SceneUpdate",
    }
    assert all(c.message_encoding == "protobuf" for c in summary.channels.values())
    assert {t: len(v) for t, v in msgs.items()} == {
        TOPIC_STEP: n,
        TOPIC_TF: n,
        TOPIC_JOINTS: n,
        TOPIC_SCENE: n,
    }
    assert summary.statistics.chunk_count == math.ceil(n / 50)  # one chunk per flush
    assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)

    names = trial["body_names"]
    for k, ((lt, step), s) in enumerate(zip(msgs[TOPIC_STEP], trial["steps"], strict=True)):
        out: ControlOutput = s["out"]
        assert lt == round(s["t"] * 1e9)
        assert step.t == s["t"] and step.step == k
        ns = len(out.polygon_b)
        kp = len(out.cp_polytope)
        expect = {
            "q": s["q"],
            "v": s["v"],
            "dv": out.dv,
            "tau": out.tau,
            "contact_points": out.contact_points,
            "contact_forces": out.contact_forces,
            "com_est": out.com,
            "com_vel_est": out.com_vel,
            "cp_est": out.capture_point,
            "com_real": s["com_real"],
            "com_vel_real": s["com_vel_real"],
            "cp_real": s["cp_real"],
            "hand_pos": out.hand_pos,
            "hand_target": s["target"],
            "polygon_normals": out.polygon_B,
            "polygon_offsets": out.polygon_b,
            "cp_rows_A": out.cp_rows_A,
            "cp_rows_u": out.cp_rows_u,
            "robust_offset": out.robust_offset,
            "cp_polytope": out.cp_polytope[:64],
        }
        for name, val in expect.items():
            np.testing.assert_array_equal(np.array(getattr(step, name)), np.ravel(val), err_msg=name)
        assert step.cp_polytope_count == kp
        assert step.qp_status == int(out.qp_status)
        assert step.qp_iterations == out.qp_iterations
        assert step.qp_solve_time == out.qp_solve_time and step.slack == out.slack
        real = capture_point_margin(
            out.polygon_B[None], out.polygon_b[None], np.array([ns]), s["cp_real"][None]
        )
        assert step.cp_margin_real == pytest.approx(float(real[0]), abs=1e-15)
        assert step.cp_margin_real == pytest.approx(
            float(np.min(out.polygon_b - out.polygon_B @ s["cp_real"]))
        )
        assert step.cp_margin_est == pytest.approx(
            float(np.min(out.polygon_b - out.polygon_B @ out.capture_point))
        )
        # the file's own schema has every documented field; arrays are on the wire (scalars may be defaults)
        assert [fd.name for fd in step.DESCRIPTOR.fields] == [f.name for f in STEP_FIELDS]
        present = {fd.name for fd, _ in step.ListFields()}
        assert {"q", "v", "dv", "tau", "polygon_normals", "cp_rows_A", "com_real", "cp_est"} <= present

    for (lt, tf), s in zip(msgs[TOPIC_TF], trial["steps"], strict=True):
        assert lt == round(s["t"] * 1e9)
        children = [tr.child_frame_id for tr in tf.transforms]
        assert children == [nm for nm in names if nm != "world"]
        j = names.index("base_link")
        tr = tf.transforms[children.index("base_link")]
        assert tr.parent_frame_id == "world"
        assert (tr.translation.x, tr.translation.y, tr.translation.z) == tuple(s["body_pos"][j])
        assert (tr.rotation.w, tr.rotation.x, tr.rotation.y, tr.rotation.z) == tuple(s["body_quat_wxyz"][j])
        assert tr.timestamp.seconds * 10**9 + tr.timestamp.nanos == lt

    nom = nominal("talos")
    _, js = msgs[TOPIC_JOINTS][5]
    s = trial["steps"][5]
    assert [j.name for j in js.joints] == list(nom.actuated_joints)
    np.testing.assert_array_equal([j.position for j in js.joints], s["q"][7:])
    np.testing.assert_array_equal([j.velocity for j in js.joints], s["v"][6:])
    np.testing.assert_array_equal([j.acceleration for j in js.joints], s["out"].dv[6:])
    np.testing.assert_array_equal([j.effort for j in js.joints], s["out"].tau)

    ids_seen: set[str] = set()
    for k, (_, sc) in enumerate(msgs[TOPIC_SCENE]):
        ents = {e.id: e for e in sc.entities}
        s = trial["steps"][k]
        ids_seen |= set(ents)
        assert all(e.frame_id == "world" for e in sc.entities)
        out = s["out"]
        line = ents["support_polygon"].lines[0]
        assert line.type == LinePrimitive.LINE_LOOP and line.thickness == 0.006 and line.color.a == 1.0
        assert line.pose.orientation.w == 1.0
        assert len(line.points) == len(out.polygon_b)
        poly = np.array([(pt.x, pt.y) for pt in line.points])
        np.testing.assert_allclose(np.max(poly @ out.polygon_B.T - out.polygon_b, axis=0), 0.0, atol=1e-12)
        assert all(
            e.timestamp.seconds * 10**9 + e.timestamp.nanos == round(s["t"] * 1e9) for e in sc.entities
        )
        assert ents["capture_point_real"].spheres[0].size.x == 0.03
        cpr = ents["capture_point_real"].spheres[0].pose.position
        assert (cpr.x, cpr.y) == tuple(s["cp_real"])
        cpe = ents["capture_point_estimated"].spheres[0].pose.position
        assert (cpe.x, cpe.y) == tuple(out.capture_point)
        n_forces = int(np.sum(np.linalg.norm(out.contact_forces, axis=1) > 1e-9))
        assert len(ents["contact_forces"].arrows) == n_forces
        tgt = ents["hand"].spheres[0].pose.position
        assert (tgt.x, tgt.y, tgt.z) == tuple(s["target"])
        if len(out.cp_polytope) >= 3:
            assert len(ents["cp_polytope"].lines[0].points) == min(64, len(out.cp_polytope))
        else:
            assert "cp_polytope" not in ents or not ents["cp_polytope"].lines
    assert {"support_polygon", "robust_polygon", "cp_polytope", "capture_point_real"} <= ids_seen
    assert {"capture_point_estimated", "contact_forces", "hand", "com"} <= ids_seen

    # an arrow points along its force, with length ∝ |f|
    _, sc = msgs[TOPIC_SCENE][1]
    arrow = next(e for e in sc.entities if e.id == "contact_forces").arrows[0]
    f = trial["steps"][1]["out"].contact_forces[0]
    o = arrow.pose.orientation
    x_axis = np.array([1 - 2 * (o.y**2 + o.z**2), 2 * (o.x * o.y + o.w * o.z), 2 * (o.x * o.z - o.w * o.y)])
    np.testing.assert_allclose(x_axis, f / np.linalg.norm(f), atol=1e-12)
    assert arrow.shaft_length + arrow.head_length == pytest.approx(np.linalg.norm(f) * 1e-3)

    tmd = md[MD_TRIAL]
    for key in (
        "scenario",
        "controller",
        "cell",
        "trial",
        "seed",
        "mass_error_pct",
        "com_error_mm",
        "errors",
    ):
        assert tmd[key] == trial["metadata"][key]
    assert set(md[MD_VERSIONS]) >= {"mujoco", "pin", "proxsuite", "numpy", "rerun-sdk", "mcap"}
    assert md[MD_VERSIONS]["mujoco"] == mujoco.__version__
    lay = md[MD_LAYOUT]
    nom = nominal("talos")
    assert (int(lay["nq"]), int(lay["nv"]), int(lay["na"]), int(lay["nc"])) == (nom.nq, nom.nv, nom.na, 8)
    assert json.loads(lay["body_names"]) == names
    assert {k: json.loads(v) for k, v in md[MD_RESULT].items()} == {
        "fell": False,
        "steps": n,
        "fall_time_s": None,
    }
    assert att["true_robot.xml"] == trial["attachments"]["true_robot.xml"]
    assert json.loads(att["errors.json"]) == json.loads(trial["metadata"]["errors"])
    # the attached MJCF compiles to the true model
    m = mujoco.MjModel.from_xml_string(att["true_robot.xml"].decode())
    assert [m.body(i).name for i in range(m.nbody)] == names


def test_read_trial_returns_the_recorded_arrays(log_path: Path, trial: dict[str, Any]) -> None:
    log = read_trial(log_path)
    n = len(trial["steps"])
    assert not log.truncated and log.truncation == ""
    assert log.n_steps == n
    np.testing.assert_array_equal(log.t, [s["t"] for s in trial["steps"]])
    np.testing.assert_array_equal(log.steps["q"], np.stack([s["q"] for s in trial["steps"]]))
    cps = np.stack([s["out"].contact_points for s in trial["steps"]])
    np.testing.assert_array_equal(log.steps["contact_points"], cps)
    assert log.steps["contact_points"].shape == (n, 8, 3)
    assert log.steps["cp_rows_A"].shape == (n, 6, nominal("talos").nv)
    np.testing.assert_array_equal(log.counts["polygon_normals"][: n // 2], 4)
    np.testing.assert_array_equal(log.counts["polygon_normals"][n // 2 :], 6)
    k = n - 1
    out = trial["steps"][k]["out"]
    np.testing.assert_array_equal(log.steps["cp_rows_A"][k], out.cp_rows_A)
    first = trial["steps"][0]["out"]
    np.testing.assert_array_equal(log.steps["polygon_normals"][0, :4], first.polygon_B)
    assert np.all(np.isnan(log.steps["polygon_normals"][0, 4:]))
    assert log.counts["cp_polytope"][4] == 64 and log.steps["cp_polytope_count"][4] == 70
    assert log.steps["qp_status"].dtype == np.int64
    assert log.body_names == [b for b in trial["body_names"] if b != "world"]
    j = trial["body_names"].index("left_sole_link")
    np.testing.assert_array_equal(
        log.body_pos[:, j - 1], np.stack([s["body_pos"][j] for s in trial["steps"]])
    )
    np.testing.assert_array_equal(
        log.body_quat_wxyz[:, j - 1], np.stack([s["body_quat_wxyz"][j] for s in trial["steps"]])
    )
    assert log.trial["controller"] == "robust"
    assert log.result == {"fell": False, "steps": n, "fall_time_s": None}
    assert log.attachments["true_robot.xml"] == trial["attachments"]["true_robot.xml"]
    assert log.joint_names == list(nominal("talos").actuated_joints)
    md, truncated = read_metadata(log_path)
    assert not truncated and md[MD_TRIAL]["trial"] == "7"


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
            np.testing.assert_array_equal(log.body_pos, full.body_pos[: log.n_steps])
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


def test_killed_recorder_leaves_a_readable_file(tmp_path: Path, trial: dict[str, Any]) -> None:
    """No close(): the file ends after the last flushed chunk, exactly as after a SIGKILL."""
    p = tmp_path / "killed.mcap"
    rec = write_log(p, trial, flush_every=40, close=False)
    rec._file.flush()  # noqa: SLF001 (what a kill leaves: the flushed bytes)
    log = read_trial(p)
    assert log.truncated and log.n_steps == 120 and "without a footer" in log.truncation
    rec.close()
    assert not read_trial(p).truncated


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
    from mcap.writer import Writer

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


def test_corrupt_chunk_after_steps_is_reported(log_path: Path, tmp_path: Path) -> None:
    data = bytearray(log_path.read_bytes())
    # flip bytes in the middle of the file, inside a chunk
    mid = len(data) // 2
    data[mid : mid + 64] = bytes(64)
    c = tmp_path / "corrupt.mcap"
    c.write_bytes(bytes(data))
    try:
        log = read_trial(c)
    except LogError as exc:
        assert "corrupt" in str(exc)
    else:
        assert log.truncated or log.n_steps == 120


def test_record_rejects_changed_sizes(tmp_path: Path, trial: dict[str, Any]) -> None:
    rec = TrialRecorder(
        tmp_path / "x.mcap",
        body_names=trial["body_names"],
        n_steps_hint=10,
        metadata={},
        attachments={},
    )
    s = dict(trial["steps"][0])
    rec.record(**s)
    s["q"] = s["q"][:-1]
    with pytest.raises(LogError, match="fixed sizes"):
        rec.record(**s)
    rec.close()
    with pytest.raises(LogError, match="closed"):
        rec.flush()
    with pytest.raises(LogError, match="closed"):
        rec.record(**trial["steps"][1])
    rec.close()  # idempotent


def test_buffers_grow_when_flush_is_late(tmp_path: Path, trial: dict[str, Any]) -> None:
    p = tmp_path / "late.mcap"
    rec = TrialRecorder(
        p,
        body_names=trial["body_names"],
        n_steps_hint=120,
        metadata={"robot": "talos"},
        attachments={},
        flush_every=16,
    )
    for s in trial["steps"]:
        rec.record(**s)  # never flushed by the caller
    assert rec.steps_recorded == 120
    rec.close()
    log = read_trial(p)
    np.testing.assert_array_equal(log.steps["tau"], np.stack([s["out"].tau for s in trial["steps"]]))


def test_halfplane_polygon() -> None:
    B, b = _rect_halfplanes(-1.0, 2.0, -0.5, 0.5)
    v = halfplane_polygon(np.vstack([B, [[0.6, 0.8]]]), np.append(b, 10.0))  # a redundant row
    assert len(v) == 4
    area = 0.5 * abs(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))
    assert area == pytest.approx(3.0)
    assert len(halfplane_polygon(B[:2], b[:2])) == 0


def test_docs_name_every_channel_field_and_metadata_key() -> None:
    text = DOCS.read_text()
    for f in STEP_FIELDS:
        assert f"`{f.name}`" in text, f.name
    for word in (
        TOPIC_STEP,
        TOPIC_TF,
        TOPIC_JOINTS,
        TOPIC_SCENE,
        MD_TRIAL,
        MD_VERSIONS,
        MD_LAYOUT,
        MD_RESULT,
    ):
        assert f"`{word}`" in text, word
    for att in ("true_robot.xml", "errors.json"):
        assert att in text


# ---------------------------------------------------------------------------------------------------------
# byte-for-byte reference: the plain per-step encoders that the recorder's block encoder replaced (the
# protobuf runtime for /step; the wire bytes of docs/log-format.md, one message at a time, for the others)

_V3 = struct.Struct("<BdBdBd")
_V4 = struct.Struct("<BdBdBdBd")


def _rv(n: int) -> bytes:
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | 0x80 if n else byte)
        if not n:
            return bytes(out)


def _rlen(number: int, payload: bytes) -> bytes:
    return _rv(number << 3 | 2) + _rv(len(payload)) + payload


def _rts(ns: int) -> bytes:
    sec, nanos = divmod(ns, 1_000_000_000)
    return (b"\x08" + _rv(sec) if sec else b"") + (b"\x10" + _rv(nanos) if nanos else b"")


def _rcolor(r: float, g: float, b: float, a: float = 1.0) -> bytes:
    return _V4.pack(0x09, r, 0x11, g, 0x19, b, 0x21, a)


def _rpose(p: Any, q: Any = (0.0, 0.0, 0.0, 1.0)) -> bytes:
    x, y, z = (float(c) for c in p)
    qx, qy, qz, qw = (float(c) for c in q)
    return (
        b"\x0a\x1b"
        + _V3.pack(0x09, x, 0x11, y, 0x19, z)
        + b"\x12\x24"
        + _V4.pack(0x09, qx, 0x11, qy, 0x19, qz, 0x21, qw)
    )


def _rsphere(p: Any, d: float, color: bytes) -> bytes:
    body = b"\x0a\x43" + _rpose(p) + b"\x12\x1b" + _V3.pack(0x09, d, 0x11, d, 0x19, d) + b"\x1a\x24" + color
    return _rlen(9, body)


def _rloop(xy: np.ndarray, z: float, color: bytes) -> bytes:
    if len(xy) < 2:
        return b""
    pts = b"".join(struct.pack("<BBBdBdBd", 0x2A, 0x1B, 0x09, x, 0x11, y, 0x19, z) for x, y in xy.tolist())
    head = b"\x08\x01\x12\x43" + _rpose((0.0, 0.0, 0.0)) + b"\x19" + struct.pack("<d", 0.006)
    return _rlen(11, head + pts + b"\x32\x24" + color)


def _rentity(head: bytes, entity_id: str, prims: list[bytes]) -> bytes:
    return _rlen(2, head + _rlen(3, entity_id.encode()) + b"".join(prims))


def _rstep(s: dict[str, Any], index: int, m_real: float, m_est: float) -> bytes:
    o = s["out"]
    return Step(
        t=float(s["t"]),
        step=index,
        q=s["q"].tolist(),
        v=s["v"].tolist(),
        dv=o.dv.tolist(),
        tau=o.tau.tolist(),
        contact_points=o.contact_points.ravel().tolist(),
        contact_forces=o.contact_forces.ravel().tolist(),
        com_est=o.com.tolist(),
        com_vel_est=o.com_vel.tolist(),
        cp_est=o.capture_point.tolist(),
        com_real=s["com_real"].tolist(),
        com_vel_real=s["com_vel_real"].tolist(),
        cp_real=s["cp_real"].tolist(),
        hand_pos=o.hand_pos.tolist(),
        hand_target=s["target"].tolist(),
        polygon_normals=o.polygon_B.ravel().tolist(),
        polygon_offsets=o.polygon_b.tolist(),
        cp_rows_A=o.cp_rows_A.ravel().tolist(),
        cp_rows_u=o.cp_rows_u.tolist(),
        robust_offset=o.robust_offset.tolist(),
        cp_polytope=o.cp_polytope[:64].ravel().tolist(),
        cp_polytope_count=len(o.cp_polytope),
        qp_status=int(o.qp_status),
        qp_iterations=max(0, o.qp_iterations),
        qp_solve_time=float(o.qp_solve_time),
        slack=float(o.slack),
        cp_margin_real=m_real,
        cp_margin_est=m_est,
    ).SerializeToString()


def _rscene(s: dict[str, Any], head: bytes, nr: int, fn: list[float], fq: list[list[float]]) -> bytes:
    o = s["out"]
    poly = halfplane_polygon(o.polygon_B[:nr], o.polygon_b[:nr])
    ents = [_rentity(head, "support_polygon", [_rloop(poly, 0.0, _rcolor(0.10, 0.75, 0.25))])]
    off = o.robust_offset[: min(nr, len(o.robust_offset))]
    robust = np.zeros((0, 2))
    if len(off) == nr and nr and np.any(off != 0.0):
        robust = halfplane_polygon(o.polygon_B[:nr], o.polygon_b[:nr] - off)
    ents.append(_rentity(head, "robust_polygon", [_rloop(robust, 0.001, _rcolor(1.00, 0.55, 0.00))]))
    pts = angular_order(o.cp_polytope[:64])
    c_poly = _rcolor(0.60, 0.20, 0.85)
    if len(pts) >= 3:
        prims = [_rloop(pts, 0.002, c_poly)]
    else:
        prims = [_rsphere((x, y, 0.002), 0.01, c_poly) for x, y in pts.tolist()]
    ents.append(_rentity(head, "cp_polytope", prims))
    cpr, cpe = s["cp_real"].tolist(), o.capture_point.tolist()
    ents.append(
        _rentity(head, "capture_point_real", [_rsphere((*cpr, 0.0), 0.03, _rcolor(0.90, 0.10, 0.10))])
    )
    ents.append(
        _rentity(head, "capture_point_estimated", [_rsphere((*cpe, 0.0), 0.03, _rcolor(0.10, 0.35, 0.95))])
    )
    com_r = _rsphere(s["com_real"], 0.04, _rcolor(0.90, 0.40, 0.40))
    ents.append(_rentity(head, "com", [com_r, _rsphere(o.com, 0.04, _rcolor(0.40, 0.55, 0.95))]))
    arrows = []
    for p, f, q in zip(o.contact_points.tolist(), fn, fq, strict=True):
        if f > 1e-9:
            length = f * 1e-3
            tip = min(0.02, 0.3 * length)
            dims = _V4.pack(0x11, length - tip, 0x19, 0.004, 0x21, tip, 0x29, 0.012)
            arrows.append(
                _rlen(7, b"\x0a\x43" + _rpose(p, q) + dims + b"\x32\x24" + _rcolor(0.95, 0.85, 0.10))
            )
    ents.append(_rentity(head, "contact_forces", arrows))
    target = _rsphere(s["target"], 0.05, _rcolor(1.00, 0.75, 0.00, 0.8))
    ents.append(_rentity(head, "hand", [target, _rsphere(o.hand_pos, 0.025, _rcolor(0.00, 0.80, 0.80))]))
    return b"".join(ents)


def reference_messages(trial: dict[str, Any], flush_every: int) -> dict[str, list[tuple[int, bytes]]]:
    """Every channel's ``(log_time, bytes)`` of a trial recorded with a flush every ``flush_every`` steps.

    Block-wise only where the old recorder was (capture-point margins on rows padded to 8, arrow
    quaternions), so that the numpy arithmetic is the same.
    """
    names = trial["body_names"]
    joints = list(nominal("talos").actuated_joints)
    out: dict[str, list[tuple[int, bytes]]] = {
        TOPIC_STEP: [],
        TOPIC_TF: [],
        TOPIC_JOINTS: [],
        TOPIC_SCENE: [],
    }
    steps = trial["steps"]
    for start in range(0, len(steps), flush_every):
        blk = steps[start : start + flush_every]
        n = len(blk)
        B, bb = np.zeros((n, 8, 2)), np.zeros((n, 8))
        for i, s in enumerate(blk):
            B[i, : len(s["out"].polygon_B)] = s["out"].polygon_B
            bb[i, : len(s["out"].polygon_b)] = s["out"].polygon_b
        nr = np.array([min(len(s["out"].polygon_B), len(s["out"].polygon_b)) for s in blk])
        m_real = capture_point_margin(B, bb, nr, np.array([s["cp_real"] for s in blk]))
        m_est = capture_point_margin(B, bb, nr, np.array([s["out"].capture_point for s in blk]))
        forces = np.array([s["out"].contact_forces for s in blk])
        fn = np.linalg.norm(forces, axis=2)
        fq = arrow_quaternions(forces.reshape(-1, 3)).reshape(n, -1, 4)
        lts = np.maximum(np.rint(np.array([s["t"] for s in blk]) * 1e9).astype(np.int64), 0).tolist()
        for i, s in enumerate(blk):
            o, lt = s["out"], lts[i]
            out[TOPIC_STEP].append((lt, _rstep(s, start + i, float(m_real[i]), float(m_est[i]))))
            ts = _rts(lt)
            head = _rlen(1, ts) + _rlen(2, b"world")
            tf = b""
            for j, name in enumerate(names):
                if name != "world":
                    x, y, z = s["body_pos"][j].tolist()
                    w, qx, qy, qz = s["body_quat_wxyz"][j].tolist()
                    tr = head + _rlen(3, name.encode()) + b"\x22\x1b" + _V3.pack(0x09, x, 0x11, y, 0x19, z)
                    tf += _rlen(1, tr + b"\x2a\x24" + _V4.pack(0x09, qx, 0x11, qy, 0x19, qz, 0x21, w))
            out[TOPIC_TF].append((lt, tf))
            js = _rlen(1, ts)
            for j, name in enumerate(joints):
                vals = (s["q"][7 + j], s["v"][6 + j], o.dv[6 + j], o.tau[j])
                js += _rlen(
                    2,
                    _rlen(1, name.encode())
                    + struct.pack("<BdBdBdBd", 0x11, vals[0], 0x19, vals[1], 0x21, vals[2], 0x29, vals[3]),
                )
            out[TOPIC_JOINTS].append((lt, js))
            out[TOPIC_SCENE].append((lt, _rscene(s, head, int(nr[i]), fn[i].tolist(), fq[i].tolist())))
    return out


def edge_case_trial(base: dict[str, Any]) -> dict[str, Any]:
    """``base`` with the corner cases of the encoders: timestamps with seconds, non-finite and signed-zero
    values, a NaN polytope vertex, no force, a redundant or missing polygon row, fewer offsets than rows,
    a negative iteration count, near-duplicate polytope vertices."""
    t = copy.deepcopy(base)
    for k, s in enumerate(t["steps"]):
        o = s["out"]
        r = k % 13
        if r == 1:
            s["t"] = 1.0 + k * 0.002
        elif r == 2:
            s["t"] = 200.0 + k * 1e-9
        elif r == 3 and len(o.cp_polytope) >= 3:
            o.cp_polytope = o.cp_polytope.copy()
            o.cp_polytope[1, 0] = np.nan
        elif r == 4:
            o.contact_forces = np.zeros_like(o.contact_forces)
        elif r == 5:
            o.robust_offset = np.zeros_like(o.robust_offset)
            o.robust_offset[0] = -0.0
        elif r == 6:
            o.polygon_B = np.vstack([o.polygon_B, [[0.6, 0.8]]])
            o.polygon_b = np.append(o.polygon_b, 10.0)
            o.robust_offset = np.append(o.robust_offset, 0.001)
        elif r == 7:
            o.polygon_B, o.polygon_b = o.polygon_B[:2], o.polygon_b[:2]
        elif r == 8:
            o.qp_iterations, o.slack, o.qp_solve_time, o.qp_status = -5, -0.0, 0.0, QPStatus.HELD
        elif r == 9:
            s["cp_real"] = np.array([np.nan, 0.0])
            o.com = np.array([-0.0, 0.0, np.inf])
        elif r == 10:
            o.robust_offset = np.full_like(o.robust_offset, np.nan)
        elif r == 11:
            o.cp_polytope = np.round(o.cp_polytope, 3)
        elif r == 12:
            o.robust_offset = o.robust_offset[:-1]
    return t


def _file_messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as fh:
        for _, channel, msg in make_reader(fh).iter_messages(log_time_order=False):
            assert msg.publish_time == msg.log_time
            out.setdefault(channel.topic, []).append((msg.log_time, bytes(msg.data)))
    return out


@pytest.mark.parametrize("flush_every", [50, 7, 1])
def test_messages_are_bytewise_the_per_step_encoding(
    tmp_path: Path, trial: dict[str, Any], flush_every: int
) -> None:
    for name, tr in (("plain", trial), ("edge", edge_case_trial(trial))):
        p = tmp_path / f"{name}.mcap"
        write_log(p, tr, flush_every=flush_every)
        got, ref = _file_messages(p), reference_messages(tr, flush_every)
        assert set(got) == set(ref)
        for topic in ref:
            assert len(got[topic]) == len(ref[topic]), topic
            for k, (g, r) in enumerate(zip(got[topic], ref[topic], strict=True)):
                assert g == r, f"{name}: {topic} message {k} differs"


def test_classic_messages_are_bytewise_the_per_step_encoding(tmp_path: Path) -> None:
    tr = synthetic_trial(30, seed=4, robust=False)
    p = tmp_path / "classic.mcap"
    write_log(p, tr, flush_every=16)
    assert _file_messages(p) == reference_messages(tr, 16)


def test_out_of_range_integer_is_a_value_error(tmp_path: Path, trial: dict[str, Any]) -> None:
    s = copy.deepcopy(trial["steps"][0])
    s["out"].qp_iterations = 2**32  # uint32 on the wire: the protobuf runtime refuses it as well
    rec = TrialRecorder(
        tmp_path / "x.mcap", body_names=trial["body_names"], n_steps_hint=1, metadata={}, attachments={}
    )
    rec.record(**s)
    with pytest.raises(ValueError, match="range"):
        rec.flush()
