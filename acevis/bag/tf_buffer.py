"""A tiny TF buffer: static and time-stamped transforms, lookups along the frame tree with
interpolation (linear translation, slerp rotation) between samples.

Time matching of a moving transform at stamp ``t`` (``tolerance_ns`` = tol, ``max_gap_ns`` = gap):

* a sample at ``t``: used as is;
* between two samples at most ``gap`` apart: interpolated;
* otherwise (before the first or after the last sample, or inside a longer gap): the nearest
  sample when it is within ``tol`` of ``t``, else :class:`TransformLookupError` (the transform is
  not available at ``t``; the caller skips that frame rather than guess its pose).

``max_gap_ns=None`` interpolates across any gap (tf2's behaviour); BagSource passes
``2 * tolerance`` so that no pose it uses is farther than the tolerance from a /tf sample.
"""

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

    ``tolerance_ns``: how far from its nearest sample a moving transform may be used when it
    cannot be interpolated; ``max_gap_ns``: the longest interval between two samples that is
    interpolated (None: any). See the module docstring.
    """

    def __init__(self, tolerance_ns: int = 100_000_000, max_gap_ns: int | None = None) -> None:
        self.edges: dict[str, _Edge] = {}
        self.tolerance_ns = int(tolerance_ns)
        self.max_gap_ns = None if max_gap_ns is None else int(max_gap_ns)
        self._sorted = True

    def add(
        self,
        parent: str,
        child: str,
        translation: NDArray[np.floating],
        quaternion_xyzw: NDArray[np.floating],
        stamp_ns: int,
        static: bool,
    ) -> None:
        parent, child = parent.lstrip("/"), child.lstrip("/")
        e = self.edges.get(child)
        if e is None or (static and not e.static):
            e = self.edges[child] = _Edge(parent, static)
        elif e.parent != parent:
            raise TransformLookupError(
                f"frame {child!r} has two parents: {e.parent!r} and {parent!r} (TF must be a tree)"
            )
        elif e.static != static and static is False:
            return  # a static transform wins over a moving one for the same edge
        if static:
            e.stamps, e.t, e.q = (
                [int(stamp_ns)],
                [np.asarray(translation, float)],
                [np.asarray(quaternion_xyzw, float)],
            )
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
                    f"{s[0] * 1e-9:.3f} .. {s[-1] * 1e-9:.3f} s ({len(s)} samples)"
                )
            return make_pose(quaternion_to_matrix(e.q[j]), e.t[j])
        if self.max_gap_ns is not None and s[i] - s[i - 1] > self.max_gap_ns:
            before, after = stamp_ns - s[i - 1], s[i] - stamp_ns
            if min(before, after) > self.tolerance_ns:
                raise TransformLookupError(
                    f"transform {e.parent} -> {child} is not available at t={stamp_ns * 1e-9:.3f} s: the nearest "
                    f"samples are {before * 1e-6:.0f} ms before and {after * 1e-6:.0f} ms after it (tolerance "
                    f"{self.tolerance_ns * 1e-6:.0f} ms)"
                )
            j = i - 1 if before <= after else i
            return make_pose(quaternion_to_matrix(e.q[j]), e.t[j])
        a = (stamp_ns - s[i - 1]) / (s[i] - s[i - 1])
        t = (1 - a) * e.t[i - 1] + a * e.t[i]
        q = slerp(e.q[i - 1], e.q[i], a)
        return make_pose(quaternion_to_matrix(q), t)

    def tree(self) -> list[tuple[str, str, bool, int, int, int]]:
        """Every edge as ``(parent, child, static, n_samples, first_ns, last_ns)``, parents first."""
        self._sort()
        depth = {f: len(self._chain(f)) for f in self.edges}
        return [
            (e.parent, c, e.static, len(e.stamps), e.stamps[0], e.stamps[-1])
            for c, e in sorted(self.edges.items(), key=lambda kv: (depth[kv[0]], kv[1].parent, kv[0]))
        ]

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
                raise TransformLookupError(
                    f"frame {fr!r} does not appear in TF; frames present: "
                    f"{', '.join(sorted(self.frames)) or 'none'}"
                )
        up_s, up_t = self._chain(source), self._chain(target)
        common = next((f for f in up_s if f in set(up_t)), None)
        if common is None:
            raise TransformLookupError(
                f"no transform between {target!r} and {source!r}: they are in separate TF trees "
                f"({target!r} connects to {self._connected(target)}; {source!r} connects to {self._connected(source)})"
            )

        def to_common(chain: list[str]) -> NDArray[np.float64]:
            T = np.eye(4)
            for f in chain[: chain.index(common)]:
                T = self._edge_at(f, stamp_ns) @ T
            return T

        return invert(to_common(up_t)) @ to_common(up_s)
