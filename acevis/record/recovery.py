"""What the recoveries of :mod:`acevis.record.recover` (MCAP, and the dispatch) and
:mod:`acevis.record.recover_rrd` share: :class:`RecoverError`, :class:`Recovery` and where a
recovered copy goes. Imports nothing else of acevis, so neither recovery imports the other's module
at import time."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

RRD_MAGIC = (b"RRF0", b"RRF1", b"RRF2")
RUN_FILES = ("episode.mcap", "episode.rrd")


class RecoverError(ValueError):
    """A file that cannot be recovered at all; the message is one line naming the file and why."""


@dataclass
class Recovery:
    """What recovering one file gave.

    source: the file read; output: the complete copy written (None when nothing was written);
    status: "recovered" (a copy was written), "complete" (the file needed nothing);
    size: bytes of ``source``; kept_bytes: bytes of ``source`` up to the end of its last complete
    record (MCAP) or frame (RRD); messages: MCAP messages or RRD frames in the output;
    steps: the acevis steps the output holds (for an MCAP: every step that reads back whole;
    for an RRD: the values of its ``step`` timeline); depth_frames: depth images of a ROS 2 bag;
    problem: what the reader hit in ``source``; checks: how the output was verified.
    """

    source: Path
    kind: str
    status: str
    size: int
    kept_bytes: int
    output: Path | None = None
    messages: int = 0
    steps: list[int] = field(default_factory=list)
    depth_frames: int | None = None
    problem: str = ""
    checks: list[str] = field(default_factory=list)

    @property
    def dropped_bytes(self) -> int:
        return self.size - self.kept_bytes

    def summary(self) -> str:
        """One line: the file, what was kept, what was dropped and where the copy went."""
        unit = "messages" if self.kind == "mcap" else "frames"
        parts = [f"{self.messages} {unit}"]
        if self.steps:
            what = "steps" if self.kind == "mcap" else "steps with data"
            parts.append(f"{len(self.steps)} {what} ({_ranges(self.steps)})")
        elif self.depth_frames is None:
            parts.append("no steps")
        if self.depth_frames is not None:
            parts.append(f"{self.depth_frames} depth frames")
        kept = ", ".join(parts)
        if self.status == "complete":
            return f"{self.source}: already complete ({kept}); nothing to recover"
        why = f" [{self.problem}]" if self.problem else ""
        return (f"{self.source} -> {self.output}: kept {kept}; dropped {self.dropped_bytes} of {self.size} bytes"
                f"{why}; {', '.join(self.checks)}")


def _ranges(xs: list[int]) -> str:
    """``[0, 1, 2, 5]`` -> ``"0-2, 5"``."""
    out: list[str] = []
    xs = sorted(xs)
    i = 0
    while i < len(xs):
        j = i
        while j + 1 < len(xs) and xs[j + 1] == xs[j] + 1:
            j += 1
        out.append(str(xs[i]) if i == j else f"{xs[i]}-{xs[j]}")
        i = j + 1
    return ", ".join(out)


def recovered_path(path: Path) -> Path:
    """Where the copy of ``path`` goes: ``episode.mcap`` -> ``episode.recovered.mcap``."""
    return path.with_name(f"{path.stem}.recovered{path.suffix}")
