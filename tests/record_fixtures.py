"""Realistic synthetic episodes for the recording tests (no simulator, no model).

A 4 cm sphere on a table (exact analytic depth, tests/conftest.py), 640x480 depth, a 40^3 TSDF
integrated from it, 16 candidate views with 40x30 imagined depth and quality maps, 100 grasps.
"""

from __future__ import annotations

import numpy as np
from conftest import render_sphere_on_plane

from acevis.core.geometry import Bbox, CameraIntrinsics, look_at, task_frame_for_bbox
from acevis.core.grasp import GraspSet, rotation_from_view_angle
from acevis.core.records import (
    CandidateView,
    EpisodeEnd,
    EpisodeSetup,
    EpisodeStart,
    GraspOutcome,
    Observation,
    SceneObject,
    StepRecord,
    StopReason,
)
from acevis.core.tsdf import TSDFVolume
from acevis.core.views import breyer_candidate_views

CENTER = np.array([0.5, 0.0, 0.04])
RADIUS = 0.04
BBOX = Bbox.from_arrays(CENTER - RADIUS, CENTER + RADIUS)


def sphere_mesh(radius: float, n_lat: int = 8, n_lon: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere: vertices (V, 3) float32, faces (F, 3) int32."""
    th = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    v = np.concatenate([[[0, 0, 1]], ring, [[0, 0, -1]]]) * radius
    faces = []
    for j in range(n_lon):
        faces.append([0, 1 + j, 1 + (j + 1) % n_lon])
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a, b = 1 + i * n_lon + j, 1 + i * n_lon + (j + 1) % n_lon
            faces += [[a, a + n_lon, b], [b, a + n_lon, b + n_lon]]
    last = 1 + (n_lat - 1) * n_lon
    for j in range(n_lon):
        faces.append([last, 1 + (n_lat - 2) * n_lon + (j + 1) % n_lon, 1 + (n_lat - 2) * n_lon + j])
    return v.astype(np.float32), np.asarray(faces, np.int32)


def render(intr: CameraIntrinsics, T: np.ndarray) -> np.ndarray:
    return render_sphere_on_plane(intr, T, CENTER, RADIUS)


def make_grasps(rng: np.random.Generator, n: int) -> GraspSet:
    view = rng.normal(size=(n, 3)) * 0.3 + np.array([0, 0, -1.0])
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    R = rotation_from_view_angle(view, rng.uniform(-np.pi, np.pi, n))
    c = CENTER + rng.normal(scale=0.01, size=(n, 3))
    q = rng.uniform(0, 1, n)
    return GraspSet(c, R, rng.uniform(0.01, 0.08, n), q,
                    {"index": np.arange(n, dtype=np.int64), "logit": rng.normal(size=n).astype(np.float32)})


def make_episode(
    n_steps: int = 3,
    seed: int = 0,
    width: int = 640,
    height: int = 480,
    n_grasps: int = 100,
    imagined: tuple[int, int] = (40, 30),
) -> tuple[EpisodeStart, list[StepRecord], EpisodeEnd]:
    """A whole episode: ``n_steps`` steps, the last one stopping (no candidates)."""
    rng = np.random.default_rng(seed)
    intr = CameraIntrinsics.from_fov(width, height, 42.5)
    views = breyer_candidate_views(BBOX)  # (16, 4, 4)
    iw, ih = imagined
    small = intr.scaled(iw, ih)
    T0 = look_at([0.2, 0.0, 0.35], CENTER)
    v, f = sphere_mesh(RADIUS)
    setup = EpisodeSetup(
        target_bbox=BBOX, T_world_cam0=T0, intrinsics=intr, seed=seed,
        scene=[SceneObject("target_sphere", v, f, np.eye(4) @ _translation(CENTER), True),
               SceneObject("table", np.array([[0, -0.5, 0], [1, -0.5, 0], [1, 0.5, 0], [0, 0.5, 0]], np.float32),
                           np.array([[0, 1, 2], [0, 2, 3]], np.int32), np.eye(4))],
        T_world_base=_translation([0.0, 0.0, 0.0]),
        info={"scene": "sphere", "n_objects": 2, "clutter": ("packed", 1)},
    )
    start = EpisodeStart(
        episode_id=f"test{seed:04d}", policy="ace-nbv", setup=setup,
        config={"loop": {"q_max": 0.95, "t_max": 8}, "policy_config": {"views": [15.0, 30.0]}},
        versions={"numpy": np.__version__, "acevis": "0.1.0"}, checkpoint_hash="sha256:abc123",
        git_commit="deadbeef", source="sim",
    )
    vol = TSDFVolume(task_frame_for_bbox(BBOX))
    steps = []
    T = T0
    for k in range(n_steps):
        depth = render(intr, T)
        vol.integrate(depth, intr, T)
        obs = Observation(depth, intr, T.copy(), stamp=0.25 * k + 0.125)
        last = k == n_steps - 1
        cands = []
        chosen = None
        if not last:
            for i, Tv in enumerate(views):
                im = render(small, Tv)
                qm = rng.uniform(0, 1, (ih, iw)).astype(np.float32)
                qm[(im == 0) | (rng.uniform(0, 1, (ih, iw)) < 0.2)] = np.nan  # no grasp candidate projects there
                cands.append(CandidateView(Tv.copy(), float(rng.uniform(0, 1)), bool(i % 5 != 3), im, qm,
                                           {"gain": np.float32(rng.uniform()), "n_visible": int(i)}))
            reach = [i for i, c in enumerate(cands) if c.reachable]
            chosen = int(max(reach, key=lambda i: cands[i].score))
        grasps = make_grasps(rng, n_grasps)
        best = grasps.best_index()
        steps.append(StepRecord(
            step=k, observation=obs, tsdf=vol.snapshot(), grasps=grasps, best_grasp=best, candidates=cands,
            chosen=chosen, stop_reason=StopReason.QUALITY_REACHED if last else StopReason.CONTINUE,
            timings={"observe": 0.02 + 0.001 * k, "integrate": 0.0023, "detect": 0.05, "plan": 0.1},
            info={"best_quality": float(grasps.qualities[best]), "n_grasps": n_grasps, "np_scalar": np.float32(0.5),
                  "counts": np.arange(4, dtype=np.int16), "pair": (1, "a"), "nested": {"x": [1.5, None, True]}},
        ))
        if chosen is not None:
            T = cands[chosen].T_world_cam
    bg = steps[-1].grasps.best()
    end = EpisodeEnd(GraspOutcome.SUCCESS, bg, n_steps, StopReason.QUALITY_REACHED, 0.45, 1.25,
                     {"best_quality": bg.quality if bg else 0.0, "lift_height": 0.1})
    return start, steps, end


def _translation(t) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = t
    return T


def assert_same(a, b, where: str = "record") -> None:
    """Field-by-field equality of data-model objects: arrays bit-exact (dtype, shape, values; NaN
    equal to NaN), floats exact, containers and dataclasses recursively. Names the first mismatch."""
    import dataclasses
    import enum
    import math

    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b), f"{where}: {type(a).__name__} != {type(b).__name__}"
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), f"{where}: array vs {type(b).__name__}"
        assert a.dtype == b.dtype, f"{where}: dtype {a.dtype} != {b.dtype}"
        assert a.shape == b.shape, f"{where}: shape {a.shape} != {b.shape}"
        assert np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"), f"{where}: values differ"
    elif isinstance(a, np.generic):
        assert type(a) is type(b) and (a == b or (np.isnan(a) and np.isnan(b))), f"{where}: {a!r} != {b!r}"
    elif isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), f"{where}: keys {list(a)} != {list(b) if isinstance(b, dict) else b}"
        for k in a:
            assert_same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, list | tuple):
        assert type(a) is type(b) and len(a) == len(b), f"{where}: {type(a).__name__}[{len(a)}] != {b!r:.80}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, enum.Enum):
        assert a is b, f"{where}: {a} != {b}"
    elif isinstance(a, float):
        assert isinstance(b, float) and (a == b or (math.isnan(a) and math.isnan(b))), f"{where}: {a!r} != {b!r}"
    else:
        assert type(a) is type(b) and a == b, f"{where}: {a!r} != {b!r}"


def sphere_bag_views() -> tuple[Bbox, list[Observation]]:
    """Five 160x120 views around the 4 cm sphere (four on a circle, one from above), depth
    quantised to whole millimetres (what a 16UC1 bag stores), stamps 0.4 s apart: the frames the
    bag tests write."""
    from acevis.core.views import circle_views

    center, radius = np.array([0.5, 0.0, 0.04]), 0.04
    bbox = Bbox.from_arrays(center - radius, center + radius)
    intr = CameraIntrinsics.from_fov(160, 120, 42.5)
    poses = np.concatenate([circle_views(bbox, 4), look_at([0.5, 0.0, 0.4], center)[None]])
    obs = []
    for k, T in enumerate(poses):
        d = render_sphere_on_plane(intr, T, center, radius)
        obs.append(Observation((np.round(d.astype(np.float64) * 1000.0) / 1000.0).astype(np.float32), intr, T,
                               stamp=0.4 * k))
    return bbox, obs
