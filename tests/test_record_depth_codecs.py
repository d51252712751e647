"""compressedDepth codecs: RVL and 16-bit PNG bit-exact, 32FC1 inverse depth within its bound, the
12-byte header as image_transport writes it, and clear errors for formats and bytes that do not decode."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from acevis.bag.depth_codecs import (
    PNG_SIGNATURE,
    CompressedDepthFormat,
    DepthCodecError,
    decode_compressed_depth,
    decode_png16,
    decode_rvl,
    encode_compressed_depth,
    encode_png16,
    encode_rvl,
    parse_format,
    quantisation_params,
)


def rvl_reference(values: np.ndarray) -> bytes:
    """A line-by-line port of image_transport_plugins' RvlCodec::CompressRVL (scalar, slow)."""
    words: list[int] = []
    state = {"word": 0, "n": 0}

    def vle(value: int) -> None:
        while True:
            nibble = value & 0x7
            value >>= 3
            if value:
                nibble |= 0x8
            state["word"] = ((state["word"] << 4) | nibble) & 0xFFFFFFFF
            state["n"] += 1
            if state["n"] == 8:
                words.append(state["word"])
                state["word"], state["n"] = 0, 0
            if not value:
                break

    v = [int(x) for x in np.asarray(values, np.uint16).ravel()]
    i, previous = 0, 0
    while i != len(v):
        zeros = 0
        while i != len(v) and v[i] == 0:
            i, zeros = i + 1, zeros + 1
        vle(zeros)
        nonzeros = 0
        while i + nonzeros != len(v) and v[i + nonzeros] != 0:
            nonzeros += 1
        vle(nonzeros)
        for _ in range(nonzeros):
            delta = v[i] - previous
            vle(((delta << 1) ^ (delta >> 31)) & 0xFFFFFFFF)
            previous = v[i]
            i += 1
    if state["n"]:
        words.append((state["word"] << 4 * (8 - state["n"])) & 0xFFFFFFFF)
    return struct.pack(f"<{len(words)}I", *words)


def _images(rng: np.random.Generator) -> list[np.ndarray]:
    smooth = (400 + np.cumsum(rng.integers(-3, 4, (48, 64)), axis=1)).astype(np.uint16)
    holes = smooth.copy()
    holes[rng.random(holes.shape) < 0.1] = 0
    holes[10:20, 5:30] = 0
    sparse = rng.integers(0, 65536, (7, 9)).astype(np.uint16)
    sparse[rng.random(sparse.shape) < 0.6] = 0
    return [
        np.zeros((1, 1), np.uint16),
        np.array([[0, 0, 5]], np.uint16),
        np.full((3, 4), 65535, np.uint16),
        np.zeros((5, 6), np.uint16),
        rng.integers(0, 65536, (16, 16)).astype(np.uint16),
        smooth,
        holes,
        sparse,
        np.array([[65535, 0, 1, 65535, 0, 0]], np.uint16),
    ]


def test_rvl_matches_the_reference_encoder_and_round_trips():
    rng = np.random.default_rng(0)
    for img in _images(rng):
        data = encode_rvl(img)
        assert data == rvl_reference(img), img
        assert np.array_equal(decode_rvl(data, img.size).reshape(img.shape), img)
    # a hand-worked stream: 2 zeros, 1 non-zero (5 -> zig-zag 10 = nibbles 0xA, 0x1) in one word
    assert encode_rvl(np.array([0, 0, 5], np.uint16)) == struct.pack("<I", 0x21A10000)


def test_rvl_rejects_streams_that_do_not_describe_the_image():
    img = _images(np.random.default_rng(1))[6]
    data = encode_rvl(img)
    with pytest.raises(DepthCodecError, match=r"ends after \d+ of 3072 pixels"):
        decode_rvl(data[: len(data) // 2], img.size)
    with pytest.raises(DepthCodecError, match="corrupt: it describes"):
        decode_rvl(data, 100)
    with pytest.raises(DepthCodecError, match="more than 11 nibbles"):
        decode_rvl(struct.pack("<II", 0xFFFFFFFF, 0xFFFF0000), 10)  # 12 continued nibbles


def test_png16_round_trip_and_agreement_with_opencv():
    rng = np.random.default_rng(2)
    img = rng.integers(0, 65536, (30, 40)).astype(np.uint16)
    data = encode_png16(img)
    assert data[:8] == PNG_SIGNATURE and np.array_equal(decode_png16(data), img)
    cv2 = pytest.importorskip("cv2")  # the encoder image_transport itself uses
    ok, theirs = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    assert ok and np.array_equal(decode_png16(theirs.tobytes()), img)
    assert np.array_equal(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED), img)
    with pytest.raises(DepthCodecError, match="mode 'L', expected 16-bit"):
        decode_png16(encode_png16_8bit(img))


def encode_png16_8bit(img: np.ndarray) -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray((img >> 8).astype(np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


@pytest.mark.parametrize("codec", ["png", "rvl"])
def test_16uc1_compressed_depth_is_lossless_with_the_plugin_header(codec):
    rng = np.random.default_rng(3)
    mm = (300 + rng.integers(0, 2000, (24, 32))).astype(np.uint16)
    mm[rng.random(mm.shape) < 0.2] = 0
    data = encode_compressed_depth(mm, f"16UC1; compressedDepth {codec}")
    kind, _a, _b = struct.unpack_from("<iff", data)
    assert kind == 0  # INV_DEPTH, as the plugin writes it for every format
    if codec == "png":
        assert data[12:20] == PNG_SIGNATURE
    else:
        assert struct.unpack_from("<II", data, 12) == (32, 24) and data[20:] == rvl_reference(mm)
    out = decode_compressed_depth(data, f"16UC1; compressedDepth {codec}")
    assert out.dtype == np.uint16 and np.array_equal(out, mm)
    far = mm.copy()
    far[0, 0] = 12000  # beyond the plugin's depth_max (10 m): dropped, as the plugin does
    assert (
        decode_compressed_depth(
            encode_compressed_depth(far, f"16UC1; compressedDepth {codec}"), f"16UC1; compressedDepth {codec}"
        )[0, 0]
        == 0
    )


@pytest.mark.parametrize("codec", ["png", "rvl"])
def test_32fc1_inverse_depth_within_the_quantisation_bound(codec):
    rng = np.random.default_rng(4)
    d = rng.uniform(0.16, 9.5, (40, 50)).astype(np.float32)
    d[:3] = 0.0
    d[3, :5] = [np.nan, np.inf, -1.0, 10.0, 12.0]  # no return, or beyond depth_max: 0
    fmt = f"32FC1; compressedDepth {codec}"
    data = encode_compressed_depth(d, fmt)
    a, b = quantisation_params()
    assert struct.unpack_from("<iff", data) == (0, a, b) and (a, b) == (10100.0, -1009.0)
    out = decode_compressed_depth(data, fmt)
    assert out.dtype == np.float32 and out.shape == d.shape
    assert np.all(out[:3] == 0) and np.all(out[3, :5] == 0)
    ok = np.isfinite(d) & (d > 0) & (d < 10.0)
    err = out[ok].astype(np.float64) - d[ok]
    bound = d[ok].astype(np.float64) ** 2 / (a - d[ok]) + 1e-6  # + float32 rounding
    assert np.all(err >= -1e-6) and np.all(err <= bound)
    assert err.max() > 0.2 * bound.max()  # really quantised, so the bound is tight enough to mean something


def test_format_strings():
    assert parse_format("16UC1; compressedDepth png") == CompressedDepthFormat("16UC1", "png")
    assert parse_format("32FC1; compressedDepth rvl") == CompressedDepthFormat("32FC1", "rvl")
    assert parse_format("16UC1; compressedDepth") == CompressedDepthFormat("16UC1", "png")  # older plugins
    assert parse_format("mono16").codec == "png"
    assert str(parse_format("32FC1;compressedDepth png ")) == "32FC1; compressedDepth png"
    with pytest.raises(
        DepthCodecError,
        match=r"unknown compressed depth format '16UC1; compressedDepth jpeg'; "
        r"supported: '16UC1; compressedDepth png'",
    ):
        parse_format("16UC1; compressedDepth jpeg")
    with pytest.raises(DepthCodecError, match="unknown compressed depth format 'bgr8; jpeg compressed bgr8'"):
        parse_format("bgr8; jpeg compressed bgr8")
    with pytest.raises(DepthCodecError, match="has image encoding 'rgb8'"):
        parse_format("rgb8; compressedDepth png")


def test_payloads_that_do_not_decode():
    mm = np.full((4, 4), 500, np.uint16)
    png = encode_compressed_depth(mm, "16UC1; compressedDepth png")
    with pytest.raises(DepthCodecError, match="too short for the 12-byte compressedDepth header"):
        decode_compressed_depth(png[:12], "16UC1; compressedDepth png")
    with pytest.raises(DepthCodecError, match="bare PNG without the 12-byte compressedDepth header"):
        decode_compressed_depth(png[12:], "16UC1; compressedDepth png")
    with pytest.raises(DepthCodecError, match="payload is not a PNG"):
        decode_compressed_depth(
            encode_compressed_depth(mm, "16UC1; compressedDepth rvl"), "16UC1; compressedDepth png"
        )
    with pytest.raises(DepthCodecError, match="invalid quantisation"):
        decode_compressed_depth(struct.pack("<iff", 0, 0.0, 0.0) + png[12:], "32FC1; compressedDepth png")
