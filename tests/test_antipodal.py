"""Geometric antipodal grasp detector on analytic box scenes fused into a TSDF."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from box_scene import BoxScene

from acevis.core.antipodal import (
    AntipodalDetector,
    GeometricDetectorConfig,
    approach_directions,
    unobserved_classes,
)
from acevis.core.geometry import Bbox, look_at, make_pose, transform_points
from acevis.core.grasp import W_MAX, GraspSet
from acevis.core.loop import LoopConfig
from acevis.core.raycast import GridTensors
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
    good = top.select(top.qualities > LoopConfig().q_max)
    # every top-down grasp confident enough to stop on closes across x or y (corner-to-corner
    # diagonals, whose contact normals the 7.5 mm grid rounds, can still reach q_min: the loop
    # executes the best grasp, never those); its width is that side of the box + margin,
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


def test_score_is_the_documented_product(full_grasps):
    q = full_grasps.qualities
    assert np.all((q >= 0) & (q <= 1))
    assert np.all(np.diff(q) <= 0)  # best first
    ex, c = full_grasps.extras, GeometricDetectorConfig()
    tilt = np.degrees(np.arccos(np.clip(-full_grasps.rotations[:, 2, 2], -1, 1)))
    side = np.clip((tilt - c.side_approach_from_deg) / (90.0 - c.side_approach_from_deg), 0, 1)
    expected = ((1 - c.antipodality_weight * (1 - ex["antipodality"])) * (1 - c.patch_weight * (1 - ex["patch"]))
                * (1 - c.clearance_weight * (1 - np.clip(ex["clearance"] / c.clearance_scale, 0, 1)))
                * (1 - c.observed_weight * (1 - ex["observed"])) * (1 - c.side_approach_weight * side)
                * (1 - ex["unobserved"]) ** c.unobserved_penalty)
    np.testing.assert_allclose(q, expected, rtol=1e-4, atol=1e-6)
    # grasps near the edge of the friction cone score well below the execution threshold; a
    # weak contact patch alone costs little (on SAPIEN it hardly changes the outcome)
    poor = ex["antipodality"] < 0.5
    assert poor.any() and q[poor].max() < 1 - 0.5 * c.antipodality_weight <= LoopConfig().q_min
    small_patch = (ex["patch"] < 0.6) & ~poor
    assert small_patch.any() and q[small_patch].max() > q[poor].max()
    # horizontal approaches are discounted (the arm behind the hand is not modelled)
    horizontal = tilt > 85
    assert horizontal.any() and q[horizontal].max() <= 1 - c.side_approach_weight + 1e-6


def finger_voxels(detector: AntipodalDetector, vol: TSDFVolume, T_world_grasp: np.ndarray) -> np.ndarray:
    """Voxel indices (P, 3) holding the opened fingers' collision points of one grasp (clipped to the grid)."""
    P = transform_points(T_world_grasp, detector._finger_points)
    ijk = np.floor((P - vol.T_world_task[:3, 3]) / vol.voxel_size).astype(int)
    return np.clip(ijk, 0, vol.resolution - 1)


def top_down_pose(center_xy, z: float, closing_axis: int) -> np.ndarray:
    """A straight-down grasp (4, 4) at (center_xy, z) closing along world x (0) or y (1)."""
    a = np.array([0.0, 0.0, -1.0])
    y = np.eye(3)[closing_axis]
    return make_pose(np.stack([np.cross(y, a), y, a], 1), np.array([center_xy[0], center_xy[1], z]))


def fingers_inside(detector: AntipodalDetector, grasps: GraspSet, lo, hi, margin: float = 0.0) -> np.ndarray:
    """(N,) whether any finger point of each grasp lies more than ``margin`` inside the box [lo, hi]."""
    P = gripper_points_world(detector, grasps)[:, : len(detector._finger_points)]
    return np.all((P > np.asarray(lo) + margin) & (P < np.asarray(hi) - margin), axis=-1).any(axis=1)


def test_side_view_occupied_mode_rejects_fingers_in_unobserved_space(scene, full_grasps):
    det = AntipodalDetector(GeometricDetectorConfig(unobserved="occupied"))
    vol = scene.volume(scene.side_view(180.0)[None])  # from -x: the +x half of the box is unseen
    gs = det.detect(vol, scene.bbox, None, torch.Generator().manual_seed(0))
    top = gs.extras["approach_source"] == 0
    closes_along_x = np.abs(gs.rotations[:, 0, 1]) > 0.87
    # with full observation there are many such grasps; from the side one finger would sit
    # behind the box, in space never seen
    assert ((full_grasps.extras["approach_source"] == 0) & (np.abs(full_grasps.rotations[:, 0, 1]) > 0.87)).sum() > 0
    assert not (top & closes_along_x).any()
    # the conservative mode: no returned grasp puts any finger point into an unobserved voxel
    W = vol.weight.numpy()
    for T in gs.poses:
        ijk = finger_voxels(det, vol, T)
        assert np.all(W[ijk[:, 0], ijk[:, 1], ijk[:, 2]] > 0)
    assert len(gs) == 0 or gs.qualities.max() < 0.95


def test_side_view_never_puts_a_finger_behind_the_box(scene, detector):
    vol = scene.volume(scene.side_view(180.0)[None])
    gs = detector.detect(vol, scene.bbox, None, torch.Generator().manual_seed(0))
    assert len(gs) > 0
    # the seen -x half offers grasps closing along y; closing along x would put the +x finger in
    # the space behind the box that no view saw (hidden behind its observed faces)
    closes_along_x = np.abs(gs.rotations[:, 0, 1]) > 0.87
    top = gs.extras["approach_source"] == 0
    assert not (top & closes_along_x).any()
    assert (top & ~closes_along_x).any()
    _, hidden = unobserved_classes(GridTensors.of(vol), detector.config.deep_unobserved, detector.config.hidden_distance)
    H = hidden.numpy()
    assert H.any()
    for T in gs.poses:
        ijk = finger_voxels(detector, vol, T)
        assert not H[ijk[:, 0], ijk[:, 1], ijk[:, 2]].any()
    assert not fingers_inside(detector, gs, scene.lo, scene.hi, 0.002).any()


def shadow_view(scene: BoxScene, offset: float = 0.05, height: float = 0.35) -> np.ndarray:
    """A straight-down camera (4, 4) ``offset`` metres to -x of the box, ``height`` above the table:
    the box's +x side lies in its own shadow."""
    eye = np.array([scene.center[0] - offset, scene.center[1], height])
    return look_at(eye, eye + np.array([0.0, 0.0, -1.0]), up=np.array([1.0, 0.0, 0.0]))


def test_single_top_view_grasps_with_a_finger_in_the_shadow(scene, detector):
    vol = scene.volume(shadow_view(scene)[None])
    W = vol.weight.numpy()
    gs = detector.detect(vol, scene.bbox, None, torch.Generator().manual_seed(0))
    top = gs.select(gs.extras["approach_source"] == 0)
    q_min = LoopConfig().q_min
    good = top.select(top.qualities > q_min)
    assert len(good) > 0
    # some of them put finger points into voxels no ray reached (the shadow beside the box)
    in_shadow = np.array([(W[tuple(finger_voxels(detector, vol, T).T)] == 0).sum() for T in good.poses])
    assert in_shadow.max() > 0
    assert np.all(good.extras["unobserved_fingers"][in_shadow > 0] > 0)
    # ... among them real grasps on the box: centred on it, closing across a side, fingers outside it
    side = np.argmax(np.abs(good.rotations[:, :2, 1]), axis=1)
    across = np.abs(good.rotations[np.arange(len(good)), side, 1]) > 0.95
    g = good.select(np.flatnonzero((in_shadow > 0) & across))
    side = side[(in_shadow > 0) & across]
    assert len(g) > 0
    k = np.arange(len(g))
    assert np.all(np.abs(g.centers[k, side] - scene.center[side]) < 0.006)  # midway across the side
    assert np.all((g.centers[:, :2] > scene.lo[:2]) & (g.centers[:, :2] < scene.hi[:2]))
    assert not fingers_inside(detector, g, scene.lo, scene.hi).any()
    assert np.all(np.abs(g.widths - (scene.size[side] + detector.config.width_margin)) < 0.0115)
    # the conservative rule finds nothing this good from this view
    old = AntipodalDetector(GeometricDetectorConfig(unobserved="occupied"))
    old_top = old.detect(vol, scene.bbox, None, torch.Generator().manual_seed(0))
    assert not (old_top.qualities[old_top.extras["approach_source"] == 0] > q_min).any()


def test_unobserved_share_lowers_the_score(scene):
    vol = scene.volume(shadow_view(scene)[None])
    plain = AntipodalDetector(GeometricDetectorConfig(unobserved_penalty=0.0)).detect(vol, scene.bbox, None, 0)
    strong = AntipodalDetector(GeometricDetectorConfig(unobserved_penalty=4.0)).detect(vol, scene.bbox, None, 0)
    # same candidates, same tests: only the score changes, by (1 - u) ** penalty
    assert len(plain) == len(strong) > 0
    a = plain.select(np.argsort(plain.extras["index"]))
    b = strong.select(np.argsort(strong.extras["index"]))
    np.testing.assert_array_equal(a.extras["index"], b.extras["index"])
    u = a.extras["unobserved"]
    assert u.max() > 0.05 and np.all((u >= 0) & (u <= 1))
    np.testing.assert_allclose(b.qualities, a.qualities * (1.0 - u) ** 4.0, rtol=1e-4, atol=1e-6)


def test_finger_in_observed_occupied_space_is_rejected():
    # a 5 cm neighbour 2.5 cm beyond the target's +y face, everything observed from all round
    sc = BoxScene(neighbours=[((0.05, 0.05, 0.08), (0.5, 0.0175 + 0.025 + 0.025))])
    vol = sc.volume(sc.all_round_views())
    det = AntipodalDetector()
    z = sc.hi[2] - 0.02
    # closing along y, the opened +y finger (4 to 5.4 cm from the centre) is 1.1 cm into the neighbour
    res = det.score_with_counts(vol, top_down_pose(sc.center, z, 1))
    assert len(res.grasps) == 0
    assert res.counts.observed_contacts == 1 and res.counts.collision_free == 0
    # closing along x is clear and a good grasp
    ok = det.score(vol, top_down_pose(sc.center, z, 0))
    assert len(ok) == 1 and ok.qualities[0] > 0.9 and ok.extras["index"][0] == 0
    # the same in the detector's own candidates: no finger more than 2 mm inside either box
    gs = det.detect(vol, sc.bbox, None, 0)
    assert len(gs) > 0
    for lo, hi in sc.boxes:
        assert not fingers_inside(det, gs, lo, hi, 0.002).any()
    top = gs.extras["approach_source"] == 0
    along_y = np.abs(gs.rotations[:, 1, 1]) > 0.87
    assert not (top & along_y).any() and (top & ~along_y).any()


def test_finger_in_a_hidden_neighbour_is_rejected():
    # target A at (0.5, 0); neighbour B 1.5 cm beyond its +x face; a taller C in front of B (-y)
    # hides B (and clears the palm of a grasp on A closing along x)
    bx = 0.5 + 0.025 + 0.015 + 0.02
    b, c = ((0.04, 0.04, 0.08), (bx, 0.0)), ((0.05, 0.03, 0.12), (bx, -0.06))
    sc = BoxScene(neighbours=[b, c])
    view = sc.side_view(270.0, polar_deg=60.0)  # from -y
    vol = sc.volume(view[None])
    det = AntipodalDetector()
    pose_x = top_down_pose(sc.center, sc.hi[2] - 0.03, 0)  # the +x finger goes into B
    ijk = finger_voxels(det, vol, pose_x)
    P = transform_points(pose_x, det._finger_points)
    plus_x = P[:, 0] > sc.center[0]
    W = vol.weight.numpy()
    assert (W[tuple(ijk[plus_x].T)] == 0).mean() > 0.6  # that finger is mostly in unseen space
    r = det.score(vol, pose_x)
    assert len(r) == 0 or r.qualities[0] < 0.5
    # the same grasp with A and C seen from all round (no B): accepted, and good
    sc_free = BoxScene(neighbours=[c])
    ok = det.score(sc_free.volume(sc_free.all_round_views()), pose_x)
    assert len(ok) == 1 and ok.qualities[0] > 0.9
    # nothing the detector proposes from this view has a finger more than 2 mm inside B
    gs = det.detect(vol, sc.bbox, view[:3, 2], 0)
    assert not fingers_inside(det, gs, *sc.boxes[1], 0.002).any()


def test_unobserved_classes_on_a_single_top_view():
    scene = BoxScene(size=(0.06, 0.06, 0.1))
    vol = scene.volume(shadow_view(scene)[None])
    grid = GridTensors.of(vol)
    cfg = GeometricDetectorConfig()
    observed, hidden = (t.numpy() for t in unobserved_classes(grid, cfg.deep_unobserved, cfg.hidden_distance))
    assert observed.shape == hidden.shape == (vol.resolution,) * 3
    assert not (observed & hidden).any()
    C = vol.voxel_centres(world=True).reshape(observed.shape + (3,))
    # the box's core, more than 2 cm inside its faces and below the observed band under its top,
    # down to the table (under a seen surface, however far from it), and the table under the box
    core = np.all((C > scene.lo + 0.02) & (C < scene.hi - [0.02, 0.02, 0.04]), axis=-1)
    assert core.any() and hidden[core].all()
    under_table = np.all(np.abs(C[..., :2] - scene.center[:2]) < 0.02, axis=-1) & (C[..., 2] < -0.01)
    assert under_table.any() and hidden[under_table].all()
    # just beside the box's shadowed +x face, at mid height: unseen, but a shadow, not hidden
    beside = (np.abs(C[..., 1] - scene.center[1]) < 0.01) & (C[..., 2] > 0.02) & (C[..., 2] < 0.06) & (
        np.abs(C[..., 0] - scene.hi[0] - 0.01) < 0.004)
    assert beside.any() and not hidden[beside].any() and not observed[beside].all()
    # outside the camera's view above the scene: unseen and far from anything seen, not hidden
    remote = ~observed & (C[..., 2] > scene.hi[2] + 0.06)
    assert remote.any() and not hidden[remote].any()
    # a smaller deep_unobserved (less free space needed nearby) or hidden_distance changes the
    # hidden set monotonically
    more = unobserved_classes(grid, 0.5 * cfg.deep_unobserved, cfg.hidden_distance)[1].numpy()
    assert more.sum() > hidden.sum() and not (hidden & ~more).any()
    less = unobserved_classes(grid, cfg.deep_unobserved, 0.0)[1].numpy()
    assert less.sum() < hidden.sum() and not (less & ~hidden).any() and less[core].all()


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
