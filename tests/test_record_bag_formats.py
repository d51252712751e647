"""Bags as people record them, written by another library (rosbags): sqlite3 and MCAP storage,
compressedDepth PNG/RVL (16UC1 and 32FC1), found from the raw topic's name; each fuses the same
TSDF as the raw-depth bag of the same frames. Depth/TF stamps matched within a stated tolerance."""

from __future__ import annotations

import logging
import shutil

import numpy as np
import pytest
from bag_fixtures import INTR, POSES, fuse, observations
from record_fixtures import BBOX

from acevis.bag.depth_codecs import quantisation_params
from acevis.bag.rosbags_writer import RosbagsWriter, write_rosbags_bag
from acevis.bag.source import BagError, BagSource
from acevis.bag.tf_buffer import TFBuffer, TransformLookupError
from acevis.bag.writer import HAND_FRAME, T_HAND_CAMERA_DEFAULT, BagTopics, write_bag

RAW = "/camera/depth/image_rect_raw"


@pytest.fixture(scope="module")
def obs():
    return observations()


@pytest.fixture(scope="module")
def reference(obs, tmp_path_factory):
    """The raw 16UC1 bag (acevis' own MCAP writer) and its fused TSDF."""
    src = BagSource(
        write_bag(tmp_path_factory.mktemp("raw") / "raw.mcap", obs, target_bbox=BBOX),
        min_translation=0.0,
        min_rotation_deg=0.0,
    )
    return src, fuse(src)


FORMATS = [
    ("sqlite3", "16UC1"),
    ("sqlite3", "16UC1; compressedDepth png"),
    ("sqlite3", "16UC1; compressedDepth rvl"),
    ("mcap", "16UC1; compressedDepth png"),
    ("mcap", "16UC1; compressedDepth rvl"),
    ("sqlite3", "32FC1; compressedDepth png"),
    ("mcap", "32FC1; compressedDepth rvl"),
]


@pytest.mark.parametrize(("storage", "fmt"), FORMATS)
def test_each_format_fuses_the_same_tsdf_as_raw_depth(storage, fmt, obs, reference, tmp_path, caplog):
    ref, (t_ref, w_ref) = reference
    bag = write_rosbags_bag(tmp_path / "bag", obs, storage=storage, depth_format=fmt, target_bbox=BBOX)
    with caplog.at_level(logging.INFO, logger="acevis.bag.source"):
        src = BagSource(bag, min_translation=0.0, min_rotation_deg=0.0)  # bbox from metadata.yaml custom_data
    compressed = "compressedDepth" in fmt
    assert src.storage == storage and src.encoding == fmt and len(src.frames) == len(obs)
    assert src.depth_topic == (RAW + "/compressedDepth" if compressed else RAW)
    notes = [r for r in caplog.records if "was not recorded; reading" in r.getMessage()]
    assert len(notes) == (1 if compressed else 0)  # the compressed twin was found, and said so once
    assert np.allclose(src.target_bbox.lo, ref.target_bbox.lo) and np.allclose(
        src.recorded_views(), ref.recorded_views(), atol=1e-12
    )
    t, w = fuse(src)
    if fmt.startswith("16UC1"):  # lossless: the very same depth, the very same voxels
        for i in range(len(obs)):
            assert np.array_equal(src.depth(i), ref.depth(i))
        assert np.array_equal(t, t_ref) and np.array_equal(w, w_ref)
        return
    a, _ = quantisation_params()
    dmax = max(float(o.depth.max()) for o in obs)
    d_bound = dmax**2 / (a - dmax) + 1e-6  # inverse-depth quantisation, metres
    for i in range(len(obs)):
        d, r = src.depth(i).astype(np.float64), ref.depth(i).astype(np.float64)
        assert np.array_equal(d > 0, r > 0) and np.all(np.abs(d - r) <= d_bound)
        assert np.abs(d - r).max() > 0  # really quantised
    seen = (w > 0) | (w_ref > 0)
    same = (w == w_ref) & (w > 0)  # observed by the same frames
    assert same.sum() > 1000
    # a voxel right at the truncation distance may be in front of it in one depth and behind in the other
    assert (seen & ~same).sum() <= 1e-3 * seen.sum()
    ray = np.sqrt(1 + (INTR.width / 2 / INTR.fx) ** 2 + (INTR.height / 2 / INTR.fy) ** 2)
    trunc = 4 * 0.30 / 40
    assert np.abs(t[same] - t_ref[same]).max() <= d_bound * ray / trunc + 1e-6


def _staged_bag(path, obs, tf_at: dict[int, float], storage="sqlite3"):
    """A bag whose /tf for frame k (its true pose) is stamped at ``tf_at[k]`` s (left out when absent)."""
    t0 = 1_700_000_000_000_000_000
    ns = [t0 + int(0.5e9 * k) for k in range(len(obs))]
    T_ch = np.linalg.inv(T_HAND_CAMERA_DEFAULT)
    with RosbagsWriter(path, storage=storage, depth_format="16UC1; compressedDepth png") as w:
        w.tf(HAND_FRAME, "camera_depth_optical_frame", T_HAND_CAMERA_DEFAULT, ns[0], static=True)
        for k, o in enumerate(obs):
            if k in tf_at:
                w.tf("panda_link0", HAND_FRAME, o.T_world_cam @ T_ch, t0 + int(tf_at[k] * 1e9))
            w.camera_info(o.intrinsics, ns[k])
            w.depth(o.depth, ns[k])
    return path


def test_frames_without_tf_at_their_stamp_are_skipped_and_counted(obs, tmp_path, caplog):
    # frame 2: no /tf sample (a 1 s gap); frame 5: its sample 0.2 s early; frame 3: 20 ms late (within 50 ms)
    bag = _staged_bag(tmp_path / "stale", obs, {0: 0.0, 1: 0.5, 3: 1.52, 4: 2.0, 5: 2.3})
    with caplog.at_level(logging.WARNING):
        src = BagSource(bag, BBOX, min_translation=0.0, min_rotation_deg=0.0)
    assert src.skipped_frames == 2 and len(src.frames) == 4
    assert np.allclose(src.recorded_views(), POSES[[0, 1, 3, 4]], atol=1e-9)  # never a guessed pose
    warned = [r.getMessage() for r in caplog.records if "skipped" in r.getMessage()]
    assert len(warned) == 1 and "2 of 6 depth frames skipped" in warned[0] and "within 0.050 s" in warned[0]
    loose = BagSource(bag, BBOX, min_translation=0.0, min_rotation_deg=0.0, tf_tolerance_s=0.6)
    assert loose.skipped_frames == 0 and len(loose.frames) == 6  # a stated tolerance, not a hidden one
    assert np.allclose(loose.recorded_views()[5], POSES[5], atol=1e-9)  # held from its one sample
    with pytest.raises(BagError, match=r"no depth frame has a camera pose: .*within 0.050 s"):
        BagSource(_staged_bag(tmp_path / "none", obs, {0: 5.0}), BBOX)
    with pytest.raises(
        BagError,
        match=r"the tf tolerance \(tf_tolerance_s, --tf-tolerance\) must be a finite number of seconds >= 0",
    ):
        BagSource(bag, BBOX, tf_tolerance_s=-1.0)


def test_tf_buffer_interpolates_only_short_gaps():
    tf = TFBuffer(tolerance_ns=100, max_gap_ns=200)
    q = [0.0, 0.0, 0.0, 1.0]
    for ns, x in [(0, 0.0), (150, 1.5), (1000, 10.0)]:
        tf.add("base", "hand", [x, 0.0, 0.0], q, ns, static=False)
    assert tf.lookup("base", "hand", 75)[0, 3] == pytest.approx(0.75)  # 150 ns gap: interpolated
    assert tf.lookup("base", "hand", 240)[0, 3] == pytest.approx(1.5)  # long gap, 90 ns after a sample: held
    assert tf.lookup("base", "hand", 950)[0, 3] == pytest.approx(10.0)
    with pytest.raises(TransformLookupError, match="nearest samples are .* before and .* after"):
        tf.lookup("base", "hand", 500)
    free = TFBuffer(tolerance_ns=100)  # no max_gap: any gap interpolates, as tf2 does
    free.add("base", "hand", [0.0, 0, 0], q, 0, static=False)
    free.add("base", "hand", [10.0, 0, 0], q, 1000, static=False)
    assert free.lookup("base", "hand", 500)[0, 3] == pytest.approx(5.0)


def test_named_topics_db3_files_and_clear_errors(obs, tmp_path):
    bag = write_rosbags_bag(
        tmp_path / "s", obs[:3], depth_format="16UC1; compressedDepth rvl", target_bbox=BBOX
    )
    named = BagSource(bag, topics=BagTopics(depth_topic=RAW + "/compressedDepth"), min_translation=0.0)
    assert named.depth_topic == RAW + "/compressedDepth" and len(named.frames) == 3
    lone = tmp_path / "lone"
    lone.mkdir()
    shutil.copy(next(bag.glob("*.db3")), lone / "x.db3")  # the .db3 file alone, without metadata.yaml
    assert np.array_equal(BagSource(lone / "x.db3", BBOX, min_translation=0.0).depth(2), named.depth(2))
    with pytest.raises(
        BagError,
        match=r"no topic /cam/depth with depth images .*depth-like: "
        r"/camera/depth/image_rect_raw/compressedDepth: pass --depth-topic",
    ):
        BagSource(bag, topics=BagTopics(depth_topic="/cam/depth"))
    # a CompressedImage whose format no decoder knows: one line naming file, topic, frame and field
    with RosbagsWriter(tmp_path / "bogus", depth_format="16UC1; compressedDepth png") as w:
        w.tf("panda_link0", "camera_depth_optical_frame", obs[0].T_world_cam, 1)
        w.camera_info(INTR, 1)
        msg = w.ts.types["sensor_msgs/msg/CompressedImage"](
            header=w.header("camera_depth_optical_frame", 1),
            format="16UC1; compressedDepth jpeg",
            data=np.zeros(40, np.uint8),
        )
        w.put(w.depth_topic, msg, 1)
    src = BagSource(tmp_path / "bogus", BBOX)
    with pytest.raises(BagError) as e:
        src.depth(0)
    assert "\n" not in str(e.value) and str(e.value).startswith(
        f"{tmp_path / 'bogus'}: {RAW}/compressedDepth frame 0: field format='16UC1; compressedDepth jpeg': unknown "
        "compressed depth format"
    )
    for mode in ("file", "message"):  # rosbag2's zstd compression of the .db3, or of each message
        with RosbagsWriter(tmp_path / mode, depth_format="16UC1", compression=mode) as w:
            w.tf("panda_link0", "camera_depth_optical_frame", obs[1].T_world_cam, 1)
            w.camera_info(INTR, 1)
            w.depth(obs[1].depth, 1)
        assert any(p.name.endswith(".db3.zstd") for p in (tmp_path / mode).iterdir()) == (mode == "file")
        assert np.array_equal(BagSource(tmp_path / mode, BBOX).depth(0), obs[1].depth)
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="a folder without .mcap or .db3 files"):
        BagSource(tmp_path / "empty", BBOX)


@pytest.mark.sim
@pytest.mark.slow  # the first SAPIEN render of a process (shader compile) dominates
def test_a_simulated_episode_through_every_compressed_format(tmp_path):
    """SAPIEN views (the initial view and reachable candidates) in a raw bag, converted to sqlite3 +
    compressedDepth PNG and RVL by rosbags: the same poses, the same TSDF."""
    from acevis.bag.rosbags_writer import convert_bag
    from acevis.core.views import breyer_candidate_views
    from acevis.sim import SimSource
    from acevis.sim.config import SimConfig

    with SimSource(SimConfig(width=160, height=120)) as sim:
        setup = sim.reset(0)
        res = sim.resolve_views(
            np.concatenate([setup.T_world_cam0[None], breyer_candidate_views(setup.target_bbox)])
        )
        views = [sim.observe(T) for T in res.T_world_cam[np.asarray(res.reachable, bool)][:4]]
    path = write_bag(
        tmp_path / "raw.mcap", views, T_world_base=setup.T_world_base, target_bbox=setup.target_bbox
    )
    raw = BagSource(path, min_translation=0.0, min_rotation_deg=0.0)
    t_raw, w_raw = fuse(raw)
    assert len(raw.frames) == 4 and (w_raw > 0).sum() > 1000
    for fmt in ("16UC1; compressedDepth png", "16UC1; compressedDepth rvl"):
        out = convert_bag(path, tmp_path / fmt.split()[-1], storage="sqlite3", depth_format=fmt)
        src = BagSource(out, min_translation=0.0, min_rotation_deg=0.0)
        assert src.encoding == fmt and np.allclose(src.recorded_views(), raw.recorded_views(), atol=1e-12)
        t, w = fuse(src)
        assert np.array_equal(t, t_raw) and np.array_equal(w, w_raw)
