"""Depth messages of a bag -> metres: raw ``sensor_msgs/Image`` and image_transport ``compressedDepth``.

* ``sensor_msgs/msg/Image``: ``16UC1``/``mono16`` (units of ``depth_scale`` m, RealSense: mm) or
  ``32FC1`` metres, any row step, either byte order.
* ``sensor_msgs/msg/CompressedImage`` with a compressedDepth ``format`` (PNG or RVL, 16UC1 or
  32FC1 inverse depth; see :mod:`acevis.bag.depth_codecs`).

All give ``depth (H, W) float32`` metres with 0 where the camera had no return. When the named
raw topic (``/camera/depth/image_rect_raw``) was not recorded but ``<topic>/compressedDepth`` was,
:func:`resolve_depth_topic` picks the compressed one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.bag.depth_codecs import DepthCodecError, decode_compressed_depth, parse_format

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
SUPPORTED_ENCODINGS = ("16UC1", "mono16", "32FC1")
COMPRESSED_SUFFIX = "/compressedDepth"


class DepthMessageError(ValueError):
    """A depth message that does not give metres; the message names the frame and field."""


@dataclass(frozen=True)
class DepthTopic:
    """The topic the depth is read from: ``topic``, its ``msgtype`` (Image or CompressedImage), and
    ``note``: a sentence when it is not the topic the user named (None otherwise)."""

    topic: str
    msgtype: str
    note: str | None = None

    @property
    def compressed(self) -> bool:
        return self.msgtype == COMPRESSED


def depth_like_topics(topics: dict[str, str]) -> list[str]:
    """Image and CompressedImage topics whose name mentions depth (hints for a wrong --depth-topic)."""
    return sorted(t for t, ty in topics.items() if ty in (IMAGE, COMPRESSED) and "depth" in t.lower())


def depth_candidates(topics: dict[str, str]) -> list[str]:
    """The depth topics a bag offers, as ``--depth-topic`` names them: Image topics whose name
    mentions depth, and the raw name of each ``<topic>/compressedDepth`` CompressedImage (the raw
    one and its compressed twin count once). Sorted."""
    out = {t for t, ty in topics.items() if ty == IMAGE and "depth" in t.lower()}
    out |= {
        t[: -len(COMPRESSED_SUFFIX)]
        for t, ty in topics.items()
        if ty == COMPRESSED and t.endswith(COMPRESSED_SUFFIX)
    }
    return sorted(out)


def resolve_depth_topic(topics: dict[str, str], requested: str) -> DepthTopic | None:
    """The depth topic to read for ``requested`` (None when neither it nor its compressedDepth twin exists).

    ``topics``: topic -> normalised type. ``requested`` itself wins when recorded; else
    ``requested + "/compressedDepth"`` when it holds CompressedImage."""
    if requested in topics:
        return DepthTopic(requested, topics[requested])
    twin = requested.rstrip("/") + COMPRESSED_SUFFIX
    if topics.get(twin) == COMPRESSED:
        return DepthTopic(
            twin,
            COMPRESSED,
            f"depth topic {requested} was not recorded; reading {twin} "
            "(sensor_msgs/CompressedImage, image_transport compressedDepth)",
        )
    return None


def encoding_of(msg: Any, msgtype: str) -> str:
    """The encoding label of a decoded depth message: ``16UC1`` or ``16UC1; compressedDepth png`` etc."""
    if msgtype == COMPRESSED:
        try:
            return str(parse_format(str(msg.format)))
        except DepthCodecError:
            return str(msg.format)
    return str(msg.encoding)


def depth_metres(
    msg: Any,
    msgtype: str,
    *,
    depth_scale: float,
    width: int,
    height: int,
    where: str,
    info_name: str = "the camera info",
) -> NDArray[np.float32]:
    """(H, W) float32 metres of a decoded depth message, checked against the camera's ``width`` x ``height``.

    ``depth_scale``: metres per unit of 16-bit depth; ``where`` prefixes every error (file, topic,
    frame); ``info_name``: how errors name the camera info (its topic)."""
    if msgtype == COMPRESSED:
        try:
            fmt = parse_format(str(msg.format))
            raw = decode_compressed_depth(bytes(msg.data), fmt)
        except DepthCodecError as e:
            raise DepthMessageError(f"{where}: field format={str(msg.format)!r}: {e}") from e
        d = (
            (raw.astype(np.float64) * depth_scale).astype(np.float32)
            if fmt.bits == 16
            else raw.astype(np.float32)
        )
        h, w = d.shape
    else:
        d = _image_metres(msg, depth_scale, where)
        h, w = d.shape
    if (w, h) != (width, height):
        raise DepthMessageError(f"{where}: image is {w}x{h} but {info_name} says {width}x{height}")
    return d


def _image_metres(img: Any, depth_scale: float, where: str) -> NDArray[np.float32]:
    enc = str(img.encoding)
    h, w, step = int(img.height), int(img.width), int(img.step)
    if enc not in SUPPORTED_ENCODINGS:
        raise DepthMessageError(
            f"{where}: unsupported depth encoding {enc!r}; supported: "
            f"{', '.join(SUPPORTED_ENCODINGS)} (16UC1 in millimetres or 32FC1 in metres)"
        )
    bpp = 4 if enc == "32FC1" else 2
    buf = np.frombuffer(bytes(img.data), np.uint8)
    if step < w * bpp or len(buf) < h * step:
        raise DepthMessageError(f"{where}: {len(buf)} bytes cannot hold {w}x{h} {enc} with step {step}")
    rows = np.ascontiguousarray(buf[: h * step].reshape(h, step)[:, : w * bpp])
    dt = np.dtype(("<" if not img.is_bigendian else ">") + ("f4" if bpp == 4 else "u2"))
    a = rows.view(dt).reshape(h, w)
    if bpp == 2:
        return (a.astype(np.float64) * depth_scale).astype(np.float32)
    d = a.astype(np.float32)
    d[~np.isfinite(d) | (d < 0)] = 0.0
    return d
