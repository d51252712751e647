"""Affordance imagination with the ACE-NBV model: grasps, quality maps and depth for any views.

World-frame front end of :mod:`acevis.core.model`:

* :func:`encode_volume` runs the encoder once per step -> :class:`SceneFeatures` (share it between
  the grasp detector and the NBV planner);
* :func:`imagine` evaluates K candidate views x N grasp centres in one batched call: per view the
  grasp candidates (grasp view = the candidate's optical axis, as in the paper), a grasp-quality
  map aligned with the imagined depth, the imagined depth map and the score (max imagined
  quality). Centres come from :mod:`acevis.core.centres`, the distribution the model was trained
  on: the observed target surface facing each view, pushed along it, plus a uniform share;
* :class:`ModelGraspDetector` is the loop's grasp detector (``detect(volume, bbox, view_dir,
  generator) -> GraspSet``), with the grasp view = the latest observation's optical axis.

Frames: ``T_world_cam`` (4, 4) OpenCV camera axes; grasps are world frame; the network works in
normalised task coordinates (see :mod:`acevis.core.model.encoder`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from numpy.typing import NDArray

from acevis.core.centres import (
    CENTRE_FREE_TSDF,
    SurfacePoints,
    in_front_of_surface,
    observed_surface,
    sample_view_centres,
)
from acevis.core.geometry import Bbox, CameraIntrinsics, invert, transform_points
from acevis.core.grasp import GraspSet, reference_axes
from acevis.core.model.network import ACENBVModel, grid_sdf_fn
from acevis.core.model.render import camera_rays_task
from acevis.core.records import CandidateView
from acevis.core.tsdf import TSDFSnapshot, TSDFVolume

DepthMode = Literal["grid", "exact"]
CentreSampling = Literal["surface", "uniform"]
CentreSamplingChoice = Literal["auto", "surface", "uniform"]


def resolve_centre_sampling(model: ACENBVModel, choice: str) -> CentreSampling:
    """'auto' -> the distribution the checkpoint was trained on (``meta["centre_sampling"]``;
    'uniform' for checkpoints from before it was recorded); 'surface'/'uniform' as given."""
    if choice == "auto":
        meta = getattr(model, "checkpoint_meta", {}) or {}
        choice = str(meta.get("centre_sampling", "uniform"))
    if choice not in ("surface", "uniform"):
        raise ValueError(f"centre sampling must be 'auto', 'surface' or 'uniform', got {choice!r}")
    return choice  # type: ignore[return-value]


def _fingerprint(volume: TSDFVolume) -> tuple:
    return (id(volume), volume.tsdf.data_ptr(), volume.weight.data_ptr(), float(volume.weight.sum()),
            float(volume.tsdf.sum()))


@dataclass
class SceneFeatures:
    """The encoded TSDF of one step: ``planes`` ``(1, 3, C, R, R)`` on the model's device, the task
    frame ``T_world_task`` (4, 4) and cube side ``size`` (m). ``sdf_grid`` caches the decoded SDF on a
    grid for fast depth maps (filled on first use); :attr:`surface` the observed surface of the
    whole cube (world points and normals, for :func:`grasp_centres`), extracted from ``tsdf`` on
    first use only (uniform centres never need it)."""

    planes: torch.Tensor
    T_world_task: NDArray[np.float64]
    size: float
    fingerprint: tuple = ()
    sdf_grid: torch.Tensor | None = None
    tsdf: TSDFSnapshot | None = None
    _surface: SurfacePoints | None = None

    @property
    def surface(self) -> SurfacePoints:
        if self._surface is None:
            self._surface = observed_surface(self.tsdf) if self.tsdf is not None else \
                SurfacePoints(np.zeros((0, 3)), np.zeros((0, 3)))
        return self._surface

    @property
    def T_task_world(self) -> NDArray[np.float64]:
        return invert(self.T_world_task)

    def world_to_norm(self, points_world: NDArray[np.floating]) -> NDArray[np.float64]:
        """World points ``(..., 3)`` -> normalised task coordinates (cube = [-0.5, 0.5]^3)."""
        return transform_points(self.T_task_world, points_world) / self.size - 0.5

    def dir_to_task(self, dirs_world: NDArray[np.floating]) -> NDArray[np.float64]:
        return np.asarray(dirs_world, dtype=np.float64) @ self.T_task_world[:3, :3].T


@torch.no_grad()
def encode_volume(model: ACENBVModel, volume: TSDFVolume | TSDFSnapshot) -> SceneFeatures:
    """Encode a TSDF (the step's fused volume) once: ``SceneFeatures`` on the model's device."""
    snapshot = volume if isinstance(volume, TSDFSnapshot) else None
    if isinstance(volume, TSDFSnapshot):
        volume = volume.to_volume()
    dev = next(model.parameters()).device
    R = model.cfg.resolution
    if volume.resolution != R:
        raise ValueError(f"encode_volume: TSDF resolution {volume.resolution} != model resolution {R}")
    grid = volume.network_input().to(dev)[None]
    planes = model.encode(grid)
    return SceneFeatures(planes, volume.T_world_task.copy(), volume.size, _fingerprint(volume),
                         tsdf=snapshot if snapshot is not None else volume.snapshot())


def _as_features(model: ACENBVModel, fv: SceneFeatures | TSDFVolume | TSDFSnapshot) -> SceneFeatures:
    return fv if isinstance(fv, SceneFeatures) else encode_volume(model, fv)


def sample_centres(bbox: Bbox, n: int, generator: torch.Generator | None = None) -> NDArray[np.float64]:
    """``n`` grasp centres ``(n, 3)`` uniform in ``bbox`` (world), drawn from ``generator``."""
    u = torch.rand(n, 3, generator=generator, dtype=torch.float64).numpy()
    return bbox.lo + u * bbox.size


def grasp_centres(feats: SceneFeatures, bbox: Bbox, views: NDArray[np.floating], n: int,
                  generator: torch.Generator | None = None, sampling: CentreSampling = "surface") -> NDArray[np.float64]:
    """Grasp centres ``(K, n, 3)`` world for approach directions ``views (K, 3)``: "surface" is the
    training distribution (:func:`acevis.core.centres.sample_view_centres` on the observed target
    surface); "uniform" the same ``n`` centres uniform in the bbox for every view."""
    K = len(np.asarray(views).reshape(-1, 3))
    if sampling == "uniform":
        return np.broadcast_to(sample_centres(bbox, n, generator), (K, n, 3)).copy()
    if sampling != "surface":
        raise ValueError(f"grasp_centres: sampling must be 'surface' or 'uniform', got {sampling!r}")
    return sample_view_centres(feats.surface.within(bbox), bbox, views, n, generator)


@torch.no_grad()
def predict_grasps_world(
    model: ACENBVModel, feats: SceneFeatures, centres_world: NDArray[np.floating], views_world: NDArray[np.floating]
) -> dict[str, NDArray]:
    """Model grasps for ``K`` views x ``N`` centres in one forward pass.

    centres_world ``(N, 3)`` shared by all views or ``(K, N, 3)`` one set per view; views_world
    ``(K, 3)`` unit approach directions (world). Returns numpy arrays ``quality, angle, width``
    ``(K, N)`` and ``rotations`` ``(K, N, 3, 3)`` world frame.
    """
    dev = feats.planes.device
    v = np.asarray(views_world, dtype=np.float64).reshape(-1, 3)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    K = len(v)
    c = np.asarray(centres_world, dtype=np.float64)
    c = np.broadcast_to(c.reshape(-1, 3), (K,) + c.reshape(-1, 3).shape) if c.ndim < 3 else c
    if c.shape[0] != K:
        raise ValueError(f"predict_grasps_world: centres {c.shape} for {K} views")
    N = c.shape[1]
    c_n = torch.as_tensor(feats.world_to_norm(c), dtype=torch.float32, device=dev)
    v_t = feats.dir_to_task(v)
    v_n = torch.as_tensor(v_t, dtype=torch.float32, device=dev)
    cc = c_n.reshape(1, K * N, 3)
    vv = v_n[:, None].expand(K, N, 3).reshape(1, K * N, 3)
    out = model.predict_grasps(feats.planes, cc, vv)
    q = out["quality"].reshape(K, N).float().cpu().numpy().astype(np.float64)
    a = out["angle"].reshape(K, N).float().cpu().numpy().astype(np.float64)
    w = out["width"].reshape(K, N).float().cpu().numpy().astype(np.float64)
    return {"quality": q, "angle": a, "width": w, "rotations": _world_rotations(feats.T_world_task[:3, :3], v_t, a)}


def _world_rotations(R_world_task: NDArray[np.float64], views_task: NDArray[np.float64],
                     angles: NDArray[np.float64]) -> NDArray[np.float64]:
    """``R_world_task @ rotation_from_view_angle(views, angles)`` ``(K, N, 3, 3)`` for one view per row
    (``views_task (K, 3)``, ``angles (K, N)``): the reference axes and their world images once per
    view, not per grasp (the same rotations within float64 rounding)."""
    v = views_task / np.linalg.norm(views_task, axis=-1, keepdims=True)
    x0, y0 = reference_axes(v)
    wx, wy, wv = (u @ R_world_task.T for u in (x0, y0, v))  # (K, 3) world frame
    ca, sa = np.cos(angles)[..., None], np.sin(angles)[..., None]
    out = np.empty(angles.shape + (3, 3))
    out[..., 0] = ca * wx[:, None] + sa * wy[:, None]
    out[..., 1] = ca * wy[:, None] - sa * wx[:, None]
    out[..., 2] = wv[:, None]
    return out


@dataclass
class Imagination:
    """What :func:`imagine` returns for K views and N centres (world frame throughout).

    centres (K, N, 3) per view; T_world_cam (K, 4, 4); approach (K, 3) grasp views (= optical axes);
    qualities, angles, widths (K, N); rotations (K, N, 3, 3); quality_maps (K, h, w) float32 (max
    quality of the centres projecting into each pixel, NaN where none); depth (K, h, w) float32
    metres, 0 = no surface (None when not asked); scores (K,) = max quality per view;
    map_intrinsics: the (h, w) camera both maps use; timings: seconds per stage.
    """

    centres: NDArray[np.float64]
    T_world_cam: NDArray[np.float64]
    approach: NDArray[np.float64]
    qualities: NDArray[np.float64]
    angles: NDArray[np.float64]
    widths: NDArray[np.float64]
    rotations: NDArray[np.float64]
    quality_maps: NDArray[np.float32]
    depth: NDArray[np.float32] | None
    scores: NDArray[np.float64]
    map_intrinsics: CameraIntrinsics
    timings: dict[str, float] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.T_world_cam)

    def grasps(self, k: int) -> GraspSet:
        """The N imagined grasps of view ``k`` (world frame)."""
        return GraspSet(self.centres[k].copy(), self.rotations[k], self.widths[k], self.qualities[k],
                        {"angle": self.angles[k]})

    def candidate_views(self, reachable: NDArray[np.bool_] | None = None) -> list[CandidateView]:
        """One :class:`CandidateView` per view with score, imagined depth and quality map."""
        reach = np.ones(len(self), bool) if reachable is None else np.asarray(reachable, bool)
        return [
            CandidateView(
                T_world_cam=self.T_world_cam[k], score=float(self.scores[k]), reachable=bool(reach[k]),
                imagined_depth=None if self.depth is None else self.depth[k],
                quality_map=self.quality_maps[k],
            )
            for k in range(len(self))
        ]


def quality_maps(
    centres_world: NDArray[np.floating], qualities: NDArray[np.floating], T_world_cam: NDArray[np.floating],
    intrinsics: CameraIntrinsics,
) -> NDArray[np.float32]:
    """Project centres ``(N, 3)`` (shared) or ``(K, N, 3)`` (per view) into K views and keep the max
    of ``qualities (K, N)`` per pixel: ``(K, h, w)`` float32 with NaN where no centre projects
    (``intrinsics`` gives h, w)."""
    T = np.asarray(T_world_cam, dtype=np.float64).reshape(-1, 4, 4)
    K = len(T)
    c = np.asarray(centres_world, np.float64)
    p = transform_points(invert(T), np.broadcast_to(c, (K,) + c.shape[-2:]))
    z = p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(intrinsics.fx * p[..., 0] / z + intrinsics.cx)
        v = np.round(intrinsics.fy * p[..., 1] / z + intrinsics.cy)
    H, W = intrinsics.height, intrinsics.width
    ok = (z > 1e-6) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    flat = np.full((K, H * W), -np.inf)
    kk = np.broadcast_to(np.arange(K)[:, None], z.shape)
    idx = (v * W + u)
    np.maximum.at(flat, (kk[ok], idx[ok].astype(np.int64)), np.asarray(qualities, np.float64)[ok])
    flat[~np.isfinite(flat)] = np.nan
    return flat.reshape(K, H, W).astype(np.float32)


@torch.no_grad()
def imagine_depth(
    model: ACENBVModel, feats: SceneFeatures, T_world_cam: NDArray[np.floating], intrinsics: CameraIntrinsics,
    mode: DepthMode = "grid", grid_resolution: int | None = None, min_opacity: float = 0.5,
) -> NDArray[np.float32]:
    """Imagined depth maps ``(K, h, w)`` float32 metres (0 where the ray leaves the cube or meets no
    surface) for views ``T_world_cam (K, 4, 4)`` at the size of ``intrinsics``.

    ``mode="exact"`` evaluates the geometry decoder at every NeuS sample (the model's inference
    sample counts); ``"grid"`` decodes the SDF once on a ``grid_resolution^3`` grid (default: the
    TSDF resolution), caches it in ``feats`` and renders from its trilinear interpolation (same
    NeuS sampling, much cheaper; within about a voxel of "exact").
    """
    if model.sdf_decoder is None:
        raise RuntimeError("imagine_depth: the model was trained with use_nvs=False (no depth branch)")
    T = np.asarray(T_world_cam, dtype=np.float64).reshape(-1, 4, 4)
    K = len(T)
    dev = feats.planes.device
    o, d = camera_rays_task(feats.T_task_world @ T, intrinsics, feats.size, device=dev)
    o, d = o.reshape(1, -1, 3), d.reshape(1, -1, 3)
    fn = None
    if mode == "grid":
        G = int(grid_resolution or model.cfg.resolution)
        if feats.sdf_grid is None or feats.sdf_grid.shape[-1] != G:
            feats.sdf_grid = model.sdf_grid(feats.planes, G)
        fn = grid_sdf_fn(feats.sdf_grid)
    elif mode != "exact":
        raise ValueError(f"imagine_depth: mode must be 'grid' or 'exact', got {mode!r}")
    out = None
    if mode == "grid" and feats.sdf_grid is not None:  # the same render, one C kernel pass per ray
        from acevis.core.model.render import render_grid_kernel

        c = model.cfg
        out = render_grid_kernel(feats.sdf_grid, o, d, float(model.inv_s), c.n_uniform_infer, c.n_importance_infer,
                                 c.n_up_steps_infer, c.up_sample_inv_s)
    if out is None:
        out = model.render(feats.planes, o, d, training=False, sdf_fn=fn, perturb=False)
    depth = out["depth"] * feats.size
    depth = torch.where(out["hit"] & (out["weight_sum"] > min_opacity), depth, torch.zeros_like(depth))
    return depth.reshape(K, intrinsics.height, intrinsics.width).float().cpu().numpy()


def imagine(
    model: ACENBVModel,
    features_or_volume: SceneFeatures | TSDFVolume | TSDFSnapshot,
    bbox: Bbox,
    views: NDArray[np.floating],
    intrinsics: CameraIntrinsics,
    n_centres: int = 512,
    depth_hw: tuple[int, int] | None = (30, 40),
    map_hw: tuple[int, int] = (30, 40),
    generator: torch.Generator | None = None,
    centres: NDArray[np.floating] | None = None,
    depth_mode: DepthMode = "grid",
    grid_resolution: int | None = None,
    centre_sampling: CentreSamplingChoice = "auto",
    centre_free_tsdf: float = CENTRE_FREE_TSDF,
) -> Imagination:
    """Imagine grasp affordances (and depth) from K views in one batched call.

    views: ``T_world_cam (K, 4, 4)``; intrinsics: the depth camera (scaled to the map size);
    n_centres: grasp centres per view from :func:`grasp_centres` with ``centre_sampling`` (or pass
    ``centres`` world, ``(N, 3)`` shared or ``(K, N, 3)`` per view);
    depth_hw: ``(h, w)`` of the imagined depth maps, or None to skip depth (quality maps then use
    ``map_hw``); depth_mode: see :func:`imagine_depth`. The grasp view of view k is its optical
    axis (camera +z). Encodes ``features_or_volume`` first if it is a volume. Centres in front of
    the observed surface (:func:`acevis.core.centres.in_front_of_surface` with ``centre_free_tsdf``)
    get quality 0: no grasp there, whatever the view.
    """
    import time

    t0 = time.perf_counter()
    feats = _as_features(model, features_or_volume)
    t1 = time.perf_counter()
    T = np.asarray(views, dtype=np.float64).reshape(-1, 4, 4)
    approach = T[:, :3, 2] / np.linalg.norm(T[:, :3, 2], axis=-1, keepdims=True)
    if centres is None:
        c = grasp_centres(feats, bbox, approach, n_centres, generator, resolve_centre_sampling(model, centre_sampling))
    else:
        c = np.asarray(centres, np.float64)
        c = np.broadcast_to(c.reshape(-1, 3), (len(T),) + c.reshape(-1, 3).shape).copy() if c.ndim < 3 else c
    g = predict_grasps_world(model, feats, c, approach)
    if feats.tsdf is not None and centre_free_tsdf < 1.0:
        g["quality"] = np.where(in_front_of_surface(feats.tsdf, c, centre_free_tsdf), 0.0, g["quality"])
    t2 = time.perf_counter()
    h, w = depth_hw if depth_hw is not None else map_hw
    intr = intrinsics.scaled(int(w), int(h))
    qmaps = quality_maps(c, g["quality"], T, intr)
    t3 = time.perf_counter()
    depth = None
    if depth_hw is not None:
        depth = imagine_depth(model, feats, T, intr, depth_mode, grid_resolution)
    t4 = time.perf_counter()
    scores = g["quality"].max(axis=1) if c.shape[1] else np.zeros(len(T))
    return Imagination(
        centres=c, T_world_cam=T, approach=approach, qualities=g["quality"], angles=g["angle"],
        widths=g["width"], rotations=g["rotations"], quality_maps=qmaps, depth=depth, scores=scores,
        map_intrinsics=intr,
        timings={"encode": t1 - t0, "grasps": t2 - t1, "quality_maps": t3 - t2, "depth": t4 - t3},
    )


class ModelGraspDetector:
    """The ACE-NBV network as the loop's grasp detector (``acevis.core.loop.GraspDetector``).

    ``detect`` samples ``n_centres`` centres (:func:`grasp_centres`; ``centre_sampling="auto"``
    uses the distribution the checkpoint was trained on) and predicts one grasp per centre with
    the grasp view = ``view_dir`` (the latest observation's optical axis; top-down when None),
    leaving out centres in front of the observed surface (``centre_free_tsdf``, as :func:`imagine`).
    Features are cached per TSDF state, so ``encode(volume)`` then ``detect(volume, ...)`` and
    ``imagine(detector.model, detector.encode(volume), ...)`` encode once.
    """

    def __init__(self, model: ACENBVModel | None = None, checkpoint: str | Path | None = None,
                 device: str | torch.device = "cpu", n_centres: int = 512, min_quality: float = 0.0,
                 centre_sampling: CentreSamplingChoice = "auto", centre_free_tsdf: float = CENTRE_FREE_TSDF) -> None:
        if model is None:
            from acevis.core.model.checkpoint import load_model

            model = load_model(checkpoint, device=device)
        self.model = model.eval()
        self.n_centres = int(n_centres)
        self.min_quality = float(min_quality)
        self.centre_free_tsdf = float(centre_free_tsdf)
        """No centre in front of the observed surface (see :data:`acevis.core.centres.CENTRE_FREE_TSDF`)."""
        self.centre_sampling: CentreSampling = resolve_centre_sampling(self.model, centre_sampling)
        self._cache: SceneFeatures | None = None

    @property
    def checkpoint_hash(self) -> str:
        return str(getattr(self.model, "checkpoint_hash", ""))

    def encode(self, volume: TSDFVolume | SceneFeatures) -> SceneFeatures:
        """Features of ``volume``, re-encoded only when the volume changed since the last call."""
        if isinstance(volume, SceneFeatures):
            return volume
        fp = _fingerprint(volume)
        if self._cache is None or self._cache.fingerprint != fp:
            self._cache = encode_volume(self.model, volume)
        return self._cache

    def rescore(self, volume: TSDFVolume | SceneFeatures, grasps: GraspSet, bbox: Bbox | None = None) -> GraspSet:
        """The same grasp centres and approach directions judged on ``volume`` (e.g. the latest
        TSDF): qualities, in-plane angles and widths predicted anew, best first;
        ``extras["index"]`` is each grasp's row in the input."""
        if len(grasps) == 0:
            return GraspSet.empty()
        feats = self.encode(volume)
        approach = grasps.rotations[:, :, 2]
        g = predict_grasps_world(self.model, feats, grasps.centers[:, None, :], approach)  # (N, 1)
        out = GraspSet(grasps.centers.copy(), g["rotations"][:, 0], g["width"][:, 0], g["quality"][:, 0],
                       {"angle": g["angle"][:, 0], "index": np.arange(len(grasps))})
        return out.sorted()

    def detect(self, volume: TSDFVolume | SceneFeatures, bbox: Bbox, view_dir: NDArray[np.float64] | None,
               generator: torch.Generator) -> GraspSet:
        """Grasps (world frame, sorted by decreasing quality) for the object in ``bbox``."""
        feats = self.encode(volume)
        v = np.array([0.0, 0.0, -1.0]) if view_dir is None else np.asarray(view_dir, dtype=np.float64).reshape(3)
        c = grasp_centres(feats, bbox, v[None], self.n_centres, generator, self.centre_sampling)[0]
        if feats.tsdf is not None and self.centre_free_tsdf < 1.0:
            c = c[~in_front_of_surface(feats.tsdf, c, self.centre_free_tsdf)]
            if len(c) == 0:
                return GraspSet.empty()
        g = predict_grasps_world(self.model, feats, c, v[None])
        gs = GraspSet(c, g["rotations"][0], g["width"][0], g["quality"][0],
                      {"angle": g["angle"][0]})
        if self.min_quality > 0:
            gs = gs.select(gs.qualities >= self.min_quality)
        return gs.sorted()
