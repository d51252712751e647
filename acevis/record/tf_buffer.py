"""A tiny TF buffer: static and time-stamped transforms, lookups along the frame tree with
interpolation (linear translation, slerp rotation) between samples."""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import invert, make_pose
from acevis.record.transforms import quaternion_to_matrix, slerp


class TransformLookupError(LookupError):
    """A transform that the buffer cannot give (frames not connected, time out of range)."""


@dataclass
class _Edge:
    parent: str
    static: bool
    stamps: list[int] = field(default_factory=list)
    t: list[NDArray[np.float64]] = field(default_factory=list)
    q: list[NDArray[np.float64]] = field(default_factory=list)


class TFBuffer:
    """Transforms ``T_parent_child`` keyed by child frame (a tree, as tf2 requires).

    ``tolerance_ns``: how far outside its sampled time range a moving transform may be used
    (its nearest sample is then taken).
    """

    def __init__(self, tolerance_ns: int = 100_000_000) -> None:
        self.edges: dict[str, _Edge] = {}
        self.tolerance_ns = int(tolerance_ns)
        self._sorted = True

    def add(self, parent: str, child: str, translation: NDArray[np.floating], quaternion_xyzw: NDArray[np.floating],
            stamp_ns: int, static: bool) -> None:
        parent, child = parent.lstrip("/"), child.lstrip("/")
        e = self.edges.get(child)
        if e is None or (static and not e.static):
            e = self.edges[child] = _Edge(parent, static)
        elif e.parent != parent:
            raise TransformLookupError(
                f"frame {child!r} has two parents: {e.parent!r} and {parent!r} (TF must be a tree)")
        elif e.static != static and static is False:
            return  # a static transform wins over a moving one for the same edge
        if static:
            e.stamps, e.t, e.q = [int(stamp_ns)], [np.asarray(translation, float)], [np.asarray(quaternion_xyzw, float)]
            return
        e.stamps.append(int(stamp_ns))
        e.t.append(np.asarray(translation, float))
        e.q.append(np.asarray(quaternion_xyzw, float))
        if len(e.stamps) > 1 and e.stamps[-1] < e.stamps[-2]:
            self._sorted = False

    @property
    def frames(self) -> set[str]:
        return set(self.edges) | {e.parent for e in self.edges.values()}

    def _sort(self) -> None:
        if self._sorted:
            return
        for e in self.edges.values():
            order = np.argsort(e.stamps, kind="stable")
            e.stamps = [e.stamps[i] for i in order]
            e.t = [e.t[i] for i in order]
            e.q = [e.q[i] for i in order]
        self._sorted = True

    def _edge_at(self, child: str, stamp_ns: int) -> NDArray[np.float64]:
        e = self.edges[child]
        if e.static:
            return make_pose(quaternion_to_matrix(e.q[0]), e.t[0])
        s = e.stamps
        i = bisect.bisect_left(s, stamp_ns)
        if i < len(s) and s[i] == stamp_ns:
            return make_pose(quaternion_to_matrix(e.q[i]), e.t[i])
        if i == 0 or i == len(s):
            j = 0 if i == 0 else len(s) - 1
            if abs(s[j] - stamp_ns) > self.tolerance_ns:
                raise TransformLookupError(
                    f"transform {e.parent} -> {child} is not available at t={stamp_ns * 1e-9:.3f} s: its samples span "
                    f"{s[0] * 1e-9:.3f} .. {s[-1] * 1e-9:.3f} s ({len(s)} samples)")
            return make_pose(quaternion_to_matrix(e.q[j]), e.t[j])
        a = (stamp_ns - s[i - 1]) / (s[i] - s[i - 1])
        t = (1 - a) * e.t[i - 1] + a * e.t[i]
        q = slerp(e.q[i - 1], e.q[i], a)
        return make_pose(quaternion_to_matrix(q), t)

    def _chain(self, frame: str) -> list[str]:
        chain = [frame]
        seen = {frame}
        while chain[-1] in self.edges:
            p = self.edges[chain[-1]].parent
            if p in seen:
                raise TransformLookupError(f"TF loop through frame {p!r}")
            chain.append(p)
            seen.add(p)
        return chain

    def _connected(self, frame: str) -> list[str]:
        root = self._chain(frame)[-1]
        return sorted(f for f in self.frames if self._chain(f)[-1] == root)

    def lookup(self, target: str, source: str, stamp_ns: int) -> NDArray[np.float64]:
        """``T_target_source`` (4, 4) at ``stamp_ns``: maps points in ``source`` into ``target``."""
        self._sort()
        target, source = target.lstrip("/"), source.lstrip("/")
        for fr in (target, source):
            if fr not in self.frames:
                raise TransformLookupError(f"frame {fr!r} does not appear in TF; frames present: "
                                           f"{', '.join(sorted(self.frames)) or 'none'}")
        up_s, up_t = self._chain(source), self._chain(target)
        common = next((f for f in up_s if f in set(up_t)), None)
        if common is None:
            raise TransformLookupError(
                f"no transform between {target!r} and {source!r}: they are in separate TF trees "
                f"({target!r} connects to {self._connected(target)}; {source!r} connects to {self._connected(source)})")

        def to_common(chain: list[str]) -> NDArray[np.float64]:
            T = np.eye(4)
            for f in chain[: chain.index(common)]:
                T = self._edge_at(f, stamp_ns) @ T
            return T

        return invert(to_common(up_t)) @ to_common(up_s)
