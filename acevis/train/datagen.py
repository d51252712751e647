"""Ground-truth grasp data in SAPIEN for training the ACE-NBV model (``acevis datagen``).

For every scene (a seeded packed clutter, :class:`acevis.sim.world.SimWorld`) and each of
``targets_per_scene`` target objects:

1. the task frame is placed under the target's bbox (:func:`acevis.core.geometry.task_frame_for_bbox`);
2. ``views_per_target`` look-at cameras around it render noise-free depth + segmentation (the
   synthesis targets) and, through the depth noise model, the noisy depth the TSDFs are fused from;
3. per view, ``centres_per_view`` grasp centres (most just behind visible target surface along the
   view, the rest uniform in the bbox, as the model samples at inference) with the grasp view = the
   camera's optical axis, each with ``n_angles`` in-plane angles;
4. label-preserving geometric rejection (:mod:`acevis.train.geometric`) fails the angles that
   certainly collide or cannot hold the target; of the rest, up to ``max_trials_per_centre``
   angles per centre (middle of the widest feasible run first, VGN-style) are tried with the
   floating Panda hand (:class:`acevis.sim.floating.FloatingHandTrials`). A centre's label is 1
   if any trial lifted the target; its angle/width are those of the successful trial;
5. input TSDFs: one per view (front-observe) and ``multi_tsdfs`` fused from 2-4 views
   (multi-observe), giving the paper's three pair types in the ratio 1 : 1 : 2.

Scenes are grouped into shards of ``scenes_per_shard`` (one ``.npz`` each, see
:mod:`acevis.train.dataset`); finished shards are skipped on a rerun (resumable). Worker processes
each own one SAPIEN world.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from acevis.core.geometry import CameraIntrinsics, look_at, task_frame_for_bbox, transform_points
from acevis.core.grasp import W_MAX, GraspSet, rotation_from_view_angle
from acevis.core.tsdf import TSDFVolume
from acevis.train.dataset import SceneRecord, file_sha256, pack_scenes, shard_paths, write_shard


@dataclass
class DatagenConfig:
    """Options of ``acevis datagen``."""

    scenes: int = 100
    """Scenes in total (seeds seed .. seed + scenes - 1)."""
    seed: int = 0
    """First scene seed."""
    scenes_per_shard: int = 50
    """Scenes per shard file."""
    targets_per_scene: int = 2
    """Target objects labelled per scene (random, among the graspable ones)."""
    views_per_target: int = 6
    """Camera views around each target (grasp views and TSDF inputs)."""
    centres_per_view: int = 48
    """Grasp centres per view."""
    surface_fraction: float = 0.7
    """Share of centres placed just behind visible target surface (the rest uniform in the bbox)."""
    max_depth_in: float = 0.045
    """Surface centres lie 0 .. this far (m) behind the visible surface along the view."""
    n_angles: int = 6
    """In-plane angles per centre checked geometrically (evenly over the half turn)."""
    max_trials_per_centre: int = 2
    """Physics trials per centre at most (feasible angles, widest run first)."""
    width: int = 160
    """Rendered depth width (pixels): inputs and synthesis targets."""
    height: int = 120
    """Rendered depth height (pixels)."""
    multi_tsdfs: int = 4
    """Multi-view TSDFs per target (2-4 views fused each)."""
    polar_max_deg: float = 55.0
    """Views: largest angle from the vertical."""
    distance_min: float = 0.30
    """Views: nearest camera distance to the bbox centre (m)."""
    distance_max: float = 0.55
    """Views: farthest camera distance (m)."""
    noise: bool = True
    """Depth noise on the TSDF inputs (synthesis targets stay noise-free)."""
    surface_spacing: float = 0.0025
    """Spacing of the surface samples of the geometric rejection (m)."""
    renderer: str = "auto"
    """SAPIEN depth renderer: auto, vulkan or raycast (open3d)."""


# ---------------------------------------------------------------------------------------------- helpers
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


def sample_views(rng: np.random.Generator, centre: NDArray, n: int, cfg: DatagenConfig) -> NDArray[np.float64]:
    """``n`` look-at camera poses (n, 4, 4) around ``centre``: random azimuth, polar angle in
    [0, polar_max], distance in [distance_min, distance_max], aim jittered by 1 cm."""
    az = rng.uniform(0, 2 * np.pi) + np.arange(n) * 2 * np.pi / n + rng.uniform(-0.3, 0.3, n)
    pol = np.deg2rad(rng.uniform(0.0, cfg.polar_max_deg, n))
    dist = rng.uniform(cfg.distance_min, cfg.distance_max, n)
    eye = centre + dist[:, None] * np.stack([np.sin(pol) * np.cos(az), np.sin(pol) * np.sin(az), np.cos(pol)], 1)
    aim = centre + rng.normal(0, 0.01, (n, 3))
    return np.stack([look_at(e, a) for e, a in zip(eye, aim, strict=True)])


# ---------------------------------------------------------------------------------------------- generator
class SceneLabeller:
    """Owns one SimWorld + floating hand; turns scene seeds into :class:`SceneRecord` s."""

    def __init__(self, cfg: DatagenConfig) -> None:
        from acevis.sim.config import SimConfig
        from acevis.sim.floating import FloatingHandTrials
        from acevis.sim.hand import SIM_GRIPPER
        from acevis.sim.world import SimWorld
        from acevis.train.geometric import RejectionBoxes

        torch.set_num_threads(1)  # one core per worker: 2 threads on a busy 2-core machine run 10x slower
        self.cfg = cfg
        self.world = SimWorld(SimConfig(width=cfg.width, height=cfg.height, noise=False, renderer=cfg.renderer))  # type: ignore[arg-type]
        self.trials = FloatingHandTrials(self.world)
        self.intr: CameraIntrinsics = self.world.intrinsics
        self.boxes = RejectionBoxes.for_gripper(SIM_GRIPPER, self.world.config.pregrasp_distance)
        self.stats: dict[str, int] = {}

    def close(self) -> None:
        self.world.close()

    def _count(self, key: str, n: int = 1) -> None:
        self.stats[key] = self.stats.get(key, 0) + int(n)

    def scene(self, seed: int) -> list[SceneRecord]:
        """Labelled records for scene ``seed`` (one per target; empty if nothing is graspable)."""
        from acevis.train.geometric import reject_view, sample_surface

        cfg, w = self.cfg, self.world
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0xDA7A]))
        w.reset(seed)
        objs = [o for o in w.objects if o.shape.min_width < W_MAX - 0.005]
        if not objs:
            return []
        surf = {o.name: sample_surface(o.world_vertices(), o.shape.faces, cfg.surface_spacing, rng) for o in w.objects}
        all_pts = np.concatenate(list(surf.values()))
        targets = rng.choice(len(objs), size=min(cfg.targets_per_scene, len(objs)), replace=False)
        out = []
        for ti in targets:
            out.append(self._target(seed, objs[int(ti)], surf, all_pts, rng, reject_view))
        return out

    def _target(self, seed: int, obj: Any, surf: dict, all_pts: NDArray, rng: np.random.Generator, reject_view: Any) -> SceneRecord:
        cfg, w, intr = self.cfg, self.world, self.intr
        bbox = obj.bbox()
        T_world_task = task_frame_for_bbox(bbox)
        origin = T_world_task[:3, 3]
        rec = SceneRecord(seed=seed, T_world_task=T_world_task,
                          target_bbox=np.concatenate([bbox.lo - origin, bbox.hi - origin]).astype(np.float32))
        poses = sample_views(rng, bbox.center, cfg.views_per_target, cfg)
        dirs_cam = intr.pixel_rays().reshape(-1, 3)
        noisy_depths = []
        per_view = []
        for T in poses:
            frame = w.render(T, intr, noise=False)
            depth = frame.depth
            noisy = w.noise.apply(depth, rng) if cfg.noise else depth
            noisy_depths.append(noisy)
            v = T[:3, 2] / np.linalg.norm(T[:3, 2])
            tgt_pix = np.flatnonzero(frame.labels.reshape(-1) == obj.label)
            n_s = int(round(cfg.centres_per_view * cfg.surface_fraction)) if len(tgt_pix) else 0
            pix = rng.choice(tgt_pix, size=n_s, replace=True) if n_s else np.zeros(0, np.int64)
            s = transform_points(T, dirs_cam[pix] * depth.reshape(-1)[pix, None]) if n_s else np.zeros((0, 3))
            c_s = s + rng.uniform(0.0, cfg.max_depth_in, (n_s, 1)) * v
            lo, hi = bbox.lo - 0.005, bbox.hi + 0.005
            c_u = lo + rng.uniform(0, 1, (cfg.centres_per_view - n_s, 3)) * (hi - lo)
            centres = np.concatenate([c_s, c_u])
            base = rng.uniform(0, np.pi / cfg.n_angles)
            angles = base + np.arange(cfg.n_angles) * np.pi / cfg.n_angles  # (A,)
            A, C = cfg.n_angles, len(centres)
            R = rotation_from_view_angle(np.broadcast_to(v, (C, A, 3)), np.broadcast_to(angles, (C, A)))
            coll, empty = reject_view(centres, v, angles, all_pts, surf[obj.name], self.boxes)
            feasible = ~coll & ~empty
            self._count("angles_checked", C * A)
            self._count("angles_collide", int(coll.sum()))
            self._count("angles_empty", int((empty & ~coll).sum()))
            per_view.append(dict(T=T, v=v, depth=depth, centres=centres, angles=angles, R=R, feasible=feasible))
        # physics: first choices of every centre of every view in one batch, then second choices
        labels = [np.zeros(len(p["centres"]), np.uint8) for p in per_view]
        g_angle = [np.broadcast_to(p["angles"][0], len(p["centres"])).copy() for p in per_view]
        g_width = [np.zeros(len(p["centres"])) for p in per_view]
        source = [np.ones(len(p["centres"]), np.uint8) for p in per_view]
        orders = [[widest_run_order(f, cfg.max_trials_per_centre) for f in p["feasible"]] for p in per_view]
        for rnd in range(cfg.max_trials_per_centre):
            todo = [(vi, ci, o[rnd]) for vi, p in enumerate(per_view) for ci, o in enumerate(orders[vi])
                    if len(o) > rnd and labels[vi][ci] == 0]
            if not todo:
                break
            gs = GraspSet(
                np.stack([per_view[vi]["centres"][ci] for vi, ci, _ in todo]),
                np.stack([per_view[vi]["R"][ci, ai] for vi, ci, ai in todo]),
                np.full(len(todo), W_MAX), np.zeros(len(todo)),
            )
            res = self.trials.run(gs, target_name=obj.name)
            self._count("physics_trials", len(todo))
            for k, (vi, ci, ai) in enumerate(todo):
                source[vi][ci] = 0
                self._count(f"reason_{res.reasons[k]}")
                if rnd == 0 or res.success[k]:
                    g_angle[vi][ci] = per_view[vi]["angles"][ai]
                    g_width[vi][ci] = res.widths[k]
                if res.success[k]:
                    labels[vi][ci] = 1
        T_task_world = np.linalg.inv(T_world_task)
        for vi, p in enumerate(per_view):
            rec.view_T_task_cam.append(T_task_world @ p["T"])
            rec.view_depth.append(p["depth"])
            rec.view_grasps.append({
                "centre": transform_points(T_task_world, p["centres"]), "angle": g_angle[vi],
                "width": np.clip(g_width[vi], 0.0, W_MAX), "label": labels[vi], "source": source[vi],
            })
            self._count("labels", len(labels[vi]))
            self._count("positives", int(labels[vi].sum()))
        # TSDFs and pairs; a fused TSDF is the weight-averaged sum of single-view ones (exactly what
        # TSDFVolume.integrate computes for a batch), so each view is integrated once
        nv = len(per_view)
        singles = []
        for vi in range(nv):
            vol = TSDFVolume(T_world_task)
            vol.integrate(noisy_depths[vi], intr, per_view[vi]["T"])
            singles.append((vol.tsdf.clone(), vol.weight.clone()))
            rec.tsdf_grids.append(vol.network_input()[0].numpy())
            rec.tsdf_views.append([vi])
            rec.samples.append((vi, vi, 0))
            if nv > 1:
                other = int(rng.choice([j for j in range(nv) if j != vi]))
                rec.samples.append((vi, other, 1))
        for _ in range(cfg.multi_tsdfs if nv > 1 else 0):
            k = int(rng.integers(2, min(4, nv) + 1))
            views = sorted(int(x) for x in rng.choice(nv, size=k, replace=False))
            vol = TSDFVolume(T_world_task)
            wsum = torch.stack([singles[j][1] for j in views]).sum(0)
            tsum = torch.stack([singles[j][0] * singles[j][1] for j in views]).sum(0)
            vol.weight = wsum
            vol.tsdf = torch.where(wsum > 0, tsum / wsum.clamp(min=1.0), torch.ones_like(wsum))
            ti = len(rec.tsdf_grids)
            rec.tsdf_grids.append(vol.network_input()[0].numpy())
            rec.tsdf_views.append(views)
            for j in views:
                rec.samples.append((ti, j, 2))
        return rec


# ---------------------------------------------------------------------------------------------- shards
def sim_source_hash() -> str:
    """SHA-256 of the acevis.sim sources (provenance of the labels: the trial protocol lives there)."""
    import hashlib

    import acevis.sim

    h = hashlib.sha256()
    for p in sorted(Path(acevis.sim.__file__).parent.glob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def shard_name(i: int) -> str:
    return f"shard_{i:05d}.npz"


def _shard_seeds(cfg: DatagenConfig, i: int) -> list[int]:
    first = i * cfg.scenes_per_shard
    return [cfg.seed + s for s in range(first, min(first + cfg.scenes_per_shard, cfg.scenes))]


_LABELLER: SceneLabeller | None = None


def _worker_labeller(cfg: DatagenConfig) -> SceneLabeller:
    global _LABELLER
    if _LABELLER is None:
        _LABELLER = SceneLabeller(cfg)
    return _LABELLER


def generate_shard(cfg: DatagenConfig, out: str, i: int, progress: Any = None) -> dict[str, Any]:
    """Label the scenes of shard ``i`` and write ``out/shard_<i>.npz``; returns its stats."""
    lab = _worker_labeller(cfg)
    lab.stats = {}
    t0 = time.perf_counter()
    records: list[SceneRecord] = []
    for seed in _shard_seeds(cfg, i):
        try:
            recs = lab.scene(seed)
        except Exception as e:  # a scene that cannot be built (e.g. no valid layout): skip it, say so
            lab._count("scenes_failed")
            recs = []
            print(f"datagen: scene {seed} skipped ({type(e).__name__}: {e})", flush=True)
        records.extend(recs)
        lab._count("scenes")
        if progress is not None:
            n_labels = sum(len(g["label"]) for r in recs for g in r.view_grasps)
            progress.put(("scene", n_labels, os.getpid()))
    meta = {"intrinsics": lab.intr.to_dict(), "resolution": 40, "size": 0.30, "source": "sapien",
            "datagen": asdict(cfg), "seeds": _shard_seeds(cfg, i), "sim_source_sha256": sim_source_hash()}
    sha = ""
    if records:
        sha = write_shard(Path(out) / shard_name(i), pack_scenes(records), meta)
    stats = dict(lab.stats, shard=i, seconds=time.perf_counter() - t0, sha256=sha, records=len(records))
    return stats


def _pool_job(args: tuple) -> dict[str, Any]:
    cfg, out, i, q = args
    return generate_shard(cfg, out, i, q)


def write_manifest(out: Path, cfg: DatagenConfig, stats: dict[int, dict[str, Any]]) -> None:
    shards = []
    for p in shard_paths(out):
        i = int(p.stem.split("_")[1])
        st = stats.get(i) or {}
        shards.append({"file": p.name, "sha256": st.get("sha256") or file_sha256(p), **{k: v for k, v in st.items() if k != "sha256"}})
    man = {"config": asdict(cfg), "shards": shards, "updated": time.strftime("%Y-%m-%d %H:%M:%S")}
    tmp = out / "manifest.json.tmp"
    tmp.write_text(json.dumps(man, indent=1))
    tmp.replace(out / "manifest.json")


def run_datagen(cfg: DatagenConfig, out: str | Path, workers: int = 1, show_progress: bool = True) -> dict[str, Any]:
    """Generate the missing shards of ``out`` (resumable); returns totals incl. labels per second."""
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    old = {}
    if (out / "manifest.json").is_file():
        man = json.loads((out / "manifest.json").read_text())
        old = {int(s["file"].split("_")[1].split(".")[0]): s for s in man.get("shards", [])}
        prev = man.get("config", {})
        keep = {k: v for k, v in asdict(cfg).items() if k != "scenes"}
        diff = {k: (prev.get(k), v) for k, v in keep.items() if k in prev and prev.get(k) != v}
        if diff:
            raise ValueError(f"datagen: {out} was generated with other settings {diff}; use another --out")
    n_shards = math.ceil(cfg.scenes / cfg.scenes_per_shard)
    done = {int(p.stem.split("_")[1]) for p in shard_paths(out)}
    todo = [i for i in range(n_shards) if i not in done]
    stats: dict[int, dict[str, Any]] = dict(old)
    t0 = time.perf_counter()
    n_scenes = sum(len(_shard_seeds(cfg, i)) for i in todo)
    bar = tqdm(total=n_scenes, desc="datagen scenes", unit="scene", disable=not show_progress, dynamic_ncols=True)
    labels = 0
    if workers <= 1:
        class _Q:
            def put(self, item: tuple) -> None:
                nonlocal labels
                labels += item[1]
                bar.update(1)
                bar.set_postfix(labels=labels, per_s=f"{labels / max(time.perf_counter() - t0, 1e-9):.1f}")

        for i in todo:
            stats[i] = generate_shard(cfg, str(out), i, _Q())
            write_manifest(out, cfg, stats)
    else:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        with ctx.Manager() as mgr:
            q = mgr.Queue()
            with ctx.Pool(workers) as pool:
                res = pool.imap_unordered(_pool_job, [(cfg, str(out), i, q) for i in todo])
                remaining = len(todo)
                while remaining:
                    while not q.empty():
                        _, n, _ = q.get()
                        labels += n
                        bar.update(1)
                        bar.set_postfix(labels=labels, per_s=f"{labels / max(time.perf_counter() - t0, 1e-9):.1f}")
                    try:
                        st = res.next(timeout=1.0)
                    except mp.TimeoutError:
                        continue
                    stats[st["shard"]] = st
                    write_manifest(out, cfg, stats)
                    remaining -= 1
                while not q.empty():
                    labels += q.get()[1]
                    bar.update(1)
    bar.close()
    wall = time.perf_counter() - t0
    new = [stats[i] for i in todo if i in stats]
    tot: dict[str, Any] = {k: sum(int(s.get(k, 0)) for s in new) for k in ("labels", "positives", "physics_trials", "scenes")}
    tot.update(seconds=wall, labels_per_s=tot["labels"] / wall if wall else 0.0,
               physics_trials_per_s=tot["physics_trials"] / wall if wall else 0.0, shards_written=len(new),
               shards_skipped=len(done & set(range(n_shards))))
    reasons: dict[str, int] = {}
    for s in new:
        for k, v in s.items():
            if k.startswith("reason_") or k.startswith("angles_"):
                reasons[k] = reasons.get(k, 0) + int(v)
    tot["detail"] = reasons
    write_manifest(out, cfg, stats)
    return tot
