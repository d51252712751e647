"""``detector=checked``: the ACE network's grasps, kept only where the model-free detector's tests
pass on the same fused TSDF.

The network ranks grasps well but its best one sometimes closes on nothing or puts a finger into a
neighbour (``acevis scenes arm-check``: its top-1 from tilted views fails where the oracle has a
grasp); the geometric tests of :class:`acevis.core.antipodal.AntipodalDetector` (the closing line
meets the target on both sides inside its box, fingers and palm clear of observed and hidden
space, contacts antipodal within the friction cone) reject exactly those. Each grasp that passes
is re-centred between its two contacts along its closing axis and keeps the network's quality (the
calibrated success probability the stop rule reads); ``extras["geometric_quality"]`` holds the
geometric score and ``extras["index"]`` the grasp's row among the network's.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from acevis.core.geometry import Bbox
from acevis.core.grasp import GraspSet
from acevis.core.tsdf import TSDFSnapshot, TSDFVolume


class CheckedModelDetector:
    """``detect(volume, bbox, view_dir, generator) -> GraspSet`` (world frame, best first): the
    network's grasps (``inner``, a :class:`acevis.core.imagine.ModelGraspDetector`) that pass
    ``geometric``'s tests (default: :class:`~acevis.core.antipodal.AntipodalDetector` with its
    defaults); ``volume`` must be the TSDF (the tests read it), not encoded features."""

    def __init__(self, inner: Any, geometric: Any = None) -> None:
        if geometric is None:
            from acevis.core.antipodal import AntipodalDetector

            geometric = AntipodalDetector()
        self.inner = inner
        self.geometric = geometric

    @property
    def model(self) -> Any:
        return self.inner.model

    @property
    def checkpoint_hash(self) -> str:
        return str(self.inner.checkpoint_hash)

    def encode(self, volume: Any) -> Any:
        """The network's features of ``volume`` (cached by the inner detector)."""
        return self.inner.encode(volume)

    def check(self, volume: TSDFVolume | TSDFSnapshot, grasps: GraspSet, bbox: Bbox | None) -> GraspSet:
        """The grasps of ``grasps`` that pass the geometric tests on ``volume``, re-centred, with
        their own quality, best first; ``extras["index"]`` (K,) each one's row in ``grasps``."""
        if not isinstance(volume, TSDFVolume | TSDFSnapshot):
            raise TypeError(f"detector=checked needs the TSDF to check grasps on, got {type(volume).__name__}")
        if not len(grasps):
            return GraspSet.empty()
        passed = self.geometric.score(volume, grasps.poses, bbox)
        idx: NDArray[np.int64] = np.asarray(passed.extras["index"], dtype=np.int64)
        n = len(grasps)
        extras = {k: v[idx] for k, v in grasps.extras.items() if isinstance(v, np.ndarray) and len(v) == n and k != "index"}
        extras.update(index=idx, geometric_quality=passed.qualities.copy())
        out = GraspSet(passed.centers.copy(), passed.rotations.copy(), grasps.widths[idx].copy(),
                       grasps.qualities[idx].copy(), extras)
        return out.sorted()

    def detect(self, volume: TSDFVolume | TSDFSnapshot, bbox: Bbox, view_dir: NDArray[np.float64] | None,
               generator: torch.Generator) -> GraspSet:
        return self.check(volume, self.inner.detect(volume, bbox, view_dir, generator), bbox)

    def rescore(self, volume: TSDFVolume | TSDFSnapshot, grasps: GraspSet, bbox: Bbox | None = None) -> GraspSet:
        """``grasps`` judged again by the network on ``volume`` and checked there; ``extras["index"]``
        is each survivor's row in ``grasps``."""
        judged = self.inner.rescore(volume, grasps, bbox)
        out = self.check(volume, judged, bbox)
        if len(out):
            out.extras["index"] = np.asarray(judged.extras["index"], dtype=np.int64)[out.extras["index"]]
        return out


__all__ = ["CheckedModelDetector"]
