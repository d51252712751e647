"""Recover an ``.rrd`` cut short by a killed run (see :mod:`acevis.record.recover`).

An ``.rrd`` is a stream header (``RRF2``, version: 4 bytes, encoding options: 4 bytes) then frames
of ``kind: u64, length: u64, payload`` (little endian); kind 0 is the end-of-stream marker, which
a footer (the manifests ``rerun rrd verify`` checks) follows. A killed writer leaves neither, and
perhaps a half-written last frame. The complete frames are piped through ``rerun rrd merge``
(the ``rerun`` CLI that ships with rerun-sdk), which re-encodes them with the marker and footer.
An ``.rrd`` has no checksums: damage inside a frame that still decodes cannot be noticed (the
exact data lives in the ``.mcap``); damage that does not decode is a :class:`RecoverError`.
"""

from __future__ import annotations

import os
import struct
import subprocess
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from acevis.record.recovery import RRD_MAGIC, RecoverError, Recovery, recovered_path
from acevis.record.rrd_reader import read_rrd, rerun_cli, rerun_decoder_stopped, rerun_first_error

RRD_HEADER_BYTES = 12
"""``RRF2`` + version (4 bytes) + encoding options (4 bytes)."""
RRD_FRAME_HEADER = struct.Struct("<QQ")
"""(kind, payload length); kind 0 is the end-of-stream marker (a footer follows it)."""


@dataclass
class RrdFrames:
    """The framing of an ``.rrd``: ``kept_bytes`` up to the last complete frame, ``frames`` before
    the end marker, ``ended``: the end-of-stream marker is present, ``problem``: what cut it short."""

    kept_bytes: int
    frames: int
    ended: bool
    problem: str


def rrd_frames(path: Path) -> RrdFrames:
    """Walk the frames of an ``.rrd`` without decoding them (see the module docstring)."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(RRD_HEADER_BYTES)
        if len(head) < RRD_HEADER_BYTES or head[:4] not in RRD_MAGIC:
            raise RecoverError(f"{path}: not an RRD file (it starts with {head[:8]!r}, not RRF2)")
        off, frames = RRD_HEADER_BYTES, 0
        while off + RRD_FRAME_HEADER.size <= size:
            f.seek(off)
            kind, length = RRD_FRAME_HEADER.unpack(f.read(RRD_FRAME_HEADER.size))
            if kind == 0:
                return RrdFrames(off + RRD_FRAME_HEADER.size + length, frames, True, "")
            if off + RRD_FRAME_HEADER.size + length > size:
                return RrdFrames(off, frames, False, f"frame {frames} at byte {off} is cut short "
                                 f"({length} bytes announced, {size - off - RRD_FRAME_HEADER.size} present)")
            off += RRD_FRAME_HEADER.size + length
            frames += 1
    what = "the file ends without the end-of-stream marker and footer (a killed run)"
    if off < size:
        what = f"the file ends in a partial frame header at byte {off} (a killed run)"
    return RrdFrames(off, frames, False, what)


def _rerun(args: list[str], stdin: Any = None, timeout: float = 600.0) -> subprocess.CompletedProcess[str]:
    exe = rerun_cli()
    try:
        return subprocess.run([exe, *args], stdin=stdin, capture_output=True, text=True, timeout=timeout,  # type: ignore[arg-type]
                              env={**os.environ, "RUST_LOG": "warn", "RUST_LOG_STYLE": "never", "NO_COLOR": "1",
                                   "RUST_BACKTRACE": "0"})
    except FileNotFoundError as e:
        raise RecoverError(f"the rerun command ({exe}) is not installed: pip install rerun-sdk") from e


def recover_rrd(src: str | Path, dst: str | Path | None = None) -> Recovery:
    """Rewrite the complete frames of the ``.rrd`` ``src`` as a file that passes ``rerun rrd
    verify`` at ``dst`` (default :func:`recovered_path`); a file that already passes is left alone."""
    src = Path(src)
    size = src.stat().st_size
    fr = rrd_frames(src)
    rec = Recovery(src, "rrd", "recovered", size, fr.kept_bytes, messages=fr.frames, problem=fr.problem)
    timeout = 120.0 + size / 2e6
    whole = _rerun(["rrd", "verify", str(src)], timeout=timeout) if fr.ended else None
    stopped = rerun_decoder_stopped(whole.stderr) if whole is not None else None
    if stopped:
        raise RecoverError(f"{src}: {stopped}: the file is damaged inside a frame, not cut short; an .rrd cannot "
                           "be repaired; the exact data is in the run's .mcap (acevis view it, or recover that)")
    if whole is not None and whole.returncode == 0:
        contents = _read_checked(src, read_rrd)  # rrd verify just decoded it: no second child-process check
        rec.status, rec.kept_bytes, rec.steps = "complete", size, contents.steps()
        if contents.damaged_steps:  # framing and Rerun's own checks pass, our step digests do not
            bad = ", ".join(str(s) for s in sorted(contents.damaged_steps))
            raise RecoverError(f"{src}: steps {bad} do not match their digests (damaged inside a frame): an .rrd "
                               "cannot be repaired; the exact data is in the run's .mcap (acevis view it, or recover that)")
        return rec
    if fr.ended:
        rec.problem = "it has an end marker but fails rerun rrd verify"
    if fr.frames == 0:
        raise RecoverError(f"{src}: nothing to recover: no complete frame after the RRD header ({fr.problem})")
    out = Path(dst) if dst is not None else recovered_path(src)
    tmp = out.with_name(out.name + ".partial")
    try:
        with open(src, "rb") as f:
            prefix = _PrefixPipe(f, fr.kept_bytes)
            res = _rerun(["rrd", "merge", "-o", str(tmp)], stdin=prefix.read_end(), timeout=timeout)
            prefix.close()
        if res.returncode != 0:
            raise RecoverError(f"{src}: rerun cannot decode its first {fr.kept_bytes} bytes "
                               f"({rerun_first_error(res.stderr)}): the file is damaged inside, not only cut short; "
                               "the exact data is in the run's .mcap (recover that)")
        ver = _rerun(["rrd", "verify", str(tmp)], timeout=timeout)
        if ver.returncode != 0 or rerun_decoder_stopped(ver.stderr):
            raise RecoverError(f"{src}: the rewritten file fails rerun rrd verify ({rerun_first_error(ver.stderr)})")
        contents = _read_checked(tmp, read_rrd)
        rec.steps = contents.steps()
        if contents.damaged_steps:
            rec.checks.append(f"steps {sorted(contents.damaged_steps)} fail their digests and are left out")
        rec.checks = ["passes rerun rrd verify (end marker + footer)", f"{len(rec.steps)} steps on the step timeline",
                      *rec.checks]
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    rec.output = out
    return rec


def _read_checked(path: Path, read_rrd: Any) -> Any:
    """``read_rrd(path)`` of a file ``rerun rrd verify`` has just passed (so its child-process crash
    check is not run again), with its damage errors as RecoverError (recover raises nothing else)."""
    import warnings

    from acevis.record.serialize import RecordFormatError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # damaged steps are reported by the caller
            return read_rrd(path, safe=False)
    except RecordFormatError as e:
        raise RecoverError(str(e)) from None


class _PrefixPipe:
    """The first ``n`` bytes of an open file, fed to a child process's stdin from a thread."""

    def __init__(self, f: BinaryIO, n: int) -> None:
        self._r, self._w = os.pipe()
        self._thread = threading.Thread(target=self._feed, args=(f, n), daemon=True)
        self._thread.start()

    def _feed(self, f: BinaryIO, n: int) -> None:
        try:
            with os.fdopen(self._w, "wb") as w:
                left = n
                while left > 0:
                    buf = f.read(min(left, 1 << 20))
                    if not buf:
                        break
                    w.write(buf)
                    left -= len(buf)
        except BrokenPipeError:
            pass  # the reader stopped early; its exit status says why

    def read_end(self) -> int:
        return self._r

    def close(self) -> None:
        self._thread.join(timeout=10)
        os.close(self._r)


