"""Tests of gadet-predict on recorded drives (pipelines/predict.py).

A tiny detector is trained for one step on toy shards (the pattern of tests/models/test_cli.py).
The same points are then written as KITTI ``.bin`` files (run through ``gadet-train predict``
on shards made from them: the reference), as gadet's own MCAP and as ROS 2 PointCloud2 in two
layouts; ``gadet-predict`` must give the reference's detections on each.
"""

import math

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from tests.datasets.test_recordings import LAYOUTS, pack_cloud, write_ros2_mcap
from tests.models.test_cli import TINY_MODEL, toy_frame, toy_transform, write_shard

from gadet.datasets.frame import Frame, ObjectMeta
from gadet.datasets.kitti.labels import read_label
from gadet.datasets.kitti.object import read_velodyne, write_velodyne
from gadet.datasets.shards.mcap_writer import write_mcap
from gadet.models.cli import main as cli_main
from pipelines.predict import main

N_FRAMES = 3
T0_NS = 1_700_000_000 * 10**9
PERIOD_NS = 100_000_000


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """(root, ckpt, the frames' points as read from .bin, the reference detections per frame:
    ``gadet-train predict`` on shards of the .bin points, (K, 9) boxes_lidar tables)."""
    root = tmp_path_factory.mktemp("predict_mcap")
    rng = np.random.default_rng(5)
    frames = [toy_frame(rng) for _ in range(N_FRAMES)]
    (root / "velodyne").mkdir()
    points = []
    for i, (pts, _, _) in enumerate(frames):
        write_velodyne(root / "velodyne" / f"{i:06d}.bin", pts)
        points.append(read_velodyne(root / "velodyne" / f"{i:06d}.bin"))
    train = root / "train-000000.tar"
    write_shard(train, [(f"{i:06d}", f) for i, f in enumerate(frames)])
    bins = root / "bins-000000.tar"
    empty = (np.zeros((0, 7), np.float32), [])
    write_shard(bins, [(f"{i:06d}", (p, *empty)) for i, p in enumerate(points)])
    cfg = {
        "data": {
            "train_shards": str(train), "val_shards": str(train), "predict_shards": str(bins),
            "transform": toy_transform(0.4),
            "loader": {"batch_size": 1, "num_workers": 0, "epoch_length": 1},
            "augment": None,
        },
        "model": {**TINY_MODEL, "roi": {**TINY_MODEL["roi"], "score_threshold": 0.0}},
        "trainer": {
            "accelerator": "cpu", "devices": 1, "logger": False, "enable_progress_bar": False,
            "enable_model_summary": False, "num_sanity_val_steps": 0,
        },
    }
    path = root / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    cli = cli_main(["fit", "--config", str(path), f"--trainer.default_root_dir={root / 'fit'}",
                    "--trainer.max_steps=1", "--trainer.limit_val_batches=0"])
    ckpt = root / "model.ckpt"
    cli.trainer.save_checkpoint(ckpt)
    out = root / "reference"
    cli_main(["predict", "--config", str(path), f"--ckpt_path={ckpt}",
              f"--trainer.default_root_dir={root / 'fit'}",
              f"--prediction_writer.output_dir={out}"])
    tables = [np.load(out / "synthetic" / "toy" / "boxes_lidar" / f"{i:06d}.npy")
              for i in range(N_FRAMES)]
    assert sum(len(t) for t in tables) > 0  # the comparison is not vacuous
    return root, ckpt, points, tables


def _frames(points):
    return [Frame(points=p, boxes=np.zeros((0, 7), np.float32), names=(),
                  meta=ObjectMeta.empty(0), source="synthetic", drive="toy", frame_id=f"{i:06d}",
                  timestamp_s=(T0_NS + i * PERIOD_NS) / 1e9)
            for i, p in enumerate(points)]


def _ros2(path, points, layout, *, nan=False, **kw):
    clouds = []
    for i, p in enumerate(points):
        if nan:  # NaN points appended: dropped by the reader
            p = np.concatenate([p, np.full((5, 4), np.nan, np.float32)])
        clouds.append((T0_NS + i * PERIOD_NS, pack_cloud(
            p, layout, nan_rows=range(len(p) - 5, len(p)) if nan else (),
            stamp_ns=T0_NS + i * PERIOD_NS)))
    return write_ros2_mcap(path, clouds, **kw)


def _scene_updates(path):
    """Per /gadet/detections message: (log_time, (K, 7) boxes from the entities, scores, ids)."""
    out = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, message, update in reader.iter_decoded_messages(topics=["/gadet/detections"]):
            boxes, scores, ids = [], [], []
            for e in update.entities:
                meta = {kv.key: kv.value for kv in e.metadata}
                c, s = e.cubes[0].pose.position, e.cubes[0].size
                boxes.append([c.x, c.y, c.z, s.x, s.y, s.z, float(meta["yaw"])])
                scores.append(float(meta["score"]))
                ids.append(e.id)
                assert meta["class"] == "Car"
            out.append((message.log_time, np.array(boxes).reshape(-1, 7), np.array(scores), ids))
    return out


def _assert_matches_reference(updates, tables):
    assert len(updates) == len(tables)
    for i, ((t, boxes, scores, ids), table) in enumerate(zip(updates, tables, strict=True)):
        assert t == T0_NS + i * PERIOD_NS
        assert len(ids) == len(set(ids)) == len(table)
        np.testing.assert_allclose(boxes[:, :6], table[:, :6], atol=1e-5)
        np.testing.assert_allclose(np.angle(np.exp(1j * (boxes[:, 6] - table[:, 6]))), 0,
                                   atol=1e-5)
        np.testing.assert_allclose(scores, table[:, 7], atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["gadet", "ros2_f32", "ros2_f64_big_endian_nan"])
def test_recordings_give_the_detections_of_predict_on_the_bin_files(drive, tmp_path, kind):
    _, ckpt, points, tables = drive
    src = tmp_path / "in.mcap"
    if kind == "gadet":
        write_mcap(src, _frames(points))
    elif kind == "ros2_f32":
        _ros2(src, points, LAYOUTS["reordered_padded"])
    else:
        layout = ([("intensity", "f4", 0), ("x", "f8", 8), ("y", "f8", 16), ("z", "f8", 24)],
                  40, True)
        _ros2(src, points, layout, nan=True)
    out = tmp_path / "out.mcap"
    assert main(["--mcap", str(src), "--out", str(out), "--ckpt_path", str(ckpt),
                 "--no-progress"]) == 0
    _assert_matches_reference(_scene_updates(out), tables)


def _records(path):
    """(schemas by id, channels by id, [(channel id, log, publish, sequence, data)])."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = [(c.id, m.log_time, m.publish_time, m.sequence, bytes(m.data))
                for _, c, m in reader.iter_messages(log_time_order=True)]
    return summary.schemas, summary.channels, msgs, summary


def _key(schemas, channels, cid):
    ch = channels[cid]
    s = schemas.get(ch.schema_id)
    return (ch.topic, ch.message_encoding, tuple(sorted(ch.metadata.items())),
            s.name, s.encoding, bytes(s.data))


def test_output_holds_every_input_message_byte_for_byte(drive, tmp_path):
    _, ckpt, points, tables = drive
    src = _ros2(tmp_path / "in.mcap", points[:2], LAYOUTS["uint8_intensity_ring"])
    out = tmp_path / "out.mcap"
    labels = tmp_path / "labels"
    assert main(["--mcap", str(src), "--out", str(out), "--ckpt_path", str(ckpt),
                 "--label-dir", str(labels), "--no-progress"]) == 0
    s_in, c_in, m_in, _ = _records(src)
    s_out, c_out, m_out, summary = _records(out)
    inputs = [(_key(s_in, c_in, c), *rest) for c, *rest in m_in]
    outputs = [(_key(s_out, c_out, c), *rest) for c, *rest in m_out]
    assert [m for m in outputs if not m[0][0].startswith(("/gadet/", "/tf_static"))] == inputs
    topics = {c.topic: c for c in c_out.values()}
    counts = summary.statistics.channel_message_counts
    assert counts[topics["/gadet/detections"].id] == 2  # one SceneUpdate per cloud
    assert counts[topics["/gadet/ground"].id] == 2
    # the input has no transform for the cloud's frame: one is added
    assert counts[topics["/tf_static"].id] == 1
    assert s_out[topics["/gadet/detections"].schema_id].name == "foxglove.SceneUpdate"
    assert s_out[topics["/gadet/ground"].schema_id].name == "foxglove.Grid"
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        grids = [m for *_, m in reader.iter_decoded_messages(topics=["/gadet/ground"])]
    g = grids[0]
    assert g.frame_id == "lidar_top" and g.column_count == 50 and g.cell_size.x == 0.4
    heights = np.frombuffer(g.data, "<f4").reshape(50, 50)
    # the toy ground lies at -1.7 m (noise 1 cm); the grid's cells under it say so
    assert abs(float(np.nanmedian(heights)) + 1.7) < 0.05
    assert sorted(p.name for p in (labels / "label_2").iterdir()) == ["000000.txt", "000001.txt"]
    assert len(read_label(labels / "label_2" / "000000.txt")) == len(tables[0])
    assert (labels / "calib" / "000000.txt").is_file()


def test_tf_static_mount_levels_the_cloud_and_boxes_stay_in_its_frame(drive, tmp_path):
    _, ckpt, points, tables = drive
    yaw = 0.5  # the lidar is mounted turned by 0.5 rad on the vehicle
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    p = points[0].copy()
    p[:, :3] = (points[0][:, :3].astype(np.float64) @ rot).astype(np.float32)  # R^T x
    q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    src = _ros2(tmp_path / "in.mcap", [p], LAYOUTS["xyzi_f32"],
                tf_static=("base_link", "lidar_top", 0.0, 0.0, 1.73, *q))
    out = tmp_path / "out.mcap"
    assert main(["--mcap", str(src), "--out", str(out), "--ckpt_path", str(ckpt),
                 "--no-progress"]) == 0
    ((_, boxes, scores, _),) = _scene_updates(out)
    table = tables[0]
    # the same cars as the unrotated frame (rounding of the rotated points aside) ...
    strong = table[:, 7] > 0.5 * table[:, 7].max()
    level = boxes[:, :3] @ rot.T  # ... whose centres, put back in the vehicle's axes, match
    for row in table[strong]:
        d = np.linalg.norm(level[:, :2] - row[:2], axis=1)
        assert d.min() < 0.05
    _, _, msgs, summary = _records(out)
    topics = {ch.topic for ch in summary.channels.values()}
    # the input has the transform: none is added (one /tf_static message, the input's)
    assert sum(1 for cid, *_ in msgs if summary.channels[cid].topic == "/tf_static") == 1
    assert "/gadet/ground" in topics


def test_lidar_to_vehicle_flag_gives_the_mount_and_its_frame_transform(drive, tmp_path):
    _, ckpt, points, _ = drive
    yaw = 0.5
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    p = points[0].copy()
    p[:, :3] = (points[0][:, :3].astype(np.float64) @ rot).astype(np.float32)
    q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    with_tf = _ros2(tmp_path / "tf.mcap", [p], LAYOUTS["xyzi_f32"],
                    tf_static=("base_link", "lidar_top", 0.0, 0.0, 1.73, *q))
    bare = _ros2(tmp_path / "bare.mcap", [p], LAYOUTS["xyzi_f32"])
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    assert main(["--mcap", str(with_tf), "--out", str(a), "--ckpt_path", str(ckpt),
                 "--no-progress"]) == 0
    assert main(["--mcap", str(bare), "--out", str(b), "--ckpt_path", str(ckpt),
                 "--lidar-to-vehicle", "0", "0", "1.73", "0", "0", "0.5", "--no-progress"]) == 0
    ((_, boxes_a, scores_a, _),) = _scene_updates(a)
    ((_, boxes_b, scores_b, _),) = _scene_updates(b)
    np.testing.assert_allclose(boxes_b, boxes_a, atol=1e-5)
    np.testing.assert_allclose(scores_b, scores_a, atol=1e-6)
    with open(b, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        (tf,) = [m for *_, m in reader.iter_decoded_messages(topics=["/tf_static"])]
    assert (tf.parent_frame_id, tf.child_frame_id) == ("gadet_vehicle", "lidar_top")
    assert tf.translation.z == pytest.approx(1.73)
    assert tf.rotation.z == pytest.approx(q[2]) and tf.rotation.w == pytest.approx(q[3])


def test_no_point_cloud_topic_is_exit_2_listing_the_topics(drive, tmp_path, capsys):
    _, ckpt, _, _ = drive
    from mcap_ros2.writer import Writer

    src = tmp_path / "chat.mcap"
    with open(src, "wb") as f:
        w = Writer(f)
        sch = w.register_msgdef("std_msgs/msg/String", "string data\n")
        w.write_message("/chatter", sch, {"data": "x"}, log_time=1)
        w.finish()
    out = tmp_path / "out.mcap"
    assert main(["--mcap", str(src), "--out", str(out), "--ckpt_path", str(ckpt)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"gadet-predict: error: {src}: no point-cloud topic (foxglove.PointCloud or "
                   "sensor_msgs/msg/PointCloud2); the file has: /chatter (std_msgs/msg/String, "
                   "cdr)")
    assert not out.exists()


def test_truncated_mcap_names_the_file_and_leaves_no_output(drive, tmp_path, capsys):
    _, ckpt, points, _ = drive
    src = _ros2(tmp_path / "in.mcap", points, LAYOUTS["xyzi_f32"], chunk_size=1024)
    with open(src, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes,
                        key=lambda c: c.chunk_start_offset)
    # cut inside the chunk of the last cloud: what comes before it stays readable
    t_last = T0_NS + 2 * PERIOD_NS
    (last,) = [c for c in chunks if c.message_start_time <= t_last <= c.message_end_time]
    before = max(c.message_end_time for c in chunks
                 if c.chunk_start_offset < last.chunk_start_offset)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[: last.chunk_start_offset + last.chunk_length // 2])
    out = tmp_path / "out.mcap"
    assert main(["--mcap", str(cut), "--out", str(out), "--ckpt_path", str(ckpt),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"gadet-predict: error: {cut}: MCAP truncated or corrupt")
    assert T0_NS + PERIOD_NS <= before < t_last
    assert err.rstrip().endswith(f"the last readable message is at log time {before} ns")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.mcap", "in.mcap"]


@pytest.mark.slow
def test_kitti_raw_drive_folder_becomes_one_annotated_mcap(drive, tmp_path):
    from gadet.datasets.synthetic import simulate_drive
    from gadet.datasets.synthetic.writers import write_drive

    _, ckpt, _, _ = drive
    frames = simulate_drive(terrain="flat", n_frames=2, seed=1, azimuth_steps=300)
    (folder,) = write_drive(frames, tmp_path / "raw", layout="kitti-raw", drive_index=1)
    out = tmp_path / "drive.mcap"
    labels = tmp_path / "labels"
    assert main(["--kitti-raw", str(folder), "--out", str(out), "--ckpt_path", str(ckpt),
                 "--label-dir", str(labels), "--no-progress"]) == 0
    _, _, msgs, summary = _records(out)
    by_topic = {}
    for cid, *_ in msgs:
        by_topic[summary.channels[cid].topic] = by_topic.get(summary.channels[cid].topic, 0) + 1
    assert by_topic["/velodyne_points"] == 2 and by_topic["/gadet/detections"] == 2
    assert by_topic["/boxes"] == 2  # the drive's own tracklet boxes
    # the drive's /tf places only the camera in the velodyne frame: the velodyne frame gets one
    assert by_topic["/tf_static"] == 1
    names = sorted(p.stem for p in (labels / "label_2").iterdir())
    assert names == sorted(f.frame_id for f in frames)


def test_added_transform_avoids_a_tf_static_topic_of_another_schema(drive, tmp_path):
    _, ckpt, points, _ = drive
    # the input's /tf_static places a camera only: the lidar frame's transform is added, on a
    # topic of gadet's own so that /tf_static keeps its one (ROS 2) schema
    src = _ros2(tmp_path / "in.mcap", points[:1], LAYOUTS["xyzi_f32"],
                tf_static=("lidar_top", "camera", 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0))
    out = tmp_path / "out.mcap"
    assert main(["--mcap", str(src), "--out", str(out), "--ckpt_path", str(ckpt),
                 "--no-progress"]) == 0
    schemas, channels, _, _ = _records(out)
    by_topic = {}
    for ch in channels.values():
        by_topic.setdefault(ch.topic, []).append(schemas[ch.schema_id].name)
    assert by_topic["/tf_static"] == ["tf2_msgs/msg/TFMessage"]
    assert by_topic["/gadet/tf_static"] == ["foxglove.FrameTransform"]
