"""Shared pieces of the hostile-input cases (see tests/fuzz_cases.py): the outcome of one case,
what counts as a clear error, seeded byte variants, and a small ROS 2 bag to damage."""

from __future__ import annotations

import traceback
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "recordings" / "sim-episode" / "episode.mcap"
BAD = ("unclear", "traceback", "silent", "code_exec")
KINDS = ("error", "partial", "intact", *BAD)


@dataclass
class Outcome:
    group: str
    case: str
    kind: str
    detail: str = ""


def clear(msg: str, *names: str) -> bool:
    """A one-line message that names at least one of ``names`` (all when none are given: any text)."""
    msg = msg.strip()
    return bool(msg) and "\n" not in msg and "Traceback" not in msg and (not names or any(n in msg for n in names))


def classify_error(e: BaseException, expected: tuple[type[BaseException], ...], *names: str) -> tuple[str, str]:
    if not isinstance(e, expected):
        return "traceback", "".join(traceback.format_exception_only(type(e), e)).strip()[:300]
    return ("error" if clear(str(e), *names) else "unclear"), str(e)[:300]


def variants(data: bytes, seed: int, n_cuts: int, n_flips: int) -> Iterator[tuple[str, bytes]]:
    """Seeded truncations (a few fixed tiny ones plus ``n_cuts`` random) and one-bit flips."""
    rng = np.random.default_rng(seed)
    cuts = [0, 5, 8, 40] + sorted(int(c) for c in rng.integers(41, len(data) - 1, n_cuts))
    for c in cuts[: 4 + n_cuts]:
        yield f"cut@{c}", data[:c]
    for _ in range(n_flips):
        b = bytearray(data)
        k = int(rng.integers(len(b)))
        bit = int(rng.integers(8))
        b[k] ^= 1 << bit
        yield f"flip@{k}.{bit}", bytes(b)


def _put(p: Path, data: bytes) -> Path:
    p.write_bytes(data)
    return p


@dataclass
class BagFixture:
    path: Path
    bbox: Any
    depths: list[np.ndarray]
    poses: np.ndarray


def make_bag(tmp: Path, compression: str = "none") -> BagFixture:
    """Five views of the sphere scene (whole-millimetre depth) as a ROS 2 bag, several chunks."""
    from record_fixtures import sphere_bag_views

    from acevis.bag.writer import write_bag

    bbox, obs = sphere_bag_views()
    poses = np.stack([o.T_world_cam for o in obs])
    path = write_bag(tmp / f"bag-{compression}.mcap", obs, target_bbox=bbox, compression=compression,
                     chunk_size=20_000)
    return BagFixture(path, bbox, [o.depth for o in obs], poses)


def _bag_matches(src: Any, fx: BagFixture, prefix: bool) -> bool:
    n = len(src.frames)
    if n == 0 or n > len(fx.depths) or (not prefix and n != len(fx.depths)):
        return False
    views = src.recorded_views()
    return all(np.array_equal(src.depth(i), fx.depths[i]) and np.allclose(views[i], fx.poses[i], atol=1e-9)
               for i in range(n))
