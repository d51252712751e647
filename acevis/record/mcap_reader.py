"""Read an acevis episode back from its MCAP file, exactly as it was logged.

The file is streamed record by record (no summary section needed), so a file left by a killed run
reads up to its last finished step; :class:`Episode` then has ``end=None`` and ``truncated=True``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.records import EpisodeEnd, EpisodeStart, StepRecord
from acevis.record import layout as L
from acevis.record import proto
from acevis.record.serialize import RecordFormatError, end_from_doc, start_from_doc, step_from_doc


@dataclass
class Episode:
    """One recorded episode.

    start: the EpisodeStart; steps: every finished step in order; end: the EpisodeEnd, or None when
    the recording stopped before it (killed run); metadata: the MCAP metadata records by name;
    truncated: the file ends without its summary/footer (``problem`` says what the reader hit);
    corrupt: a record failed its CRC or did not decode before the end of the file (a damaged file,
    not a killed run); ``problem`` then names the byte offset. Either way ``steps`` holds what came
    before the damage.
    """

    start: EpisodeStart
    steps: list[StepRecord]
    end: EpisodeEnd | None
    path: Path
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = False
    problem: str = ""
    corrupt: bool = False

    @property
    def complete(self) -> bool:
        return self.end is not None and not self.truncated and not self.corrupt


@dataclass
class RawMessage:
    topic: str
    schema_name: str
    encoding: str
    log_time: int
    data: bytes
    channel_id: int = 0
    publish_time: int = 0


@dataclass
class McapScan:
    """Everything streamed out of an MCAP file (see :func:`scan_mcap`)."""

    messages: list[RawMessage]
    metadata: dict[str, dict[str, str]]
    topics: dict[str, str]
    """topic -> schema name"""
    schemas: dict[int, Any]
    channels: dict[int, Any]
    truncated: bool
    problem: str
    profile: str = ""
    corrupt: bool = False


def scan_mcap(path: str | Path, topics: set[str] | None = None) -> McapScan:
    """Stream every record of an MCAP file (summary not required, CRCs checked), keeping messages on
    ``topics`` (all when None). A file that ends early yields what came before with
    ``truncated=True``; a record that fails its CRC or does not decode yields what came before with
    ``truncated=corrupt=True`` and the byte offset in ``problem``; a file that is not MCAP at all
    raises :class:`RecordFormatError`."""
    from mcap import records as R
    from mcap.exceptions import EndOfFile, McapError
    from mcap.stream_reader import StreamReader

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    metadata: dict[str, dict[str, str]] = {}
    messages: list[RawMessage] = []
    truncated, problem, profile, corrupt = True, "", "", False
    n_records = 0
    size = path.stat().st_size
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False, emit_chunks=False, validate_crcs=True).records:
                n_records += 1
                if isinstance(rec, R.Header):
                    profile = rec.profile
                elif isinstance(rec, R.Schema):  # the summary repeats them: the data section's copy wins
                    schemas.setdefault(rec.id, rec)
                elif isinstance(rec, R.Channel):
                    channels.setdefault(rec.id, rec)
                elif isinstance(rec, R.Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        raise McapError(f"message on unknown channel {rec.channel_id}")
                    if topics is None or ch.topic in topics:
                        sch = schemas.get(ch.schema_id)
                        messages.append(RawMessage(ch.topic, sch.name if sch else "", ch.message_encoding,
                                                   rec.log_time, rec.data, rec.channel_id, rec.publish_time))
                elif isinstance(rec, R.Metadata):
                    metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, R.Footer):
                    truncated = False
        except Exception as e:  # EndOfFile, bad CRC, garbage: keep what was read
            if n_records == 0:
                raise RecordFormatError(f"{path}: not an MCAP file ({type(e).__name__}: {e})") from e
            what = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
            at = f.tell()
            truncated = True
            if isinstance(e, EndOfFile) and at >= size:  # the writer stopped mid-record: a killed run
                problem = f"the file ends mid-record ({what})"
            else:
                corrupt = True
                problem = f"corrupt near byte {at} of {size} ({what}); the records before it were read"
    if truncated and not problem:
        problem = "the file ends without a footer"
    if not truncated:
        bad = summary_crc_problem(path)
        if bad:
            corrupt, problem = True, bad
    tops = {}
    for ch in channels.values():
        sch = schemas.get(ch.schema_id)
        tops[ch.topic] = sch.name if sch else ""
    return McapScan(messages, metadata, tops, schemas, channels, truncated, problem, profile, corrupt)


FOOTER_BYTES = 1 + 8 + 8 + 8 + 4
"""An MCAP footer record: opcode, length, summary_start, summary_offset_start, summary_crc."""


def summary_crc_problem(path: str | Path) -> str | None:
    """What is wrong with the summary section of a complete MCAP (None when its CRC matches, or the
    writer stored none): the footer's ``summary_crc`` covers the summary from ``summary_start`` up
    to the footer's own ``summary_offset_start`` field."""
    import struct
    import zlib

    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        if size < 8 + FOOTER_BYTES + 8:
            return None
        f.seek(size - 8 - FOOTER_BYTES)
        op, length, start, _offsets, crc = struct.unpack("<BQQQI", f.read(FOOTER_BYTES))
        if op != 0x02 or length != FOOTER_BYTES - 9:
            return f"the footer is damaged (opcode {op:#x}, length {length}); `acevis recover` rewrites it"
        if start == 0 or crc == 0:
            return None
        if not 8 <= start <= size - 8 - 4:
            return f"the footer's summary start {start} lies outside the file ({size} bytes); `acevis recover` rewrites it"
        f.seek(start)
        got = zlib.crc32(f.read(size - 8 - 4 - start))
    if got != crc:
        return (f"the summary section fails its CRC (stored {crc:08x}, computed {got:08x}) near bytes {start}-{size}: "
                "the data records read fine; `acevis recover` rewrites the summary")
    return None


def _decoder_for(scan: McapScan) -> Any:
    """``decode(raw: RawMessage)`` with protobuf decoders built from the file's own schemas."""
    from mcap_protobuf.decoder import DecoderFactory

    factory = DecoderFactory()
    by_topic: dict[str, Any] = {}
    for ch in scan.channels.values():
        sch = scan.schemas.get(ch.schema_id)
        if sch is not None and ch.message_encoding == "protobuf":
            try:
                by_topic[ch.topic] = factory.decoder_for(ch.message_encoding, sch)
            except Exception as e:  # protobuf raises TypeError/DecodeError/McapError for a damaged schema
                raise RecordFormatError(f"schema {sch.name!r} of topic {ch.topic} cannot be read ({type(e).__name__}: "
                                        f"{str(e)[:120]}); the file is damaged") from None

    def decode(raw: RawMessage) -> Any:
        fn = by_topic.get(raw.topic)
        if fn is None:
            raise RecordFormatError(f"no protobuf decoder for topic {raw.topic} ({raw.encoding})")
        try:
            return fn(raw.data)
        except Exception as e:  # a message whose bytes do not decode
            raise RecordFormatError(f"{raw.topic} at log time {raw.log_time} does not decode ({type(e).__name__}: "
                                    f"{str(e)[:120]}); the file is damaged") from None

    return decode


def depth_from_raw_image(img: Any, where: str = "depth") -> NDArray[np.float32]:
    """(H, W) float32 metres from a decoded foxglove RawImage (32FC1 metres or 16UC1 millimetres)."""
    h, w, step = int(img.height), int(img.width), int(img.step)
    dt: np.dtype[Any]
    if img.encoding == "32FC1":
        dt, bpp = np.dtype("<f4"), 4
    elif img.encoding in ("16UC1", "mono16"):
        dt, bpp = np.dtype("<u2"), 2
    else:
        raise RecordFormatError(f"{where}: unsupported depth encoding {img.encoding!r} (32FC1 or 16UC1)")
    buf = np.frombuffer(img.data, np.uint8)
    if len(buf) < h * step or step < w * bpp:
        raise RecordFormatError(f"{where}: {len(buf)} bytes for a {w}x{h} image with step {step}")
    rows = buf[: h * step].reshape(h, step)[:, : w * bpp]
    a = np.ascontiguousarray(rows).view(dt).reshape(h, w)
    if dt.kind == "u":
        return (a.astype(np.float64) / 1000.0).astype(np.float32)
    return a.astype(np.float32, copy=True)


def grids_from_voxel_grid(vg: Any, shape: tuple[int, int, int]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """(tsdf, weight) ``[i, j, k]`` float32 grids from a decoded VoxelGrid written by McapSink."""
    nx, ny, nz = shape
    fields = {f.name: int(f.offset) for f in vg.fields}
    if "tsdf" not in fields or "weight" not in fields:
        raise RecordFormatError(f"VoxelGrid without tsdf/weight fields (has {sorted(fields)})")
    cs = int(vg.cell_stride)
    buf = np.frombuffer(vg.data, np.uint8)
    if len(buf) != nx * ny * nz * cs or int(vg.row_stride) != nx * cs or int(vg.slice_stride) != nx * ny * cs:
        raise RecordFormatError(f"VoxelGrid layout does not match a {shape} grid")
    cells = buf.reshape(nz, ny, nx, cs)

    def field(off: int) -> NDArray[np.float32]:
        return np.ascontiguousarray(cells[..., off:off + 4]).view("<f4")[..., 0].transpose(2, 1, 0).astype(np.float32)

    return field(fields["tsdf"]), field(fields["weight"])


def read_episode(path: str | Path) -> Episode:
    """The :class:`Episode` recorded in an acevis ``.mcap`` (or a folder holding ``episode.mcap``)."""
    path = Path(path)
    if path.is_dir():
        path = path / "episode.mcap"
    wanted = {L.TOPIC_START, L.TOPIC_STEP, L.TOPIC_END, L.TOPIC_DEPTH, L.TOPIC_TSDF}
    scan = scan_mcap(path, wanted)
    by_topic: dict[str, list[RawMessage]] = {t: [] for t in wanted}
    for m in scan.messages:
        by_topic[m.topic].append(m)
    if not by_topic[L.TOPIC_START]:
        hint = ""
        if any(s.startswith(("sensor_msgs/", "tf2_msgs/")) for s in scan.topics.values()):
            hint = "; it looks like a ROS 2 bag: use it as a source (acevis run --source bag:PATH, BagSource)"
        raise RecordFormatError(
            f"{path}: not an acevis episode recording (no {L.TOPIC_START}; topics: "
            f"{', '.join(sorted(scan.topics)) or 'none'}){hint}"
        )
    try:
        decode = _decoder_for(scan)
    except RecordFormatError as e:
        raise RecordFormatError(f"{path}: {e}") from None

    def record(raw: RawMessage) -> tuple[dict[str, Any], list[NDArray[Any]]]:
        rec = decode(raw)
        try:
            doc = json.loads(rec.json)
        except json.JSONDecodeError as e:
            raise RecordFormatError(f"{path}: {raw.topic} at log time {raw.log_time}: bad JSON ({e})") from e
        return doc, proto.decode_arrays(rec)

    start = start_from_doc(*record(by_topic[L.TOPIC_START][0]))
    steps = []
    for raw in by_topic[L.TOPIC_STEP]:
        doc, arrays = record(raw)
        dref, tref = doc["depth_ref"], doc["tsdf_ref"]
        depth = _resolve(by_topic, dref, path, doc["step"])
        grid = _resolve(by_topic, tref, path, doc["step"])
        d = depth_from_raw_image(decode(depth), f"{path}: step {doc['step']} depth")
        tsdf, weight = grids_from_voxel_grid(decode(grid), tuple(doc["tsdf"]["shape"]))  # type: ignore[arg-type]
        steps.append(step_from_doc(doc, arrays, d, tsdf, weight))
    end = None
    if by_topic[L.TOPIC_END]:
        end = end_from_doc(*record(by_topic[L.TOPIC_END][-1]))
    return Episode(start, steps, end, path, scan.metadata, scan.truncated, scan.problem, scan.corrupt)


def _resolve(by_topic: dict[str, list[RawMessage]], ref: dict[str, Any], path: Path, step: int) -> RawMessage:
    msgs = by_topic.get(ref["topic"], [])
    i = int(ref["index"])
    if not 0 <= i < len(msgs):
        raise RecordFormatError(f"{path}: step {step} refers to message {i} on {ref['topic']}, "
                                f"which holds {len(msgs)} messages")
    return msgs[i]


def recover(src: str | Path, dst: str | Path) -> Path:
    """Rewrite a truncated MCAP (killed writer: no summary/footer) as a complete file holding every
    message that was fully written, so tools that need the summary (Rerun, Foxglove) open it."""
    from mcap.writer import CompressionType, Writer

    scan = scan_mcap(src)
    dst = Path(dst)
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile=scan.profile, library="acevis recover")
        sid_map: dict[int, int] = {}
        cid_map: dict[int, int] = {}
        for s in scan.schemas.values():
            sid_map[s.id] = w.register_schema(s.name, s.encoding, s.data)
        for c in scan.channels.values():
            cid_map[c.id] = w.register_channel(c.topic, c.message_encoding, sid_map.get(c.schema_id, 0), c.metadata)
        for m in scan.messages:
            w.add_message(cid_map[m.channel_id], m.log_time, m.data, m.publish_time)
        for name, md in scan.metadata.items():
            w.add_metadata(name, md)
        w.finish()
    return dst
