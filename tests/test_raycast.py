"""TSDF ray casting against exact depth of an analytic box scene."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from box_scene import BoxScene

from acevis.core.geometry import look_at, transform_points
from acevis.core.raycast import GridTensors, ray_box, raycast
from acevis.core.tsdf import TSDFVolume


@pytest.fixture(scope="module")
def scene() -> BoxScene:
    return BoxScene()


@pytest.fixture(scope="module")
def volume(scene) -> TSDFVolume:
    return scene.volume(scene.all_round_views())


def surface_in_cube(scene: BoxScene, poses, intr, ref) -> np.ndarray:
    """(K, H, W) bool: pixels whose true surface point lies inside the TSDF cube (a voxel in)."""
    rays = intr.pixel_rays().reshape(-1, 3)
    out = []
    for k, T in enumerate(poses):
        p = transform_points(T, rays * ref[k].reshape(-1, 1)) - scene.T_world_task[:3, 3]
        m = np.all((p > 0.0075) & (p < 0.3 - 0.0075), axis=1) & (ref[k].reshape(-1) > 0)
        out.append(m.reshape(intr.height, intr.width))
    return np.stack(out)


@pytest.mark.parametrize("mode, med_tol", [("trilinear", 0.0015), ("nearest", 0.004)])
def test_depth_matches_the_analytic_scene(scene, volume, mode, med_tol):
    poses = scene.all_round_views()
    small = scene.intr.scaled(40, 30)
    res = raycast(volume, poses, small, mode=mode)
    assert res.depth.shape == (len(poses), 30, 40) and res.hit.shape == (len(poses), 30, 40)
    ref = np.stack([scene.render(T, small) for T in poses])
    inside = surface_in_cube(scene, poses, small, ref)
    d = res.depth_numpy()
    assert inside.sum() > 5000
    assert (d[inside] > 0).mean() > 0.99  # almost every visible surface inside the cube is found
    assert not (d > 0)[ref == 0].any()  # and nothing where there is nothing
    np.testing.assert_array_equal(res.hit.numpy(), d > 0)
    err = np.abs(d - ref)[inside & (d > 0)]
    assert np.median(err) < med_tol
    assert np.mean(err < 0.0075) > 0.95  # within a voxel except at depth edges


def test_batched_equals_one_view_at_a_time(scene, volume):
    poses = scene.all_round_views()[:4]
    small = scene.intr.scaled(40, 30)
    batch = raycast(volume, poses, small).depth
    for k, T in enumerate(poses):
        single = raycast(volume, T, small).depth[0]
        torch.testing.assert_close(single, batch[k], atol=1e-5, rtol=0)


def test_snapshot_and_volume_agree(scene, volume):
    T = scene.side_view(90.0)
    small = scene.intr.scaled(40, 30)
    a = raycast(volume, T, small).depth
    b = raycast(volume.snapshot(), T, small).depth
    torch.testing.assert_close(a, b)


def test_visited_voxels_are_free_or_unobserved_and_on_the_ray(scene):
    T = scene.side_view(180.0)
    vol = scene.volume(T[None])
    small = scene.intr.scaled(20, 15)
    res = raycast(vol, T, small, mode="nearest", return_voxels=True)
    vox = res.voxel_indices
    assert vox is not None and vox.shape[:3] == (1, 15, 20)
    flat = vox[vox >= 0]
    assert len(flat) > 1000
    tsdf, w = vol.tsdf.reshape(-1)[flat], vol.weight.reshape(-1)[flat]
    assert torch.all((tsdf > 0) | (w == 0))  # nothing behind a surface before the hit
    # visited voxels lie on their pixel's ray (within a voxel's half diagonal of it)
    R, v = vol.resolution, vol.voxel_size
    ijk = np.stack(np.unravel_index(flat.numpy(), (R, R, R)), -1)
    centres = transform_points(vol.T_world_task, (ijk + 0.5) * v)
    pix = torch.nonzero(vox[0] >= 0)[:, :2].numpy()  # (n, 2) = (v, u) for every visited sample
    rays = small.pixel_rays()[pix[:, 0], pix[:, 1]] @ T[:3, :3].T
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    rel = centres - T[:3, 3]
    dist = np.linalg.norm(rel - np.sum(rel * rays, 1, keepdims=True) * rays, axis=1)
    assert dist.max() < 0.5 * np.sqrt(3) * v + 1e-6
    # rays that hit stop right at the surface: the last visited voxel is next to the hit point
    hit = res.hit[0].numpy()
    assert hit.sum() > 100
    vv, uu = np.nonzero(hit)
    last = np.array([vox[0, a, b][vox[0, a, b] >= 0][-1].item() for a, b in zip(vv, uu, strict=True)])
    ijk = np.stack(np.unravel_index(last, (R, R, R)), -1)
    last_c = transform_points(vol.T_world_task, (ijk + 0.5) * v)
    p_hit = transform_points(T, small.pixel_rays()[vv, uu] * res.depth[0].numpy()[vv, uu, None])
    assert np.linalg.norm(last_c - p_hit, axis=1).max() < (0.5 * np.sqrt(3) + 0.5) * v + 1e-6


def test_empty_volume_and_missing_rays(scene, small_camera):
    vol = TSDFVolume(scene.T_world_task)
    res = raycast(vol, scene.all_round_views()[:2], small_camera.scaled(40, 30))
    assert not res.hit.any() and float(res.depth.abs().max()) == 0.0
    away = look_at([0.5, 0.0, 1.0], [0.5, 0.0, 2.0])  # looking up, away from the cube
    res = raycast(scene.volume(scene.all_round_views()), away, small_camera.scaled(40, 30), return_voxels=True)
    assert not res.hit.any()
    assert torch.all(res.voxel_indices == -1)


def test_ray_box_slab():
    o = torch.tensor([[-1.0, 0.5, 0.5], [-1.0, 2.0, 0.5]])
    d = torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    tn, tf = ray_box(o, d, torch.zeros(3), torch.ones(3))
    assert float(tn[0]) == pytest.approx(1.0) and float(tf[0]) == pytest.approx(2.0)
    assert float(tn[1]) > float(tf[1])  # misses


def test_bad_poses_are_rejected(volume, small_camera):
    with pytest.raises(ValueError, match="T_world_cam"):
        raycast(volume, np.eye(3), small_camera)
    with pytest.raises(TypeError, match="TSDFVolume"):
        GridTensors.of(np.zeros((40, 40, 40)))  # type: ignore[arg-type]


# --- the C kernel (empty-space skipping) against the torch march over whole rays --------------------------

from conftest import KERNELS_OFF  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from acevis.core import raycast as rc  # noqa: E402
from acevis.core.ckernel import kernels  # noqa: E402
from acevis.core.geometry import CameraIntrinsics  # noqa: E402

needs_kernel = pytest.mark.skipif(kernels() is None, reason=KERNELS_OFF)


def _random_grid(seed: int, R: int, kind: str, observed: float) -> rc.GridTensors:
    """A random TSDF over a 0.3 m cube: independent values, or spheres' signed distance (real surfaces),
    with a random share of voxels unobserved."""
    g = np.random.default_rng(seed)
    v = 0.3 / R
    if kind == "noise":
        tsdf = g.uniform(-1.0, 1.0, (R, R, R))
        tsdf[g.uniform(size=tsdf.shape) < 0.3] = 1.0  # free space beyond truncation
    else:
        c = (np.stack(np.meshgrid(*[np.arange(R)] * 3, indexing="ij"), -1) + 0.5) * v
        sd = np.full((R, R, R), np.inf)
        for _ in range(int(g.integers(1, 4))):
            centre, radius = g.uniform(0.05, 0.25, 3), g.uniform(0.02, 0.1)
            sd = np.minimum(sd, np.linalg.norm(c - centre, axis=-1) - radius)
        tsdf = np.clip(sd / (4 * v) + g.normal(0, 0.05, sd.shape), -1.0, 1.0)
    weight = (g.uniform(size=tsdf.shape) < observed).astype(np.float32) * g.integers(1, 4, tsdf.shape)
    T = np.eye(4)
    T[:3, 3] = g.uniform(-1, 1, 3)
    return rc.GridTensors(torch.as_tensor(tsdf, dtype=torch.float32), torch.as_tensor(weight, dtype=torch.float32),
                          T, v, 4 * v)


def _random_views(seed: int, grid: rc.GridTensors, k: int) -> np.ndarray:
    g = np.random.default_rng(seed + 1)
    centre = grid.T_world_task[:3, 3] + 0.15
    out = []
    for _ in range(k):
        dirn = g.normal(size=3)
        dirn /= np.linalg.norm(dirn)
        eye = centre + dirn * g.uniform(0.05, 0.8)  # some inside the cube
        out.append(look_at(eye, centre + g.normal(0, 0.05, 3), up=g.normal(size=3)))
    return np.stack(out)


@needs_kernel
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10**6), R=st.integers(3, 14), kind=st.sampled_from(["noise", "spheres"]),
       observed=st.sampled_from([0.3, 0.8, 1.0]), mode=st.sampled_from(["trilinear", "nearest"]),
       step=st.sampled_from([0.5, 0.37, 1.0]), kind_x=st.sampled_from(["surface", "any"]))
def test_kernel_equals_the_torch_march_on_random_grids_and_rays(seed, R, kind, observed, mode, step, kind_x):
    """The kernel's first crossing equals :func:`first_crossing` of one torch :func:`march` over each
    whole ray, exactly (the same samples and float32 arithmetic; the skipping only leaves out samples
    that cannot be a crossing's second one)."""
    grid = _random_grid(seed, R, kind, observed)
    T = _random_views(seed, grid, 3)
    intr = CameraIntrinsics.from_fov(12, 9, 60.0)
    o, d, t0, t1, dt, n = rc._rays(grid, T, intr, step, 0.0, 10.0)
    ms = rc.march(grid, o, d, t0, t0 + (n - 1).clamp(min=0) * dt, step * grid.voxel_size, mode, with_index=False)
    j_ref, t_ref = rc.first_crossing(ms, kind_x)
    j_ref = torch.where(n > 1, j_ref, torch.full_like(j_ref, -1))
    t_ref = torch.where(n > 1, t_ref, torch.zeros_like(t_ref))
    for skip in (True, False):
        got = rc.march_kernel(grid, o, d, t0, dt, n, step, mode, kind_x, skip=skip, threads=1)
        assert got is not None
        j, t = got
        assert torch.equal(j, j_ref), (skip, torch.nonzero(j != j_ref)[:5])
        assert torch.equal(t, t_ref), (skip, (t - t_ref).abs().max())


@needs_kernel
@pytest.mark.parametrize("mode", ["trilinear", "nearest"])
def test_raycast_equals_the_torch_block_march(scene, volume, mode):
    """The public raycast (kernel) against the torch block march it replaces, on the bench-like scene:
    the same hits, depths within 1e-6 m (the block march restarts its sample parameter every 32
    steps, one rounding away from the kernel's)."""
    poses = scene.all_round_views()
    small = scene.intr.scaled(40, 30)
    grid = GridTensors.of(volume)
    T = rc.as_pose_batch(poses)
    o, d, t0, t1, dt, n = rc._rays(grid, T, small, 0.5, 0.0, 10.0)
    ref = rc._raycast_torch(grid, len(T), 30, 40, o, d, t0, t1, dt, n, 0.5, mode, False, 4_000_000)
    for threads in (1, 2):
        torch.set_num_threads(threads)
        got = raycast(volume, poses, small, mode=mode)
        assert torch.equal(got.hit, ref.hit)
        torch.testing.assert_close(got.depth, ref.depth, atol=1e-6, rtol=0)
    torch.set_num_threads(2)


def test_raycast_without_the_kernel_is_the_torch_path(scene, volume, monkeypatch):
    monkeypatch.setenv("ACEVIS_CKERNEL", "0")
    assert kernels() is None
    poses = scene.all_round_views()[:2]
    res = raycast(volume, poses, scene.intr.scaled(20, 15))
    assert res.hit.any()


@needs_kernel
def test_the_skip_field_is_the_chessboard_distance():
    from scipy.ndimage import distance_transform_cdt

    grid = _random_grid(3, 11, "spheres", 0.8)
    neg = ((grid.weight > 0) & (grid.tsdf < 1e-20)).numpy()
    f = rc.skip_field(grid, "nearest").numpy()
    np.testing.assert_array_equal(f, np.minimum(distance_transform_cdt(~neg, metric="chessboard"), 255))
    cells = np.zeros((12, 12, 12), bool)
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):
                cells[a:a + 11, b:b + 11, c:c + 11] |= neg
    f = rc.skip_field(grid, "trilinear").numpy()
    np.testing.assert_array_equal(f, np.minimum(distance_transform_cdt(~cells, metric="chessboard"), 255))
