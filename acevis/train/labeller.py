"""One SAPIEN world turning scene seeds into labelled training records (the work of ``acevis datagen``).

Per scene (a seeded packed clutter, :class:`acevis.sim.world.SimWorld`) and each of
``targets_per_scene`` target objects:

1. the task frame is placed under the target's bbox (:func:`acevis.core.geometry.task_frame_for_bbox`);
2. ``grasp_views`` + ``extra_observations`` look-at cameras around it render depth at the
   evaluation resolution (640x480 by default); the noise model of the evaluation gives the noisy
   depth each view's input TSDF is fused from; every ``target_stride``-th pixel of the noise-free
   depth of a grasp view is its depth-synthesis target;
3. per grasp view, ``centres_per_view`` grasp centres from :mod:`acevis.core.centres`, the very
   sampler inference uses (the target surface seen from that view, pushed 0-4.5 cm along it, plus
   a share uniform in the bbox), with the grasp view = the camera's optical axis, each at
   ``n_angles`` in-plane angles;
4. label-preserving geometric rejection (:mod:`acevis.train.geometric`) fails the angles that
   certainly collide or cannot hold the target; of the rest, up to ``max_trials_per_centre``
   angles per centre (middle of the widest feasible run first) are tried with the floating Panda
   hand (:class:`acevis.sim.floating.FloatingHandTrials`). A centre's label is 1 if any trial
   lifted the target ("any angle succeeds");
5. the labels do not depend on the view that observes the scene, so one physics-labelled target
   serves many observations: single-view TSDFs of every rendered view and ``multi_tsdfs`` fused
   ones pair with the grasp views as the four pair types of :data:`acevis.train.dataset.PAIR_TYPES`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from numpy.typing import NDArray

from acevis.core.centres import observed_surface, sample_view_centres
from acevis.core.geometry import Bbox, CameraIntrinsics, look_at, task_frame_for_bbox, transform_points
from acevis.core.grasp import W_MAX, GraspSet, rotation_from_view_angle
from acevis.core.tsdf import TSDFVolume
from acevis.train.dataset import SceneRecord

if TYPE_CHECKING:
    from acevis.train.datagen_config import DatagenConfig


def widest_run_order(feasible: NDArray[np.bool_], k: int) -> list[int]:
    """Angle indices to try for one centre: the middle of each run of feasible angles (circular over
    the half turn), widest run first, at most ``k``."""
    n = len(feasible)
    if not feasible.any():
        return []
    if feasible.all():
        return [0, n // 2][:k] if n > 1 else [0]
    start = int(np.flatnonzero(~feasible)[0])
    runs, cur = [], []
    for j in range(1, n + 1):
        i = (start + j) % n
        if feasible[i]:
            cur.append(i)
        elif cur:
            runs.append(cur)
            cur = []
    if cur:
        runs.append(cur)
    runs.sort(key=len, reverse=True)
    return [r[len(r) // 2] for r in runs][:k]


def sample_views(rng: np.random.Generator, centre: NDArray, n: int, polar_max_deg: float,
                 distance_min: float, distance_max: float) -> NDArray[np.float64]:
    """``n`` look-at camera poses ``(n, 4, 4)`` around ``centre`` (world): azimuths spread over the
    circle, polar angle uniform in [0, polar_max], distance in [distance_min, distance_max], aim
    jittered by 1 cm."""
    az = rng.uniform(0, 2 * np.pi) + np.arange(n) * 2 * np.pi / max(n, 1) + rng.uniform(-0.3, 0.3, n)
    pol = np.deg2rad(rng.uniform(0.0, polar_max_deg, n))
    dist = rng.uniform(distance_min, distance_max, n)
    eye = centre + dist[:, None] * np.stack([np.sin(pol) * np.cos(az), np.sin(pol) * np.sin(az), np.cos(pol)], 1)
    aim = centre + rng.normal(0, 0.01, (n, 3))
    return np.stack([look_at(e, a) for e, a in zip(eye, aim, strict=True)]) if n else np.zeros((0, 4, 4))


def strided_intrinsics(intr: CameraIntrinsics, stride: int) -> CameraIntrinsics:
    """The camera of ``depth[::stride, ::stride]``: pixel (u', v') is pixel (stride u', stride v')."""
    s = int(stride)
    return CameraIntrinsics((intr.width + s - 1) // s, (intr.height + s - 1) // s, intr.fx / s, intr.fy / s,
                            intr.cx / s, intr.cy / s)


class SceneLabeller:
    """Owns one SimWorld + floating hand; turns scene seeds into :class:`SceneRecord` s."""

    def __init__(self, cfg: DatagenConfig, world: Any = None) -> None:
        """``world``: label in this :class:`~acevis.sim.world.SimWorld` (e.g. an evaluation source's,
        :mod:`acevis.train.oracle`) instead of a new one; its config's lift and pre-grasp count."""
        from acevis.sim.config import SimConfig
        from acevis.sim.floating import FloatingHandTrials, TrialTiming
        from acevis.sim.hand import SIM_GRIPPER
        from acevis.sim.world import SimWorld
        from acevis.train.geometric import RejectionBoxes

        self.cfg = cfg
        self.world = world if world is not None else SimWorld(
            SimConfig(width=cfg.width, height=cfg.height, noise=False, renderer=cfg.renderer))  # type: ignore[arg-type]
        self.trials = FloatingHandTrials(self.world, TrialTiming(lift_speed=cfg.lift_speed,
                                                                 approach_contact=cfg.approach_contact), detach_arm=True)
        self.intr: CameraIntrinsics = self.world.intrinsics
        self.target_intr = strided_intrinsics(self.intr, cfg.target_stride)
        self.boxes = RejectionBoxes.for_gripper(SIM_GRIPPER, self.world.config.pregrasp_distance)
        self.stats: dict[str, int] = {}

    def close(self) -> None:
        self.world.close()

    def _count(self, key: str, n: int = 1) -> None:
        self.stats[key] = self.stats.get(key, 0) + int(n)

    def scene(self, seed: int) -> list[SceneRecord]:
        """Labelled records for scene ``seed`` (one per target; empty if nothing is graspable)."""
        from acevis.train.geometric import sample_surface

        cfg, w = self.cfg, self.world
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0xDA7A]))
        w.reset(seed)
        objs = [o for o in w.movable_objects if o.shape.min_width < W_MAX - 0.005]
        if not objs:
            return []
        surf = {o.name: sample_surface(o.world_vertices(), o.shape.faces, cfg.surface_spacing, rng) for o in w.objects}
        all_pts = np.concatenate(list(surf.values()))
        targets = rng.choice(len(objs), size=min(cfg.targets_per_scene, len(objs)), replace=False)
        return [self._target(seed, objs[int(ti)], surf[objs[int(ti)].name], all_pts, rng) for ti in targets]

    # ------------------------------------------------------------------------------------------ stages
    def _render_views(self, T_world_task: NDArray, poses: NDArray, rng: np.random.Generator) -> tuple[list, list]:
        """Noise-free depth ``(H, W)`` and the single-view input TSDF (tsdf, weight) of each pose."""
        cfg, w = self.cfg, self.world
        clean, singles = [], []
        for T in poses:
            depth = w.render(T, self.intr, noise=False, segmentation=False).depth
            noisy = w.noise.apply(depth, rng) if cfg.noise else depth
            vol = TSDFVolume(T_world_task)
            vol.integrate(noisy, self.intr, T)
            clean.append(depth)
            singles.append((vol.tsdf.clone(), vol.weight.clone()))
        return clean, singles

    def _centres(self, T_world_task: NDArray, bbox: Bbox, T: NDArray, depth: NDArray, rng: np.random.Generator) -> NDArray:
        """Grasp centres ``(C, 3)`` world for grasp view ``T``: the inference sampler on the target
        surface this view sees (its noise-free single-view TSDF)."""
        vol = TSDFVolume(T_world_task)
        vol.integrate(depth, self.intr, T)
        gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
        return sample_view_centres(observed_surface(vol, bbox), bbox, T[None, :3, 2], self.cfg.centres_per_view, gen)[0]

    def _label(self, obj: Any, views: list[dict], target_pts: NDArray, all_pts: NDArray) -> None:
        """Geometric rejection, then physics trials (first choices of every centre of every view in
        one batch, then second choices); fills ``label, angle, width, source`` of every view."""
        from acevis.train.geometric import reject_view

        cfg = self.cfg
        for p in views:
            C = len(p["centres"])
            base = float(p["angle_base"])
            p["angles"] = base + np.arange(cfg.n_angles) * np.pi / cfg.n_angles
            p["R"] = rotation_from_view_angle(np.broadcast_to(p["v"], (C, cfg.n_angles, 3)),
                                              np.broadcast_to(p["angles"], (C, cfg.n_angles)))
            coll, empty = reject_view(p["centres"], p["v"], p["angles"], all_pts, target_pts, self.boxes)
            p["order"] = [widest_run_order(f, cfg.max_trials_per_centre) for f in ~coll & ~empty]
            p["label"] = np.zeros(C, np.uint8)
            p["angle"] = np.full(C, p["angles"][0])
            p["width"] = np.zeros(C)
            p["source"] = np.ones(C, np.uint8)
            self._count("angles_checked", C * cfg.n_angles)
            self._count("angles_collide", int(coll.sum()))
            self._count("angles_empty", int((empty & ~coll).sum()))
        for rnd in range(cfg.max_trials_per_centre):
            todo = [(vi, ci, o[rnd]) for vi, p in enumerate(views) for ci, o in enumerate(p["order"])
                    if len(o) > rnd and p["label"][ci] == 0]
            if not todo:
                break
            gs = GraspSet(np.stack([views[vi]["centres"][ci] for vi, ci, _ in todo]),
                          np.stack([views[vi]["R"][ci, ai] for vi, ci, ai in todo]),
                          np.full(len(todo), W_MAX), np.zeros(len(todo)))
            res = self.trials.run(gs, target_name=obj.name)
            self._count("physics_trials", len(todo))
            for k, (vi, ci, ai) in enumerate(todo):
                p = views[vi]
                p["source"][ci] = 0
                self._count(f"reason_{res.reasons[k]}")
                if rnd == 0 or res.success[k]:
                    p["angle"][ci] = p["angles"][ai]
                    p["width"][ci] = res.widths[k]
                if res.success[k]:
                    p["label"][ci] = 1

    def _target(self, seed: int, obj: Any, target_pts: NDArray, all_pts: NDArray, rng: np.random.Generator) -> SceneRecord:
        cfg = self.cfg
        bbox = obj.bbox()
        T_world_task = task_frame_for_bbox(bbox)
        T_task_world = np.linalg.inv(T_world_task)
        origin = T_world_task[:3, 3]
        rec = SceneRecord(seed=seed, T_world_task=T_world_task,
                          target_bbox=np.concatenate([bbox.lo - origin, bbox.hi - origin]).astype(np.float32))
        G, n_obs = cfg.grasp_views, cfg.extra_observations
        poses = sample_views(rng, bbox.center, G + n_obs, cfg.polar_max_deg, cfg.distance_min, cfg.distance_max)
        rng.shuffle(poses)  # grasp views and observation views from the same distribution
        clean, singles = self._render_views(T_world_task, poses, rng)
        views = []
        for g in range(G):
            T = poses[g]
            views.append(dict(T=T, v=T[:3, 2] / np.linalg.norm(T[:3, 2]), angle_base=rng.uniform(0, np.pi / cfg.n_angles),
                              centres=self._centres(T_world_task, bbox, T, clean[g], rng)))
        self._label(obj, views, target_pts, all_pts)
        s = cfg.target_stride
        for p, depth in zip(views, clean[:G], strict=True):
            rec.view_T_task_cam.append(T_task_world @ p["T"])
            rec.view_depth.append(depth[::s, ::s])
            rec.view_grasps.append({"centre": transform_points(T_task_world, p["centres"]), "angle": p["angle"],
                                    "width": np.clip(p["width"], 0.0, W_MAX), "label": p["label"], "source": p["source"]})
            self._count("labels", len(p["label"]))
            self._count("positives", int(p["label"].sum()))
        self._pair(rec, singles, T_world_task, rng)
        return rec

    def _pair(self, rec: SceneRecord, singles: list, T_world_task: NDArray, rng: np.random.Generator) -> None:
        """Input TSDFs and samples. Views 0..G-1 are grasp views (labelled), G.. observation-only.
        A fused TSDF is :meth:`TSDFVolume.fuse` of single-view ones (what TSDFVolume.integrate
        computes for a batch), so each view is rendered and integrated once."""
        cfg = self.cfg
        G, nv = cfg.grasp_views, len(singles)
        obs_index: dict[int, int] = {}  # rendered view -> index in rec views (-1 for observation-only)
        for vi in range(nv):
            vol = TSDFVolume.fuse(T_world_task, [singles[vi]])
            rec.tsdf_grids.append(vol.network_input()[0].numpy())
            rec.tsdf_views.append([vi] if vi < G else [])
            obs_index[vi] = len(rec.tsdf_grids) - 1
        for g in range(G):
            rec.samples.append((obs_index[g], g, 0))
            others = [j for j in range(nv) if j != g]
            for j in rng.choice(others, size=min(cfg.side_pairs, len(others)), replace=False):
                rec.samples.append((obs_index[int(j)], g, 1))
        for _ in range(cfg.multi_tsdfs if nv > 1 else 0):
            k = int(rng.integers(2, min(4, nv) + 1))
            fused = sorted(int(x) for x in rng.choice(nv, size=k, replace=False))
            vol = TSDFVolume.fuse(T_world_task, [singles[j] for j in fused])
            ti = len(rec.tsdf_grids)
            rec.tsdf_grids.append(vol.network_input()[0].numpy())
            rec.tsdf_views.append([j for j in fused if j < G])
            seen = [j for j in fused if j < G]
            unseen = [j for j in range(G) if j not in fused]
            for j in seen:
                rec.samples.append((ti, j, 2))
            for j in rng.choice(unseen, size=min(cfg.side_pairs, len(unseen)), replace=False) if unseen else []:
                rec.samples.append((ti, int(j), 3))
