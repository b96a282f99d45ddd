"""``export-foxglove``: the export decodes with the standard stack and holds frames, joints and scenes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from balance_harness.cli.main import main
from balance_harness.logs.metadata import LogCorruptError
from balance_harness.logs.reader import check_log, read_trial, step_messages
from balance_harness.models.nominal import nominal
from balance_harness.pictures import derive
from balance_harness.pictures.foxglove import export_foxglove, export_steps
from tests.test_reader import attachment_data_offset, flipped, records
from tests.test_writer import synthetic_trial, write_log

N = 60


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("fox")
    out = {}
    for name, robust in (("robust", True), ("classic", False)):
        p = d / f"{name}-1.mcap"
        write_log(p, synthetic_trial(N, seed=8, robust=robust), flush_every=20)
        out[name] = p
    return out


def _decoded(path: Path) -> tuple[Any, dict[str, list[tuple[Any, Any]]]]:
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        by: dict[str, list[tuple[Any, Any]]] = {}
        for _s, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            by.setdefault(channel.topic, []).append((message, decoded))
    return summary, by


def test_export_has_frames_joints_scene_and_robot(logs: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "robust.foxglove.mcap"
    stats = export_foxglove(logs["robust"], out, rate=100.0)
    log = read_trial(logs["robust"])
    idx = export_steps(log, 100.0)
    assert idx.tolist() == list(range(0, N, 5)) + [N - 1]
    summary, by = _decoded(out)
    schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert schemas == {
        "/step": "balance_harness.Step",
        "/tf": "foxglove.FrameTransforms",
        "/joint_states": "foxglove.JointStates",
        "/scene": "foxglove.SceneUpdate",
        "/robot": "foxglove.SceneUpdate",
    }
    counts = {t: len(v) for t, v in by.items()}
    assert counts == {"/step": N, "/tf": len(idx), "/joint_states": len(idx), "/scene": len(idx), "/robot": 1}
    assert stats.messages == counts
    # /step: one Step per control step, the log's blocks cut into steps
    assert [(m.log_time, m.sequence, bytes(m.data)) for m, _ in by["/step"]] == list(step_messages(log))
    # metadata and attachments come along (run --from-log works on the export too), and its steps read
    # back as the log's
    back = read_trial(out)
    assert back.trial == log.trial and back.attachments["true_robot.xml"] == log.attachments["true_robot.xml"]
    assert set(back.steps) == set(log.steps)
    for name, arr in log.steps.items():
        np.testing.assert_array_equal(back.steps[name], arr, err_msg=name)

    kin = derive.kinematics(log, idx)
    polygons = derive.support_polygons(kin.contact_points)
    for i, ((msg, tf), (_, js), (_, sc)) in enumerate(
        zip(by["/tf"], by["/joint_states"], by["/scene"], strict=True)
    ):
        k = int(idx[i])
        assert msg.log_time == round(log.t[k] * 1e9)
        children = [t.child_frame_id for t in tf.transforms]
        assert children == kin.body_names and {t.parent_frame_id for t in tf.transforms} == {"world"}
        base = tf.transforms[children.index("base_link")]
        np.testing.assert_allclose(
            [base.translation.x, base.translation.y, base.translation.z], log.steps["q"][k, :3], atol=1e-12
        )
        assert [j.name for j in js.joints] == list(nominal("talos").actuated_joints)
        np.testing.assert_allclose([j.effort for j in js.joints], log.steps["tau"][k])
        np.testing.assert_allclose([j.position for j in js.joints], log.steps["q"][k, 7:])
        ents = {e.id: e for e in sc.entities}
        assert all(e.frame_id == "world" for e in sc.entities)
        line = ents["support_polygon"].lines[0]
        assert line.type == LinePrimitive.LINE_LOOP
        pts = np.array([(p.x, p.y) for p in line.points])
        B, b = polygons.halfplanes(i)
        assert np.all(pts @ B.T <= b + 1e-9) and len(pts) == len(b)
        assert {"capture_point_real", "com", "contact_forces", "hand"} <= set(ents)
        cpr = ents["capture_point_real"].spheres[0].pose.position
        np.testing.assert_allclose([cpr.x, cpr.y], log.steps["cp_real"][k])
        if np.all(np.isfinite(log.steps["cp_est"][k])):
            assert {"cp_polytope", "robust_polygon", "capture_point_estimated"} <= set(ents)
        else:  # no estimated capture point logged at this step: no polytope around it
            assert not {"cp_polytope", "robust_polygon", "capture_point_estimated"} & set(ents)
        f = np.nan_to_num(log.steps["contact_forces"][k])
        assert len(ents["contact_forces"].arrows) == int(np.sum(np.linalg.norm(f, axis=1) > 1e-9))
        arrow = ents["contact_forces"].arrows[0]
        assert arrow.shaft_length + arrow.head_length == pytest.approx(np.linalg.norm(f[0]) * 1e-3)

    ((_, robot),) = by["/robot"]
    frames = {e.frame_id for e in robot.entities}
    assert frames <= set(kin.body_names) and all(e.frame_locked for e in robot.entities)
    models = [m for e in robot.entities for m in e.models]
    assert len(models) >= 30 and all(m.media_type == "model/stl" and len(m.data) > 84 for m in models)


def test_classic_export_draws_no_polytope(logs: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "classic.foxglove.mcap"
    export_foxglove(logs["classic"], out)
    _, by = _decoded(out)
    ids = {e.id for _, sc in by["/scene"] for e in sc.entities}
    assert "support_polygon" in ids and not {"cp_polytope", "robust_polygon"} & ids


def test_cli_exports_a_truncated_log_and_refuses_bad_input(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = logs["robust"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.8)])
    held = read_trial(cut).n_steps
    assert 0 < held < N
    out = tmp_path / "cut.foxglove.mcap"
    assert main(["export-foxglove", str(cut), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "wrote" in printed and "truncated" in printed
    _, by = _decoded(out)
    assert len(by["/step"]) == held
    assert main(["export-foxglove", str(cut)]) == 0  # default output beside the log
    assert cut.with_suffix(".foxglove.mcap").is_file()
    capsys.readouterr()
    assert main(["export-foxglove", str(tmp_path / "nope.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["export-foxglove", str(cut), "--rate", "0"]) == 2
    assert "--rate" in capsys.readouterr().err
    assert main(["export-foxglove", str(cut), "--rate", "inf"]) == 2
    assert "--rate inf: must be > 0 and finite [Hz]" in capsys.readouterr().err
    assert main(["export-foxglove", str(cut), "--out", str(tmp_path)]) == 2
    assert f"--out '{tmp_path}' is a directory: give a file path" in capsys.readouterr().err
    assert main(["export-foxglove", str(cut), "--out", str(cut / "x.mcap")]) == 2
    assert f"--out '{cut / 'x.mcap'}': '{cut}' is a file, not a directory" in capsys.readouterr().err


JS = Path(__file__).resolve().parent / "js"


def _node_stack() -> str | None:
    """``node`` if Foxglove's JS reader stack is in tests/js (``npm install --prefix tests/js``)."""
    import shutil

    node = shutil.which("node")
    ok = all((JS / "node_modules" / m / "package.json").is_file() for m in ("@mcap/core", "protobufjs"))
    return node if node and ok else None


@pytest.mark.skipif(_node_stack() is None, reason="needs node and `npm install --prefix tests/js`")
def test_foxglove_js_stack_reads_log_and_export(logs: dict[str, Path], tmp_path: Path) -> None:
    """@mcap/core + protobufjs (from the files' own descriptors) decode the log and its export."""
    import json
    import subprocess

    def read(path: Path, *topics: str) -> dict[str, Any]:
        node = _node_stack()
        assert node is not None
        out = subprocess.run(
            [node, str(JS / "read_log.mjs"), str(path), *topics], capture_output=True, text=True, check=True
        ).stdout
        return json.loads(out)

    log = read_trial(logs["robust"])
    r = read(logs["robust"], "/steps")
    assert r["counts"] == {"/steps": N // 20} and r["metadata"] == [
        "trial",
        "versions",
        "layout",
        "result",
        "recorder",
    ]
    blocks = r["messages"]["/steps"]  # 20 steps each
    np.testing.assert_array_equal(np.concatenate([b["q"] for b in blocks]), log.steps["q"].ravel())
    np.testing.assert_array_equal(np.concatenate([b["t"] for b in blocks]), log.t)
    assert [b["logTime"] for b in blocks] == [round(log.t[k] * 1e9) for k in (0, 20, 40)]
    present = np.all(np.isfinite(log.steps["cp_est"]), axis=1)  # step 4 has none: a count of 0
    np.testing.assert_array_equal(np.concatenate([b["cp_est_count"] for b in blocks]), 2 * present)
    cp_est = np.concatenate([b["cp_est"] for b in blocks])
    np.testing.assert_array_equal(cp_est, log.steps["cp_est"][present].ravel())
    out = tmp_path / "e.mcap"
    export_foxglove(logs["robust"], out)
    r = read(out, "/step", "/robot", "/tf")
    assert r["counts"]["/step"] == N and r["counts"]["/robot"] == 1 and r["counts"]["/tf"] > 1
    steps = r["messages"]["/step"]
    for k in (0, 4, N - 1):  # the export's per-step messages, for Foxglove's plots
        m = steps[k]
        assert m["logTime"] == round(log.t[k] * 1e9)
        np.testing.assert_array_equal(m["q"], log.steps["q"][k])
        np.testing.assert_array_equal(m["cp_real"], log.steps["cp_real"][k])
        assert ("cp_est" in m) == bool(present[k])
    models = [m for e in r["messages"]["/robot"][0]["entities"] for m in e.get("models", [])]
    assert len(models) >= 30 and all(m["media_type"] == "model/stl" for m in models)
    assert len(r["messages"]["/tf"][0]["transforms"]) == len(derive.kinematics(log, [0]).body_names)


def test_export_carries_its_crcs_and_refuses_a_corrupt_log(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The export is checked as a log is (data section's CRC written); a corrupt log exports nothing."""
    out = tmp_path / "robust.foxglove.mcap"
    export_foxglove(logs["robust"], out)
    data = out.read_bytes()
    (end,) = [pos for op, pos, _ in records(data) if op == 0x0F]
    assert data[end + 9 : end + 13] != bytes(4)  # the data section's CRC is there
    check = check_log(out)
    assert check.faults == [] and not check.truncated
    src = logs["robust"].read_bytes()
    at, size = attachment_data_offset(src, "true_robot.xml")
    bad = tmp_path / "robust-1.mcap"
    bad.write_bytes(flipped(src, at + size // 3))
    with pytest.raises(LogCorruptError, match="true_robot.xml"):
        export_foxglove(bad, tmp_path / "bad.foxglove.mcap")
    assert not (tmp_path / "bad.foxglove.mcap").exists()
    assert main(["export-foxglove", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"'{bad}' is corrupt" in err and "attachment 'true_robot.xml'" in err
