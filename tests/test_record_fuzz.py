"""Seeded, bounded fuzzing of recordings: byte flips and truncations of the sample MCAP episode.
Every variant must end in a clear error, or a partial load flagged as truncated (killed run) or
corrupt (damaged file, with the byte offset); never a silent wrong load, never a traceback from
inside a decoder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import acevis.record as record
from acevis.record.serialize import RecordFormatError

SAMPLE = Path(__file__).resolve().parents[1] / "recordings" / "sim-episode" / "episode.mcap"


def _same(a, b) -> bool:
    if len(a.steps) != len(b.steps) or (a.end is None) != (b.end is None):
        return False
    return all(np.array_equal(x.observation.depth, y.observation.depth, equal_nan=True)
               and np.array_equal(x.tsdf.tsdf, y.tsdf.tsdf) and np.array_equal(x.grasps.qualities, y.grasps.qualities)
               for x, y in zip(a.steps, b.steps, strict=True))


def _classify(path: Path, orig) -> str:
    try:
        ep = record.open(path)
    except (RecordFormatError, ValueError, OSError):
        return "error"
    if ep.corrupt:
        assert "near byte" in ep.problem
        return "corrupt"
    if ep.truncated:
        return "truncated"
    return "identical" if _same(ep, orig) else "silent"


@pytest.fixture(scope="module")
def orig():
    return record.open(SAMPLE)


def test_byte_flips_are_never_loaded_silently(tmp_path, orig):
    data = SAMPLE.read_bytes()
    rng = np.random.default_rng(20261216)
    seen: dict[str, int] = {}
    for i in range(25):
        b = bytearray(data)
        k = int(rng.integers(len(b)))
        b[k] ^= 1 << int(rng.integers(8))
        p = tmp_path / f"flip{i}.mcap"
        p.write_bytes(bytes(b))
        kind = _classify(p, orig)
        seen[kind] = seen.get(kind, 0) + 1
    assert seen.get("silent", 0) == 0, seen
    assert seen.get("corrupt", 0) >= 20, seen  # a flip inside the data is reported as corrupt


def test_truncations_are_incomplete_not_corrupt(tmp_path, orig):
    data = SAMPLE.read_bytes()
    rng = np.random.default_rng(7)
    for i, cut in enumerate(sorted(rng.integers(2000, len(data) - 10, 8).tolist())):
        p = tmp_path / f"cut{i}.mcap"
        p.write_bytes(data[:cut])
        ep = record.open(p)
        assert ep.truncated and not ep.corrupt and not ep.complete, (cut, ep.problem)
        assert len(ep.steps) <= len(orig.steps)
        for x, y in zip(ep.steps, orig.steps, strict=False):  # what was read is what was written
            np.testing.assert_array_equal(x.observation.depth, y.observation.depth)
    p = tmp_path / "tiny.mcap"
    p.write_bytes(data[:5])
    with pytest.raises(RecordFormatError, match="not an MCAP file"):
        record.open(p)
