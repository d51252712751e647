"""The physics oracle of a scene instance: the datagen labeller's grasp stages (centre sampling from
a view, geometric rejection, floating-hand trials; :class:`acevis.train.labeller.SceneLabeller`)
run on the very instance an evaluation episode gets, from rings of views around the target.

It answers "can this target be grasped at all, and from which side?": per ring of approach tilt
(``polar_deg`` from straight down), how many grasp centres were tried and how many lifted the
target. A hard scene family counts only when the oracle finds a successful grasp in >= 90 % of its
instances and a top-down one (approach within :data:`TOP_DOWN_MAX_DEG` of vertical) in <= 30 %
(issue 28). The views are free cameras (no arm); the trials use the source's own lift and
pre-grasp distance, so they hold the grasps to what the arm's execution requires.

Usage::

    oracle = GraspOracle(SimConfig(scenes="hard:shelf", lift_height=0.05))
    res = oracle.check(seed=1000000)   # OracleResult: per-ring tried / succeeded, any, top-down
    oracle.close()
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from acevis.core.grasp import GraspSet
    from acevis.sim.floating import ApproachContact

from acevis.core.geometry import look_at, task_frame_for_bbox

ORACLE_POLAR_DEG: tuple[float, ...] = (0.0, 15.0, 30.0, 45.0, 60.0, 75.0)
"""Approach tilts tried (degrees from straight down)."""
TOP_DOWN_MAX_DEG = 15.0
"""A grasp from a ring at most this tilted counts as top-down."""


@dataclass
class OracleResult:
    """One instance: ``tried[p]`` / ``succeeded[p]`` grasp centres of ring ``p`` (deg)."""

    seed: int
    family: str
    tried: dict[float, int] = field(default_factory=dict)
    succeeded: dict[float, int] = field(default_factory=dict)
    trials: int = 0
    seconds: float = 0.0

    @property
    def any_success(self) -> bool:
        return any(v > 0 for v in self.succeeded.values())

    @property
    def top_down_success(self) -> bool:
        return any(v > 0 for p, v in self.succeeded.items() if p <= TOP_DOWN_MAX_DEG)

    def row(self) -> dict[str, Any]:
        """A flat row for a CSV: seed, family, any, top_down, trials, seconds, ok_<p>/n_<p> per ring."""
        out: dict[str, Any] = {"seed": self.seed, "family": self.family, "any": int(self.any_success),
                               "top_down": int(self.top_down_success), "trials": self.trials,
                               "seconds": round(self.seconds, 2)}
        for p in sorted(self.tried):
            out[f"ok_{p:g}"] = self.succeeded[p]
            out[f"n_{p:g}"] = self.tried[p]
        return out


def ring_views(centre: NDArray[np.floating], polar_deg: float, n_azimuth: int, distance: float,
               azimuth0: float = 0.0) -> NDArray[np.float64]:
    """Look-at camera poses (K, 4, 4) at ``distance`` from ``centre`` (3,) on one ring: 1 view at
    polar 0, else ``n_azimuth`` evenly spaced azimuths starting at ``azimuth0`` (rad)."""
    c = np.asarray(centre, np.float64)
    th = np.deg2rad(polar_deg)
    k = 1 if polar_deg == 0 else n_azimuth
    az = azimuth0 + np.arange(k) * 2 * np.pi / k
    eyes = c + distance * np.stack([np.sin(th) * np.cos(az), np.sin(th) * np.sin(az), np.full(k, np.cos(th))], 1)
    return np.asarray(look_at(eyes, np.broadcast_to(c, eyes.shape)), np.float64).reshape(k, 4, 4)


@dataclass
class LabelledRings:
    """What :meth:`GraspOracle.label` found on one instance: the counts, the target's name, and per
    view (``ring_of[i]`` its ring, deg) the labeller's dict: ``v`` (3,) the approach (world),
    ``centres`` (C, 3) world metres, ``angle`` (C,) the in-plane angle tried last or that
    succeeded, ``label`` (C,) uint8 1 where the floating hand lifted the target."""

    result: OracleResult
    target: str
    views: list[dict[str, Any]]
    ring_of: list[float]

    def successes(self, ring: float) -> GraspSet:
        """The successful floating-hand grasps of ``ring`` (world frame), views in ring order."""
        from acevis.core.grasp import W_MAX, GraspSet, rotation_from_view_angle

        idx = [(v, int(c)) for v, p in zip(self.views, self.ring_of, strict=True) if p == ring
               for c in np.flatnonzero(v["label"])]
        if not idx:
            return GraspSet.empty()
        centres = np.stack([v["centres"][c] for v, c in idx])
        R = rotation_from_view_angle(np.stack([v["v"] for v, _ in idx]), np.array([v["angle"][c] for v, c in idx]))
        return GraspSet(centres, R, np.full(len(idx), W_MAX), np.ones(len(idx)))


class GraspOracle:
    """The labeller's grasp stages on a :class:`~acevis.sim.SimSource`'s instances (see module
    docstring). ``sim``: the evaluation's SimConfig (its scenes, lift, pre-grasp; noise is off), or
    ``source``: an open SimSource to use (one SimWorld per process; it is not closed here)."""

    def __init__(self, sim: Any = None, polar_deg: tuple[float, ...] = ORACLE_POLAR_DEG, n_azimuth: int = 8,
                 distance: float = 0.4, centres_per_view: int = 16, n_angles: int = 6,
                 max_trials_per_centre: int = 2, source: Any = None, approach_contact: ApproachContact = "fail") -> None:
        from acevis.sim import SimSource
        from acevis.train.datagen import DatagenConfig
        from acevis.train.labeller import SceneLabeller

        if (sim is None) == (source is None):
            raise ValueError("GraspOracle: give sim (a SimConfig) or source (an open SimSource), not both")
        self._owns_source = source is None
        self.source = source if source is not None else SimSource(sim.replace(noise=False))
        sim = self.source.config
        cfg = DatagenConfig(width=sim.width, height=sim.height, centres_per_view=centres_per_view, n_angles=n_angles,
                            max_trials_per_centre=max_trials_per_centre, noise=False,
                            approach_contact=approach_contact)
        self.labeller = SceneLabeller(cfg, world=self.source.world)
        self.polar_deg = tuple(float(p) for p in polar_deg)
        self.n_azimuth = int(n_azimuth)
        self.distance = float(distance)

    def check(self, seed: int) -> OracleResult:
        """Reset the source to ``seed``'s instance and try grasps from every ring."""
        return self.label(seed).result

    def label(self, seed: int) -> LabelledRings:
        """:meth:`check` with the labelled grasps kept: every view's centres, angles and labels."""

        def rings(centre: NDArray[np.floating], rng: np.random.Generator) -> Iterator[tuple[float, NDArray[np.float64]]]:
            for p in self.polar_deg:  # lazily: each ring's azimuth is drawn after the views before it (the draws' order)
                for T in ring_views(centre, p, self.n_azimuth, self.distance, float(rng.uniform(0, 2 * np.pi))):
                    yield p, T

        return self._label_poses(int(seed), rings, 0x0AC1E)

    def label_views(self, seed: int, poses: list[tuple[float, NDArray[np.float64]]], copies: int) -> LabelledRings:
        """The labeller's stages on the given grasp views of ``seed``'s instance: ``poses`` as (ring
        in deg, ``T_world_cam`` (4, 4)), each tried ``copies`` times (fresh centres and in-plane angles
        each time, so one view gets the trial budget of ``copies`` views of a ring). Its own random
        stream: the draws of :meth:`label` on the same seed are not changed."""
        return self._label_poses(int(seed), lambda _c, _r: [pt for pt in poses for _ in range(int(copies))], 0x0AC1F)

    def _label_poses(self, seed: int, poses: Any, stream: int) -> LabelledRings:
        """Reset to ``seed``, then label the views ``poses(target_centre, rng)`` yields as (ring, T)."""
        from acevis.train.geometric import sample_surface

        t0 = time.perf_counter()
        setup = self.source.reset(seed)
        w, lab = self.source.world, self.labeller
        target = w.object(setup.info["target"])
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), stream]))
        surf = {o.name: sample_surface(o.world_vertices(), o.shape.faces, lab.cfg.surface_spacing, rng) for o in w.objects}
        all_pts = np.concatenate(list(surf.values()))
        bbox = target.bbox()
        T_world_task = task_frame_for_bbox(bbox)
        views, ring_of = [], []
        for p, T in poses(bbox.center, rng):
            depth = w.render(T, lab.intr, noise=False, segmentation=False).depth
            views.append(dict(T=T, v=T[:3, 2] / np.linalg.norm(T[:3, 2]), angle_base=rng.uniform(0, np.pi / lab.cfg.n_angles),
                              centres=lab._centres(T_world_task, bbox, T, depth, rng)))
            ring_of.append(float(p))
        trials0 = lab.stats.get("physics_trials", 0)
        lab._label(target, views, surf[target.name], all_pts)
        res = OracleResult(int(seed), str(setup.info.get("scene_family", "packed")))
        for p, v in zip(ring_of, views, strict=True):
            res.tried[p] = res.tried.get(p, 0) + len(v["label"])
            res.succeeded[p] = res.succeeded.get(p, 0) + int(np.sum(v["label"]))
        res.trials = lab.stats.get("physics_trials", 0) - trials0
        res.seconds = time.perf_counter() - t0
        return LabelledRings(res, str(target.name), views, ring_of)

    def close(self) -> None:
        if self._owns_source:
            self.source.close()


__all__ = ["ORACLE_POLAR_DEG", "TOP_DOWN_MAX_DEG", "GraspOracle", "LabelledRings", "OracleResult", "ring_views"]
