"""ROS 2 bags in MCAP: write_bag, BagSource as a Source, clear errors, 16UC1 vs 32FC1, the loop on a bag."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from acevis.bag.source import BagError, BagSource
from acevis.bag.tf_buffer import TFBuffer, TransformLookupError
from acevis.bag.writer import MSGDEFS, BagTopics, camera_info_msg, depth_image_msg, write_bag
from acevis.core.geometry import look_at, task_frame_for_bbox
from acevis.core.protocols import Source, UnreachableViewError
from acevis.core.records import GraspOutcome
from acevis.core.tsdf import TSDFVolume
from acevis.record.transforms import matrix_to_quaternion, quaternion_to_matrix


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    """Five views around the sphere scene (exact depth, quantised to whole millimetres)."""
    from record_fixtures import sphere_bag_views

    return sphere_bag_views()


def _tsdf(src: BagSource) -> np.ndarray:
    vol = TSDFVolume(task_frame_for_bbox(src.target_bbox))
    for T in src.recorded_views():
        o = src.observe(T)
        vol.integrate(o.depth, o.intrinsics, o.T_world_cam)
    return vol.tsdf.numpy()


def test_16uc1_mm_and_32fc1_m_give_the_same_tsdf(views, tmp_path):
    bbox, obs = views
    a = BagSource(write_bag(tmp_path / "mm.mcap", obs, encoding="16UC1", target_bbox=bbox))
    b = BagSource(write_bag(tmp_path / "m.mcap", obs, encoding="32FC1", target_bbox=bbox))
    assert (a.encoding, b.encoding) == ("16UC1", "32FC1")
    for i in range(len(obs)):
        assert np.array_equal(a.depth(i), obs[i].depth) and np.array_equal(b.depth(i), obs[i].depth)
    ta, tb = _tsdf(a), _tsdf(b)
    assert (ta < 0.99).sum() > 100  # something was observed
    assert np.array_equal(ta, tb)


def test_bag_source_is_a_source_of_recorded_views_only(views, tmp_path):
    bbox, obs = views
    path = write_bag(tmp_path / "s.mcap", obs, target_bbox=bbox)
    src = BagSource(path)
    assert isinstance(src, Source) and src.name == "bag:s.mcap"
    setup = src.reset(0)
    assert setup.target_bbox == bbox and setup.scene == [] and setup.intrinsics == obs[0].intrinsics
    rec = src.recorded_views()
    assert rec.shape == (5, 4, 4)
    assert np.allclose(rec, np.stack([o.T_world_cam for o in obs]), atol=1e-12)
    assert np.allclose(setup.T_world_cam0, obs[0].T_world_cam, atol=1e-12)
    # observe snaps to the recorded frame: a 2 mm offset and any roll about the optical axis
    T = obs[2].T_world_cam.copy()
    T[:3, 3] += [0.002, 0.0, 0.0]
    T[:3, :3] = T[:3, :3] @ quaternion_to_matrix([0.0, 0.0, np.sin(0.5), np.cos(0.5)])  # roll 1 rad
    o = src.observe(T)
    assert np.array_equal(o.depth, obs[2].depth) and np.allclose(o.T_world_cam, obs[2].T_world_cam, atol=1e-12)
    assert o.stamp == pytest.approx(0.8)
    far = look_at([0.8, 0.3, 0.5], bbox.center)
    with pytest.raises(UnreachableViewError, match="not one of the 5 recorded views"):
        src.observe(far)
    res = src.resolve_views(np.stack([T, far, rec[4]]))
    assert res.reachable.tolist() == [True, False, True]
    assert np.allclose(res.T_world_cam[0], rec[2]) and np.allclose(res.T_world_cam[1], far)
    ex = src.execute(setup and _grasp(bbox))
    assert ex.outcome is GraspOutcome.NOT_EXECUTABLE and "cannot be executed" in ex.info["reason"]


def _grasp(bbox):
    from acevis.core.geometry import translation_pose
    from acevis.core.grasp import Grasp

    return Grasp(translation_pose(bbox.center), 0.04, 0.95)


def test_recorded_outcome_folder_bag_and_world_to_base(views, tmp_path):
    bbox, obs = views
    T_world_base = look_at([0.0, 0.0, 0.0], [1.0, 0.5, 0.0], up=(0, 0, 1))  # any rigid transform
    T_world_base[:3, 3] = [-0.2, 0.1, 0.05]
    folder = tmp_path / "session"
    mcap = write_bag(folder, obs, encoding="32FC1", T_world_base=T_world_base, target_bbox=bbox,
                     outcome="success", outcome_info={"lift": 0.1})
    assert mcap.parent == folder and (folder / "metadata.yaml").exists()
    src = BagSource(folder)  # a rosbag2 folder as ros2 bag record writes it
    T_base_world = np.linalg.inv(T_world_base)
    assert np.allclose(src.recorded_views(), T_base_world @ np.stack([o.T_world_cam for o in obs]), atol=1e-9)
    ex = src.execute(_grasp(bbox))
    assert ex.outcome is GraspOutcome.NOT_EXECUTABLE  # a recording cannot execute a grasp
    assert ex.info["session_outcome"] == "success" and ex.info["session_lift"] == 0.1  # kept for reference
    lo, hi = src.target_bbox.lo, src.target_bbox.hi  # the bbox was converted to the base frame
    from acevis.core.geometry import transform_points

    assert np.all(transform_points(T_base_world, bbox.center) >= lo - 1e-9)
    assert np.all(transform_points(T_base_world, bbox.center) <= hi + 1e-9)


def test_rosbags_reads_what_we_write(views, tmp_path):
    """The bag decodes with an independent reader (rosbags), folder and single file."""
    from rosbags.highlevel import AnyReader

    bbox, obs = views
    folder = tmp_path / "rb"
    write_bag(folder, obs, encoding="16UC1")
    with AnyReader([folder]) as r:
        topics = {c.topic: c.msgtype for c in r.connections}
        assert topics["/camera/depth/image_rect_raw"] == "sensor_msgs/msg/Image"
        assert topics["/tf_static"] == "tf2_msgs/msg/TFMessage"
        imgs = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages()
                if c.topic == "/camera/depth/image_rect_raw"]
    assert len(imgs) == 5 and imgs[0].encoding == "16UC1" and imgs[0].header.frame_id == "camera_depth_optical_frame"
    mm = np.frombuffer(imgs[3].data.tobytes(), "<u2").reshape(120, 160)
    assert np.array_equal(mm.astype(np.float64) / 1000.0, obs[3].depth.astype(np.float64).round(3))


def _custom_bag(path: Path, obs, *, encoding="16UC1", tf=True, info=True, frame="camera_depth_optical_frame"):
    """A bag written with mcap_ros2's own Writer (another writer than ours)."""
    from mcap_ros2.writer import Writer

    from acevis.bag.writer import _tf

    with open(path, "wb") as f:
        w = Writer(f)
        s = {k: w.register_msgdef(k, v) for k, v in MSGDEFS.items()}
        for k, o in enumerate(obs):
            ns = 1_000_000_000 * (k + 1)
            if tf:
                w.write_message("/tf", s["tf2_msgs/msg/TFMessage"],
                                {"transforms": [_tf("panda_link0", frame, o.T_world_cam, ns)]}, ns)
            if info:
                w.write_message("/camera/depth/camera_info", s["sensor_msgs/msg/CameraInfo"],
                                camera_info_msg(o.intrinsics, frame, ns), ns)
            msg = depth_image_msg(o.depth, "16UC1", frame, ns)
            msg["encoding"] = encoding
            w.write_message("/camera/depth/image_rect_raw", s["sensor_msgs/msg/Image"], msg, ns)
        w.finish()
    return path


def test_bags_from_another_writer(views, tmp_path):
    bbox, obs = views
    src = BagSource(_custom_bag(tmp_path / "ok.mcap", obs), bbox)
    assert len(src.frames) == 5 and np.array_equal(src.depth(1), obs[1].depth)


def test_clear_errors(views, tmp_path):
    bbox, obs = views
    no_info = _custom_bag(tmp_path / "noinfo.mcap", obs, info=False)
    with pytest.raises(BagError, match=r"noinfo.mcap: no topic /camera/depth/camera_info.*topics present: "
                                       r"/camera/depth/image_rect_raw \(sensor_msgs/msg/Image\), /tf"):
        BagSource(no_info, bbox)
    with pytest.raises(BagError, match="no topic /cam/depth"):
        BagSource(no_info, bbox, BagTopics(depth_topic="/cam/depth"))
    wrong_frame = _custom_bag(tmp_path / "frame.mcap", obs, frame="camera_link")
    with pytest.raises(BagError, match=r"frame 'base_link' does not appear in TF; frames present: camera_link, panda_link0"):
        BagSource(wrong_frame, bbox, BagTopics(base_frame="base_link"))
    no_tf = _custom_bag(tmp_path / "notf.mcap", obs, tf=False)
    with pytest.raises(BagError, match="neither /tf nor /tf_static"):
        BagSource(no_tf, bbox)
    rgb = _custom_bag(tmp_path / "rgb.mcap", obs, encoding="rgb8")
    src = BagSource(rgb, bbox)
    with pytest.raises(BagError, match=r"rgb.mcap: /camera/depth/image_rect_raw frame 0: unsupported depth encoding "
                                       r"'rgb8'; supported: 16UC1, mono16, 32FC1"):
        src.observe(src.recorded_views()[0])
    with pytest.raises(BagError, match="no target bbox"):
        BagSource(_custom_bag(tmp_path / "nobbox.mcap", obs))


def test_truncated_and_corrupt_files(views, tmp_path):
    bbox, obs = views
    full = write_bag(tmp_path / "full.mcap", obs, target_bbox=bbox, compression="none", chunk_size=20_000)
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    with pytest.raises(BagError, match=r"cut.mcap: the file is truncated or corrupt .* depth frames"):
        BagSource(cut, bbox)
    part = BagSource(cut, bbox, allow_truncated=True)
    assert 1 <= len(part.frames) < 5
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x00" * 100)
    with pytest.raises(BagError, match="junk.mcap: not an MCAP file"):
        BagSource(junk, bbox)
    with pytest.raises(BagError, match="no such file"):
        BagSource(tmp_path / "missing.mcap", bbox)


def test_tf_buffer_chains_and_interpolates():
    tf = TFBuffer(tolerance_ns=10)
    T_hc = look_at([0.1, 0.0, 0.0], [0.1, 0.0, 1.0])
    tf.add("hand", "cam", T_hc[:3, 3], matrix_to_quaternion(T_hc[:3, :3]), 0, static=True)
    q0 = [0.0, 0.0, 0.0, 1.0]
    q1 = [0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]  # 90 deg about z
    tf.add("base", "hand", [0.0, 0.0, 0.0], q0, 100, static=False)
    tf.add("base", "hand", [1.0, 0.0, 0.0], q1, 200, static=False)
    T = tf.lookup("base", "hand", 150)
    assert np.allclose(T[:3, 3], [0.5, 0, 0]) and np.allclose(quaternion_to_matrix([0, 0, np.sin(np.pi / 8), np.cos(np.pi / 8)]), T[:3, :3])
    T_bc = tf.lookup("base", "cam", 200)
    assert np.allclose(T_bc, tf.lookup("base", "hand", 200) @ T_hc)
    assert np.allclose(tf.lookup("cam", "base", 200), np.linalg.inv(T_bc))
    assert np.allclose(tf.lookup("base", "hand", 205)[:3, 3], [1, 0, 0])  # within tolerance: nearest sample
    with pytest.raises(TransformLookupError, match="not available at"):
        tf.lookup("base", "hand", 500)
    tf.add("map", "odom", [0, 0, 0], q0, 0, static=True)
    with pytest.raises(TransformLookupError, match="separate TF trees"):
        tf.lookup("base", "odom", 150)


def test_quaternions_round_trip():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    R = quaternion_to_matrix(q)
    q2 = matrix_to_quaternion(R)
    assert np.allclose(np.abs(np.sum(q * q2, 1)), 1.0)
    assert np.allclose(quaternion_to_matrix(q2), R)


def test_the_loop_runs_on_a_recorded_session(views, tmp_path):
    """fixed-traj replays the recorded views in order; every observation is a recorded frame."""
    import torch

    from acevis.core.grasp import GraspSet
    from acevis.core.loop import LoopConfig, run_episode
    from acevis.core.policies import make_policy
    from acevis.core.protocols import ListSink

    class Centre:
        def detect(self, volume, bbox, view_dir, generator: torch.Generator) -> GraspSet:
            return GraspSet(bbox.center[None], np.eye(3)[None], np.array([0.04]), np.array([0.95]))

    bbox, obs = views
    src = BagSource(write_bag(tmp_path / "loop.mcap", obs, target_bbox=bbox))
    policy = make_policy("fixed-traj", n_views=5)
    policy.detector = Centre()
    sink = ListSink()
    res = run_episode(src, policy, 0, sink, LoopConfig(t_max=8))
    assert len(res.steps) == 5
    for k, s in enumerate(res.steps):
        assert np.array_equal(s.observation.depth, obs[k].depth)
    assert res.end.outcome is GraspOutcome.NOT_EXECUTABLE


def test_plausible_but_wrong_inputs_warn_or_fail(views, tmp_path, caplog):
    """A camera frame the user named but /tf lacks is an error (never silently replaced); the images'
    own frame stands in for the default name with a warning; a bbox no view sees warns; depth that
    is millimetres passed as metres warns when it is integrated."""
    import logging

    from acevis.core.geometry import Bbox

    bbox, obs = views
    bag = _custom_bag(tmp_path / "frame.mcap", obs, frame="camera_link")
    with pytest.raises(BagError, match=r"camera frame 'camera_depth_optical_frame' is not in /tf.*camera_link"):
        BagSource(bag, bbox, BagTopics(camera_frame_required=True))
    with caplog.at_level(logging.WARNING):
        src = BagSource(bag, bbox)
    assert src.camera_frame == "camera_link" and "using the images' frame_id 'camera_link'" in caplog.text
    assert src.frames_seeing_bbox == 5
    caplog.clear()
    far = Bbox.from_arrays(bbox.lo + [3.0, 3.0, 0.0], bbox.hi + [3.0, 3.0, 0.0])
    with caplog.at_level(logging.WARNING):
        src = BagSource(bag, far)
    assert src.frames_seeing_bbox == 0 and "outside every one of the 5 recorded views" in caplog.text
    caplog.clear()
    o = obs[0]
    vol = TSDFVolume(task_frame_for_bbox(bbox))
    with caplog.at_level(logging.WARNING):
        vol.integrate(o.depth * 1000.0, o.intrinsics, o.T_world_cam, name="bag frame 0 (test)")
    assert "millimetres?" in caplog.text and "bag frame 0 (test)" in caplog.text
