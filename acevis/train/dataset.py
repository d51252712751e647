"""The ground-truth grasp dataset: shard files on disk and the in-memory view the trainer samples.

A dataset is a directory of shards ``shard_00000.npz`` ... (``np.savez_compressed``) plus
``manifest.json`` (per-shard SHA-256, counts, the datagen config). Each shard holds whole scenes;
indices inside a shard are local to it. Frames: every pose and point is in the scene's *task frame*
(the TSDF cube's lower corner, axis-aligned with the world; metres), ``T_world_task`` is stored.

Arrays of one shard (``Ns`` scenes, ``Nt`` TSDFs, ``Nv`` views, ``Ng`` grasps, ``S`` samples)::

    scene_seed (Ns,) int64            scene_T_world_task (Ns, 4, 4) float64
    scene_target_bbox (Ns, 6) float32 target bbox (lo, hi) in the task frame
    tsdf_grid (Nt, R, R, R) uint8     network input (TSDFVolume.network_input(), noisy depth) x 255,
                                      rounded (0 = free or unobserved; version-1 shards: float16)
    tsdf_scene (Nt,) int32            tsdf_views (Nt, 8) int16   views fused into it (-1 = none)
    view_T_task_cam (Nv, 4, 4) float32   OpenCV camera; grasp view = its +z axis
    view_scene (Nv,) int32            view_depth (Nv, h, w) float16 metres, noise-free (0 = none)
    view_grasp_start (Nv + 1,) int64  grasps of view v: [start[v], start[v+1])
    grasp_centre (Ng, 3) float32      grasp_angle (Ng,) float32 (in-plane, rad, see core.grasp)
    grasp_width (Ng,) float32 m       grasp_label (Ng,) uint8 (1 success)
    grasp_source (Ng,) uint8          0 physics trial, 1 geometric rejection (label-preserving)
    sample_tsdf (S,) int32            sample_view (S,) int32     sample_type (S,) uint8
    meta: JSON string (intrinsics of view_depth, resolution, size, version, ...)

A *sample* pairs an input TSDF with a grasp view: its grasps and its ground-truth depth image.
``sample_type``: 0 front-observe-front-grasp, 1 front-observe-side-grasp, 2 multi-observe-front-grasp,
3 multi-observe-side-grasp (the grasp view was not fused: what the NBV planner imagines).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import CameraIntrinsics

SHARD_VERSION = 2
READABLE_VERSIONS = (1, 2)
PAIR_TYPES = ("front-observe-front-grasp", "front-observe-side-grasp", "multi-observe-front-grasp",
              "multi-observe-side-grasp")
GRID_SCALE = 255.0
"""uint8 grids hold round(network input x GRID_SCALE); near-surface values are >= 0.01, so >= 3."""


def quantise_grid(grid: NDArray[np.floating]) -> NDArray[np.uint8]:
    """Network-input grid (values in [0, 1]) -> uint8 (error <= 0.002, compresses ~10x)."""
    return np.clip(np.rint(np.asarray(grid, np.float32) * GRID_SCALE), 0, 255).astype(np.uint8)


def dequantise_grid(grid: NDArray) -> NDArray[np.float32]:
    """The stored grid as float32 network input (uint8 from version 2, float16 before)."""
    g = np.asarray(grid)
    return g.astype(np.float32) / GRID_SCALE if g.dtype == np.uint8 else g.astype(np.float32)
MAX_FUSED = 8

_INDEX_FIELDS = {  # field -> the table it indexes (offset when shards are concatenated)
    "tsdf_scene": "scene", "view_scene": "scene", "sample_tsdf": "tsdf", "sample_view": "view",
}


class DatasetError(ValueError):
    """A shard or dataset directory that cannot be used (names the file and field)."""


@dataclass
class SceneRecord:
    """Everything datagen produced for one scene, before it is packed into a shard (task frame)."""

    seed: int
    T_world_task: NDArray[np.float64]
    target_bbox: NDArray[np.float32]  # (6,)
    tsdf_grids: list[NDArray[np.float32]] = field(default_factory=list)  # (R, R, R) each
    tsdf_views: list[list[int]] = field(default_factory=list)  # local view indices fused
    view_T_task_cam: list[NDArray[np.float64]] = field(default_factory=list)
    view_depth: list[NDArray[np.float32]] = field(default_factory=list)
    view_grasps: list[dict[str, NDArray]] = field(default_factory=list)  # centre, angle, width, label, source
    samples: list[tuple[int, int, int]] = field(default_factory=list)  # (tsdf, view, type) local


def pack_scenes(scenes: list[SceneRecord]) -> dict[str, NDArray]:
    """Concatenate scene records into shard arrays (see the module docstring)."""
    out: dict[str, list] = {k: [] for k in (
        "scene_seed", "scene_T_world_task", "scene_target_bbox", "tsdf_grid", "tsdf_scene", "tsdf_views",
        "view_T_task_cam", "view_scene", "view_depth", "grasp_centre", "grasp_angle", "grasp_width",
        "grasp_label", "grasp_source", "sample_tsdf", "sample_view", "sample_type")}
    starts = [0]
    nt = nv = 0
    for si, sc in enumerate(scenes):
        out["scene_seed"].append(sc.seed)
        out["scene_T_world_task"].append(np.asarray(sc.T_world_task, np.float64))
        out["scene_target_bbox"].append(np.asarray(sc.target_bbox, np.float32).reshape(6))
        for g, views in zip(sc.tsdf_grids, sc.tsdf_views, strict=True):
            out["tsdf_grid"].append(quantise_grid(g))
            out["tsdf_scene"].append(si)
            row = np.full(MAX_FUSED, -1, np.int16)
            vv = [nv + v for v in views][:MAX_FUSED]
            row[: len(vv)] = vv
            out["tsdf_views"].append(row)
        for T, d, gr in zip(sc.view_T_task_cam, sc.view_depth, sc.view_grasps, strict=True):
            out["view_T_task_cam"].append(np.asarray(T, np.float32))
            out["view_scene"].append(si)
            out["view_depth"].append(np.asarray(d, np.float16))
            n = len(gr["label"])
            starts.append(starts[-1] + n)
            out["grasp_centre"].append(np.asarray(gr["centre"], np.float32).reshape(n, 3))
            out["grasp_angle"].append(np.asarray(gr["angle"], np.float32).reshape(n))
            out["grasp_width"].append(np.asarray(gr["width"], np.float32).reshape(n))
            out["grasp_label"].append(np.asarray(gr["label"], np.uint8).reshape(n))
            out["grasp_source"].append(np.asarray(gr.get("source", np.zeros(n)), np.uint8).reshape(n))
        for t, v, ty in sc.samples:
            out["sample_tsdf"].append(nt + t)
            out["sample_view"].append(nv + v)
            out["sample_type"].append(ty)
        nt += len(sc.tsdf_grids)
        nv += len(sc.view_T_task_cam)
    arrays: dict[str, NDArray] = {}
    dtypes = {"scene_seed": np.int64, "tsdf_scene": np.int32, "view_scene": np.int32, "sample_tsdf": np.int32,
              "sample_view": np.int32, "sample_type": np.uint8}
    for k, vals in out.items():
        if k.startswith("grasp_"):
            arrays[k] = np.concatenate(vals) if vals else np.zeros((0, 3) if k == "grasp_centre" else (0,), np.float32)
        elif k in dtypes:
            arrays[k] = np.asarray(vals, dtype=dtypes[k])
        else:
            arrays[k] = np.stack(vals) if vals else np.zeros((0,))
    arrays["view_grasp_start"] = np.asarray(starts, np.int64)
    return arrays


def shard_bytes(arrays: dict[str, NDArray], meta: dict[str, Any]) -> bytes:
    """The ``.npz`` file of one shard, in memory (``np.savez_compressed``)."""
    import io

    buf = io.BytesIO()
    m = dict(meta, version=SHARD_VERSION)
    np.savez_compressed(buf, meta=np.asarray(json.dumps(m)), **arrays)  # type: ignore[arg-type]
    return buf.getvalue()


def write_shard_bytes(path: str | Path, payload: bytes) -> str:
    """Write a shard file atomically (``.tmp`` then rename); returns its SHA-256."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    tmp.write_bytes(payload)
    tmp.replace(path)
    return hashlib.sha256(payload).hexdigest()


def write_shard(path: str | Path, arrays: dict[str, NDArray], meta: dict[str, Any]) -> str:
    """Write one shard atomically; returns its SHA-256."""
    return write_shard_bytes(path, shard_bytes(arrays, meta))


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


REQUIRED = ("scene_seed", "scene_T_world_task", "scene_target_bbox", "tsdf_grid", "tsdf_scene", "view_T_task_cam",
            "view_scene", "view_depth", "view_grasp_start", "grasp_centre", "grasp_angle", "grasp_width",
            "grasp_label", "sample_tsdf", "sample_view", "sample_type")


def read_shard(path: str | Path) -> tuple[dict[str, NDArray], dict[str, Any]]:
    """Arrays and meta of one shard; :class:`DatasetError` names the file and the missing field."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as e:
        raise DatasetError(f"shard {path}: cannot be read ({type(e).__name__}: {e})") from e
    missing = [k for k in REQUIRED + ("meta",) if k not in arrays]
    if missing:
        raise DatasetError(f"shard {path}: missing field(s) {missing}")
    meta = json.loads(str(arrays.pop("meta")))
    if meta.get("version") not in READABLE_VERSIONS:
        raise DatasetError(f"shard {path}: version {meta.get('version')!r}, this acevis reads {READABLE_VERSIONS}")
    if "grasp_source" not in arrays:
        arrays["grasp_source"] = np.zeros(len(arrays["grasp_label"]), np.uint8)
    return arrays, meta


def shard_paths(root: str | Path) -> list[Path]:
    root = Path(root)
    return sorted(p for p in root.glob("shard_*.npz") if ".tmp" not in p.name)


def dataset_hash(root: str | Path) -> str:
    """SHA-256 over the shards' names and contents (what a checkpoint records as its data)."""
    h = hashlib.sha256()
    for p in shard_paths(root):
        h.update(p.name.encode())
        h.update(file_sha256(p).encode())
    return h.hexdigest()


class GraspDataset:
    """All shards of a directory concatenated in memory (indices made global).

    Attributes are the shard arrays (module docstring); ``intrinsics`` is the camera of
    ``view_depth``; ``size``/``resolution`` describe the TSDF cube.
    """

    scene_seed: NDArray[np.int64]
    scene_T_world_task: NDArray[np.float64]
    scene_target_bbox: NDArray[np.float32]
    tsdf_grid: NDArray[np.uint8]
    tsdf_scene: NDArray[np.int32]
    tsdf_views: NDArray[np.int16]
    view_T_task_cam: NDArray[np.float32]
    view_scene: NDArray[np.int32]
    view_depth: NDArray[np.float16]
    view_grasp_start: NDArray[np.int64]
    grasp_centre: NDArray[np.float32]
    grasp_angle: NDArray[np.float32]
    grasp_width: NDArray[np.float32]
    grasp_label: NDArray[np.uint8]
    grasp_source: NDArray[np.uint8]
    sample_tsdf: NDArray[np.int32]
    sample_view: NDArray[np.int32]
    sample_type: NDArray[np.uint8]

    def __init__(self, arrays: dict[str, NDArray], meta: dict[str, Any]) -> None:
        self.arrays = arrays
        self.meta = meta
        for k, v in arrays.items():
            setattr(self, k, v)
        self.intrinsics = CameraIntrinsics.from_dict(meta["intrinsics"])
        self.size = float(meta.get("size", 0.30))
        self.resolution = int(meta.get("resolution", 40))
        if tuple(self.view_depth.shape[1:]) != (self.intrinsics.height, self.intrinsics.width):
            raise DatasetError(f"dataset: view_depth {self.view_depth.shape[1:]} does not match its intrinsics "
                               f"({self.intrinsics.height}, {self.intrinsics.width})")

    @staticmethod
    def load(root: str | Path, max_shards: int | None = None) -> GraspDataset:
        paths = shard_paths(root)[:max_shards]
        if not paths:
            raise DatasetError(f"dataset {root}: no shard_*.npz files (run `acevis datagen --out {root}` first)")
        parts = [read_shard(p) for p in paths]
        return GraspDataset.concatenate(parts, [str(p) for p in paths])

    @staticmethod
    def concatenate(parts: list[tuple[dict[str, NDArray], dict[str, Any]]], names: list[str] | None = None) -> GraspDataset:
        names = names or [f"part {i}" for i in range(len(parts))]
        meta0 = parts[0][1]
        for (_, m), n in zip(parts, names, strict=True):
            for key in ("intrinsics", "resolution", "size"):
                if m.get(key) != meta0.get(key):
                    raise DatasetError(f"{n}: meta {key}={m.get(key)!r} differs from {names[0]}'s {meta0.get(key)!r}")
        counts = {"scene": 0, "tsdf": 0, "view": 0}
        acc: dict[str, list[NDArray]] = {}
        g_off = 0
        for a, _ in parts:
            for k, v in a.items():
                if k == "view_grasp_start":
                    v = v[:-1] + g_off
                elif k in _INDEX_FIELDS:
                    v = v + counts[_INDEX_FIELDS[k]]
                elif k == "tsdf_views":
                    v = np.where(v >= 0, v + counts["view"], -1).astype(np.int16)
                acc.setdefault(k, []).append(v)
            counts["scene"] += len(a["scene_seed"])
            counts["tsdf"] += len(a["tsdf_grid"])
            counts["view"] += len(a["view_T_task_cam"])
            g_off += len(a["grasp_label"])
        arrays = {k: np.concatenate(v) for k, v in acc.items()}
        arrays["view_grasp_start"] = np.concatenate([arrays["view_grasp_start"], [g_off]]).astype(np.int64)
        meta = dict(meta0, n_shards=len(parts))
        return GraspDataset(arrays, meta)

    # -- summaries ---------------------------------------------------------------------------------
    @property
    def n_samples(self) -> int:
        return len(self.sample_tsdf)

    @property
    def n_grasps(self) -> int:
        return len(self.grasp_label)

    def sample_scene(self) -> NDArray[np.int32]:
        """Scene index (S,) of every sample."""
        return self.tsdf_scene[self.sample_tsdf]

    def grid(self, t: int) -> NDArray[np.float32]:
        """Input TSDF ``t`` as the network reads it: ``(R, R, R)`` float32 in [0, 1]."""
        return dequantise_grid(self.tsdf_grid[t])

    def view_grasp_slice(self, v: int) -> slice:
        return slice(int(self.view_grasp_start[v]), int(self.view_grasp_start[v + 1]))

    def summary(self) -> dict[str, Any]:
        lab = self.grasp_label
        types = np.bincount(self.sample_type, minlength=len(PAIR_TYPES))
        return {  # a record is one labelled target: datagen v2 labels 2 per scene
            "scenes": int(len(np.unique(self.scene_seed))), "targets": int(len(self.scene_seed)), "tsdfs": int(len(self.tsdf_grid)), "views": int(len(self.view_T_task_cam)),
            "grasps": int(len(lab)), "positives": int(lab.sum()), "positive_rate": float(lab.mean()) if len(lab) else 0.0,
            "samples": int(self.n_samples), **{PAIR_TYPES[i]: int(types[i]) for i in range(len(PAIR_TYPES))},
        }

    def split_by_scene(self, val_fraction: float, seed: int = 0) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Sample indices ``(train, val)`` with whole scenes held out (a scene's seed decides, so the
        split is stable when more shards are added)."""
        seeds = self.scene_seed[self.sample_scene()]
        h = (seeds.astype(np.uint64) * np.uint64(2654435761) + np.uint64(seed * 97 + 13)) % np.uint64(1000)
        is_val = h < np.uint64(round(val_fraction * 1000))
        idx = np.arange(self.n_samples)
        return idx[~is_val], idx[is_val]
