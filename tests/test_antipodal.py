"""Geometric antipodal grasp detector on analytic box scenes fused into a TSDF."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from box_scene import BoxScene

from acevis.core.antipodal import AntipodalDetector, GeometricDetectorConfig, approach_directions
from acevis.core.geometry import Bbox, transform_points
from acevis.core.grasp import W_MAX, GraspSet
from acevis.core.tsdf import TSDFVolume


@pytest.fixture(scope="module")
def scene() -> BoxScene:
    # a 5 x 3.5 x 8 cm box at (0.5, 0): the task frame's origin is far from the world's
    return BoxScene()


@pytest.fixture(scope="module")
def full_volume(scene) -> TSDFVolume:
    return scene.volume(scene.all_round_views())


@pytest.fixture(scope="module")
def detector() -> AntipodalDetector:
    return AntipodalDetector()


@pytest.fixture(scope="module")
def full_grasps(scene, full_volume, detector) -> GraspSet:
    return detector.detect(full_volume, scene.bbox, None, torch.Generator().manual_seed(0))


def gripper_points_world(detector: AntipodalDetector, grasps: GraspSet) -> np.ndarray:
    """Collision points of the opened fingers and the palm of every grasp (N, P, 3), world."""
    P = np.concatenate([detector._finger_points, detector._palm_points])
    return np.stack([transform_points(T, P) for T in grasps.poses])


def test_best_grasp_on_fully_observed_box(scene, full_grasps):
    assert len(full_grasps) > 50
    best = full_grasps.best()
    assert best.quality > 0.95
    # centred on the object: xy on the box's axis, height inside the box
    assert np.linalg.norm(best.center[:2] - scene.center[:2]) < 0.006
    assert 0.0 < best.center[2] < scene.hi[2]
    # the closing axis is horizontal and crosses the box along one of its sides
    y = best.pose[:3, 1]
    assert abs(y[2]) < 0.1
    side = int(np.argmax(np.abs(y[:2])))
    assert abs(y[side]) > 0.95
    # contacts on the two opposite faces; width = that side + margin (the projective TSDF puts
    # a thin box's faces a few mm outward, so allow one voxel)
    c0, c1 = full_grasps.extras["contacts"][0]
    assert abs(abs(c1[side] - c0[side]) - scene.size[side]) < 0.0075
    margin = GeometricDetectorConfig().width_margin
    assert abs(best.width - (scene.size[side] + margin)) < 0.0075


def test_top_down_grasps_are_high_quality_and_widths_match(scene, full_grasps):
    top = full_grasps.select(full_grasps.extras["approach_source"] == 0)
    assert len(top) > 20 and top.qualities.max() > 0.95
    good = top.select(top.qualities > 0.9)
    # every good top-down grasp closes across x or y; its width is that side of the box + margin,
    # never narrower, and at most ~1.5 voxels wider: a projective TSDF fused from views all around
    # bleeds a thin box's faces outward (voxels seen *through* the box within the truncation
    # band get negative observations), by ~2-5 mm per side here
    y = good.rotations[:, :, 1]
    side = np.argmax(np.abs(y[:, :2]), axis=1)
    expected = scene.size[side] + GeometricDetectorConfig().width_margin
    err = good.widths - expected
    assert np.all(err > -0.003) and np.all(err < 0.0115), err


def test_no_grasp_collides_with_table_or_box(scene, full_grasps, detector):
    pts = gripper_points_world(detector, full_grasps)  # (N, P, 3)
    assert pts[..., 2].min() > 0.0  # fingers and palm above the table
    top = full_grasps.extras["approach_source"] == 0
    tips_z = full_grasps.centers[top, 2] - detector.gripper.tip_offset
    assert np.all(tips_z > 0.0)
    # no finger point (opened to the max width) inside the box
    fingers = pts[:, : len(detector._finger_points)]
    inside = np.all((fingers > scene.lo) & (fingers < scene.hi), axis=-1)
    assert not inside.any()


def test_scores_are_calibrated(full_grasps):
    q = full_grasps.qualities
    assert np.all((q >= 0) & (q <= 1))
    assert np.all(np.diff(q) <= 0)  # best first
    # marginal grasps (poor antipodality or contact patch) score well below the best
    marginal = (full_grasps.extras["antipodality"] < 0.5) | (full_grasps.extras["patch"] < 0.6)
    assert marginal.any()
    assert q[marginal].max() < 0.6


def test_side_view_only_rejects_fingers_in_unobserved_space(scene, detector, full_grasps):
    vol = scene.volume(scene.side_view(180.0)[None])  # from -x: the +x half of the box is unseen
    gs = detector.detect(vol, scene.bbox, None, torch.Generator().manual_seed(0))
    top = gs.extras["approach_source"] == 0
    closes_along_x = np.abs(gs.rotations[:, 0, 1]) > 0.87
    # with full observation there are many such grasps; from the side one finger would sit
    # behind the box, in space never seen
    assert (full_grasps.extras["approach_source"] == 0).sum() > 0
    assert not (top & closes_along_x).any()
    # no returned grasp puts any finger point into an unobserved voxel
    W = vol.weight.numpy()
    o, v = vol.T_world_task[:3, 3], vol.voxel_size
    fingers = gripper_points_world(detector, gs)[:, : len(detector._finger_points)].reshape(-1, 3)
    ijk = np.floor((fingers - o) / v).astype(int)
    ok = np.all((ijk >= 0) & (ijk < vol.resolution), axis=1)
    ijk = ijk[ok]
    assert np.all(W[ijk[:, 0], ijk[:, 1], ijk[:, 2]] > 0)
    # partial observation: nothing reaches the confident-stop threshold
    assert len(gs) == 0 or gs.qualities.max() < 0.95


def test_empty_bbox_and_unobserved_volume_give_no_grasps(scene, full_volume, detector):
    beside = Bbox.from_arrays(scene.lo + [0.0, 0.08, 0.0], scene.hi + [0.0, 0.08, 0.0])  # observed free space
    assert len(detector.detect(full_volume, beside, None, 0)) == 0
    fresh = TSDFVolume(scene.T_world_task)  # nothing observed at all
    empty = detector.detect(fresh, scene.bbox, None, 0)
    assert len(empty) == 0
    assert empty.centers.shape == (0, 3) and empty.rotations.shape == (0, 3, 3)


def test_deterministic_for_a_seed(scene, full_volume):
    detector = AntipodalDetector(GeometricDetectorConfig(num_candidates=1024))
    a = detector.detect(full_volume, scene.bbox, None, torch.Generator().manual_seed(7))
    b = detector.detect(full_volume, scene.bbox, None, torch.Generator().manual_seed(7))
    c = detector.detect(full_volume, scene.bbox, None, torch.Generator().manual_seed(8))
    np.testing.assert_array_equal(a.centers, b.centers)
    np.testing.assert_array_equal(a.qualities, b.qualities)
    np.testing.assert_array_equal(a.rotations, b.rotations)
    assert len(a) != len(c) or not np.array_equal(a.centers, c.centers)
    # an int seed or a numpy generator work as well
    d = detector.detect(full_volume, scene.bbox, None, 7)
    np.testing.assert_array_equal(a.centers, d.centers)
    e = detector.detect(full_volume, scene.bbox, None, np.random.default_rng(3))
    assert len(e) > 0


def test_output_frames_and_shapes(scene, full_grasps):
    n = len(full_grasps)
    R = full_grasps.rotations
    assert full_grasps.centers.shape == (n, 3) and R.shape == (n, 3, 3)
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-5)
    assert np.all((full_grasps.widths >= 0) & (full_grasps.widths <= W_MAX))
    # approach on the upper hemisphere (the hand comes from above or the side)
    assert np.all(R[:, 2, 2] <= 1e-6)
    # centres in the world frame, within the target bbox grown by a voxel
    assert np.all(full_grasps.centers > scene.lo - 0.0075) and np.all(full_grasps.centers < scene.hi + 0.0075)
    ex = full_grasps.extras
    assert ex["contacts"].shape == (n, 2, 3)
    for k in ("antipodality", "patch", "clearance", "observed", "approach_source", "shift"):
        assert ex[k].shape == (n,), k
    # the contacts lie on the closing line, on either side of the centre
    d = ex["contacts"] - full_grasps.centers[:, None]
    y = R[:, :, 1]
    along = np.einsum("nki,ni->nk", d, y)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), np.abs(along), atol=1e-5)
    assert np.all(along[:, 0] < 0) and np.all(along[:, 1] > 0)
    # sorted copies and transforms keep the extras consistent
    sub = full_grasps.select(np.arange(min(5, n)))
    assert len(sub) == min(5, n) and sub.extras["contacts"].shape == (len(sub), 2, 3)


def test_view_direction_adds_approaches_along_it(scene, full_volume, detector):
    view = scene.side_view(180.0, polar_deg=40.0)
    vdir = view[:3, 2]
    gs = detector.detect(full_volume, scene.bbox, vdir, 0)
    along = gs.extras["approach_source"] == 2
    assert along.any()
    np.testing.assert_allclose(gs.rotations[along][:, :, 2], np.broadcast_to(vdir, (along.sum(), 3)), atol=1e-5)
    # an upward view direction is ignored (no approach from below the table)
    up = detector.detect(full_volume, scene.bbox, np.array([0.0, 0.0, 1.0]), 0)
    assert not (up.extras["approach_source"] == 2).any()


def test_config_and_directions():
    d = approach_directions((30.0, 90.0), 4)
    assert d.shape == (9, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    np.testing.assert_allclose(d[0], [0, 0, -1])
    np.testing.assert_allclose(d[5:, 2], 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="friction_cone_deg"):
        AntipodalDetector(GeometricDetectorConfig(friction_cone_deg=0.0))
    cfg = GeometricDetectorConfig(num_candidates=256, max_grasps=3)
    from acevis.config import field_docs

    docs = field_docs(GeometricDetectorConfig)
    assert set(docs) >= {"num_candidates", "friction_cone_deg", "width_margin", "pad_z"}
    assert cfg.max_grasps == 3


def test_max_grasps_caps_the_output(scene, full_volume):
    det = AntipodalDetector(GeometricDetectorConfig(num_candidates=1024, max_grasps=4))
    gs = det.detect(full_volume, scene.bbox, None, 0)
    assert len(gs) == 4
