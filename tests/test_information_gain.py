"""Information gain (Breyer et al.) of candidate views on an analytic box scene."""

from __future__ import annotations

import numpy as np
import pytest
from box_scene import BoxScene
from hypothesis import given, settings
from hypothesis import strategies as st

from acevis.core.geometry import invert, look_at, transform_points
from acevis.core.information_gain import bbox_voxel_mask, information_gain
from acevis.core.raycast import GridTensors
from acevis.core.tsdf import TSDFVolume
from acevis.core.views import breyer_candidate_views, sphere_views


@pytest.fixture(scope="module")
def scene() -> BoxScene:
    return BoxScene()


@pytest.fixture(scope="module")
def rays(scene):
    return scene.intr.scaled(64, 48)


def test_unseen_side_has_more_gain_than_the_view_taken(scene, rays):
    front, back = scene.side_view(180.0), scene.side_view(0.0)
    vol = scene.volume(front[None])
    ig = information_gain(vol, scene.bbox, np.stack([front, back]), rays)
    assert ig.gain.shape == (2,) and ig.gain.dtype == np.int64
    assert ig.gain[1] > 50  # the hidden back half of the box
    assert ig.gain[0] <= 5  # what the camera already saw
    assert ig.gain[1] > 10 * max(ig.gain[0], 1)


def test_gain_drops_after_integrating_the_view(scene, rays):
    front, back = scene.side_view(180.0), scene.side_view(0.0)
    cands = breyer_candidate_views(scene.bbox)
    before = information_gain(scene.volume(front[None]), scene.bbox, np.concatenate([back[None], cands]), rays)
    after = information_gain(scene.volume(np.stack([front, back])), scene.bbox, np.concatenate([back[None], cands]), rays)
    assert after.gain[0] < 0.1 * before.gain[0]
    assert np.all(after.gain <= before.gain)  # observing never adds unknown voxels here
    assert after.gain.sum() < 0.5 * before.gain.sum()


def _frustum_count(vol: TSDFVolume, scene: BoxScene, T: np.ndarray, intr) -> int:
    """Bbox voxels whose centres project inside the image, in front of the camera."""
    grid = GridTensors.of(vol)
    mask = bbox_voxel_mask(grid, scene.bbox).numpy()
    ijk = np.argwhere(mask)
    p = transform_points(invert(T), transform_points(vol.T_world_task, (ijk + 0.5) * vol.voxel_size))
    u = intr.fx * p[:, 0] / p[:, 2] + intr.cx
    v = intr.fy * p[:, 1] / p[:, 2] + intr.cy
    inside = (p[:, 2] > 0) & (u > -0.5) & (u < intr.width - 0.5) & (v > -0.5) & (v < intr.height - 0.5)
    return int(inside.sum())


def test_all_unobserved_bbox_counts_the_voxels_in_the_frustum(scene, rays):
    vol = TSDFVolume(scene.T_world_task)
    n_box = int(bbox_voxel_mask(GridTensors.of(vol), scene.bbox).sum())
    full_view = scene.side_view(180.0)
    # a camera that sees only part of the bbox: looking past it
    partial = look_at(scene.center + np.array([-0.3, 0.0, 0.25]), scene.center + np.array([0.0, 0.22, 0.0]))
    ig = information_gain(vol, scene.bbox, np.stack([full_view, partial]), rays)
    covered = [_frustum_count(vol, scene, T, rays) for T in (full_view, partial)]
    assert covered[0] == n_box and 0 < covered[1] < n_box
    # rays at the image border also pass voxels whose centres project just outside it
    for g, c in zip(ig.gain, covered, strict=True):
        assert 0.9 * c <= g <= min(c + 0.1 * n_box, n_box), (g, c)


def test_deterministic_and_batched_like_single_views(scene, rays):
    vol = scene.volume(scene.side_view(180.0)[None])
    poses = breyer_candidate_views(scene.bbox)
    a = information_gain(vol, scene.bbox, poses, rays)
    b = information_gain(vol.snapshot(), scene.bbox, poses, rays)
    np.testing.assert_array_equal(a.gain, b.gain)
    np.testing.assert_array_equal(a.gain_images, b.gain_images)
    singles = [information_gain(vol, scene.bbox, T, rays).gain[0] for T in poses[:4]]
    np.testing.assert_array_equal(a.gain[:4], singles)


def test_gain_images_and_depth(scene, rays):
    vol = scene.volume(scene.side_view(180.0)[None])
    poses = np.stack([scene.side_view(0.0), scene.side_view(90.0)])
    ig = information_gain(vol, scene.bbox, poses, rays, render_depth=True)
    assert ig.gain_images.shape == (2, rays.height, rays.width) and ig.gain_images.dtype == np.float32
    assert ig.depth_images.shape == (2, rays.height, rays.width)
    # per-ray counts add up to at least the distinct count (rays may share voxels), and the rays
    # that gain something are ones that reached the bbox
    assert np.all(ig.gain_images.reshape(2, -1).sum(1) >= ig.gain)
    assert np.all((ig.gain_images > 0).reshape(2, -1).sum(1) <= ig.rays)
    # rays far from the target gain nothing
    assert ig.gain_images[:, 0, 0].max() == 0 and ig.gain_images[:, -1, -1].max() == 0
    assert (ig.depth_images > 0).any()
    none = information_gain(vol, scene.bbox, poses, rays, return_images=False)
    assert none.gain_images is None and none.depth_images is None
    np.testing.assert_array_equal(none.gain, ig.gain)


@settings(max_examples=12, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 70.0), st.floats(0.0, 360.0)), min_size=1, max_size=3),
       st.sampled_from([1, 5, 32]))
def test_blocked_march_counts_exactly_what_one_long_march_counts(scene, rays, seen_from, block):
    """The early-exit march (rays dropped once they cross a surface) gives today's gains and per-ray
    images for any observed views, neighbours included."""
    sc = BoxScene(neighbours=[((0.04, 0.05, 0.12), (0.5, 0.075)), ((0.06, 0.03, 0.05), (0.43, -0.02))])
    views = np.stack([sphere_views(sc.center, 0.4, (p,), 1, a)[0] for p, a in seen_from])
    vol = sc.volume(views)
    poses = breyer_candidate_views(sc.bbox, 0.3, (0.0, 15.0, 30.0, 45.0, 60.0), 8)
    ref = information_gain(vol, sc.bbox, poses, rays, block_steps=0)
    got = information_gain(vol, sc.bbox, poses, rays, block_steps=block)
    np.testing.assert_array_equal(got.gain, ref.gain)
    np.testing.assert_array_equal(got.gain_images, ref.gain_images)
    np.testing.assert_array_equal(got.rays, ref.rays)
