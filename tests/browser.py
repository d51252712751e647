"""Helpers for the viewer tests: real episodes from the closed loop on the analytic spheres scene,
free ports, and a headless Chromium (Debian's /usr/bin/chromium through Playwright, never a
downloaded browser).

Episodes come from :func:`acevis.core.loop.run_episode` on :class:`analytic_source.AnalyticSource`
(exact depth of two spheres on a table) with a small model-free test policy: its grasps sit on
observed surface voxels of the target, its candidate views are Breyer's sphere of views with a
ray-traced "imagined" depth and a quality map, so every field a StepRecord holds is filled.
"""

from __future__ import annotations

import socket
from typing import Any

import numpy as np
import torch
from analytic_source import AnalyticSource, render_spheres

from acevis.core.geometry import CameraIntrinsics, invert, transform_points
from acevis.core.grasp import GraspSet, rotation_from_view_angle
from acevis.core.loop import LoopConfig, Plan, StepContext, run_episode
from acevis.core.policies.base import PolicyBase
from acevis.core.protocols import ListSink
from acevis.core.records import CandidateView, EpisodeSetup, SceneObject
from acevis.core.views import breyer_candidate_views
from acevis.viewer.headless import (  # noqa: F401 - re-exported for the tests
    BrowserUnavailable,
    check_browser,
    chromium_page,
    dismiss_notifications,
    wait_until,
)

# ------------------------------------------------------------------------------------------------
# episodes

def uv_sphere(radius: float, n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere mesh: vertices (V, 3) float32, faces (F, 3) int32."""
    th = np.linspace(0, np.pi, n + 1)
    ph = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
    t, p = np.meshgrid(th, ph, indexing="ij")
    v = radius * np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    m = 2 * n
    f = []
    for i in range(n):
        for j in range(m):
            a, b = i * m + j, i * m + (j + 1) % m
            c, d = a + m, b + m
            f += [[a, c, b], [b, c, d]]
    return v.astype(np.float32), np.array(f, np.int32)


class SceneSpheres(AnalyticSource):
    """The analytic source, plus its spheres as ground-truth scene objects."""

    def reset(self, seed: int) -> EpisodeSetup:
        setup = super().reset(seed)
        for i, (c, r) in enumerate(zip(self.centers, self.radii, strict=True)):
            v, f = uv_sphere(float(r))
            T = np.eye(4)
            T[:3, 3] = c
            setup.scene.append(SceneObject("target" if i == 0 else f"occluder_{i}", v, f, T, is_target=i == 0))
        return setup


class SurfaceDetector:
    """Grasps on observed near-surface voxels of the target, approaching from above; quality grows
    with the share of the target's bbox that has been observed (so later steps score higher)."""

    def detect(self, volume: Any, bbox: Any, view_dir: Any, generator: torch.Generator) -> GraspSet:
        snap = volume.snapshot()
        pts = snap.surface_points(band=0.5)
        near = np.all((pts >= bbox.lo - 0.01) & (pts <= bbox.hi + 0.01), axis=1)
        pts = pts[near]
        if len(pts) == 0:
            return GraspSet.empty()
        idx = torch.randperm(len(pts), generator=generator).numpy()[:60]
        c = pts[idx]
        centres = transform_points(invert(snap.T_world_task), np.asarray(bbox.corners()))
        lo = np.clip(np.floor(centres.min(0) / snap.voxel_size).astype(int), 0, snap.resolution - 1)
        hi = np.clip(np.ceil(centres.max(0) / snap.voxel_size).astype(int), 0, snap.resolution)
        seen = float((snap.weight[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] > 0).mean())
        ang = torch.rand(len(c), generator=generator).numpy() * np.pi
        R = rotation_from_view_angle(np.broadcast_to([0.0, 0.0, -1.0], (len(c), 3)), ang)
        q = np.clip(seen * (0.6 + 0.4 * torch.rand(len(c), generator=generator).numpy()), 0, 1)
        return GraspSet(c, R, np.full(len(c), 0.05), q)


class ImaginingTestPolicy(PolicyBase):
    """Breyer's candidate views; score = a smooth function of azimuth (prefers the side behind the
    occluder); imagined depth = exact depth at 40x30; quality map = score where the target shows."""

    name = "test-imagine"

    def __init__(self) -> None:
        super().__init__(SurfaceDetector())

    def plan(self, ctx: StepContext) -> Plan:
        wanted = breyer_candidate_views(ctx.setup.target_bbox)
        res = ctx.source.resolve_views(wanted)
        poses, reach = res.T_world_cam, np.asarray(res.reachable, bool)
        small = ctx.observation.intrinsics.scaled(40, 30)
        src: AnalyticSource = ctx.source  # type: ignore[assignment]
        c = ctx.setup.target_bbox.center
        az = np.arctan2(poses[:, 1, 3] - c[1], poses[:, 0, 3] - c[0])
        visited = np.array([min(np.linalg.norm(p[:3, 3] - v[:3, 3]) for v in ctx.visited) for p in poses])
        scores = 0.55 + 0.35 * np.cos(az) + 0.05 * ctx.step - 0.5 * (visited < 0.02)
        cands = []
        for k in range(len(poses)):
            d = render_spheres(small, poses[k], src.centers, src.radii)
            target = render_spheres(small, poses[k], src.centers[:1], src.radii[:1])
            plane = render_spheres(small, poses[k], src.centers[:1], np.zeros(1))
            on_target = (target > 0) & (target < plane - 1e-4) & (np.abs(target - d) < 1e-6)
            qm = np.where(on_target, scores[k], np.nan).astype(np.float32)
            cands.append(CandidateView(poses[k], float(scores[k]), bool(reach[k]), d, qm,
                                       {"azimuth": float(az[k])}))
        s = np.where(reach, scores, -np.inf)
        return Plan(cands, int(np.argmax(s)), info={"max_score": float(s.max())})


def make_episode(t_max: int = 3, seed: int = 0, intr: CameraIntrinsics | None = None) -> ListSink:
    """One episode of the test policy on the spheres scene, collected in a ListSink
    (``.starts[0]``, ``.steps``, ``.ends[0]``)."""
    sink = ListSink()
    src = SceneSpheres(intr or CameraIntrinsics.from_fov(160, 120, 42.5))
    run_episode(src, ImaginingTestPolicy(), seed, sink,
                LoopConfig(t_max=t_max, q_max=1.01, q_min=0.0),
                run_config={"loop": {"q_max": 0.95}})
    return sink


def viewer_episode(t_max: int = 3, seed: int = 0, label: str = "test episode") -> Any:
    from acevis.viewer.episodes import ViewerEpisode

    s = make_episode(t_max, seed)
    return ViewerEpisode(label, s.starts[0], s.steps, s.ends[0])


def untrained_model_scorer() -> Any:
    """The real ACE-NBV network with seeded random weights (no checkpoint needed)."""
    from acevis.core.model.config import ModelConfig
    from acevis.core.model.network import ACENBVModel
    from acevis.viewer.scoring import ModelScorer

    torch.manual_seed(0)
    return ModelScorer(model=ACENBVModel(ModelConfig()).eval(), label="ACE-NBV model (untrained test weights)")


# ------------------------------------------------------------------------------------------------
# ports and the browser

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def chromium_available() -> bool:
    try:
        check_browser()
    except BrowserUnavailable:
        return False
    return True


def image_stats(png: bytes, background: tuple[int, int, int] = (255, 255, 255)) -> dict[str, float]:
    """Pixel statistics of a screenshot: ``std`` over all channels and ``non_background`` share of
    pixels that differ from ``background`` by more than 30 (sum over RGB)."""
    import io

    from PIL import Image

    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.int32)
    diff = np.abs(a - np.array(background)).sum(-1)
    return {"std": float(a.std()), "non_background": float((diff > 30).mean())}


def pixels(png: bytes) -> np.ndarray:
    import io

    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.int16)


def write_recording(path: Any, t_max: int = 3, seed: int = 0, intr: CameraIntrinsics | None = None) -> Any:
    """Run the test episode into an MCAP file with the real McapSink; returns the path."""
    from pathlib import Path

    from acevis.record.mcap_sink import McapSink

    p = Path(path)
    sink = McapSink(p)
    try:
        run_episode(SceneSpheres(intr or CameraIntrinsics.from_fov(160, 120, 42.5)), ImaginingTestPolicy(), seed,
                    sink, LoopConfig(t_max=t_max, q_max=1.01, q_min=0.0), run_config={"loop": {"q_max": 0.95}})
    finally:
        sink.close()
    return p
