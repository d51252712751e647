"""Say what a recorded session (ROS 2 bag) offers before you run the engine on it.

Reads the bag exactly as `acevis run --source bag:PATH` would (MCAP file or rosbag2 folder in
MCAP or sqlite3 storage; depth as sensor_msgs/Image 16UC1/32FC1 or image_transport
compressedDepth PNG/RVL, with `<depth-topic>/compressedDepth` found by itself) and prints:
storage, topics with types and message counts (and, when the default depth / camera-info topics
were not recorded, the bag's only depth topic and its CameraInfo that are read instead), the depth encodings, the frame tree of /tf and
/tf_static, how many depth frames have a camera pose at their stamp (within --tf-tolerance
seconds: each moving transform is interpolated between /tf samples at most twice that apart, or
held from a sample that close; other frames are skipped), their time span, where the cameras
stand around the target (polar angle from the base frame's +z, the azimuth arc they cover,
distance; around the --bbox centre, else the bbox stored in the bag, else a centre estimated
from the depth), and what is missing for a run, or the `acevis run` command that replays it
(with the flags it needs).

Exit status: 0 when the session can serve a run, 1 when something is missing, 2 when the bag
cannot be read at all.

examples:
  acevis inspect-bag recordings/session.mcap
  acevis inspect-bag my_session/ --bbox 0.36,-0.11,0.0,0.43,-0.04,0.05 --depth-topic /camera/depth/image_rect_raw
  acevis inspect-bag my_session/ --json | jq .frames.usable
"""

from __future__ import annotations

import argparse
import json
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    from acevis.config import float_in

    p.add_argument("path", help="the bag: a .mcap file, or a rosbag2 folder (MCAP or sqlite3 storage)")
    p.add_argument("--bbox", default=None, help="target bbox x0,y0,z0,x1,y1,z1 in the base frame (metres)")
    p.add_argument(
        "--depth-topic",
        default=None,
        help="depth topic (default /camera/depth/image_rect_raw, else the bag's only depth topic, e.g. "
        "realsense-ros 4.x's /camera/camera/depth/image_rect_raw; <topic>/compressedDepth is used when only "
        "that was recorded)",
    )
    p.add_argument(
        "--info-topic",
        default=None,
        help="sensor_msgs/CameraInfo topic (default /camera/depth/camera_info, else the bag's only CameraInfo, "
        "or the one in the depth topic's namespace)",
    )
    p.add_argument(
        "--camera-frame",
        default=None,
        help="optical frame of the depth camera "
        "(default camera_depth_optical_frame, else the images' frame_id)",
    )
    p.add_argument("--base-frame", default=None, help="robot base / world frame (default panda_link0)")
    p.add_argument(
        "--tf-tolerance",
        type=float_in(0.0, 10.0, unit="s"),
        default=None,
        metavar="SECONDS",
        help="how far from a /tf sample a frame's pose may be taken (default 0.05 s)",
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON (for scripts)")


def main(args: argparse.Namespace) -> int:
    import dataclasses

    from acevis.bag.reader import BagError
    from acevis.bag.report import format_report, inspect_bag
    from acevis.bag.session import TF_TOLERANCE_S
    from acevis.bag.writer import BagTopics
    from acevis.commands.options import parse_bbox
    from acevis.config import ConfigError

    tol = TF_TOLERANCE_S if args.tf_tolerance is None else args.tf_tolerance  # its range: float_in
    over = {
        k: getattr(args, k)
        for k in ("depth_topic", "info_topic", "camera_frame", "base_frame")
        if getattr(args, k)
    }
    topics = dataclasses.replace(BagTopics(), **over, camera_frame_required=bool(args.camera_frame))
    try:
        bbox = parse_bbox(args.bbox) if args.bbox else None
    except ConfigError as e:
        print(f"acevis inspect-bag: {e}", file=sys.stderr)
        return 2
    try:
        rep = inspect_bag(args.path, topics, bbox=bbox, tf_tolerance_s=tol)
    except (BagError, ValueError) as e:
        print(f"acevis inspect-bag: {e}", file=sys.stderr)
        return 2
    print(json.dumps(rep, indent=1) if args.json else format_report(rep))
    return 0 if rep["can_serve"] else 1
