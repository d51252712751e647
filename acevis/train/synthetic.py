"""A tiny analytic stand-in for ``acevis datagen``: spheres on a table, exact depth by ray casting,
labels from a geometric rule. For tests and smoke runs of the training code only (no simulator);
the shipped checkpoint is trained on SAPIEN data.

Rule: a grasp at centre ``c`` with approach ``v`` on a sphere (centre ``s``, radius ``r``) succeeds
when ``|c - s| < 0.4 r``, the sphere fits the gripper (``2 r < w_max``) and nothing else lies on the
approach ray within 10 cm; the width label is ``2 r``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from acevis.core.analytic import render_spheres
from acevis.core.geometry import Bbox, CameraIntrinsics, invert, look_at, task_frame_for_bbox
from acevis.core.grasp import W_MAX
from acevis.core.tsdf import TSDFVolume
from acevis.train.dataset import SceneRecord, pack_scenes


def _ray_blocked(c: NDArray, v: NDArray, centres: NDArray, radii: NDArray, skip: int) -> bool:
    for i, (s, r) in enumerate(zip(centres, radii, strict=True)):
        if i == skip:
            continue
        w = s - c
        t = float(np.dot(w, -v))
        if 0 < t < 0.10 and np.linalg.norm(w + t * v) < r + 0.01:
            return True
    return False


def synthetic_scene(seed: int, intr: CameraIntrinsics, n_grasps: int = 48, noise: float = 0.001) -> SceneRecord:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 5))
    radii = rng.uniform(0.02, 0.045, n)
    xy = np.array([0.45, 0.0]) + rng.uniform(-0.08, 0.08, (n, 2))
    centres = np.concatenate([xy, radii[:, None]], 1)
    target = 0
    bbox = Bbox.from_arrays(centres[target] - radii[target], centres[target] + radii[target])
    T_world_task = task_frame_for_bbox(bbox)
    T_task_world = invert(T_world_task)
    az = rng.uniform(0, 2 * np.pi) + np.array([0.0, 2.1, 4.2])
    eyes = centres[target] + 0.45 * np.stack([np.sin(0.6) * np.cos(az), np.sin(0.6) * np.sin(az), np.full(3, np.cos(0.6))], 1)
    poses = [look_at(e, centres[target]) for e in eyes]
    sc = SceneRecord(seed=seed, T_world_task=T_world_task,
                     target_bbox=np.concatenate([bbox.lo, bbox.hi]) - np.tile(T_world_task[:3, 3], 2))
    noisy = []
    for T in poses:
        d = render_spheres(intr, T, centres, radii)
        noisy.append(np.where(d > 0, d + rng.normal(0, noise, d.shape), 0).astype(np.float32))
        sc.view_T_task_cam.append(T_task_world @ T)
        sc.view_depth.append(d)
        v = T[:3, 2]
        near = centres[target] + rng.normal(0, 0.4 * radii[target] * 0.6, (n_grasps // 2, 3))
        anywhere = bbox.lo + rng.uniform(0, 1, (n_grasps - n_grasps // 2, 3)) * bbox.size
        c = np.concatenate([near, anywhere])
        lab = np.array([
            np.linalg.norm(ci - centres[target]) < 0.4 * radii[target] and 2 * radii[target] < W_MAX
            and not _ray_blocked(ci, v, centres, radii, target) for ci in c
        ], dtype=np.uint8)
        sc.view_grasps.append({
            "centre": c @ T_task_world[:3, :3].T + T_task_world[:3, 3], "angle": rng.uniform(-np.pi / 2, np.pi / 2, len(c)),
            "width": np.full(len(c), min(2 * radii[target], W_MAX)), "label": lab,
        })
    for views in ([0], [0, 1, 2]):
        vol = TSDFVolume(T_world_task)
        vol.integrate(np.stack([noisy[i] for i in views]), intr, np.stack([poses[i] for i in views]))
        sc.tsdf_grids.append(vol.network_input()[0].numpy())
        sc.tsdf_views.append(list(views))
    sc.samples = [(0, 0, 0), (0, 1, 1), (0, 2, 1), (1, 0, 2)]
    return sc


def synthetic_shard(seeds: list[int], intr: CameraIntrinsics | None = None) -> tuple[dict, dict]:
    """Shard arrays and meta for the given scene seeds (see :mod:`acevis.train.dataset`)."""
    intr = intr or CameraIntrinsics.from_fov(64, 48, 42.5)
    scenes = [synthetic_scene(s, intr) for s in seeds]
    meta = {"intrinsics": intr.to_dict(), "resolution": 40, "size": 0.30, "source": "synthetic-spheres"}
    return pack_scenes(scenes), meta
