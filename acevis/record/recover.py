"""Recover the files of a killed (or damaged) run: a complete, readable copy of what can be read.

A run killed mid-episode leaves ``episode.mcap`` without its summary and footer (and perhaps a
half-written chunk at the end) and ``episode.rrd`` without the end-of-stream marker and footer
that ``rerun rrd verify`` requires (and perhaps a half-written frame). Recovery keeps the longest
readable prefix of each file and writes it back as a complete file:

- ``.mcap``: every record is streamed with its CRC checked (:func:`acevis.record.mcap_reader.scan_mcap`);
  the records before the first damaged or missing one are rewritten by
  :func:`acevis.record.mcap_reader.recover` with a summary, a footer and CRCs. Only a prefix is
  kept, never records after a damaged one: acevis steps refer to their depth image and TSDF by
  their index on a topic, so skipping a damaged chunk in the middle would pair a step with
  another step's data.
- ``.rrd`` (:mod:`acevis.record.recover_rrd`): the complete frames are piped through
  ``rerun rrd merge``, which re-encodes them with the end marker and footer; the result must pass
  ``rerun rrd verify``.

The original file is never changed: the copy goes beside it (``episode.mcap`` ->
``episode.recovered.mcap``), or, with ``in_place``, takes the original's name while the original
is kept as ``episode.mcap.orig``. Every outcome is a :class:`~acevis.record.recovery.Recovery` that says
what was kept (the types both recoveries share live in :mod:`acevis.record.recovery`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from acevis.record.recovery import RRD_MAGIC, RUN_FILES, RecoverError, Recovery, recovered_path


def file_kind(path: Path) -> str:
    """"mcap" or "rrd", from the file's first bytes (its suffix when it is too short to tell)."""
    with open(path, "rb") as f:
        head = f.read(8)
    if head.startswith(b"\x89MCAP"):
        return "mcap"
    if head[:4] in RRD_MAGIC:
        return "rrd"
    if len(head) < 8 and path.suffix in (".mcap", ".rrd"):
        return path.suffix[1:]
    if head.startswith(b"SQLite f"):
        raise RecoverError(f"{path}: a sqlite3 bag, not MCAP or RRD: acevis reads what sqlite can; to repair it "
                           f"use sqlite itself (sqlite3 {path.name} .recover | sqlite3 fixed.db3)")
    raise RecoverError(f"{path}: neither an MCAP nor an RRD file (it starts with {head[:8]!r})")


# -------------------------------------------------------------------------------------------------
# MCAP


@dataclass
class McapPrefix:
    """The readable prefix of an MCAP: ``kept_bytes`` up to the end of the last record that read
    whole with a good CRC, of ``size``; ``messages`` read per topic; ``complete``: it reached the
    footer."""

    kept_bytes: int
    size: int
    messages: dict[str, int]
    complete: bool

    @property
    def dropped_bytes(self) -> int:
        return self.size - self.kept_bytes


def mcap_prefix(path: str | Path) -> McapPrefix:
    """Stream ``path`` (CRCs checked, nothing kept in memory) and measure its readable prefix."""
    from mcap import records as R
    from mcap.stream_reader import StreamReader

    path = Path(path)
    end, complete = 0, False
    topics: dict[int, str] = {}
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False, emit_chunks=False, validate_crcs=True).records:
                if isinstance(rec, R.Channel):
                    topics[rec.id] = rec.topic
                elif isinstance(rec, R.Message):
                    t = topics.get(rec.channel_id, f"<channel {rec.channel_id}>")
                    counts[t] = counts.get(t, 0) + 1
                elif isinstance(rec, R.Footer):
                    complete = True
                end = f.tell()  # a chunk's records come out after the whole chunk was read and checked
        except Exception:  # noqa: BLE001 - EndOfFile, bad CRC, garbage: the prefix ends here
            pass
    return McapPrefix(end, path.stat().st_size, counts, complete)


def damage_notes(path: str | Path, count_topic: str) -> list[str]:
    """One line per damaged MCAP of a bag (``path``: an ``.mcap`` or a rosbag2 folder): how many
    messages on ``count_topic`` were read and how many bytes (from where) are dropped. Undamaged
    files and files that are not MCAP (sqlite3 bags) give nothing."""
    path = Path(path)
    notes = []
    for f in [path] if path.is_file() else sorted(path.glob("*.mcap")):
        with open(f, "rb") as fh:
            if not fh.read(8).startswith(b"\x89MCAP"):
                continue  # a sqlite3 bag (.db3): its reader says what it could not read
        pre = mcap_prefix(f)
        if pre.complete:
            continue
        n = pre.messages.get(count_topic, 0)
        cut = ("no bytes dropped: only the summary and footer are missing" if pre.dropped_bytes == 0 else
               f"the last {pre.dropped_bytes} of {pre.size} bytes (from byte {pre.kept_bytes}) are dropped")
        notes.append(f"{f}: truncated or damaged: using the {n} messages on {count_topic} before the damage; {cut}")
    return notes


def recover_mcap(src: str | Path, dst: str | Path | None = None) -> Recovery:
    """Rewrite the readable prefix of the MCAP ``src`` as a complete file at ``dst`` (default
    :func:`recovered_path`); an MCAP that is already complete is left alone (``status="complete"``)."""
    from acevis.record import layout as L
    from acevis.record.mcap_reader import read_episode, recover, scan_mcap
    from acevis.record.serialize import RecordFormatError

    src = Path(src)
    size = src.stat().st_size
    try:
        scan = scan_mcap(src)
    except RecordFormatError as e:
        raise RecoverError(f"{src}: nothing to recover: {str(e).removeprefix(f'{src}: ')}") from e
    n_depth = sum(m.schema_name in ("sensor_msgs/msg/Image", "sensor_msgs/Image") for m in scan.messages)
    is_episode = L.TOPIC_START in scan.topics
    rec = Recovery(src, "mcap", "recovered", size, size, messages=len(scan.messages),
                   depth_frames=None if is_episode or not n_depth else n_depth, problem=scan.problem)
    if not scan.truncated and not scan.corrupt:
        rec.status = "complete"
        if is_episode:
            rec.steps = _episode_steps(src, read_episode)
        return rec
    rec.kept_bytes = mcap_prefix(src).kept_bytes
    if rec.kept_bytes == size and not scan.corrupt:
        rec.problem = "the file ends after its last complete record, without summary and footer (a killed run)"
    out = Path(dst) if dst is not None else recovered_path(src)
    tmp = out.with_name(out.name + ".partial")
    try:
        recover(src, tmp)
        rec.checks = _check_mcap(tmp, len(scan.messages))
        if is_episode:
            rec.steps = _episode_steps(tmp, read_episode)
            rec.checks.append(f"acevis.record.open reads {len(rec.steps)} steps")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    rec.output = out
    return rec


def _check_mcap(path: Path, n_messages: int) -> list[str]:
    """Open ``path`` with the indexed reader (it needs the summary) and count its messages."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        n = sum(1 for _ in reader.iter_messages(log_time_order=False))
    if summary is None or summary.statistics is None:
        raise RecoverError(f"{path}: the rewritten file has no summary section")
    if n != n_messages or summary.statistics.message_count != n_messages:
        raise RecoverError(f"{path}: the rewritten file holds {n} messages "
                           f"(summary says {summary.statistics.message_count}), expected {n_messages}")
    return [f"summary + footer + CRCs ({n} messages indexed)"]


def _episode_steps(path: Path, read_episode: object) -> list[int]:
    """Steps of the acevis episode in ``path`` that read back whole (RecoverError when it does not read)."""
    from acevis.record.serialize import RecordFormatError

    try:
        ep = read_episode(path)  # type: ignore[operator]
    except (RecordFormatError, KeyError, ValueError, TypeError) as e:
        raise RecoverError(f"{path}: the episode does not read back ({str(e).removeprefix(f'{path}: ')[:200]})") from None
    return [int(s.step) for s in ep.steps]


# -------------------------------------------------------------------------------------------------
# run folders and files


def targets(path: str | Path) -> list[Path]:
    """The files to recover for ``path``: a run folder's ``episode.mcap``/``episode.rrd``, or the file."""
    p = Path(path)
    if p.is_dir():
        found = [p / n for n in RUN_FILES if (p / n).is_file()]
        if not found:
            have = ", ".join(sorted(x.name for x in p.iterdir())[:8]) or "nothing"
            raise RecoverError(f"{p}: a folder without episode.mcap or episode.rrd (it holds {have})")
        return found
    if not p.exists():
        raise RecoverError(f"{p}: no such file or folder")
    if not p.is_file():
        raise RecoverError(f"{p}: not a file or folder")
    return [p]


def recover_file(path: str | Path, in_place: bool = False) -> Recovery:
    """Recover one ``.mcap`` or ``.rrd`` (see module docstring). With ``in_place`` the copy takes
    the original's name and the original is kept as ``NAME.orig``."""
    p = Path(path)
    if p.stat().st_size == 0:
        raise RecoverError(f"{p}: the file is empty (the run was killed before it wrote anything)")
    if file_kind(p) == "mcap":
        rec = recover_mcap(p)
    else:
        from acevis.record.recover_rrd import recover_rrd

        rec = recover_rrd(p)
    if in_place and rec.output is not None:
        backup = p.with_name(p.name + ".orig")
        if backup.exists():
            raise RecoverError(f"{p}: --in-place would overwrite the earlier original {backup}; move it away first "
                               f"(the recovered copy is {rec.output})")
        os.replace(p, backup)
        os.replace(rec.output, p)
        rec.output = p
        rec.checks.append(f"original kept as {backup.name}")
    return rec
