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
