"""McapSink + acevis.record.open: exact round trip, standard decoders, Rerun's MCAP loader, SIGKILL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from record_fixtures import assert_same, make_episode

import acevis.record as record
from acevis.record import layout as L
from acevis.record.mcap_reader import recover
from acevis.record.mcap_sink import McapSink
from acevis.record.rrd_reader import read_rrd, rerun_cli
from acevis.record.serialize import RecordFormatError

TESTS = Path(__file__).parent


@pytest.fixture(scope="module")
def episode():
    return make_episode(n_steps=3)


@pytest.fixture(scope="module")
def mcap_file(episode, tmp_path_factory):
    start, steps, end = episode
    out = tmp_path_factory.mktemp("mcap") / "ep0"
    with McapSink(out) as sink:
        sink.start(start)
        for r in steps:
            sink.step(r)
        sink.end(end)
    assert sink.path == out / "episode.mcap"
    return sink.path


def test_round_trip_is_exact_field_by_field(episode, mcap_file):
    start, steps, end = episode
    ep = record.open(mcap_file)
    assert ep.complete and not ep.truncated and ep.problem == ""
    assert_same(start, ep.start, "start")
    assert len(ep.steps) == len(steps)
    for a, b in zip(steps, ep.steps, strict=True):
        assert_same(a, b, f"step {a.step}")
    assert_same(end, ep.end, "end")
    # spot checks of what assert_same covers, so a broken comparer cannot hide a broken reader
    s0 = ep.steps[0]
    assert s0.observation.depth.dtype == np.float32 and s0.observation.depth.shape == (480, 640)
    assert np.array_equal(s0.observation.depth, steps[0].observation.depth)
    assert s0.tsdf.tsdf.shape == (40, 40, 40) and np.array_equal(s0.tsdf.weight, steps[0].tsdf.weight)
    assert len(s0.candidates) == 16 and s0.candidates[0].imagined_depth.shape == (30, 40)
    assert np.isnan(s0.candidates[0].quality_map).any()
    assert len(s0.grasps) == 100 and s0.grasps.extras["logit"].dtype == np.float32
    assert s0.info["pair"] == (1, "a") and type(s0.info["np_scalar"]) is np.float32
    assert ep.steps[-1].chosen is None and ep.steps[-1].candidates == []
    # a folder works too
    assert len(record.open(mcap_file.parent).steps) == 3


def test_metadata_record_describes_the_run(episode, mcap_file):
    start, _, end = episode
    md = record.open(mcap_file).metadata
    m = md[L.METADATA_START]
    assert m["episode_id"] == start.episode_id and m["policy"] == "ace-nbv" and m["seed"] == "0"
    assert m["checkpoint_hash"] == "sha256:abc123" and m["git_commit"] == "deadbeef"
    import json

    assert json.loads(m["config"]) == start.config and json.loads(m["versions"]) == start.versions
    assert md[L.METADATA_END]["outcome"] == end.outcome.value


def test_every_channel_decodes_with_mcap_protobuf(episode, mcap_file):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    _, steps, _ = episode
    counts: dict[str, int] = {}
    schemas: dict[str, str] = {}
    depth = []
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_summary().statistics.message_count > 0
        for schema, channel, _message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            schemas[channel.topic] = schema.name
            if channel.topic == L.TOPIC_DEPTH:
                depth.append(decoded)
    assert schemas[L.TOPIC_DEPTH] == "foxglove.RawImage" and schemas[L.TOPIC_CALIB] == "foxglove.CameraCalibration"
    assert schemas[L.TOPIC_TF] == "foxglove.FrameTransform" and schemas[L.TOPIC_TSDF] == "foxglove.VoxelGrid"
    assert schemas[L.TOPIC_SURFACE] == "foxglove.PointCloud" and schemas[L.TOPIC_GRASPS] == "foxglove.SceneUpdate"
    assert schemas[L.TOPIC_STEP] == "acevis.Record" and schemas[L.TOPIC_METRICS] == "acevis.StepSummary"
    assert counts[L.TOPIC_DEPTH] == counts[L.TOPIC_STEP] == counts[L.TOPIC_METRICS] == 3
    # camera, task, 16 candidates and the chosen view on two steps; camera and task on the last; base
    assert counts[L.TOPIC_TF] == 1 + 2 * (2 + 16 + 1) + 2
    assert counts[L.TOPIC_CHOSEN_DEPTH] == 2
    img = depth[1]
    assert (img.width, img.height, img.encoding) == (640, 480, "32FC1")
    assert np.array_equal(np.frombuffer(img.data, "<f4").reshape(480, 640), steps[1].observation.depth)


def test_rerun_mcap_loader_sees_images_pinholes_transforms(mcap_file, tmp_path):
    exe = rerun_cli()
    check = subprocess.run([exe, "mcap", "check", str(mcap_file)], capture_output=True, text=True, timeout=120)
    assert check.returncode == 0, check.stderr
    out = tmp_path / "converted.rrd"
    conv = subprocess.run([exe, "mcap", "convert", str(mcap_file), "-o", str(out)], capture_output=True, text=True,
                          timeout=120)
    assert conv.returncode == 0, conv.stderr
    rrd = read_rrd(out)
    depth = rrd.entities[L.TOPIC_DEPTH]
    assert "Image:buffer" in depth.components
    fmt = depth.latest("Image:format")
    assert (fmt["width"], fmt["height"]) == (640, 480)
    assert "Pinhole:image_from_camera" in rrd.entities[L.TOPIC_CALIB].components
    tf = rrd.entities[L.TOPIC_TF]
    assert {"Transform3D:translation", "Transform3D:child_frame"} <= tf.components
    assert {"candidate_0", "camera", "task", "base"} <= {r[1] for r in tf.rows["Transform3D:child_frame"]}
    assert "VoxelGridMap:voxel_indices" in rrd.entities[L.TOPIC_TSDF].components
    assert "Points3D:positions" in rrd.entities[L.TOPIC_SURFACE].components


_CHILD = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from record_fixtures import make_episode
    from acevis.record.mcap_sink import McapSink
    import pickle
    start, steps, end = make_episode(n_steps=4, width=160, height=120)
    with open({path!r} + ".expected.pkl", "wb") as f:  # what was logged (torch's TSDF can differ in the
        pickle.dump(steps[:2], f)                      # last bits between processes with other thread counts)
    sink = McapSink({path!r})
    sink.start(start)
    for r in steps[:2]:
        sink.step(r)
    print("steps written", flush=True)
    sys.stdin.read()  # wait to be killed mid-episode
""")


def test_sigkill_mid_episode_leaves_every_finished_step(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _CHILD.format(tests=str(TESTS), path=str(path))],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "steps written"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    ep = record.open(path)
    assert ep.truncated and ep.end is None and not ep.complete
    assert [s.step for s in ep.steps] == [0, 1]
    import pickle

    with open(str(path) + ".expected.pkl", "rb") as f:
        expected = pickle.load(f)
    for a, b in zip(expected, ep.steps, strict=True):
        assert_same(a, b, f"step {a.step}")
    # recover() rewrites it with a summary, which indexed readers need
    from mcap.reader import make_reader

    fixed = recover(path, tmp_path / "recovered.mcap")
    with open(fixed, "rb") as f:
        stats = make_reader(f).get_summary().statistics
    assert stats.channel_message_counts and not record.open(fixed).truncated
    assert len(record.open(fixed).steps) == 2


def test_lz4_and_16uc1_depth(episode, tmp_path):
    start, steps, end = episode
    with McapSink(tmp_path / "a.mcap", compression="lz4", depth_encoding="16UC1") as s:
        s.start(start)
        s.step(steps[0])
        s.end(end)
    ep = record.open(tmp_path / "a.mcap")
    d0 = steps[0].observation.depth
    assert np.abs(ep.steps[0].observation.depth - d0).max() <= 0.0005 + 1e-7  # rounded to 1 mm
    assert np.array_equal(ep.steps[0].tsdf.tsdf, steps[0].tsdf.tsdf)


def test_one_file_per_episode_needs_a_template(episode, tmp_path):
    start, steps, end = episode
    sink = McapSink(tmp_path / "{episode_id}" / "episode.mcap")
    for k in range(2):
        s = make_episode(n_steps=1, seed=k, width=80, height=60)
        sink.start(s[0])
        sink.step(s[1][0])
        sink.end(s[2])
    sink.close()
    assert [p.parent.name for p in sink.paths] == ["test0000", "test0001"]
    assert all(record.open(p).complete for p in sink.paths)
    single = McapSink(tmp_path / "one.mcap")
    single.start(start)
    with pytest.raises(RuntimeError, match="episode_id"):
        single.start(start)
    single.close()


def test_readers_reject_what_is_not_an_episode(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordFormatError, match="not an MCAP file"):
        record.open(junk)
    from acevis.bag.writer import write_bag
    from acevis.core.geometry import CameraIntrinsics, look_at
    from acevis.core.records import Observation

    intr = CameraIntrinsics.from_fov(8, 6, 40.0)
    bag = write_bag(tmp_path / "bag.mcap", [Observation(np.ones((6, 8), np.float32), intr, look_at([0, 0, 1], [0, 0, 0]))])
    with pytest.raises(RecordFormatError, match="ROS 2 bag"):
        record.open(bag)
    with pytest.raises(ValueError, match="read_rrd"):
        record.open(tmp_path / "episode.rrd")
    with pytest.raises(FileNotFoundError):
        record.open(tmp_path / "missing.mcap")


def test_free_form_values_round_trip():
    import json

    import torch

    from acevis.core.records import StopReason
    from acevis.record.serialize import pack_value, unpack_value

    value = {"f": 0.1, "nan": float("nan"), "i": 3, "b": True, "none": None, "s": "x", "t": (1, (2.5, "y")),
             "l": [1, [2, {"k": np.int64(7)}]], "keys": {1: "one", (2, 3): "pair"}, "a": np.eye(2, dtype=np.float16),
             "e": StopReason.MAX_VIEWS, "torch": torch.arange(3, dtype=torch.int32), "__nd__": "marker key",
             "obj": object()}
    arrays: list = []
    back = unpack_value(json.loads(json.dumps(pack_value(value, arrays))), arrays)
    assert back["f"] == 0.1 and np.isnan(back["nan"]) and back["t"] == (1, (2.5, "y"))
    assert type(back["l"][1][1]["k"]) is np.int64 and back["keys"] == {1: "one", (2, 3): "pair"}
    assert back["a"].dtype == np.float16 and np.array_equal(back["a"], np.eye(2))
    assert back["e"] == "max_views" and back["torch"].dtype == np.int32 and back["__nd__"] == "marker key"
    assert back["obj"].startswith("<object object")
