"""run.mcap: channels, schemas, message counts and values against log.npz, read back with ``mcap``."""

import json

import numpy as np
import pytest

from pcnmpc import run_scenario
from pcnmpc.apps.cli import main
from pcnmpc.config import load_scenario
from pcnmpc.io.mcap import CHANNELS, STATIC_PERIOD_S

from conftest import EXAMPLES

mcap_reader = pytest.importorskip("mcap.reader")
pytest.importorskip("foxglove")


def read(path):
    """{topic: (schema name, encoding, [(log_time_ns, message)])}, protobuf decoded from the schema."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    out = {}
    classes = {}
    with open(path, "rb") as fh:
        reader = mcap_reader.make_reader(fh)
        for schema, channel, message in reader.iter_messages():
            entry = out.setdefault(channel.topic, (schema.name, schema.encoding, []))
            if schema.encoding == "protobuf":
                if schema.name not in classes:
                    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
                    pool = descriptor_pool.DescriptorPool()
                    for fd in fds.file:
                        pool.Add(fd)
                    desc = pool.FindMessageTypeByName(schema.name)
                    classes[schema.name] = message_factory.GetMessageClass(desc)
                msg = classes[schema.name].FromString(message.data)
            else:
                msg = json.loads(message.data)
            entry[2].append((message.log_time, msg))
    return out


def short(duration, camera="geometric"):
    return load_scenario(EXAMPLES / "fig2_upper.yaml").with_changes(
        duration=duration, camera_mode=camera
    )


def test_geometric_run_mcap_matches_the_log(tmp_path):
    res = run_scenario(short(1.0), out=tmp_path / "run", mcap=True)
    path = tmp_path / "run" / "run.mcap"
    assert path.is_file() and not list((tmp_path / "run").glob(".*.tmp"))
    data = read(path)
    with np.load(tmp_path / "run" / "log.npz") as z:
        log = dict(z)
    n = len(log["t"])
    assert n == len(res.log["t"]) > 50
    assert set(data) == set(CHANNELS) - {"/camera/image"}  # no images in geometric mode
    assert data["/tf"][0] == "foxglove.FrameTransforms"
    assert data["/camera/detections"][0] == "foxglove.ImageAnnotations"
    assert data["/scene"][0] == "foxglove.SceneUpdate"
    assert data["/control"][1] == "jsonschema"
    for topic in ("/tf", "/control", "/estimator"):
        assert len(data[topic][2]) == n, topic
    assert len(data["/scene"][2]) == n + 1  # markers and reference once, the horizon per step
    assert (
        len(data["/tf_static"][2])
        == int(np.floor((log["t"][-1] - log["t"][0]) / STATIC_PERIOD_S)) + 1
    )
    # Simulation clock, and values as logged.
    times = np.array([t for t, _ in data["/tf"][2]]) * 1e-9
    np.testing.assert_allclose(times, log["t"], atol=1e-9)
    k = n // 2
    tf = {x.child_frame_id: x for x in data["/tf"][2][k][1].transforms}
    p = tf["body"].translation
    np.testing.assert_allclose([p.x, p.y, p.z], log["p_true"][k], atol=1e-12)
    q = tf["body_est"].rotation
    np.testing.assert_allclose([q.w, q.x, q.y, q.z], log["q_est"][k], atol=1e-12)
    mapped = [f for f in tf if f.endswith("_est") and f.startswith("marker_")]
    assert mapped, "the filter's map is published"
    ctrl = data["/control"][2][k][1]
    np.testing.assert_allclose(ctrl["thrust_cmd"], log["thrust_cmd"][k])
    assert ctrl["visible_count"] == log["visible_count"][k] and ctrl["n_min"] == log["n_min"][k]
    np.testing.assert_allclose(ctrl["marker_weights"], log["marker_weights"][k])
    # Detections: one annotation message per camera frame with accepted tags, corners as logged.
    det_t = np.unique(log["det_t"])
    assert len(data["/camera/detections"][2]) == len(det_t)
    first = data["/camera/detections"][2][0][1]
    sel = log["det_t"] == det_t[0]
    assert len(first.points) == int(sel.sum())
    c0 = log["det_corners"][np.flatnonzero(sel)[0]]
    np.testing.assert_allclose([[pt.x, pt.y] for pt in first.points[0].points], c0)
    # Static: the true markers in the world.
    static = {x.child_frame_id: x for x in data["/tf_static"][2][0][1].transforms}
    for j, i in enumerate(log["marker_ids"]):
        tr = static[f"marker_{int(i)}"].translation
        np.testing.assert_allclose([tr.x, tr.y, tr.z], log["marker_positions"][j])


def test_export_mcap_converts_an_existing_run(tmp_path, capsys):
    run_scenario(short(0.5), out=tmp_path / "run")
    assert not (tmp_path / "run" / "run.mcap").exists()
    assert main(["export-mcap", str(tmp_path / "run")]) == 0
    assert capsys.readouterr().out.strip().endswith("run.mcap")
    data = read(tmp_path / "run" / "run.mcap")
    with np.load(tmp_path / "run" / "log.npz") as z:
        assert len(data["/tf"][2]) == len(z["t"])
    assert main(["export-mcap", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a run folder" in err[0]


@pytest.mark.slow
def test_rendered_run_mcap_has_the_images(tmp_path):
    cv2 = pytest.importorskip("cv2")
    res = run_scenario(short(0.5, "rendered"), out=tmp_path / "run", mcap=True)
    data = read(tmp_path / "run" / "run.mcap")
    images = data["/camera/image"][2]
    frames = res.summary["camera_frames"] - res.summary["camera_dropped_frames"]
    assert data["/camera/image"][0] == "foxglove.CompressedImage"
    assert len(images) == frames > 10
    img = cv2.imdecode(np.frombuffer(images[-1][1].data, np.uint8), cv2.IMREAD_UNCHANGED)
    w, h = load_scenario(EXAMPLES / "fig2_upper.yaml").platform.camera.resolution
    assert img.shape == (h, w) and img.std() > 5.0  # a real picture, not a blank
