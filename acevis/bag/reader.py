"""Read a rosbag2 recording without ROS: MCAP storage (files or a rosbag2 folder) and sqlite3 storage.

:func:`read_bag` returns a :class:`BagContents`: which storage it was, the topics with their types
and message counts, the raw (CDR) messages of the wanted topics in file order, and a decoder per
topic. MCAP files are streamed with :func:`acevis.record.mcap_reader.scan_mcap` (CRCs checked, a
truncated file yields what precedes the damage) and decoded with ``mcap_ros2`` from the message
definitions stored in the file. sqlite3 bags (``*.db3``, the ROS 2 Humble default; also
zstd-compressed ones) are read in place through the ``rosbags`` package's reader and decoded
with its typestore (ROS 2 Humble message definitions, plus any stored in the bag); nothing is
converted.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from acevis.record.mcap_reader import RawMessage, scan_mcap
from acevis.record.serialize import RecordFormatError


class BagError(ValueError):
    """A bag that cannot be replayed; the message names the file and the problem."""


def normalise_type(name: str) -> str:
    """``sensor_msgs/Image`` -> ``sensor_msgs/msg/Image`` (ROS 2 type names as rosbag2 stores them)."""
    parts = str(name).split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else str(name)


@dataclass
class BagContents:
    """What :func:`read_bag` found. ``topics``: topic -> message type (``pkg/msg/Type``); ``counts``:
    messages per topic (every topic when the storage says; else only the wanted ones);
    ``messages``: the wanted topics' messages in file order; ``metadata``: MCAP metadata records
    by name; ``truncated``/``problem``: the file ended early or is damaged (what was read is kept)."""

    path: Path
    storage: str
    files: list[Path]
    topics: dict[str, str]
    counts: dict[str, int]
    messages: list[RawMessage]
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = False
    problem: str = ""
    damaged: Path | None = None
    """the file in which ``problem`` was found"""
    encodings: dict[str, str] = field(default_factory=dict)
    """topic -> message (serialisation) encoding, e.g. ``cdr``"""
    _decoders: dict[str, Callable[[bytes], Any]] = field(default_factory=dict, repr=False)

    @property
    def size_bytes(self) -> int:
        return sum(f.stat().st_size for f in self.files if f.exists())

    def can_decode(self, topic: str) -> bool:
        return topic in self._decoders

    def decoder(self, topic: str) -> Callable[[bytes], Any]:
        """``decode(cdr_bytes) -> message`` for ``topic`` (attribute access as in ROS: ``msg.header.stamp.sec``)."""
        if topic not in self._decoders:
            raise BagError(
                f"{self.path}: no decoder for topic {topic} ({self.topics.get(topic, 'not in the bag')})"
            )
        return self._decoders[topic]


def bag_storage(path: Path) -> tuple[str, list[Path]]:
    """``("mcap" | "sqlite3", files)`` of a bag path: an ``.mcap`` file, a ``.db3`` file (its rosbag2
    folder is read when it has a metadata.yaml, else the file alone), or a rosbag2 folder. Raises :class:`BagError` naming what was found instead."""
    if path.is_file():
        if path.suffix == ".db3" or path.name.endswith(".db3.zstd"):
            return "sqlite3", [path]
        return "mcap", [path]
    if path.is_dir():
        files = sorted(path.glob("*.mcap"), key=lambda p: (len(p.name), p.name))
        if files:
            return "mcap", files
        db3 = sorted([*path.glob("*.db3"), *path.glob("*.db3.zstd")], key=lambda p: (len(p.name), p.name))
        if db3:
            return "sqlite3", db3
        listed = ", ".join(sorted(p.name for p in path.iterdir())[:8]) or "empty"
        raise BagError(f"{path}: a folder without .mcap or .db3 files ({listed})")
    raise BagError(f"{path}: no such file or folder")


def read_bag(
    path: str | Path, wanted: set[str] | None = None, *, allow_truncated: bool = True
) -> BagContents:
    """Read the bag at ``path`` keeping the messages on ``wanted`` topics (all when None).

    A truncated or corrupt MCAP raises :class:`BagError` unless ``allow_truncated`` (then
    ``truncated``/``problem`` say so)."""
    path = Path(path)
    storage, files = bag_storage(path)
    if storage == "mcap":
        return _read_mcap(path, files, wanted, allow_truncated)
    return _read_sqlite3(path, files, wanted)


def _mcap_counts(f: Path) -> dict[str, int] | None:
    """Messages per topic from the MCAP summary (None without one: a truncated file)."""
    from mcap.reader import make_reader

    try:
        with open(f, "rb") as fh:
            summary = make_reader(fh).get_summary()
    except Exception:  # no summary or no footer: counted from the scan instead
        return None
    if summary is None or summary.statistics is None:
        return None
    counts: dict[str, int] = {}
    for cid, n in summary.statistics.channel_message_counts.items():
        ch = summary.channels.get(cid)
        if ch is not None:
            counts[ch.topic] = counts.get(ch.topic, 0) + int(n)
    return counts


def _read_mcap(path: Path, files: list[Path], wanted: set[str] | None, allow_truncated: bool) -> BagContents:
    from mcap_ros2.decoder import DecoderFactory

    out = BagContents(path, "mcap", files, {}, {}, [])
    channels: dict[str, Any] = {}
    schemas: dict[str, Any] = {}
    summary_counts: dict[str, int] = {}
    have_summary = True
    for f in files:
        try:
            scan = scan_mcap(f, wanted)
        except RecordFormatError as e:
            raise BagError(f"{f}: not an MCAP file or corrupt from the start ({e})") from e
        if scan.truncated:
            if not allow_truncated:
                raise BagError(
                    f"{f}: the file is truncated or corrupt ({scan.problem}); {len(scan.messages)} "
                    "messages precede the damage. Pass allow_truncated=True to use them, or repair it "
                    "(mcap recover)"
                )
            out.truncated, out.problem, out.damaged = True, scan.problem, f
        out.messages += scan.messages
        out.metadata.update(scan.metadata)
        out.topics.update({t: normalise_type(s) for t, s in scan.topics.items()})
        for ch in scan.channels.values():
            channels[ch.topic] = ch
            schemas[ch.topic] = scan.schemas.get(ch.schema_id)
        c = None if scan.truncated else _mcap_counts(f)
        if c is None:
            have_summary = False
        else:
            for t, n in c.items():
                summary_counts[t] = summary_counts.get(t, 0) + n
    if path.is_dir() and (path / "metadata.yaml").exists():
        _custom_metadata(path, out.metadata)
    counted: dict[str, int] = {}
    for m in out.messages:
        counted[m.topic] = counted.get(m.topic, 0) + 1
    out.counts = summary_counts if have_summary else counted
    factory = DecoderFactory()
    for topic, ch in channels.items():
        out.encodings[topic] = ch.message_encoding
        sch = schemas[topic]
        if ch.message_encoding == "cdr" and sch is not None and (wanted is None or topic in wanted):
            try:
                fn = factory.decoder_for("cdr", sch)
            except (
                Exception
            ) as e:  # a schema mcap_ros2 cannot parse: reported as undecodable when the topic is used
                fn = None
                out.problem = out.problem or f"{topic}: message definition does not parse ({e})"
            if fn is not None:
                out._decoders[topic] = fn
    return out


def _custom_metadata(folder: Path, metadata: dict[str, dict[str, str]]) -> None:
    """metadata.yaml ``custom_data`` entries ``acevis.<key>`` -> ``metadata["acevis"][key]`` (rosbags
    reads the yaml; without rosbags, or for an unreadable yaml, nothing is added: it is optional)."""
    try:
        from rosbags.rosbag2 import Reader

        with Reader(folder) as r:
            custom = getattr(getattr(r, "storage", None), "metadata", None)
            custom = getattr(custom, "custom", None) or {}
    except Exception:
        return
    for k, v in custom.items():
        if str(k).startswith("acevis."):
            metadata.setdefault("acevis", {})[str(k)[7:]] = str(v)


def _read_sqlite3(path: Path, files: list[Path], wanted: set[str] | None) -> BagContents:
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ModuleNotFoundError as e:
        raise BagError(
            f"{path}: reading rosbag2 sqlite3 storage needs the 'rosbags' package "
            "(pip install rosbags), or convert the bag to MCAP"
        ) from e
    folder = path if path.is_dir() or not (path.parent / "metadata.yaml").exists() else path.parent
    try:
        reader = AnyReader([folder], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as e:  # rosbags' ReaderError / AnyReaderError and sqlite errors
        raise BagError(f"{folder}: not a readable rosbag2 sqlite3 bag ({type(e).__name__}: {e})") from e
    out = BagContents(folder, "sqlite3", files, {}, {}, [])
    try:
        typestore = reader.typestore
        for r in getattr(
            reader, "readers", []
        ):  # metadata.yaml custom_data "acevis.<key>" -> metadata["acevis"]
            custom = getattr(getattr(getattr(r, "storage", None), "metadata", None), "custom", None) or {}
            for k, v in custom.items():
                if str(k).startswith("acevis."):
                    out.metadata.setdefault("acevis", {})[str(k)[7:]] = str(v)
        for c in reader.connections:
            out.topics[c.topic] = normalise_type(c.msgtype)
            out.counts[c.topic] = out.counts.get(c.topic, 0) + int(c.msgcount)
            out.encodings[c.topic] = getattr(c.ext, "serialization_format", "cdr")
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for c in conns:

            def decode(data: bytes, _t: str = c.msgtype) -> Any:
                return typestore.deserialize_cdr(data, _t)

            out._decoders[c.topic] = decode
        if conns:
            for c, stamp, raw in reader.messages(connections=conns):
                out.messages.append(
                    RawMessage(
                        c.topic,
                        out.topics[c.topic],
                        out.encodings[c.topic],
                        int(stamp),
                        bytes(raw),
                        c.id,
                        int(stamp),
                    )
                )
    except Exception as e:
        raise BagError(f"{folder}: reading the sqlite3 bag failed ({type(e).__name__}: {e})") from e
    finally:
        reader.close()
    return out
