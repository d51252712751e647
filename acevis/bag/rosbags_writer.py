"""Write rosbag2 bags with the ``rosbags`` package: sqlite3 or MCAP storage, raw or compressed depth.

Another writer than :func:`acevis.bag.writer.write_bag` (which writes MCAP with ``mcap_ros2``):
messages are built from rosbags' ROS 2 Humble typestore and serialised by it, in a rosbag2
folder (``metadata.yaml`` + ``<name>_0.db3`` or ``.mcap``) as ``ros2 bag record`` lays it out.
Depth goes out as ROS drivers publish it: ``sensor_msgs/Image`` (``16UC1`` units of
``BagTopics.depth_scale`` m, or ``32FC1`` m) on ``depth_topic``, or, for a compressedDepth
format (``"16UC1; compressedDepth png"``, ``"... rvl"``, ``"32FC1; compressedDepth png"``, ...),
``sensor_msgs/CompressedImage`` on ``<depth_topic>/compressedDepth`` as image_transport names it.
The target bbox goes into ``metadata.yaml``'s ``custom_data`` (``acevis.target_bbox``).

Make a compressed sqlite3 session from the sample bag (3.6 MB, so it is not shipped):

    python -m acevis.bag.rosbags_writer recordings/session.mcap out/session-sqlite \
        --storage sqlite3 --depth-format "16UC1; compressedDepth png"
    acevis inspect-bag out/session-sqlite
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.bag.depth_codecs import encode_compressed_depth, parse_format
from acevis.bag.writer import HAND_FRAME, T_HAND_CAMERA_DEFAULT, BagTopics, _bbox_in_base
from acevis.core.geometry import Bbox, CameraIntrinsics, invert
from acevis.core.records import Observation
from acevis.record.transforms import matrix_to_quaternion

RAW_FORMATS = ("16UC1", "32FC1")


class RosbagsWriter:
    """A rosbag2 folder being written (``storage``: "sqlite3" or "mcap"); ``depth_format``: one of
    :data:`RAW_FORMATS` or a compressedDepth format string; ``compression``: rosbag2's zstd
    compression of each "file" or each "message", or "none". Use as a context manager."""

    def __init__(
        self,
        path: str | Path,
        *,
        storage: str = "sqlite3",
        depth_format: str = "16UC1",
        topics: BagTopics | None = None,
        compression: str = "none",
    ) -> None:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        if storage not in ("sqlite3", "mcap"):
            raise ValueError(f"storage must be sqlite3 or mcap, got {storage!r}")
        modes = {
            "none": CompressionMode.NONE,
            "file": CompressionMode.FILE,
            "message": CompressionMode.MESSAGE,
        }
        if compression not in modes:
            raise ValueError(f"compression must be none, file or message, got {compression!r}")
        self.tp = topics or BagTopics()
        self.compressed = depth_format not in RAW_FORMATS
        self.format = parse_format(depth_format) if self.compressed else None
        self.depth_format = depth_format
        self.depth_topic = (
            self.tp.depth_topic.rstrip("/") + "/compressedDepth" if self.compressed else self.tp.depth_topic
        )
        self.path = Path(path)
        self.ts = get_typestore(Stores.ROS2_HUMBLE)
        plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
        self.writer = Writer(self.path, version=8, storage_plugin=plugin)
        self.writer.set_compression(modes[compression], CompressionFormat.ZSTD)
        self.writer.open()
        self._conns: dict[str, Any] = {}

    def __enter__(self) -> RosbagsWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.writer.close()

    def put(self, topic: str, msg: Any, ns: int) -> None:
        """Write ``msg`` (a message of :attr:`ts`, the Humble typestore) on ``topic`` at log time ``ns``."""
        if topic not in self._conns:
            self._conns[topic] = self.writer.add_connection(topic, msg.__msgtype__, typestore=self.ts)
        self.writer.write(self._conns[topic], int(ns), self.ts.serialize_cdr(msg, msg.__msgtype__))

    def header(self, frame: str, ns: int) -> Any:
        """A ``std_msgs/Header`` stamped ``ns`` in ``frame``."""
        T = self.ts.types
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](
                sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000)
            ),
            frame_id=frame,
        )

    def tf(
        self, parent: str, child: str, T_parent_child: NDArray[np.floating], ns: int, static: bool = False
    ) -> None:
        """One transform ``T_parent_child`` (4, 4) on /tf (or /tf_static) stamped ``ns``."""
        T = self.ts.types
        M = np.asarray(T_parent_child, np.float64)
        q = matrix_to_quaternion(M[:3, :3])
        tr = T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=M[0, 3], y=M[1, 3], z=M[2, 3]),
            rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        st = T["geometry_msgs/msg/TransformStamped"](
            header=self.header(parent, ns), child_frame_id=child, transform=tr
        )
        self.put(
            self.tp.tf_static_topic if static else self.tp.tf_topic,
            T["tf2_msgs/msg/TFMessage"](transforms=[st]),
            ns,
        )

    def camera_info(self, intr: CameraIntrinsics, ns: int) -> None:
        T = self.ts.types
        k = np.array([intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0])
        p = np.array([intr.fx, 0.0, intr.cx, 0.0, 0.0, intr.fy, intr.cy, 0.0, 0.0, 0.0, 1.0, 0.0])
        roi = T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        msg = T["sensor_msgs/msg/CameraInfo"](
            header=self.header(self.tp.camera_frame, ns),
            height=intr.height,
            width=intr.width,
            distortion_model="plumb_bob",
            d=np.zeros(5),
            k=k,
            r=np.eye(3).ravel(),
            p=p,
            binning_x=0,
            binning_y=0,
            roi=roi,
        )
        self.put(self.tp.info_topic, msg, ns)

    def depth(self, depth: NDArray[np.floating], ns: int) -> None:
        """``depth`` (H, W) metres (0 = no return) in this writer's depth format."""
        T = self.ts.types
        d = np.nan_to_num(np.asarray(depth, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
        header = self.header(self.tp.camera_frame, ns)
        units = np.clip(np.round(d / self.tp.depth_scale), 0, 65535).astype("<u2")
        if self.format is not None:
            img = d.astype(np.float32) if self.format.bits == 32 else units
            data = encode_compressed_depth(img, self.format)
            msg = T["sensor_msgs/msg/CompressedImage"](
                header=header, format=str(self.format), data=np.frombuffer(data, np.uint8)
            )
        else:
            a = units if self.depth_format == "16UC1" else d.astype("<f4")
            msg = T["sensor_msgs/msg/Image"](
                header=header,
                height=d.shape[0],
                width=d.shape[1],
                encoding=self.depth_format,
                is_bigendian=0,
                step=a.itemsize * d.shape[1],
                data=np.frombuffer(a.tobytes(), np.uint8),
            )
        self.put(self.depth_topic, msg, ns)

    def custom(self, key: str, value: str) -> None:
        """A ``custom_data`` entry of metadata.yaml (set before close)."""
        self.writer.set_custom_data(key, value)


def write_rosbags_bag(
    path: str | Path,
    observations: Sequence[Observation],
    *,
    storage: str = "sqlite3",
    depth_format: str = "16UC1",
    topics: BagTopics | None = None,
    T_world_base: NDArray[np.floating] | None = None,
    T_hand_camera: NDArray[np.floating] | None = None,
    start_time_ns: int = 1_700_000_000_000_000_000,
    period_s: float = 0.5,
    target_bbox: Bbox | None = None,
) -> Path:
    """Write ``observations`` (world-frame camera poses) as a rosbag2 folder; returns the folder.

    The same content as :func:`acevis.bag.writer.write_bag` (``/tf`` base -> hand at every frame,
    ``/tf_static`` hand -> camera, camera info with every image, one frame every ``period_s``),
    written by rosbags in ``storage`` with depth in ``depth_format``; ``target_bbox`` (world frame)
    is stored in the base frame as ``custom_data`` ``acevis.target_bbox``. ``path`` must not exist."""
    if not observations:
        raise ValueError("write_rosbags_bag: no observations to write")
    T_bw = invert(np.eye(4) if T_world_base is None else np.asarray(T_world_base, np.float64))
    T_hc = T_HAND_CAMERA_DEFAULT if T_hand_camera is None else np.asarray(T_hand_camera, np.float64)
    T_ch = invert(T_hc)
    with RosbagsWriter(path, storage=storage, depth_format=depth_format, topics=topics) as w:
        tp = w.tp
        times = [int(start_time_ns + round(k * period_s * 1e9)) for k in range(len(observations))]
        w.tf(HAND_FRAME, tp.camera_frame, T_hc, times[0], static=True)
        for obs, ns in zip(observations, times, strict=True):
            w.tf(tp.base_frame, HAND_FRAME, T_bw @ np.asarray(obs.T_world_cam, np.float64) @ T_ch, ns)
            w.camera_info(obs.intrinsics, ns)
            w.depth(obs.depth, ns)
        if target_bbox is not None:
            lo, hi = _bbox_in_base(target_bbox, T_bw)
            w.custom("acevis.target_bbox", ",".join(repr(float(v)) for v in [*lo, *hi]))
        w.custom("acevis.writer", "acevis write_rosbags_bag")
    return Path(path)


def convert_bag(
    src: str | Path,
    dst: str | Path,
    *,
    storage: str = "sqlite3",
    depth_format: str = "16UC1",
    topics: BagTopics | None = None,
    target_bbox: Bbox | None = None,
) -> Path:
    """Rewrite the bag ``src`` (any format BagSource reads) as a rosbag2 folder ``dst`` in ``storage``
    with depth in ``depth_format``: every posed depth frame (16-bit depth is written back in the
    same units, so 16UC1 -> 16UC1 is lossless), its camera pose, the camera info and the bbox
    (``target_bbox`` in the base frame, default: the one stored in ``src``)."""
    from acevis.bag.source import BagSource

    s = BagSource(src, target_bbox, topics=topics, min_translation=0.0, min_rotation_deg=0.0)
    obs = [
        Observation(s.depth(i), s.intrinsics, f.T_base_cam, (f.stamp_ns - s.t0_ns) * 1e-9)
        for i, f in enumerate(s.frames)
    ]
    return write_rosbags_bag(
        dst, obs, storage=storage, depth_format=depth_format, topics=s.topics, target_bbox=s.target_bbox
    )


def main(argv: list[str] | None = None) -> int:
    """``python -m acevis.bag.rosbags_writer SRC DST [--storage] [--depth-format] [--bbox]``: :func:`convert_bag`."""
    p = argparse.ArgumentParser(
        prog="python -m acevis.bag.rosbags_writer",
        description="Rewrite a bag (any format acevis reads) as a rosbag2 folder written by "
        "rosbags, in sqlite3 or MCAP storage, with raw or compressedDepth depth.",
    )
    p.add_argument("src", help="the bag to read")
    p.add_argument("dst", help="the rosbag2 folder to write (must not exist)")
    p.add_argument("--storage", choices=("sqlite3", "mcap"), default="sqlite3")
    p.add_argument(
        "--depth-format",
        default="16UC1; compressedDepth png",
        help="16UC1, 32FC1, or a compressedDepth format such as '16UC1; compressedDepth rvl'",
    )
    p.add_argument(
        "--bbox", default=None, help="target bbox in the base frame (default: the one stored in SRC)"
    )
    args = p.parse_args(argv)
    if Path(args.dst).exists():
        print(f"{p.prog}: {args.dst} exists; name a new folder", file=sys.stderr)
        return 2
    try:
        bbox = Bbox.parse(args.bbox) if args.bbox else None
    except ValueError as e:
        print(f"{p.prog}: --bbox: {e}", file=sys.stderr)
        return 2
    try:
        out = convert_bag(args.src, args.dst, storage=args.storage, depth_format=args.depth_format, target_bbox=bbox)
    except ValueError as e:  # BagError, DepthCodecError
        print(f"{p.prog}: {e}", file=sys.stderr)
        return 2
    size = sum(f.stat().st_size for f in out.iterdir())
    print(f"{out}: rosbag2 {args.storage}, depth {args.depth_format}, {size / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
