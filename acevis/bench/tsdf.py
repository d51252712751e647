"""TSDF-side compute: integration (torch vs Open3D), the geometric grasp detector, ray casting and
information gain, on an analytic box-on-a-table scene (no simulator needed)."""

from __future__ import annotations

import os
from collections.abc import Callable
from functools import partial

import numpy as np

from acevis.bench import CPU_CLOCK, BenchOptions, BenchResult, interleaved, time_call, time_samples
from acevis.core.geometry import Bbox, CameraIntrinsics, invert, task_frame_for_bbox
from acevis.core.views import breyer_candidate_views, sphere_views

AREA = "tsdf"


def _best(fn: Callable[[], object], repeat: int) -> float:
    """The best wall time of ``repeat`` runs: on a shared machine the closest to the call's own cost
    (the model bench's convention; the same for every figure and its peer)."""
    return min(time_samples(fn, repeat))


def _then(f: Callable[[], object], g: Callable[[], object]) -> Callable[[], None]:
    """A call of ``f`` then ``g`` (a timed call that waits for the device)."""

    def both() -> None:
        f()
        g()

    return both


def _box_depth(intr: CameraIntrinsics, T_world_cam: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Exact z-depth (H, W) float32 of the box [lo, hi] standing on the table z = 0."""
    d = intr.pixel_rays().reshape(-1, 3) @ T_world_cam[:3, :3].T
    t = T_world_cam[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - t) / d, (hi - t) / d
        s_plane = -t[2] / d[:, 2]
    tn = np.nanmax(np.minimum(t0, t1), 1)
    tf = np.nanmin(np.maximum(t0, t1), 1)
    s = np.minimum(np.where((tn <= tf) & (tn > 0), tn, np.inf), np.where(s_plane > 0, s_plane, np.inf))
    s[~np.isfinite(s)] = 0.0
    return s.reshape(intr.height, intr.width).astype(np.float32)


def _open3d_integrator(intr: CameraIntrinsics, T_world_task: np.ndarray) -> Callable[[np.ndarray, np.ndarray], None]:
    """``integrate(depths, poses)`` into one Open3D UniformTSDFVolume over the same cube (created once,
    as ours is: the timed calls are the integration and the image wrapping it needs)."""
    import open3d as o3d

    vol = o3d.pipelines.integration.UniformTSDFVolume(
        length=0.3, resolution=40, sdf_trunc=4 * 0.3 / 40,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
        origin=T_world_task[:3, 3].reshape(3, 1),
    )
    pinhole = o3d.camera.PinholeCameraIntrinsic(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
    color = o3d.geometry.Image(np.zeros((intr.height, intr.width, 3), np.uint8))  # type: ignore[call-overload]

    def integrate(depths: np.ndarray, poses: np.ndarray) -> None:
        for d, T in zip(depths, poses, strict=True):
            rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
                color, o3d.geometry.Image(d), depth_scale=1.0, depth_trunc=3.0, convert_rgb_to_intensity=False)
            vol.integrate(rgbd, pinhole, invert(T))

    return integrate


def run(opts: BenchOptions) -> list[BenchResult]:
    import torch

    from acevis.core.antipodal import AntipodalDetector, GeometricDetectorConfig
    from acevis.core.information_gain import information_gain
    from acevis.core.raycast import SampleMode, raycast
    from acevis.core.tsdf import TSDFVolume

    repeat = 3 if opts.quick else 15
    dev = opts.device
    out: list[BenchResult] = []
    lo, hi = np.array([0.475, -0.0175, 0.0]), np.array([0.525, 0.0175, 0.08])
    bbox = Bbox.from_arrays(lo, hi)
    T_world_task = task_frame_for_bbox(bbox)
    cam = CameraIntrinsics.from_fov(640, 480, 42.5)
    poses = sphere_views(bbox.center, 0.4, (35.0, 65.0), 4, 22.5)  # 8 views around the box
    depths = np.stack([_box_depth(cam, T, lo, hi) for T in poses])
    sync = (lambda: torch.cuda.synchronize()) if str(dev).startswith("cuda") else (lambda: None)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    # shared machines: torch's intra-op threads suffer most when other processes compete
    threads = f"torch threads {torch.get_num_threads()}, device {dev}, load avg {load:.1f} on {os.cpu_count()} cores"

    # --- integration: one 640x480 frame, and 8 frames in one call -----------------------------
    vol = TSDFVolume(T_world_task, device=dev)

    def one() -> None:
        vol.integrate(depths[0], cam, poses[0])
        sync()

    def batch8() -> None:
        vol.integrate(depths, cam, poses)
        sync()

    from acevis.bench import torch_code
    from acevis.core.ckernel import kernels

    how = "C kernel" if kernels() is not None and str(dev) == "cpu" else "torch"
    # ours, the torch code and Open3D in turns (the same load for all three), wall time: Open3D runs
    # on its own threads
    try:
        o3d_int = _open3d_integrator(cam, T_world_task)
        peers1: list[Callable[[], object]] = [lambda: o3d_int(depths[:1], poses[:1])]
        peers8: list[Callable[[], object]] = [lambda: o3d_int(depths, poses)]
    except ImportError:
        peers1 = peers8 = []
    s1 = interleaved([one, torch_code(one), *peers1], repeat)
    s8 = interleaved([batch8, torch_code(batch8), *peers8], max(2, repeat // 3))
    t_one, t_one_t = min(s1[0]), min(s1[1])
    t_b8, t_b8_t = min(s8[0]), min(s8[1])
    t_o3d: float | None = min(s1[2]) if peers1 else None
    t_o3d8: float | None = min(s8[2]) if peers8 else None
    peer = "open3d UniformTSDFVolume, same run"
    out.append(BenchResult(AREA, f"integrate ({how}), 1 frame 640x480 (40^3 / 0.3 m)", t_one * 1e3, "ms",
                           f"best run; {threads}",
                           limit=None if t_o3d is None else t_o3d * 1e3, limit_label=peer))
    out.append(BenchResult(AREA, f"integrate ({how}), 8 frames in one call, per frame", t_b8 / 8 * 1e3, "ms",
                           f"{t_b8 * 1e3:.1f} ms per call", limit=None if t_o3d8 is None else t_o3d8 / 8 * 1e3,
                           limit_label="open3d, 8 frames one after another, same run"))
    out.append(BenchResult(AREA, "  integrate, the torch code (before the kernel), 1 frame", t_one_t * 1e3, "ms",
                           f"8 frames in one call: {t_b8_t / 8 * 1e3:.2f} ms per frame", limit=t_one * 1e3,
                           limit_label=f"{how}, same run"))
    if t_o3d is not None and t_o3d8 is not None:
        out.append(BenchResult(AREA, "integrate open3d UniformTSDFVolume, 1 frame", t_o3d * 1e3, "ms",
                               "volume created once; its own threads"))
        out.append(BenchResult(AREA, "integrate open3d, 8 frames sequentially, per frame", t_o3d8 / 8 * 1e3, "ms"))
    else:
        out.append(BenchResult(AREA, "integrate open3d", float("nan"), "ms", "open3d not installed"))

    # the fused volume the rest works on: the 8 views at 640x480
    vol = TSDFVolume(T_world_task, device=dev)
    vol.integrate(depths, cam, poses)

    # --- geometric antipodal detector ---------------------------------------------------------
    for n in (GeometricDetectorConfig().num_candidates, 5000):
        det = AntipodalDetector(GeometricDetectorConfig(num_candidates=n))
        seeds = iter(range(1, 10**6))

        def detect(det: AntipodalDetector = det, seeds=seeds) -> None:
            det.detect(vol, bbox, poses[0][:3, 2], torch.Generator().manual_seed(next(seeds)))
            sync()

        t = time_call(detect, repeat)
        n_kept = len(det.detect(vol, bbox, poses[0][:3, 2], torch.Generator().manual_seed(0)))
        out.append(BenchResult(AREA, f"antipodal detector, {n} candidates", t * 1e3, "ms", f"{n_kept} grasps kept"))

    # --- information gain over the Breyer candidate set, after the first view ------------------
    cands = breyer_candidate_views(bbox)  # 16 views
    small = cam.scaled(64, 48)  # one ray per 10 x 10 pixels, as active_grasp
    vol1 = TSDFVolume(T_world_task, device=dev)
    vol1.integrate(depths[0], cam, poses[0])
    ig = information_gain(vol1, bbox, cands, small)
    t = time_call(lambda: (information_gain(vol1, bbox, cands, small), sync()), repeat)
    out.append(BenchResult(AREA, f"information gain, {len(cands)} views, {small.width}x{small.height} rays", t * 1e3,
                           "ms", f"{int(ig.rays.sum()) if ig.rays is not None else 0} rays reach the bbox; max gain {int(ig.gain.max())} voxels"))

    # --- ray casting: per core (1 thread), the kernel against the torch block march on the same rays ---
    from acevis.bench import torch_threads
    from acevis.core.ckernel import kernels
    from acevis.core.raycast import GridTensors, _raycast_torch, _rays, as_pose_batch

    grid = GridTensors.of(vol)
    Tc = as_pose_batch(cands)
    kernel = "C kernel, empty-space skipping" if kernels() is not None and str(dev) == "cpu" else "torch block march"
    cases: tuple[tuple[int, int, SampleMode], ...] = ((40, 30, "trilinear"), (40, 30, "nearest"), (160, 120, "trilinear"))
    for w, h, mode in cases:
        intr = cam.scaled(w, h)
        n_rays = len(cands) * w * h
        with torch_threads(1):  # per core: CPU time, the kernel and the previous code in turns
            o, d, t0, t1, dt, n_steps = _rays(grid, Tc, intr, 0.5, 0.0, 10.0)
            old = _then(partial(_raycast_torch, grid, len(Tc), h, w, o, d, t0, t1, dt, n_steps, 0.5, mode, False,
                                4_000_000), sync)
            new = _then(partial(raycast, vol, cands, intr, mode=mode), sync)
            if w > 40:  # the previous code takes seconds here: fewer of its runs
                ts_new = time_samples(new, repeat, clock=CPU_CLOCK)
                ts_old = time_samples(old, max(2, repeat // 5), clock=CPU_CLOCK)
            else:
                ts_new, ts_old = interleaved([new, old], repeat, clock=CPU_CLOCK)
            t, t_old = min(ts_new), min(ts_old)
        out.append(BenchResult(AREA, f"ray casting, {len(cands)} views {w}x{h}, {mode}, 1 thread (CPU time)", n_rays / t / 1e6,
                               "M rays/s", f"{t * 1e3:.2f} ms CPU time, best run; {kernel}", limit=2.0,
                               limit_label="target per core"))
        out.append(BenchResult(AREA, "  same rays, torch block march (the previous code), 1 thread", n_rays / t_old / 1e6,
                               "M rays/s", f"{t_old * 1e3:.1f} ms CPU time, best run; the kernel is {t_old / t:.1f}x faster",
                               limit=n_rays / t / 1e6, limit_label="the kernel, same run"))
    t2 = _best(_then(partial(raycast, vol, cands, cam.scaled(160, 120)), sync), repeat)
    out.append(BenchResult(AREA, f"ray casting, {len(cands)} views 160x120, trilinear, {torch.get_num_threads()} threads (wall time)",
                           len(cands) * 160 * 120 / t2 / 1e6, "M rays/s", f"{t2 * 1e3:.2f} ms, best run"))
    return out
