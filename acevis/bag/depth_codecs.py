"""Depth codecs of ROS image_transport's ``compressedDepth`` plugin, in numpy (no ROS, no OpenCV).

A ``sensor_msgs/CompressedImage`` from ``compressed_depth_image_transport`` has ``format`` like
``"16UC1; compressedDepth png"`` or ``"32FC1; compressedDepth rvl"`` (older releases wrote
``"16UC1; compressedDepth"``, meaning png) and ``data`` laid out as (little-endian, as the plugin's
``memcpy`` of a C struct on x86/ARM):

* a 12-byte ``ConfigHeader``: ``int32 format`` (0 = ``INV_DEPTH``), ``float32 depthQuantA``,
  ``float32 depthQuantB``;
* then the payload: a 16-bit single-channel PNG, or for rvl ``uint32 cols, uint32 rows`` and the
  RVL stream (Wilson 2017, "Fast lossless depth image compression").

16UC1 payloads hold the raw 16-bit values (RealSense: millimetres), and the quantisation fields
are unused. 32FC1 payloads hold inverse depth quantised to uint16: ``v = A / d + B`` (truncated;
``A = z0 (z0 + 1)``, ``B = 1 - A / depth_max``, the plugin's defaults ``z0 = depth_quantization =
100``, ``depth_max = 10`` m), ``v = 0`` for no return, decoded as ``d = A / (v - B)``. The decoded
depth is never nearer than the true one and at most ``d^2 / (A - d)`` farther (2.5e-5 m at 0.5 m
with the defaults); depths nearer than ``A / (65535 - B)`` (15 cm with the defaults) saturate.

Layout checked against ros-perception/image_transport_plugins (``codec.cpp``, ``rvl_codec.cpp``,
``compression_common.h``). The RVL stream: 32-bit little-endian words, each holding 8 nibbles
from its most significant end; a value is written 3 bits per nibble, low bits first, with bit 3
set while more nibbles follow. The image is a sequence of (zero-run length, non-zero-run length,
then each non-zero value as the zig-zag code of its difference to the previous non-zero value).
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

HEADER_SIZE = 12
"""Bytes of the ConfigHeader that precedes every compressedDepth payload."""
INV_DEPTH = 0
"""ConfigHeader.format value written by every compressedDepth encoder."""
DEPTH_MAX_DEFAULT = 10.0
"""compressed_depth_image_transport's default ``depth_max`` (m)."""
DEPTH_QUANTIZATION_DEFAULT = 100.0
"""compressed_depth_image_transport's default ``depth_quantization`` (z0)."""
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
SUPPORTED_FORMATS = (
    "16UC1; compressedDepth png",
    "16UC1; compressedDepth rvl",
    "32FC1; compressedDepth png",
    "32FC1; compressedDepth rvl",
)
_BITS = {"16UC1": 16, "mono16": 16, "32FC1": 32}


class DepthCodecError(ValueError):
    """Bytes or a format string that do not decode; the message says what was found."""


@dataclass(frozen=True)
class CompressedDepthFormat:
    """A parsed ``CompressedImage.format``: the image ``encoding`` (16UC1, mono16 or 32FC1) and the
    ``codec`` (png or rvl)."""

    encoding: str
    codec: str

    @property
    def bits(self) -> int:
        return _BITS[self.encoding]

    def __str__(self) -> str:
        return f"{self.encoding}; compressedDepth {self.codec}"


def parse_format(fmt: str) -> CompressedDepthFormat:
    """Parse a compressedDepth ``format`` string the way the plugin's decoder does.

    ``"16UC1; compressedDepth png"`` -> (16UC1, png); ``"...rvl"`` -> rvl; ``"16UC1;
    compressedDepth"`` and a bare ``"16UC1"`` (older plugins) -> png. Anything else (another
    plugin's ``"bgr8; jpeg compressed bgr8"``, an unknown codec, a non-depth encoding) raises
    :class:`DepthCodecError` naming the string and the supported formats."""
    text = str(fmt)
    encoding, sep, rest = text.partition(";")
    encoding, rest = encoding.strip(), rest.strip()
    supported = "supported: " + ", ".join(repr(f) for f in SUPPORTED_FORMATS)
    if not sep:
        codec = "png"
    elif rest in ("compressedDepth png", "compressedDepth"):
        codec = "png"
    elif rest == "compressedDepth rvl":
        codec = "rvl"
    else:
        raise DepthCodecError(f"unknown compressed depth format {text!r}; {supported}")
    if encoding not in _BITS:
        raise DepthCodecError(
            f"compressed depth format {text!r} has image encoding {encoding!r}; {supported}"
        )
    return CompressedDepthFormat(encoding, codec)


# --- PNG (16-bit grey) ---------------------------------------------------------------------------


def encode_png16(values: NDArray[np.integer], level: int = 1) -> bytes:
    """A 16-bit greyscale PNG of ``values`` (H, W) uint16 (zlib ``level`` 0-9; the plugin's default 1)."""
    from PIL import Image

    a = np.ascontiguousarray(values, np.uint16)
    if a.ndim != 2 or a.size == 0:
        raise DepthCodecError(f"encode_png16: expected a non-empty (H, W) array, got shape {a.shape}")
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="PNG", compress_level=int(level))
    return buf.getvalue()


def decode_png16(data: bytes) -> NDArray[np.uint16]:
    """The (H, W) uint16 values of a 16-bit single-channel PNG (8-bit or colour PNGs are errors)."""
    from PIL import Image, UnidentifiedImageError

    if not bytes(data[:8]) == PNG_SIGNATURE:
        raise DepthCodecError(f"payload is not a PNG (starts with {bytes(data[:8])!r})")
    try:
        with Image.open(io.BytesIO(bytes(data))) as im:
            mode = im.mode
            if mode not in ("I;16", "I;16B", "I;16L", "I"):
                raise DepthCodecError(f"PNG is mode {mode!r}, expected 16-bit single-channel (I;16)")
            a = np.asarray(im)
    except (OSError, UnidentifiedImageError, ValueError) as e:
        if isinstance(e, DepthCodecError):
            raise
        raise DepthCodecError(f"PNG does not decode ({e})") from e
    if a.dtype != np.uint16:
        if a.min(initial=0) < 0 or a.max(initial=0) > 65535:
            raise DepthCodecError(f"PNG values outside 0..65535 (dtype {a.dtype})")
        a = a.astype(np.uint16)
    return a


# --- RVL -----------------------------------------------------------------------------------------

_MAX_PIXELS = 1 << 28  # a size prefix beyond this is corrupt (16k x 16k)
_MAX_NIBBLES = 11  # a value below 2^33 needs at most 11 three-bit groups
_SHIFTS = np.arange(28, -1, -4, dtype=np.uint32)  # nibble k of a word sits at bits 28 - 4k


def _vle_nibbles(values: NDArray[np.int64]) -> NDArray[np.uint8]:
    """Variable-length nibbles of non-negative ``values`` (N,): 3 bits each, low first, bit 3 = more."""
    n_nib = np.ones(len(values), np.int64)
    for j in range(1, _MAX_NIBBLES):
        n_nib += (values >> (3 * j)) > 0
    owner = np.repeat(np.arange(len(values)), n_nib)
    first = np.cumsum(n_nib) - n_nib
    pos = np.arange(len(owner)) - first[owner]
    nib = (values[owner] >> (3 * pos)) & 7
    nib |= np.where(pos < n_nib[owner] - 1, 8, 0)
    return nib.astype(np.uint8)


def encode_rvl(values: NDArray[np.integer]) -> bytes:
    """RVL-compress ``values`` (any shape, read in C order) uint16 -> the RVL word stream (no size prefix)."""
    v = np.ascontiguousarray(values, np.uint16).ravel()
    if v.size == 0:
        return b""
    nz = v != 0
    starts = np.concatenate([[0], np.flatnonzero(nz[1:] != nz[:-1]) + 1])
    lengths = np.diff(np.append(starts, v.size))
    run_nz = nz[starts]
    if run_nz[0]:  # the stream always opens with a zero run, maybe empty
        lengths, run_nz = np.concatenate([[0], lengths]), np.concatenate([[False], run_nz])
    if not run_nz[-1]:  # ... and every zero run is followed by a non-zero run, maybe empty
        lengths = np.append(lengths, 0)
    zeros, nonzeros = lengths[0::2].astype(np.int64), lengths[1::2].astype(np.int64)
    delta = np.diff(v[nz].astype(np.int64), prepend=0)
    zigzag = (delta << 1) ^ (delta >> 63)
    n_runs = len(zeros)
    stream = np.empty(2 * n_runs + len(zigzag), np.int64)
    head = 2 * np.arange(n_runs) + np.cumsum(nonzeros) - nonzeros
    is_value = np.ones(len(stream), bool)
    is_value[head] = is_value[head + 1] = False
    stream[head], stream[head + 1], stream[is_value] = zeros, nonzeros, zigzag
    nib = _vle_nibbles(stream)
    nib = np.concatenate([nib, np.zeros(-len(nib) % 8, np.uint8)]).reshape(-1, 8).astype(np.uint32)
    words = (nib << _SHIFTS).sum(axis=1, dtype=np.uint32)
    return words.astype("<u4").tobytes()


def decode_rvl(data: bytes, n_pixels: int) -> NDArray[np.uint16]:
    """Decode an RVL word stream into ``n_pixels`` uint16 values (flat, C order).

    Vectorised except the walk over (zero run, non-zero run) headers, which is one Python step per
    run. A stream that ends early, overruns ``n_pixels`` or holds a value longer than 11 nibbles
    raises :class:`DepthCodecError`."""
    n_pixels = int(n_pixels)
    out = np.zeros(n_pixels, np.uint16)
    if n_pixels == 0:
        return out
    words = np.frombuffer(bytes(data[: len(data) // 4 * 4]), "<u4")
    nib = ((words[:, None] >> _SHIFTS[None, :]) & 0xF).astype(np.uint8).ravel()
    ends = np.flatnonzero(nib < 8)  # the last nibble of every value
    if len(ends) == 0:
        raise DepthCodecError(f"RVL stream of {len(data)} bytes holds no complete value")
    n = int(ends[-1]) + 1
    start = np.zeros(n, np.int64)
    start[ends[:-1] + 1] = ends[:-1] + 1
    j = np.arange(n) - np.maximum.accumulate(start)  # nibble index within its value
    if int(j.max()) >= _MAX_NIBBLES:
        raise DepthCodecError(f"RVL stream is corrupt: a value spans more than {_MAX_NIBBLES} nibbles")
    cs = np.cumsum((nib[:n] & 7).astype(np.int64) << (3 * j))
    vals = cs[ends]
    vals[1:] -= cs[ends[:-1]]
    vl = memoryview(np.ascontiguousarray(vals).data)  # fast scalar reads for the walk below
    heads: list[int] = []  # value index of every (zero run, non-zero run) header
    p = done = 0
    try:
        while done < n_pixels:
            heads.append(p)
            k = vl[p + 1]
            done += vl[p] + k
            p += 2 + k
    except IndexError:
        raise DepthCodecError(f"RVL stream ends after {done} of {n_pixels} pixels") from None
    if done > n_pixels or p > len(vl):
        raise DepthCodecError(
            f"RVL stream is corrupt: it describes {done} pixels for {n_pixels}, or ends inside a run"
        )
    h = np.asarray(heads, np.int64)
    zeros, cnt = vals[h], vals[h + 1]
    dst = np.cumsum(zeros + cnt) - cnt  # first pixel of each non-zero run
    total = int(cnt.sum())
    if total:
        offs = np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        zz = vals[np.repeat(h + 2, cnt) + offs]
        delta = (zz >> 1) ^ -(zz & 1)
        out[np.repeat(dst, cnt) + offs] = (np.cumsum(delta) & 0xFFFF).astype(np.uint16)
    return out


# --- inverse-depth quantisation (32FC1) ----------------------------------------------------------


def quantisation_params(
    depth_max: float = DEPTH_MAX_DEFAULT, depth_quantization: float = DEPTH_QUANTIZATION_DEFAULT
) -> tuple[float, float]:
    """``(depthQuantA, depthQuantB)`` as float32 values, computed as the plugin does."""
    z0, dmax = np.float32(depth_quantization), np.float32(depth_max)
    a = np.float32(z0 * (z0 + np.float32(1.0)))
    return float(a), float(np.float32(np.float32(1.0) - a / dmax))


def quantise_inverse_depth(
    depth: NDArray[np.floating], quant_a: float, quant_b: float, depth_max: float = DEPTH_MAX_DEFAULT
) -> NDArray[np.uint16]:
    """(H, W) float metres -> uint16 ``A / d + B`` in float32, truncated; 0 where ``d`` is 0, negative,
    not finite or ``>= depth_max``; clipped at 65535 (the plugin overflows there)."""
    d = np.asarray(depth, np.float32)
    ok = np.isfinite(d) & (d > 0) & (d < np.float32(depth_max))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        q = np.float32(quant_a) / np.where(ok, d, np.float32(1.0)) + np.float32(quant_b)
    q = np.clip(np.floor(q), 1.0, 65535.0)
    return np.where(ok, q, 0).astype(np.uint16)


def dequantise_inverse_depth(
    values: NDArray[np.integer], quant_a: float, quant_b: float
) -> NDArray[np.float32]:
    """uint16 inverse depth -> (H, W) float32 metres ``A / (v - B)``; 0 (no return) where ``v == 0``."""
    v = np.asarray(values).astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.float32(quant_a) / (v - np.float32(quant_b))
    d[(v == 0) | ~np.isfinite(d) | (d < 0)] = 0.0
    return d.astype(np.float32)


# --- whole CompressedImage payloads --------------------------------------------------------------


def encode_compressed_depth(
    image: NDArray[np.number],
    fmt: str | CompressedDepthFormat,
    *,
    depth_max: float = DEPTH_MAX_DEFAULT,
    depth_quantization: float = DEPTH_QUANTIZATION_DEFAULT,
    png_level: int = 1,
) -> bytes:
    """``CompressedImage.data`` for ``image`` as the plugin writes it (header + payload).

    ``image``: (H, W) uint16 raw units for 16UC1/mono16 (values above ``depth_max * 1000`` become 0,
    as the plugin does, assuming millimetres), (H, W) float metres for 32FC1 (quantised as the
    module docstring says)."""
    f = fmt if isinstance(fmt, CompressedDepthFormat) else parse_format(fmt)
    if f.bits == 32:
        qa, qb = quantisation_params(depth_max, depth_quantization)
        values = quantise_inverse_depth(np.asarray(image, np.float32), qa, qb, depth_max)
    else:
        qa = qb = 0.0
        values = np.asarray(image).astype(np.uint16, copy=True)
        values[values > np.uint16(min(int(np.float32(depth_max) * np.float32(1000.0)), 65535))] = 0
    if values.ndim != 2 or values.size == 0:
        raise DepthCodecError(
            f"encode_compressed_depth: expected a non-empty (H, W) image, got shape {values.shape}"
        )
    if f.codec == "png":
        payload = encode_png16(values, png_level)
    else:
        h, w = values.shape
        payload = struct.pack("<II", w, h) + encode_rvl(values)
    return struct.pack("<iff", INV_DEPTH, qa, qb) + payload


def decode_compressed_depth(
    data: bytes, fmt: str | CompressedDepthFormat
) -> NDArray[np.uint16] | NDArray[np.float32]:
    """Decode ``CompressedImage.data``: (H, W) uint16 raw values for 16UC1/mono16, (H, W) float32
    metres for 32FC1 (0 = no return, where the plugin gives NaN)."""
    f = fmt if isinstance(fmt, CompressedDepthFormat) else parse_format(fmt)
    data = bytes(data)
    if len(data) <= HEADER_SIZE:
        raise DepthCodecError(
            f"{len(data)} bytes: too short for the {HEADER_SIZE}-byte compressedDepth header and a payload"
        )
    _kind, qa, qb = struct.unpack_from("<iff", data, 0)
    payload = data[HEADER_SIZE:]
    if f.codec == "png":
        if payload[:8] != PNG_SIGNATURE and data[:8] == PNG_SIGNATURE:
            raise DepthCodecError(
                "the data is a bare PNG without the 12-byte compressedDepth header "
                "(written by the 'compressed' plugin, not 'compressedDepth'?)"
            )
        values = decode_png16(payload)
    else:
        if len(payload) < 8:
            raise DepthCodecError(f"RVL payload of {len(payload)} bytes has no size prefix")
        w, h = struct.unpack_from("<II", payload, 0)
        if w == 0 or h == 0 or w * h > _MAX_PIXELS:
            raise DepthCodecError(f"RVL payload says {w}x{h} pixels in {len(payload)} bytes: malformed")
        values = decode_rvl(payload[8:], w * h).reshape(h, w)
    if f.bits == 32:
        if not (np.isfinite(qa) and np.isfinite(qb)) or qa <= 0:
            raise DepthCodecError(f"32FC1 compressedDepth header has invalid quantisation A={qa!r}, B={qb!r}")
        return dequantise_inverse_depth(values, qa, qb)
    return values
