"""ROS 2 bags in MCAP: the topic/frame configuration and a writer (no ROS install needed).

A bag as ``ros2 bag record -s mcap`` writes it: profile ``ros2``, ``ros2msg`` schemas, CDR
messages, ``offered_qos_profiles`` channel metadata (``/tf_static`` transient-local). Written:

* ``sensor_msgs/msg/Image`` depth on ``depth_topic``: ``16UC1`` millimetres (RealSense) or
  ``32FC1`` metres, header frame = the camera's optical frame;
* ``sensor_msgs/msg/CameraInfo`` on ``info_topic`` with every image;
* ``tf2_msgs/msg/TFMessage``: ``/tf`` base -> hand at every image stamp, ``/tf_static``
  hand -> camera optical frame (a fixed hand-eye mount);
* optionally ``std_msgs/msg/String`` on ``outcome_topic`` (JSON ``{"outcome": ...}``) and an MCAP
  metadata record ``acevis`` with the target bbox, so a replay needs no ``--bbox``.

:func:`write_bag` writes a single ``.mcap`` file, or a rosbag2 folder (``metadata.yaml`` plus
``<name>_0.mcap``) when the path has no ``.mcap`` suffix.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import Bbox, CameraIntrinsics, invert
from acevis.core.records import GraspOutcome, Observation
from acevis.record.transforms import matrix_to_quaternion


@dataclass
class BagTopics:
    """Topic and frame names of a recorded session (defaults: RealSense on a Franka Panda)."""

    depth_topic: str = "/camera/depth/image_rect_raw"
    """Depth topic: sensor_msgs/Image (16UC1 millimetres or 32FC1 metres) or CompressedImage
    (image_transport compressedDepth); when it was not recorded, ``<depth_topic>/compressedDepth`` is read."""
    info_topic: str = "/camera/depth/camera_info"
    """sensor_msgs/CameraInfo of the depth camera."""
    tf_topic: str = "/tf"
    """tf2_msgs/TFMessage with the moving transforms."""
    tf_static_topic: str = "/tf_static"
    """tf2_msgs/TFMessage with the fixed transforms."""
    base_frame: str = "panda_link0"
    """The robot base: the world frame of the replay; the target bbox is given in it."""
    camera_frame: str = "camera_depth_optical_frame"
    """Optical frame of the depth camera (OpenCV axes); when absent from /tf the images' frame_id is
    used, with a warning (unless camera_frame_required)."""
    camera_frame_required: bool = False
    """camera_frame was named by the user: absent from /tf is an error, never replaced."""
    pick_topics: bool = True
    """When ``depth_topic`` / ``info_topic`` keep their defaults and were not recorded, read the
    bag's only depth topic / CameraInfo instead (realsense-ros 4.x records
    ``/camera/camera/depth/image_rect_raw``); see :func:`acevis.bag.session.pick_topics`.
    A topic that differs from its default was named by the user and is never replaced."""
    outcome_topic: str = "/acevis/outcome"
    """Optional std_msgs/String (JSON {"outcome": ...}) with the recorded grasp outcome."""
    depth_scale: float = 0.001
    """Metres per unit of 16UC1 depth (RealSense D4xx: 0.001)."""


HAND_FRAME = "panda_hand"

T_HAND_CAMERA_DEFAULT = np.array([
    [0.0, -1.0, 0.0, 0.05],
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.04],
    [0.0, 0.0, 0.0, 1.0],
])
"""Default hand-eye mount written to /tf_static: the optical frame 5 cm off the hand's x axis and
4 cm forward, looking along the hand's approach axis (+z), turned 90 deg about it."""

# Message definitions as ROS 2 (Humble..Jazzy) ships them, with their dependencies.
_SEP = "=" * 80
_HEADER = f"""{_SEP}
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
{_SEP}
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
MSGDEFS: dict[str, str] = {
    "sensor_msgs/msg/Image": "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
                             "uint8 is_bigendian\nuint32 step\nuint8[] data\n" + _HEADER,
    "sensor_msgs/msg/CameraInfo": "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
                                  "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
                                  "uint32 binning_y\nsensor_msgs/RegionOfInterest roi\n" + _HEADER
                                  + f"{_SEP}\nMSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\n"
                                  "uint32 height\nuint32 width\nbool do_rectify\n",
    "tf2_msgs/msg/TFMessage": f"geometry_msgs/TransformStamped[] transforms\n{_SEP}\nMSG: geometry_msgs/TransformStamped\n"
                              "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n"
                              + _HEADER + f"{_SEP}\nMSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\n"
                              f"geometry_msgs/Quaternion rotation\n{_SEP}\nMSG: geometry_msgs/Vector3\nfloat64 x\n"
                              f"float64 y\nfloat64 z\n{_SEP}\nMSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\n"
                              "float64 z\nfloat64 w\n",
    "std_msgs/msg/String": "string data\n",
}


def _qos_yaml(transient_local: bool) -> str:
    """``offered_qos_profiles`` as rosbag2 (Humble) writes it: reliable, keep-all, durability
    transient-local (1) for /tf_static, volatile (2) otherwise."""
    inf = "    sec: 2147483647\n    nsec: 4294967295\n"
    return ("- history: 3\n  depth: 0\n  reliability: 1\n"
            f"  durability: {1 if transient_local else 2}\n"
            f"  deadline:\n{inf}  lifespan:\n{inf}  liveliness: 1\n  liveliness_lease_duration:\n{inf}"
            "  avoid_ros_namespace_conventions: false")


def _time(ns: int) -> dict[str, int]:
    return {"sec": int(ns // 1_000_000_000), "nanosec": int(ns % 1_000_000_000)}


def _tf(parent: str, child: str, T: NDArray[np.floating], ns: int) -> dict[str, Any]:
    T = np.asarray(T, np.float64)
    q = matrix_to_quaternion(T[:3, :3])
    return {
        "header": {"stamp": _time(ns), "frame_id": parent},
        "child_frame_id": child,
        "transform": {"translation": {"x": float(T[0, 3]), "y": float(T[1, 3]), "z": float(T[2, 3])},
                      "rotation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}},
    }


def depth_image_msg(depth: NDArray[np.floating], encoding: str, frame: str, ns: int, depth_scale: float = 0.001
                    ) -> dict[str, Any]:
    """A sensor_msgs/Image dict of ``depth`` (H, W) metres as 16UC1 (units of ``depth_scale`` m) or 32FC1."""
    d = np.nan_to_num(np.asarray(depth, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    h, w = d.shape
    if encoding == "16UC1":
        data = np.clip(np.round(d / depth_scale), 0, 65535).astype("<u2")
        step = 2 * w
    elif encoding == "32FC1":
        data = np.asarray(depth, "<f4")
        step = 4 * w
    else:
        raise ValueError(f"depth encoding must be 16UC1 or 32FC1, got {encoding!r}")
    return {"header": {"stamp": _time(ns), "frame_id": frame}, "height": h, "width": w, "encoding": encoding,
            "is_bigendian": 0, "step": step, "data": data.tobytes()}


def camera_info_msg(intr: CameraIntrinsics, frame: str, ns: int) -> dict[str, Any]:
    fx, fy, cx, cy = intr.fx, intr.fy, intr.cx, intr.cy
    return {"header": {"stamp": _time(ns), "frame_id": frame}, "height": intr.height, "width": intr.width,
            "distortion_model": "plumb_bob", "d": [0.0] * 5, "k": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            "p": [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0], "binning_x": 0, "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}


def write_bag(
    path: str | Path,
    observations: Sequence[Observation],
    *,
    encoding: str = "16UC1",
    topics: BagTopics | None = None,
    T_world_base: NDArray[np.floating] | None = None,
    T_hand_camera: NDArray[np.floating] | None = None,
    hand_frame: str = HAND_FRAME,
    start_time_ns: int = 1_700_000_000_000_000_000,
    period_s: float = 0.5,
    target_bbox: Bbox | None = None,
    outcome: GraspOutcome | str | None = None,
    outcome_info: dict[str, Any] | None = None,
    metadata: dict[str, str] | None = None,
    compression: str = "zstd",
    chunk_size: int = 1 << 20,
    more_depth_topics: Sequence[str] = (),
    more_info_topics: Sequence[str] = (),
) -> Path:
    """Write ``observations`` (world-frame camera poses) as a ROS 2 bag in MCAP; returns the .mcap path.

    Camera poses go to TF as ``base -> hand`` (``/tf``) and ``hand -> camera`` (``/tf_static``,
    ``T_hand_camera``, default :data:`T_HAND_CAMERA_DEFAULT`), with ``T_base_cam =
    inv(T_world_base) @ T_world_cam``. Stamps: ``start_time_ns`` plus each observation's ``stamp``
    when the stamps increase strictly, else one frame every ``period_s``. ``target_bbox`` (world
    frame, converted to the base frame) is stored in the ``acevis`` metadata record.
    ``compression``: zstd, lz4 or none; ``chunk_size``: target uncompressed chunk bytes.
    ``more_depth_topics`` / ``more_info_topics``: further topics carrying the same depth images /
    camera info (a camera driver's aligned depth, a colour camera's info: bags with a choice).
    """
    from mcap.writer import CompressionType, Writer
    from mcap_ros2.writer import serialize_dynamic  # the CDR encoder mcap_ros2's own Writer uses

    if not observations:
        raise ValueError("write_bag: no observations to write")
    tp = topics or BagTopics()
    T_wb = np.eye(4) if T_world_base is None else np.asarray(T_world_base, np.float64)
    T_hc = T_HAND_CAMERA_DEFAULT if T_hand_camera is None else np.asarray(T_hand_camera, np.float64)
    T_bw = invert(T_wb)
    stamps = np.array([float(o.stamp) for o in observations])
    if len(stamps) > 1 and not np.all(np.diff(stamps) > 0):
        stamps = np.arange(len(observations)) * period_s
    stamps = stamps - stamps[0]
    times = [int(start_time_ns + round(s * 1e9)) for s in stamps]

    path = Path(path)
    folder: Path | None = None
    if path.suffix != ".mcap":
        folder = path
        folder.mkdir(parents=True, exist_ok=True)
        mcap_path = folder / f"{folder.name}_0.mcap"
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        mcap_path = path
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    with open(mcap_path, "wb") as f:
        w = Writer(f, compression=comp, chunk_size=chunk_size)
        w.start(profile="ros2", library="acevis write_bag")
        schema_ids: dict[str, int] = {}
        encoders: dict[str, Any] = {}
        channel_ids: dict[str, int] = {}

        def channel(topic: str, datatype: str) -> int:
            if topic not in channel_ids:
                if datatype not in schema_ids:
                    schema_ids[datatype] = w.register_schema(datatype, "ros2msg", MSGDEFS[datatype].encode())
                    encoders[datatype] = serialize_dynamic(datatype, MSGDEFS[datatype])[datatype]
                channel_ids[topic] = w.register_channel(
                    topic, "cdr", schema_ids[datatype],
                    {"offered_qos_profiles": _qos_yaml(topic == tp.tf_static_topic)})
                types[topic] = datatype
            return channel_ids[topic]

        def put(topic: str, datatype: str, msg: dict[str, Any], ns: int) -> None:
            cid = channel(topic, datatype)
            w.add_message(cid, log_time=ns, data=encoders[datatype](msg), publish_time=ns,
                          sequence=counts.get(topic, 0))
            counts[topic] = counts.get(topic, 0) + 1

        t0 = times[0]
        put(tp.tf_static_topic, "tf2_msgs/msg/TFMessage",
            {"transforms": [_tf(hand_frame, tp.camera_frame, T_hc, t0)]}, t0)
        T_ch = invert(T_hc)
        for obs, ns in zip(observations, times, strict=True):
            T_base_cam = T_bw @ np.asarray(obs.T_world_cam, np.float64)
            put(tp.tf_topic, "tf2_msgs/msg/TFMessage",
                {"transforms": [_tf(tp.base_frame, hand_frame, T_base_cam @ T_ch, ns)]}, ns)
            for topic in (tp.info_topic, *more_info_topics):
                put(topic, "sensor_msgs/msg/CameraInfo", camera_info_msg(obs.intrinsics, tp.camera_frame, ns), ns)
            for topic in (tp.depth_topic, *more_depth_topics):
                put(topic, "sensor_msgs/msg/Image",
                    depth_image_msg(obs.depth, encoding, tp.camera_frame, ns, tp.depth_scale), ns)
        if outcome is not None:
            payload = {"outcome": GraspOutcome(outcome).value, "info": outcome_info or {}}
            put(tp.outcome_topic, "std_msgs/msg/String", {"data": json.dumps(payload, default=repr)}, times[-1])
        md = {"base_frame": tp.base_frame, "camera_frame": tp.camera_frame, "writer": "acevis write_bag"}
        if target_bbox is not None:
            lo, hi = _bbox_in_base(target_bbox, T_bw)
            md["target_bbox"] = ",".join(repr(float(v)) for v in [*lo, *hi])
        md.update(metadata or {})
        w.add_metadata("acevis", md)
        w.finish()
    if folder is not None:
        _write_metadata_yaml(folder, mcap_path.name, times, counts, types, tp)
    return mcap_path


def _bbox_in_base(b: Bbox, T_base_world: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The axis-aligned box (in the base frame) around the world box's corners."""
    from acevis.core.geometry import transform_points

    c = transform_points(T_base_world, b.corners())
    return c.min(0), c.max(0)


def _write_metadata_yaml(folder: Path, file_name: str, times: list[int], counts: dict[str, int],
                         types: dict[str, str], tp: BagTopics) -> None:
    """rosbag2 ``metadata.yaml`` (version 5, storage mcap) next to the .mcap file."""
    start, dur = min(times), max(times) - min(times)
    total = sum(counts.values())
    lines = ["rosbag2_bagfile_information:", "  version: 5", "  storage_identifier: mcap",
             "  duration:", f"    nanoseconds: {dur}", "  starting_time:", f"    nanoseconds_since_epoch: {start}",
             f"  message_count: {total}", "  topics_with_message_count:"]
    for topic, n in counts.items():
        qos = json.dumps(_qos_yaml(topic == tp.tf_static_topic))
        lines += ["    - topic_metadata:", f"        name: {topic}", f"        type: {types[topic]}",
                  "        serialization_format: cdr", f"        offered_qos_profiles: {qos}",
                  f"      message_count: {n}"]
    lines += ['  compression_format: ""', '  compression_mode: ""', "  relative_file_paths:", f"    - {file_name}",
              "  files:", f"    - path: {file_name}", "      starting_time:", f"        nanoseconds_since_epoch: {start}",
              "      duration:", f"        nanoseconds: {dur}", f"      message_count: {total}"]
    (folder / "metadata.yaml").write_text("\n".join(lines) + "\n")
