"""acevis inspect-bag: the report of what a session offers, read back from --json, and its text form."""

from __future__ import annotations

import json

import numpy as np
import pytest
from bag_fixtures import INTR, observations
from record_fixtures import BBOX

from acevis.bag.rosbags_writer import RosbagsWriter, write_rosbags_bag
from acevis.bag.writer import HAND_FRAME, T_HAND_CAMERA_DEFAULT, write_bag
from acevis.cli import main

RAW = "/camera/depth/image_rect_raw"
PNG = "16UC1; compressedDepth png"


@pytest.fixture(scope="module")
def obs():
    return observations()


def _report(capsys, *args: str) -> tuple[int, dict]:
    rc = main(["inspect-bag", *args, "--json"])
    return rc, json.loads(capsys.readouterr().out)


def test_json_report_of_a_compressed_sqlite3_session(obs, tmp_path, capsys):
    bag = write_rosbags_bag(tmp_path / "s", obs, depth_format=PNG, target_bbox=BBOX)
    rc, rep = _report(capsys, str(bag))
    assert rc == 0 and rep["can_serve"] and rep["missing"] == [] and rep["warnings"] == []
    assert rep["storage"] == "sqlite3" and rep["files"][0].endswith(".db3") and rep["size_bytes"] > 0
    assert {t["name"]: (t["type"], t["count"]) for t in rep["topics"]} == {
        RAW + "/compressedDepth": ("sensor_msgs/msg/CompressedImage", 6),
        "/camera/depth/camera_info": ("sensor_msgs/msg/CameraInfo", 6),
        "/tf": ("tf2_msgs/msg/TFMessage", 6),
        "/tf_static": ("tf2_msgs/msg/TFMessage", 1),
    }
    d = rep["depth"]
    assert d["topic"] == RAW + "/compressedDepth" and d["requested"] == RAW and d["found_compressed"]
    assert d["encodings"] == {PNG: 6} and (d["width"], d["height"]) == (160, 120)
    med = float(np.median([np.median(o.depth[o.depth > 0]) for o in obs]))
    assert rep["depth_sample"]["frames"] == 6 and rep["depth_sample"]["median_depth_m"] == pytest.approx(
        med, abs=1e-4
    )
    valid = float(np.mean([(o.depth > 0).mean() for o in obs]))
    assert rep["depth_sample"]["valid_fraction"] == pytest.approx(valid, abs=1e-3)
    assert rep["camera_info"]["fx"] == pytest.approx(INTR.fx)
    tf = rep["tf"]
    assert [(e["parent"], e["child"], e["static"], e["samples"]) for e in tf["edges"]] == [
        ("panda_link0", HAND_FRAME, False, 6),
        (HAND_FRAME, "camera_depth_optical_frame", True, 1),
    ]
    assert tf["edges"][0]["first_s"] == 0.0 and tf["edges"][0]["last_s"] == 2.5 and tf["tolerance_s"] == 0.05
    assert rep["frames"] == {
        "depth_messages": 6,
        "usable": 6,
        "skipped_no_tf": 0,
        "distinct_views": 6,
        "distinct_rule": "moved >= 1 cm or turned >= 5 deg",
    }
    assert rep["time_span"] == {"first_s": 0.0, "last_s": 2.5, "duration_s": 2.5}
    v = rep["views"]
    assert v["centre_from"] == "bag metadata" and np.allclose(v["centre"], BBOX.center, atol=1e-4)
    assert v["polar_deg"] == pytest.approx([0.0, 30.0], abs=0.05)  # the view from above, the 30 deg circle
    assert v["azimuth_span_deg"] == pytest.approx(288.0, abs=0.05)  # five views 72 deg apart
    assert v["distance_m"] == pytest.approx([0.34, 0.36], abs=1e-3) and v["seeing_centre"] == 6


def test_what_is_missing_is_listed_and_the_exit_status_says_so(obs, tmp_path, capsys):
    # /tf for frames 0, 1, 4 only (the others more than 0.05 s from a sample), no camera info, no bbox
    t0 = 1_700_000_000_000_000_000
    T_ch = np.linalg.inv(T_HAND_CAMERA_DEFAULT)
    with RosbagsWriter(tmp_path / "gappy", depth_format=PNG) as w:
        w.tf(HAND_FRAME, "camera_depth_optical_frame", T_HAND_CAMERA_DEFAULT, t0, static=True)
        for k, o in enumerate(obs):
            if k in (0, 1, 4):
                w.tf("panda_link0", HAND_FRAME, o.T_world_cam @ T_ch, t0 + int(0.5e9 * k))
            w.depth(o.depth, t0 + int(0.5e9 * k))
    rc, rep = _report(capsys, str(tmp_path / "gappy"))
    assert rc == 1 and not rep["can_serve"]
    assert any("no topic /camera/depth/camera_info" in m for m in rep["missing"])
    assert any("no target bbox" in m and "--bbox" in m for m in rep["missing"])
    assert rep["frames"]["usable"] == 3 and rep["frames"]["skipped_no_tf"] == 3
    assert any("3 of 6 depth frames skipped" in m for m in rep["warnings"])
    # with the camera info recorded and a bbox given, the same gaps only warn
    with RosbagsWriter(tmp_path / "ok", depth_format=PNG) as w:
        w.tf(HAND_FRAME, "camera_depth_optical_frame", T_HAND_CAMERA_DEFAULT, t0, static=True)
        for k, o in enumerate(obs):
            if k in (0, 1, 4):
                w.tf("panda_link0", HAND_FRAME, o.T_world_cam @ T_ch, t0 + int(0.5e9 * k))
            w.camera_info(INTR, t0 + int(0.5e9 * k))
            w.depth(o.depth, t0 + int(0.5e9 * k))
    box = ",".join(str(x) for x in BBOX.to_list())
    rc, rep = _report(capsys, str(tmp_path / "ok"), "--bbox", box)
    assert rc == 0 and rep["can_serve"] and rep["views"]["centre_from"] == "--bbox"
    assert rep["time_span"] == {"first_s": 0.0, "last_s": 2.0, "duration_s": 2.0}  # the usable frames 0, 1, 4
    rc, rep = _report(
        capsys, str(tmp_path / "ok"), "--tf-tolerance", "1.0"
    )  # everything within 1 s of a sample
    assert rep["frames"]["usable"] == 6 and rep["tf"]["tolerance_s"] == 1.0
    far = ",".join(str(x + 3.0) for x in BBOX.to_list())
    rc, rep = _report(capsys, str(tmp_path / "ok"), "--bbox", far)
    assert rc == 1 and any("outside every one of the 3 usable views" in m for m in rep["missing"])


def test_text_report_and_unreadable_input(obs, tmp_path, capsys):
    raw = write_bag(tmp_path / "raw.mcap", obs, target_bbox=BBOX)
    assert main(["inspect-bag", str(raw)]) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    assert lines[0].startswith(f"bag       {raw}: rosbag2 mcap, 1 file(s)")
    assert f"depth     {RAW}: 6 x 16UC1, 160x120; 6 decoded: median" in text
    assert "tf tree   panda_link0" in text and "-> panda_hand  (6 samples, 0.00..2.50 s)" in text
    assert "-> camera_depth_optical_frame  (static)" in text
    assert (
        "frames    6 of 6 depth frames have a camera pose (panda_link0 <- camera_depth_optical_frame within "
        "0.05 s of their stamps); 6 distinct views" in text
    )
    assert (
        "(bag metadata): polar 0..30 deg, azimuth " in text
        and "deg (span 288), distance 0.340..0.360 m; 6 of 6 see it" in text
    )
    assert lines[-1] == f"verdict   the session can serve: acevis run --source bag:{raw}"
    assert main(["inspect-bag", str(tmp_path / "nope.mcap")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"acevis inspect-bag: {tmp_path / 'nope.mcap'}: no such file or folder"
    with pytest.raises(SystemExit) as exit_:
        main(["inspect-bag", str(raw), "--tf-tolerance", "-1"])
    assert exit_.value.code == 2
    assert "--tf-tolerance: expected a number in [0, 10] s, got -1" in capsys.readouterr().err
    # depth that does not decode is found before a run, naming the topic, frame and field
    with RosbagsWriter(tmp_path / "bogus", depth_format=PNG) as w:
        w.tf("panda_link0", "camera_depth_optical_frame", obs[0].T_world_cam, 1)
        w.camera_info(INTR, 1)
        w.put(
            w.depth_topic,
            w.ts.types["sensor_msgs/msg/CompressedImage"](
                header=w.header("camera_depth_optical_frame", 1),
                format="16UC1; compressedDepth jpeg",
                data=np.zeros(40, np.uint8),
            ),
            1,
        )
    rc, rep = _report(capsys, str(tmp_path / "bogus"), "--bbox", ",".join(str(x) for x in BBOX.to_list()))
    assert rc == 1 and any(
        "frame 0: field format='16UC1; compressedDepth jpeg': unknown compressed depth format" in m
        for m in rep["missing"]
    )


def test_view_spread_covers_the_arc_across_180_deg():
    from acevis.bag.report import view_spread
    from acevis.core.geometry import look_at

    c = np.array([0.5, 0.0, 0.0])
    az = np.radians([170.0, -170.0, -150.0, 90.0])  # the widest gap (240 deg) lies between -150 and 90
    poses = np.stack(
        [
            look_at(c + 0.4 * np.array([np.cos(a) * np.sin(0.5), np.sin(a) * np.sin(0.5), np.cos(0.5)]), c)
            for a in az
        ]
        + [look_at(c + [0.0, 0.0, 0.3], c, up=(1, 0, 0))]
    )
    sp = view_spread(poses, c)
    assert sp["azimuth_deg"] == pytest.approx([90.0, -150.0], abs=0.05)  # from 90 through 180 = -180 to -150
    assert sp["azimuth_span_deg"] == pytest.approx(120.0, abs=0.05)
    assert sp["polar_deg"] == pytest.approx([0.0, np.degrees(0.5)], abs=0.05)  # reported to 0.1 deg
    assert sp["distance_m"] == pytest.approx([0.3, 0.4], abs=5e-4)
    assert view_spread(poses[4:], c)["azimuth_deg"] is None  # from straight above only


RS4 = "/camera/camera/depth/image_rect_raw"  # realsense-ros 4.x: camera_namespace/camera_name/depth/...
RS4_INFO = "/camera/camera/depth/camera_info"


def _rs4_bag(obs, path, **kw):
    from acevis.bag.writer import BagTopics

    return write_bag(path, obs, topics=BagTopics(depth_topic=RS4, info_topic=RS4_INFO), target_bbox=BBOX, **kw)


def test_the_only_depth_topic_and_its_camera_info_are_picked_and_the_verdict_command_works(
    obs, tmp_path, capsys, caplog
):
    """A realsense-ros 4.x bag (depth and colour CameraInfo beside the depth) needs no topic flags:
    inspect-bag and run say in one line what they read; the verdict's command replays it."""
    import logging
    import shlex

    from acevis.cli import _command_parser
    from acevis.commands.run import build_source

    def run_args(argv: list[str]):
        return _command_parser("run", argv[1:])[0].parse_args(argv[1:])

    bag = _rs4_bag(obs, tmp_path / "rs4.mcap", more_info_topics=["/camera/camera/color/camera_info"])
    rc, rep = _report(capsys, str(bag))
    assert rc == 0 and rep["can_serve"] and rep["missing"] == [] and rep["warnings"] == []
    assert rep["picked"] == {"--depth-topic": RS4, "--info-topic": RS4_INFO}
    assert rep["depth"]["topic"] == RS4 and rep["camera_info"]["topic"] == RS4_INFO
    assert rep["frames"]["usable"] == 6
    assert rep["picked_note"] == (
        f"picked depth {RS4} (the only depth topic) and camera info {RS4_INFO} (the CameraInfo beside "
        f"{RS4}); the default {RAW} and /camera/depth/camera_info are not recorded"
    )
    assert main(["inspect-bag", str(bag)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert sum(rep["picked_note"] in ln for ln in lines) == 1
    cmd = f"acevis run --source bag:{bag} --depth-topic {RS4} --info-topic {RS4_INFO}"
    assert rep["command"] == cmd and lines[-1] == f"verdict   the session can serve: {cmd}"
    src = build_source(run_args(shlex.split(cmd)[1:]))  # the command's bag options
    assert src.depth_topic == RS4 and len(src.frames) == 6
    with caplog.at_level(logging.WARNING):  # and `acevis run --source bag:PATH` alone reads the same
        bare = build_source(run_args(["run", "--source", f"bag:{bag}"]))
    assert [r.getMessage() for r in caplog.records] == [f"{bag}: {rep['picked_note']}"]
    assert bare.topics.info_topic == RS4_INFO and np.array_equal(bare.depth(3), src.depth(3))
    # sqlite3 with only the compressedDepth twin recorded: the raw name is picked, its twin read
    from acevis.bag.writer import BagTopics

    db3 = write_rosbags_bag(
        tmp_path / "rs4db", obs, depth_format=PNG, topics=BagTopics(depth_topic=RS4, info_topic=RS4_INFO),
        target_bbox=BBOX,
    )
    rc, rep = _report(capsys, str(db3))
    assert rc == 0 and rep["picked"] == {"--depth-topic": RS4, "--info-topic": RS4_INFO}
    assert rep["depth"]["topic"] == RS4 + "/compressedDepth" and rep["frames"]["usable"] == 6
    # the flags the user passed (and a --bbox) are part of the verdict's command
    box = ",".join(f"{x:g}" for x in BBOX.to_list())
    rc, rep = _report(capsys, str(bag), "--depth-topic", RS4, "--tf-tolerance", "0.1", "--bbox", box)
    assert rc == 0 and rep["picked"] == {"--info-topic": RS4_INFO}
    assert rep["command"] == (
        f"acevis run --source bag:{bag} --depth-topic {RS4} --info-topic {RS4_INFO} --tf-tolerance 0.1 --bbox {box}"
    )


def test_ambiguous_topics_give_one_line_listing_the_candidates(obs, tmp_path, capsys):
    from acevis.bag.source import BagError, BagSource

    aligned = "/camera/camera/aligned_depth_to_color/image_raw"
    two = _rs4_bag(obs[:2], tmp_path / "two.mcap", more_depth_topics=[aligned])
    rc, rep = _report(capsys, str(two))
    msg = (
        f"{two}: no topic {RAW}, and 2 depth topics to choose from: {aligned}, {RS4}; pass --depth-topic one of them"
    )
    assert rc == 1 and rep["missing"][0] == msg and rep["command"] is None and rep["picked"] == {}
    with pytest.raises(BagError) as e:
        BagSource(two)
    assert str(e.value) == msg
    rc, rep = _report(capsys, str(two), "--depth-topic", aligned)  # named: the only CameraInfo is read
    assert rc == 0 and rep["picked"] == {"--info-topic": RS4_INFO}
    # two CameraInfo topics, neither beside the depth topic: one line naming them
    from acevis.bag.writer import BagTopics

    color = "/camera/camera/color/camera_info"
    infos = write_bag(
        tmp_path / "infos.mcap",
        obs[:2],
        topics=BagTopics(depth_topic=aligned, info_topic=RS4_INFO),
        more_info_topics=[color],
        target_bbox=BBOX,
    )
    rc, rep = _report(capsys, str(infos))
    msg = (
        f"{infos}: no topic /camera/depth/camera_info, and 2 CameraInfo topics, none in "
        f"/camera/camera/aligned_depth_to_color/: {color}, {RS4_INFO}; pass --info-topic one of them"
    )
    assert rc == 1 and rep["missing"] == [msg]
    rc, rep = _report(capsys, str(infos), "--info-topic", RS4_INFO)
    assert rc == 0 and rep["picked"] == {"--depth-topic": aligned}
    # a named topic that was not recorded is never replaced
    with pytest.raises(BagError, match=f"no topic /cam/depth with depth images .*depth-like: {aligned}: pass"):
        BagSource(infos, topics=BagTopics(depth_topic="/cam/depth", info_topic=RS4_INFO))
