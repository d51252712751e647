"""The recording's own checkpoint: found by its SHA-256 among the checkpoints shipped with acevis.

A recording of a learned policy names the file SHA-256 of the checkpoint that made it
(``EpisodeStart.checkpoint_hash``, as :func:`acevis.core.model.checkpoint.load_model` sets it).
Re-scoring it ("score all candidates", :mod:`acevis.viewer.replay`) and imagining on it
(:class:`acevis.viewer.scoring.ModelScorer`) use that checkpoint when it is one of the shipped files
(``acevis/core/model/weights/*.pt``), else the default with a line naming the missing one.
Hashes are computed once per file (and again only when its size or modification time changes).
"""

from __future__ import annotations

import hashlib
import threading
from dataclasses import dataclass
from pathlib import Path

_cache: dict[Path, tuple[int, int, str]] = {}
_lock = threading.Lock()


def weights_dir() -> Path:
    """Where the shipped checkpoints are (``acevis/core/model/weights``)."""
    from acevis.core.model.checkpoint import DEFAULT_CHECKPOINT

    return DEFAULT_CHECKPOINT.parent


def file_sha256(path: Path) -> str:
    """The file's SHA-256 (hex), cached by (path, size, mtime)."""
    st = path.stat()
    with _lock:
        hit = _cache.get(path)
        if hit is not None and hit[:2] == (st.st_size, st.st_mtime_ns):
            return hit[2]
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    digest = h.hexdigest()
    with _lock:
        _cache[path] = (st.st_size, st.st_mtime_ns, digest)
    return digest


def shipped_checkpoints(root: Path | None = None) -> dict[str, Path]:
    """SHA-256 -> path of every shipped ``.pt`` checkpoint (under ``root``, default :func:`weights_dir`)."""
    d = root or weights_dir()
    return {file_sha256(p): p for p in sorted(d.glob("*.pt"))} if d.is_dir() else {}


@dataclass(frozen=True)
class CheckpointMatch:
    """Which checkpoint to use for a recording: ``path`` (None: the default, as nothing matched or
    nothing was recorded) and ``note`` (empty when the recording's own checkpoint is used or none
    was recorded; else why the numbers may differ)."""

    path: Path | None
    note: str = ""


def recording_checkpoint(sha: str, root: Path | None = None) -> CheckpointMatch:
    """The shipped checkpoint whose SHA-256 is ``sha`` (the recording's ``checkpoint_hash``)."""
    if not sha:
        return CheckpointMatch(None)
    shipped = shipped_checkpoints(root)
    if sha in shipped:
        return CheckpointMatch(shipped[sha])
    have = ", ".join(f"{p.name} {h[:10]}" for h, p in shipped.items()) or "none"
    return CheckpointMatch(None, f"the recording's checkpoint {sha[:10]} is not among the shipped ones ({have}): "
                                 "scored with the default checkpoint, so the numbers differ from the recording's")
