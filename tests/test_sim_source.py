"""SimSource through SAPIEN: the Source protocol, IK and views, arm grasps, floating-hand trials."""

from __future__ import annotations

import numpy as np
import pytest

from acevis.core.geometry import Bbox, look_at, make_pose
from acevis.core.grasp import Grasp, GraspSet, rotation_from_view_angle
from acevis.core.protocols import Source, UnreachableViewError
from acevis.core.records import GraspOutcome
from acevis.core.views import breyer_candidate_views
from acevis.sim.clutter import PlacedObject
from acevis.sim.config import SimConfig
from acevis.sim.poses import pose_error
from acevis.sim.shapes import make_box

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def source():
    from acevis.sim.source import SimSource

    src = SimSource(SimConfig(width=320, height=240))
    yield src
    src.close()


def _lone_box(source, size=(0.05, 0.04, 0.08), xy=(0.45, 0.05), yaw=0.3):
    setup = source.reset_layout([PlacedObject("box", make_box(np.array(size)), np.array(xy, dtype=float), yaw)], "box")
    assert setup.info["target"] == "box" and setup.info["target_visible_fraction"] > 0.99
    return source.world.object("box")


def _top_down(obj, depth_below_top=0.025) -> Grasp:
    """Straight down onto ``obj``, closing along its y axis (the default box's 4 cm side)."""
    T = obj.T_world_obj
    z = np.array([0.0, 0.0, -1.0])
    y = T[:3, 1] - (T[:3, 1] @ z) * z
    y /= np.linalg.norm(y)
    R = np.stack([np.cross(y, z), y, z], axis=1)
    c = obj.bbox().center.copy()
    c[2] = obj.bbox().hi[2] - depth_below_top
    return Grasp(make_pose(R, c), 0.08, 1.0)


def test_is_a_source_and_reset_fills_the_setup(source):
    assert isinstance(source, Source) and source.name == "sim"
    setup = source.reset(0)
    assert setup.seed == 0 and setup.intrinsics.width == 320
    names = [o.name for o in setup.scene]
    assert names[0] == "table" and sum(o.is_target for o in setup.scene) == 1
    target = next(o for o in setup.scene if o.is_target)
    assert target.name == setup.info["target"]
    v = target.vertices @ target.T_world_obj[:3, :3].T + target.T_world_obj[:3, 3]
    assert np.allclose(v.min(0), setup.target_bbox.lo, atol=1e-6) and np.allclose(v.max(0), setup.target_bbox.hi, atol=1e-6)
    assert setup.info["n_objects"] == len(setup.scene) - 1 >= 1
    assert 0 < setup.info["target_visible_fraction"] <= 0.9
    assert np.allclose(setup.T_world_base, np.eye(4))
    assert source.recorded_views() is None
    again = source.reset(0)
    assert again.target_bbox == setup.target_bbox and again.info["target"] == setup.info["target"]
    assert source.reset(1).target_bbox != setup.target_bbox


def test_observe_moves_the_camera_within_a_millimetre(source):
    setup = source.reset(2)
    obs = source.observe(setup.T_world_cam0)
    dp, da = pose_error(obs.T_world_cam, setup.T_world_cam0)
    assert dp < 1e-3 and da < np.deg2rad(0.5)
    assert np.allclose(source.world.robot.fk_camera(source.world.robot.qpos()), obs.T_world_cam, atol=1e-5)  # qpos is float32
    assert obs.depth.shape == (240, 320) and obs.depth.dtype == np.float32 and np.all(np.isfinite(obs.depth))
    truth = source.ground_truth_depth(obs.T_world_cam)
    both = (obs.depth > 0) & (truth > 0)
    assert both.mean() > 0.9 and 0 < np.std((obs.depth - truth)[both]) < 5e-3  # noisy by default
    # the target is seen where the setup says it is
    pts = truth[truth > 0]
    assert pts.min() > 0.2 and pts.max() < 1.5


def test_resolve_views_reports_reachability_without_moving(source):
    setup = source.reset(3)
    q_before = source.world.robot.qpos()
    views = breyer_candidate_views(setup.target_bbox)
    far = look_at([1.6, 0.0, 0.4], [1.9, 0.0, 0.0])[None]  # 1.6 m away: out of reach
    res = source.resolve_views(np.concatenate([views, far]))
    assert np.array_equal(source.world.robot.qpos(), q_before)
    assert res.T_world_cam.shape == (17, 4, 4) and res.reachable.shape == (17,)
    assert res.reachable[:16].mean() >= 0.75 and not res.reachable[16]
    for T_req, T_got, ok in zip(views, res.T_world_cam[:16], res.reachable[:16], strict=True):
        if ok:  # same eye and optical axis, roll may differ
            assert np.allclose(T_req[:3, 3], T_got[:3, 3], atol=1e-3)
            assert T_req[:3, 2] @ T_got[:3, 2] > np.cos(np.deg2rad(0.5))
    k = int(np.argmax(res.reachable))
    first = source.observe(setup.T_world_cam0)
    obs = source.observe(res.T_world_cam[k])
    assert pose_error(obs.T_world_cam, res.T_world_cam[k])[0] < 1e-3
    travel = np.linalg.norm(obs.T_world_cam[:3, 3] - first.T_world_cam[:3, 3])
    assert obs.stamp - first.stamp == pytest.approx(0.1 + travel / 0.25, abs=1e-6)
    with pytest.raises(UnreachableViewError, match=r"camera at \(1\.600, 0\.000, 0\.400\)"):
        source.observe(far[0])


def test_a_view_resolved_as_reachable_is_reached_with_the_joints_found(source, monkeypatch):
    """Breyer's planner on Table-1 scene 1000236 chose a view resolve_views reported reachable whose
    forward-kinematics pose, solved again, missed the IK tolerance: the episode raised. The source
    now moves to a resolved pose with the joints it found, exactly, without solving again."""
    setup = source.reset(3)
    res = source.resolve_views(breyer_candidate_views(setup.target_bbox))
    k = int(np.argmax(res.reachable))
    robot = source.world.robot
    unsolvable = robot.solve_camera(look_at([1.6, 0.0, 0.4], [1.9, 0.0, 0.0])[None], 1)
    monkeypatch.setattr(robot, "solve_camera", lambda T, n_rolls=8: unsolvable)  # IK now fails everywhere
    obs = source.observe(res.T_world_cam[k])
    dp, da = pose_error(obs.T_world_cam, res.T_world_cam[k])
    assert dp < 1e-9 and da < 1e-9
    nudged = res.T_world_cam[k].copy()
    nudged[2, 3] += 1e-4  # not a resolved pose: solved afresh (and here refused)
    with pytest.raises(UnreachableViewError):
        source.observe(nudged)
    source.reset(3)  # a new episode forgets the last one's resolved views
    monkeypatch.setattr(source.world.robot, "solve_camera", lambda T, n_rolls=8: unsolvable)
    with pytest.raises(UnreachableViewError):
        source.observe(res.T_world_cam[k])


def test_views_resolved_twice_in_one_step_are_both_reached_with_their_joints(source, monkeypatch):
    """giga-nbv resolves its candidates, then its along-the-grasp view; when it chose a candidate,
    the second call had replaced the first's joints and the move solved IK afresh (one Table-2
    episode raised UnreachableViewError). Every resolve_views since the arm last moved now counts;
    a move forgets them."""
    setup = source.reset(3)
    first = source.resolve_views(breyer_candidate_views(setup.target_bbox))
    k = int(np.argmax(first.reachable))
    source.resolve_views(first.T_world_cam[k + 1:k + 2])  # a second call in the same step
    robot = source.world.robot
    unsolvable = robot.solve_camera(look_at([1.6, 0.0, 0.4], [1.9, 0.0, 0.0])[None], 1)
    monkeypatch.setattr(robot, "solve_camera", lambda T, n_rolls=8: unsolvable)
    obs = source.observe(first.T_world_cam[k])
    assert pose_error(obs.T_world_cam, first.T_world_cam[k])[0] < 1e-9
    with pytest.raises(UnreachableViewError):  # the arm moved: the step's resolved views are gone
        source.observe(first.T_world_cam[k])


def test_ik_reaches_a_reachable_hand_pose_within_a_millimetre(source):
    robot = source.world.robot
    R = rotation_from_view_angle(np.array([0.1, -0.2, -1.0]), 0.4)
    T = make_pose(R, [0.45, 0.1, 0.25])
    q = robot.ik_hand(T)
    assert q is not None
    lo, hi = robot.qlimits[:7].T
    assert np.all(q >= lo) and np.all(q <= hi)
    dp, da = pose_error(robot.fk_hand(q), T)
    assert dp < 1e-3 and da < np.deg2rad(0.5)
    robot.set_qpos(q)
    source.world.step(1)
    from acevis.sim.poses import from_sapien

    dp2, _ = pose_error(from_sapien(robot.hand.entity.get_pose()), T)
    assert dp2 < 1e-3  # the simulated link, not only the model, is there
    assert robot.ik_hand(make_pose(R, [1.5, 0.0, 0.3])) is None  # beyond the arm's reach
    assert robot.ik_hand(make_pose(R, [0.45, 0.1, -0.05])) is None  # under the table


def test_top_down_grasp_on_an_isolated_box_succeeds(source):
    box = _lone_box(source)
    z0 = box.T_world_obj[2, 3]
    res = source.execute(_top_down(box))
    assert res.outcome == GraspOutcome.SUCCESS, res.info
    assert box.T_world_obj[2, 3] - z0 > 0.08
    assert 0.035 < res.info["finger_width"] < 0.045  # closed on the 4-5 cm box
    with pytest.raises(RuntimeError, match="already executed"):
        source.execute(_top_down(box))


def test_grasp_in_empty_air_fails_and_unreachable_is_not_executable(source):
    box = _lone_box(source)
    air = Grasp(make_pose(rotation_from_view_angle(np.array([0, 0, -1.0]), 0.0), [0.4, -0.15, 0.2]), 0.08, 1.0)
    res = source.execute(air)
    assert res.outcome == GraspOutcome.FAILURE and res.info["reason"] == "closed_empty"
    assert abs(box.T_world_obj[2, 3] - 0.04) < 2e-3
    _lone_box(source)
    far = Grasp(make_pose(np.eye(3), [1.5, 0.0, 0.1]), 0.08, 1.0)
    assert source.execute(far).outcome == GraspOutcome.NOT_EXECUTABLE


def test_floating_hand_trials_label_and_restore(source):
    from acevis.sim.floating import FloatingHandTrials

    box = _lone_box(source)
    world = source.world
    before = world.object_poses()
    q_arm = world.robot.qpos()
    good = _top_down(box)
    air = Grasp(make_pose(good.pose[:3, :3], good.center + [0.0, 0.12, 0.0]), 0.08, 1.0)
    below = Grasp(make_pose(good.pose[:3, :3], good.center - [0.0, 0.0, 0.09]), 0.08, 1.0)  # hand in the table
    rotated = Grasp(good.pose @ make_pose(rotation_from_view_angle(np.array([0, 0, 1.0]), np.pi / 2), np.zeros(3)), 0.08, 1.0)
    grasps = GraspSet(np.array([g.center for g in (good, air, below, rotated)]),
                      np.array([g.pose[:3, :3] for g in (good, air, below, rotated)]), np.full(4, 0.08), np.ones(4))
    trials = FloatingHandTrials(world)
    res = trials.run(grasps, "box")
    assert len(res) == 4
    assert res.reasons[0] == "success" and res.success[0] and res.lifted[0] == "box"
    assert res.reasons[1] == "closed_empty" and not res.success[1]
    assert res.reasons[2] == "collision_pregrasp"
    assert res.outcomes[0] == GraspOutcome.SUCCESS and res.outcomes[1] == GraspOutcome.FAILURE
    assert 0.035 < res.widths[0] < 0.045
    # the scene and the arm are exactly as before
    after = world.object_poses()
    assert all(np.array_equal(before[k], after[k]) for k in before)
    assert np.array_equal(world.robot.qpos(), q_arm) and np.allclose(world.robot.T_world_base, np.eye(4))
    again = trials.run(grasps.select(np.array([0])), "box")
    assert again.success[0] and again.seconds > 0
    with pytest.raises(KeyError, match="no object 'nope'"):
        trials.run(grasps, "nope")


def test_target_bbox_matches_depth(source):
    """Points of the initial depth image that fall in the target's bbox exist (the target is seen)."""
    setup = source.reset(7)
    depth = source.ground_truth_depth(setup.T_world_cam0)
    from acevis.core.geometry import depth_to_points

    pts = depth_to_points(depth, setup.intrinsics, setup.T_world_cam0)
    grown = Bbox.from_arrays(setup.target_bbox.lo - 2e-3, setup.target_bbox.hi + 2e-3)
    assert grown.contains(pts).sum() >= setup.info["target_visible_pixels"] * 0.8


def test_a_pushing_hand_decides_by_the_lift_and_agrees_wherever_nothing_was_touched(source):
    """approach_contact='push' (the arm's rule) never reports collision_approach, and every trial
    that touched nothing on the way in ends exactly as with 'fail' (the same physics until then)."""
    import torch

    from acevis.core.centres import observed_surface, sample_view_centres
    from acevis.core.geometry import look_at, task_frame_for_bbox
    from acevis.core.tsdf import TSDFVolume
    from acevis.sim.floating import FloatingHandTrials, TrialTiming

    setup = source.reset(11)
    world = source.world
    target = world.object(setup.info["target"])
    bbox = target.bbox()
    T = look_at(bbox.center + np.array([0.28, 0.0, 0.28]), bbox.center)  # a 45 deg view of the target
    vol = TSDFVolume(task_frame_for_bbox(bbox))
    vol.integrate(world.render_depth(T, noise=False), world.intrinsics, T)
    centres = sample_view_centres(observed_surface(vol, bbox), bbox, T[None, :3, 2], 48, torch.Generator().manual_seed(0))[0]
    R = rotation_from_view_angle(np.broadcast_to(T[:3, 2], centres.shape), np.linspace(0, np.pi, len(centres), endpoint=False))
    grasps = GraspSet(centres, R, np.full(len(centres), 0.08), np.ones(len(centres)))
    strict = FloatingHandTrials(world).run(grasps, target.name)
    push = FloatingHandTrials(world, TrialTiming(approach_contact="push")).run(grasps, target.name)
    assert "collision_approach" in strict.reasons  # the case the rule is about occurs here
    assert "collision_approach" not in push.reasons
    for a, b in zip(strict.reasons, push.reasons, strict=True):
        if a != "collision_approach":
            assert a == b


def test_a_reset_of_the_same_seed_rebuilds_the_same_scene_without_choosing_its_target_again(source):
    """The view-budget replays of an evaluation reset the same seed: the scene of its (seed, attempt)
    is rebuilt bit for bit and the target chosen the first time is reused (no target renders)."""
    for seed in (5, 6):
        first = source.reset(seed)
        poses = {o.name: o.T_world_obj.copy() for o in source.world.objects}
        depth = source.observe(first.T_world_cam0).depth
        calls = []
        real = source.world.render
        source.world.render = lambda *a, calls=calls, real=real, **k: calls.append(1) or real(*a, **k)  # count renders
        try:
            again = source.reset(seed)
        finally:
            del source.world.render
        assert calls == []
        assert again.info["target"] == first.info["target"] and again.info["scene_attempt"] == first.info["scene_attempt"]
        assert again.info["visible_pixels"] == first.info["visible_pixels"] and again.target_bbox == first.target_bbox
        for o in source.world.objects:
            np.testing.assert_array_equal(o.T_world_obj, poses[o.name])
        np.testing.assert_array_equal(source.observe(again.T_world_cam0).depth, depth)  # the same noise draws too
