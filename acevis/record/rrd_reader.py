"""A small reader of acevis ``.rrd`` files (Rerun 0.41 ``rerun.chunk.RrdReader``), enough to check
what a recording holds: entity paths, components, steps, depth images, images (the candidates'
quality maps, with their exact values) and scalar series.

The ``.rrd`` is for viewing; the exact data lives in the ``.mcap`` (:func:`acevis.record.open`).
"""

from __future__ import annotations

import os
import re
import struct
import subprocess
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.record import layout as L

_CONTROL = "rerun.controls.RowId"


@dataclass
class EntityData:
    """What was logged at one entity path: components -> list of (step or None, value) rows."""

    path: str
    rows: dict[str, list[tuple[int | None, Any]]] = field(default_factory=dict)
    static: bool = False

    @property
    def components(self) -> set[str]:
        return set(self.rows)

    def latest(self, component: str) -> Any:
        rows = self.rows.get(component) or []
        return rows[-1][1] if rows else None


@dataclass
class RrdContents:
    """The contents of an ``.rrd``: ``entities`` by path (:mod:`acevis.record.layout` names them),
    ``recording_id``, ``application_id``, ``has_blueprint`` and ``properties`` (``/__properties/...``
    entities as plain dicts)."""

    path: Path
    entities: dict[str, EntityData]
    recording_id: str
    application_id: str
    has_blueprint: bool
    timelines: set[str]
    verified_steps: list[int] = field(default_factory=list)
    """Steps whose digest (:data:`acevis.record.layout.RR_STEP_DIGEST`) matched what was read."""
    damaged_steps: dict[int, str] = field(default_factory=dict)
    """Steps whose digest did not match (or whose covered data is missing): step -> what differs.
    Their rows are left out of :attr:`entities`."""

    @property
    def entity_paths(self) -> set[str]:
        return set(self.entities)

    def steps(self) -> list[int]:
        """Every value of the ``step`` timeline that holds data."""
        out: set[int] = set()
        for e in self.entities.values():
            for rows in e.rows.values():
                out.update(s for s, _ in rows if s is not None)
        return sorted(out)

    def depth_image_sizes(self, entity: str = L.RR_CAMERA_DEPTH) -> dict[int, tuple[int, int]]:
        """``{step: (width, height)}`` of the depth images at ``entity`` (encoded or raw)."""
        e = self.entities.get(entity)
        if e is None:
            raise KeyError(f"{self.path}: no entity {entity}; have {sorted(self.entities)[:20]}...")
        out: dict[int, tuple[int, int]] = {}
        for step, blob in e.rows.get("EncodedDepthImage:blob", []):
            out[step if step is not None else -1] = _png_size(bytes(blob))
        for step, fmt in e.rows.get("DepthImage:format", []):
            out[step if step is not None else -1] = (int(fmt["width"]), int(fmt["height"]))
        return out

    def depth_images(self, entity: str = L.RR_CAMERA_DEPTH) -> dict[int, NDArray[np.float32]]:
        """``{step: depth (H, W) float32 metres}`` decoded from PNG or raw buffers and ``meter``."""
        e = self.entities[entity]
        meters = {s: float(v) for s, v in e.rows.get("EncodedDepthImage:meter", []) + e.rows.get("DepthImage:meter", [])}
        out: dict[int, NDArray[np.float32]] = {}
        for step, blob in e.rows.get("EncodedDepthImage:blob", []):
            raw = _decode_png16(bytes(blob))
            assert step is not None, "a blob row without a step"
            out[step] = (raw.astype(np.float64) / meters.get(step, 1.0)).astype(np.float32)
        fmts = dict(e.rows.get("DepthImage:format", []))
        for step, buf in e.rows.get("DepthImage:buffer", []):
            assert step is not None, "a buffer row without a step"
            f = fmts[step]
            dt = _channel_dtype(int(f["channel_datatype"]))
            a = np.frombuffer(bytes(buf), dt).reshape(int(f["height"]), int(f["width"]))
            out[step] = (a.astype(np.float64) / meters.get(step, 1.0)).astype(np.float32)
        return out

    def images(self, entity: str) -> dict[int, NDArray[Any]]:
        """``{step: image (H, W, C) or (H, W)}`` of the raw ``Image`` rows at ``entity`` (e.g. a
        candidate's RGBA quality map, :func:`acevis.record.layout.rr_candidate_quality`)."""
        e = self.entities[entity]
        fmts = dict(e.rows.get("Image:format", []))
        out: dict[int, NDArray[Any]] = {}
        for step, buf in e.rows.get("Image:buffer", []):
            assert step is not None, "a buffer row without a step"
            f = fmts[step]
            a = np.frombuffer(bytes(buf), _channel_dtype(int(f["channel_datatype"])))
            a = a.reshape(int(f["height"]), int(f["width"]), -1)
            out[step] = a[..., 0] if a.shape[-1] == 1 else a
        return out

    def quality_maps(self, entity: str) -> dict[int, NDArray[np.float32]]:
        """``{step: quality (H, W) float32}``, exact (NaN: no grasp projects there), from the
        ``values`` logged beside a quality-map image (shaped by the image's format)."""
        e = self.entities[entity]
        fmts = dict(e.rows.get("Image:format", []))
        out: dict[int, NDArray[np.float32]] = {}
        for step, v in e.rows.get("values", []):
            assert step is not None, "a values row without a step"
            f = fmts[step]
            out[step] = np.asarray(v, np.float32).reshape(int(f["height"]), int(f["width"]))
        return out

    def candidates(self) -> list[int]:
        """Indices of the candidate entities (:func:`acevis.record.layout.rr_candidate`) in the file."""
        return [i for i, _ in indexed_entities(self, L.rr_candidate("{i}"))]

    def scalars(self, entity: str) -> dict[int, float | list[float]]:
        """``{step: value}`` of a ``Scalars`` series (a list per step where several series share the entity)."""
        e = self.entities[entity]
        out: dict[int, float | list[float]] = {}
        for s, v in e.rows.get("Scalars:scalars", []):
            if s is not None:
                out[s] = [float(x) for x in v] if isinstance(v, list | tuple) else float(v)
        return out

    def properties(self, name: str) -> dict[str, Any]:
        """A recording property sent with ``send_property(name, AnyValues(...))``."""
        e = self.entities.get(f"{L.RR_PROPERTIES}/{name}")
        if e is None:
            return {}
        return {k: (v[-1][1][0] if isinstance(v[-1][1], list) and len(v[-1][1]) == 1 else v[-1][1])
                for k, v in e.rows.items()}


def _channel_dtype(code: int) -> Any:
    """Rerun ChannelDatatype code -> numpy dtype."""
    import rerun as rr

    name = rr.ChannelDatatype(code).name.lower()
    return np.dtype({"u8": np.uint8, "i8": np.int8, "u16": np.uint16, "i16": np.int16, "u32": np.uint32,
                     "i32": np.int32, "u64": np.uint64, "i64": np.int64, "f16": np.float16, "f32": np.float32,
                     "f64": np.float64}[name])


def _png_size(blob: bytes) -> tuple[int, int]:
    if blob[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG blob")
    w, h = struct.unpack(">II", blob[16:24])
    return int(w), int(h)


def _decode_png16(blob: bytes) -> NDArray[np.uint16]:
    try:
        import cv2

        a = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_UNCHANGED)
        if a is not None:
            return np.asarray(a, dtype=np.uint16)
    except ImportError:
        pass
    import io

    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(blob)))


RERUN_CRASH = 100
"""Exit codes from this up (and signals) mean the rerun decoder crashed rather than reported an error."""

_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def rerun_decoder_stopped(stderr: str) -> str | None:
    """The decoder error ``rerun`` logged (and exited 0 after) when a damaged message inside a frame
    made it stop reading early, e.g. ``trailing bytes in rrd stream ... position=74142``; everything
    after that point is silently left unread, so such a file must be refused. None when there is none."""
    for ln in _ANSI.sub("", stderr).splitlines():
        if " ERROR " in f" {ln} " and "re_log_encoding" in ln:
            at = re.search(r"position=(\d+)", ln)
            msg = ln.split(": ", 1)[-1].split(" is_first_header")[0].strip()
            return (f"Rerun's decoder stops at byte {at.group(1)}" if at else "Rerun's decoder stops early") + \
                f" and leaves the rest unread ({msg[:160]})"
    return None


def _rerun_refuses(path: Path) -> str | None:
    """Run ``rerun rrd verify`` on ``path`` in a child process: why the file cannot be read in this
    process (a damaged frame can make Rerun's decoder abort its process, e.g. on a huge allocation,
    or stop reading early without an error), None when it decodes to the end."""
    try:
        res = verify_rrd(path, check_footers=False)
    except (OSError, subprocess.TimeoutExpired) as e:
        return None if isinstance(e, FileNotFoundError) else f"{type(e).__name__}: {e}"
    if res.returncode >= RERUN_CRASH or res.returncode < 0:
        return f"Rerun's decoder crashes on it (exit {res.returncode}: {rerun_first_error(res.stderr)[:200]})"
    return rerun_decoder_stopped(res.stderr)


def read_rrd(path: str | Path, safe: bool = True) -> RrdContents:
    """Read every chunk of the (first) recording in an ``.rrd`` into :class:`RrdContents`, each
    step checked against its digest (damaged steps named and left out, see :func:`check_step_digests`).

    ``safe``: first let ``rerun rrd verify`` decode the file in a child process, so a frame that
    crashes Rerun's decoder, or makes it stop early and silently drop the rest, is refused
    (:class:`RecordFormatError`) instead of aborting this process or reading part of it (~0.3 s per MB)."""
    import rerun.chunk as rc

    from acevis.record.serialize import RecordFormatError

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    refused = _rerun_refuses(path) if safe else None
    if refused:
        raise RecordFormatError(f"{path}: damaged: {refused}; the .mcap beside it holds the exact data")
    try:
        return _read_rrd(path, rc)
    except RuntimeError as e:  # the decoder's own error for a damaged frame
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:200]
        raise RecordFormatError(f"{path}: damaged: {first}; `acevis recover {path}` keeps its readable frames") from None
    except RecordFormatError:
        raise
    except (TypeError, ValueError, KeyError, IndexError) as e:  # a flip that decodes into data of the wrong shape
        first = (str(e).strip().splitlines() or [""])[0][:160]
        raise RecordFormatError(f"{path}: damaged: its data does not have the layout acevis writes "
                                f"({type(e).__name__}: {first}); the .mcap beside it holds the exact data") from None


def _read_rrd(path: Path, rc: Any) -> RrdContents:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no footer" on files of killed runs
        reader = rc.RrdReader(path)
        recs = reader.recordings()
        bps = reader.blueprints()
        entities: dict[str, EntityData] = {}
        timelines: set[str] = set()
        for chunk in reader.stream():
            batch = chunk.to_record_batch()
            meta = batch.schema.metadata or {}
            ep = meta.get(b"rerun:entity_path", b"").decode()
            ent = entities.setdefault(ep, EntityData(ep))
            names = batch.schema.names
            index_cols = [n for n in names if _is_index(batch.schema.field(n))]
            timelines.update(index_cols)
            ent.static = ent.static or not index_cols
            steps = _chunk_steps(path, ep, batch)
            for n in names:
                if n == _CONTROL or n in index_cols:
                    continue
                vals = batch.column(n).to_pylist()
                rows = ent.rows.setdefault(n, [])
                for s, v in zip(steps, vals, strict=True):
                    if v is None:
                        continue
                    rows.append((s, v[0] if isinstance(v, list) and len(v) == 1 else v))
    out = RrdContents(path, entities, recs[0].recording_id if recs else "", recs[0].application_id if recs else "",
                      bool(bps), timelines)
    check_step_digests(out)
    return out


def _chunk_steps(path: Path, entity: str, batch: Any) -> list[int | None]:
    """The ``step`` of each row of a chunk (None for every row of one off the step timeline); a
    ``step`` column that is not an integer index (a flipped bit in the chunk's schema) is refused
    rather than read as data at the wrong steps."""
    import pyarrow as pa

    from acevis.record.serialize import RecordFormatError

    if "step" not in batch.schema.names:
        return [None] * batch.num_rows
    f = batch.schema.field("step")
    if not (_is_index(f) and pa.types.is_integer(f.type)):
        raise RecordFormatError(f"{path}: damaged: a chunk at {entity or '/'} has a 'step' column of {f.type} "
                                "that is not the step timeline; the .mcap beside it holds the exact data")
    return batch.column("step").to_pylist()


def _step_value(ent: EntityData | None, component: str, step: int) -> Any:
    rows = [v for s, v in (ent.rows.get(component, []) if ent else []) if s == step]
    return rows[-1] if rows else None


def indexed_entities(c: RrdContents, template: str) -> list[tuple[int, EntityData]]:
    """``(i, entity)`` of every entity matching ``template`` with ``{i}`` for an index
    (e.g. ``/world/candidates/{i}/imagined_depth``), by index."""
    head, tail = template.split("{i}")
    out = []
    for p, e in c.entities.items():
        mid = p[len(head):len(p) - len(tail)] if p.startswith(head) and p.endswith(tail) else ""
        if mid.isdigit():
            out.append((int(mid), e))
    return sorted(out, key=lambda t: t[0])


def _digest_value(c: RrdContents, entity: str, component: str, dtype: Any, step: int) -> Any:
    """What the digest part at ``entity`` (``{i}``: concatenated over the indices) holds at ``step``."""
    if "{i}" not in entity:
        return _step_value(c.entities.get(entity), component, step)
    vals = [v for _, e in indexed_entities(c, entity) if (v := _step_value(e, component, step)) is not None]
    return np.concatenate([np.asarray(v, dtype).ravel() for v in vals]) if vals else None


def check_step_digests(c: RrdContents) -> None:
    """Recompute every step's digest from what was read (:func:`acevis.record.encoding.rrd.digest_of`);
    a step that does not match, or whose data read back without its digest, is named in
    ``c.damaged_steps`` (one warning for the file) and its rows leave ``c.entities``. Recordings made
    before digests existed verify nothing."""
    from acevis.record.encoding.rrd import DIGEST_PARTS, digest_of

    dig = c.entities.get(L.RR_STEP_DIGEST)
    if dig is None:
        return
    covers = {s: str(v) for s, v in dig.rows.get("covers", []) if s is not None}
    for step, want in dig.rows.get("sha256", []):
        if step is None:
            continue
        parts: dict[str, Any] = {}
        missing = []
        for name in (covers.get(step) or "").split(","):
            if name not in DIGEST_PARTS:
                missing.append(name or "?")
                continue
            entity, component, dtype = DIGEST_PARTS[name]
            v = _digest_value(c, entity, component, dtype, step)
            if v is None:
                missing.append(name)
            else:
                parts[name] = v if name != "best_quality" else [float(v)]
        try:
            got = digest_of(parts) if not missing else ""
        except (TypeError, ValueError):
            got = ""
        if missing:
            c.damaged_steps[step] = f"no {', '.join(missing)} read back"
        elif got != str(want):
            c.damaged_steps[step] = "its depth, TSDF mesh, best quality or candidate maps differ from what was written"
        else:
            c.verified_steps.append(step)
    # a step whose data read back but whose digest did not (the flip hit the digest itself)
    known = set(c.verified_steps) | set(c.damaged_steps)
    for ent in c.entities.values():
        for rows in ent.rows.values():
            for s, _ in rows:
                if s is not None and s >= 0 and s not in known:
                    c.damaged_steps[s] = "its step digest did not read back"
                    known.add(s)
    if c.damaged_steps:
        for ent in c.entities.values():
            for comp, rows in ent.rows.items():
                ent.rows[comp] = [(s, v) for s, v in rows if s not in c.damaged_steps]
        bad = ", ".join(f"{s} ({why})" for s, why in sorted(c.damaged_steps.items()))
        warnings.warn(f"{c.path}: damaged steps left out: {bad}; the .mcap beside it holds the exact data",
                      stacklevel=3)


def _is_index(f: Any) -> bool:
    md = f.metadata or {}
    return md.get(b"rerun:kind") == b"index"


def rerun_first_error(text: str) -> str:
    """The first meaningful line of rerun's stderr (not its log noise or backtrace)."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    for ln in lines:
        if "panicked" in ln or "err=" in ln or ln.startswith("Error"):
            return ln[:300]
    return (lines[0] if lines else "no output")[:300]


def rerun_cli() -> str:
    """Path of the ``rerun`` executable next to this Python (the venv's)."""
    exe = Path(sys.executable).parent / "rerun"
    return str(exe) if exe.exists() else "rerun"


def verify_rrd(path: str | Path, check_footers: bool = True) -> subprocess.CompletedProcess[str]:
    """Run ``rerun rrd verify`` on ``path`` (``check_footers=False`` for files of killed runs)."""
    cmd = [rerun_cli(), "rrd", "verify", *([] if check_footers else ["--check-footers", "false"]), str(path)]
    env = {**os.environ, "RUST_LOG": "warn", "RUST_LOG_STYLE": "never", "NO_COLOR": "1", "RUST_BACKTRACE": "0"}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
