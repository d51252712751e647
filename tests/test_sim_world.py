"""SimWorld through SAPIEN (Vulkan via lavapipe): scenes, determinism, depth, renderers, memory."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from acevis.core.geometry import CameraIntrinsics, look_at
from acevis.sim.config import SimConfig
from acevis.sim.targets import initial_camera_pose

pytestmark = pytest.mark.sim

SMALL = CameraIntrinsics.from_fov(160, 120, 42.5)


@pytest.fixture(scope="module")
def world():
    from acevis.sim.world import SimWorld

    w = SimWorld(SimConfig(renderer="vulkan"))
    yield w
    w.close()


def _poses(world, seed: int) -> dict[str, np.ndarray]:
    world.reset(seed)
    return world.object_poses()


def test_same_seed_same_scene_different_seed_differs(world):
    a = _poses(world, 11)
    b = _poses(world, 12)
    c = _poses(world, 11)
    assert a.keys() == c.keys() and len(a) >= 3
    assert all(np.array_equal(a[k], c[k]) for k in a)  # bit-identical after other scenes
    shared = a.keys() & b.keys()
    assert any(not np.allclose(a[k], b[k]) for k in shared) or a.keys() != b.keys()


def test_same_seed_same_scene_in_another_process(world):
    here = _poses(world, 5)
    code = (
        "import json; from acevis.sim.world import SimWorld; from acevis.sim.config import SimConfig\n"
        "w = SimWorld(SimConfig()); w.reset(5)\n"
        "print(json.dumps({k: v.tolist() for k, v in w.object_poses().items()}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    there = {k: np.array(v) for k, v in json.loads(out.stdout.strip().splitlines()[-1]).items()}
    assert there.keys() == here.keys()
    assert all(np.array_equal(here[k], there[k]) for k in here)


def test_objects_settle_upright_in_the_workspace(world):
    world.reset(3)
    cfg = world.config
    lo = np.asarray(cfg.workspace_center) - cfg.workspace_size / 2
    for o in world.objects:
        T = o.T_world_obj
        assert np.all(T[:2, 3] >= lo) and np.all(T[:2, 3] <= lo + cfg.workspace_size)
        bb = o.bbox()
        assert abs(bb.lo[2]) < 3e-3, (o.name, bb.lo)  # resting on the table
    assert cfg.min_objects - 1 <= len(world.objects) <= cfg.max_objects


def test_table_depth_from_a_known_top_down_pose(world):
    world.reset(0)
    T = look_at([0.75, 0.35, 0.5], [0.75, 0.35, 0.0])  # outside the workspace: only table below
    depth = world.render_depth(T, noise=False)
    assert depth.shape == (480, 640) and depth.dtype == np.float32
    assert np.all(np.isfinite(depth))
    assert abs(float(depth[240, 320]) - 0.5) < 2e-3
    assert np.allclose(depth, 0.5, atol=3e-3)  # a plane facing the camera: depth is constant
    small = world.render_depth(T, SMALL, noise=False)
    assert small.shape == (120, 160) and abs(float(np.median(small)) - 0.5) < 2e-3


def test_depth_is_finite_and_segmentation_counts_objects(world):
    world.reset(1)
    frame = world.render(initial_camera_pose(world.config), noise=False)
    assert np.all(np.isfinite(frame.depth)) and frame.depth.min() >= 0
    assert frame.depth.max() <= world.config.far
    counts = frame.visible_pixels()
    assert set(counts) == set(world.object_names)
    assert sum(counts.values()) > 5000 and sum(v > 0 for v in counts.values()) >= 2
    # labelled object pixels lie on their object: back-projected points inside its bbox (+ margin)
    name = max(counts, key=counts.get)
    lab = world.object(name).label
    v, u = np.nonzero(frame.labels == lab)
    rays = frame.intrinsics.pixel_rays()[v, u] * frame.depth[v, u, None]
    pts = rays @ frame.T_world_cam[:3, :3].T + frame.T_world_cam[:3, 3]
    bb = world.object(name).bbox()
    assert np.all(pts >= bb.lo - 3e-3) and np.all(pts <= bb.hi + 3e-3)


def test_noise_is_on_by_default_seeded_and_bounded(world):
    T = initial_camera_pose(world.config)
    world.reset(2)
    clean = world.render_depth(T, noise=False)
    a = world.render_depth(T)
    world.reset(2)
    b = world.render_depth(T)
    assert np.array_equal(a, b)
    both = (a > 0) & (clean > 0)
    err = (a - clean)[both]
    assert 0.5e-3 < np.std(err) < 5e-3 and abs(np.mean(err)) < 3e-4
    dropped = (clean > 0) & (a == 0)
    assert 0.001 < dropped.mean() < 0.02


def test_raycast_renderer_agrees_with_vulkan(world):
    from acevis.sim.render_raycast import RaycastDepthRenderer

    world.reset(4)
    rc = RaycastDepthRenderer()
    cfg = world.config
    for T in (initial_camera_pose(cfg), look_at([0.55, -0.2, 0.35], [0.4, 0.0, 0.03])):
        frame = world.render(T, noise=False)
        d2, l2 = rc.render(T, world.intrinsics, cfg.near, cfg.far, world.mesh_instances(None))
        valid = (frame.depth > 0) & (d2 > 0)
        assert valid.mean() > 0.9
        assert np.median(np.abs(frame.depth - d2)[valid]) < 2e-3
        assert np.mean(np.abs(frame.depth - d2)[valid] < 5e-3) > 0.99
        assert np.mean(frame.labels == l2) > 0.99


def test_target_is_partly_occluded_from_the_initial_view(world):
    from acevis.sim.targets import select_target

    cfg = world.config
    T0 = initial_camera_pose(cfg)
    found = 0
    for seed in range(6):
        world.reset(seed)
        choice = select_target(world, T0, cfg.min_target_pixels_scaled, cfg.max_target_visible_fraction)
        if choice is None:
            continue
        found += 1
        alone = world.render(T0, noise=False, only=[choice.name]).visible_pixels()[choice.name]
        visible = choice.counts[choice.name]
        assert cfg.min_target_pixels <= visible < alone
        # no other partly occluded object is less visible
        fewer = [n for n, c in choice.counts.items() if cfg.min_target_pixels <= c < visible]
        for n in fewer:
            alone_n = world.render(T0, noise=False, only=[n]).visible_pixels()[n]
            assert choice.counts[n] > cfg.max_target_visible_fraction * alone_n * 0.97
    assert found >= 3


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


@pytest.mark.slow
def test_fifty_resets_in_a_row_stay_flat_in_memory(world):
    T = initial_camera_pose(world.config)
    for seed in range(5):
        world.reset(seed)
        world.render(T, SMALL, noise=False)
    before = _rss_mb()
    for seed in range(50):
        world.reset(100 + seed)
        frame = world.render(T, SMALL)
        assert np.all(np.isfinite(frame.depth))
    grown = _rss_mb() - before
    assert grown < 40, f"RSS grew {grown:.1f} MB over 50 resets"
