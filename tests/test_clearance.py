"""The arm-against-map check (acevis.core.clearance, LoopConfig.clear_pregrasp): points behind or
within the clearance of an observed surface are blocked, points in free or unobserved space and
outside the cube are not (generated points over a TSDF of a plane); and in SAPIEN its verdict on
the model's grasps agrees with the physics contacts the arm's execution checks at the pre-grasp."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from acevis.core.clearance import arm_clear, blocked_points
from acevis.core.tsdf import TSDFVolume

PLANE_Z = 0.10
"""The synthetic surface: a horizontal plane 0.10 m above the cube's floor, seen from above."""


def plane_volume(observed_below: float = 0.03) -> TSDFVolume:
    """A TSDF of the plane z = PLANE_Z (task frame = world, translated), observed from above: the band
    ``observed_below`` m under it observed (negative), everything above observed (positive)."""
    T = np.eye(4)
    T[:3, 3] = [0.2, -0.1, 0.05]
    vol = TSDFVolume(T)
    z = torch.from_numpy(vol.voxel_centres()[:, 2].reshape((vol.resolution,) * 3)).float()
    d = z - PLANE_Z
    vol.tsdf = (d / vol.trunc).clamp(-1, 1)
    vol.weight = (d > -observed_below).float()
    return vol


@settings(max_examples=80, deadline=None)
@given(xy=st.tuples(st.floats(0.01, 0.29), st.floats(0.01, 0.29)), dz=st.floats(-0.025, 0.1),
       clearance=st.sampled_from([0.0, 0.005, 0.01]))
def test_points_near_or_behind_the_surface_are_blocked(xy, dz, clearance):
    vol = plane_volume()
    p_task = np.array([[xy[0], xy[1], PLANE_Z + dz]])
    p_world = p_task + vol.T_world_task[:3, 3]
    got = bool(blocked_points(vol, p_world, clearance)[0])
    # nearest voxel: the centre's signed distance decides (half a voxel of slack either side)
    half = vol.voxel_size / 2
    if dz < clearance - half - 1e-9:
        assert got, (dz, clearance)
    elif dz > clearance + half + 1e-9:
        assert not got, (dz, clearance)
    assert arm_clear(vol, p_world, clearance) is (not got)


@settings(max_examples=40, deadline=None)
@given(offset=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)))
def test_unobserved_and_outside_points_are_free(offset):
    vol = plane_volume(observed_below=0.0)  # nothing under the plane observed
    deep = np.array([[0.15, 0.15, PLANE_Z - 0.05]]) + vol.T_world_task[:3, 3]
    assert not blocked_points(vol, deep).any()
    p = vol.T_world_task[:3, 3] + 0.15 + np.asarray(offset) * 0.3
    if np.any(np.abs(p - (vol.T_world_task[:3, 3] + 0.15)) > 0.15):  # outside the cube
        assert not blocked_points(vol, p[None]).any()
    assert arm_clear(vol, None) is False  # no pose to check (unreachable): not clear


@pytest.mark.sim
@pytest.mark.slow
def test_the_map_verdict_matches_the_arms_contacts_at_the_pregrasp():
    """Two packed instances, a 60 deg view each: for the model's 20 best reachable grasps, the arm put at the
    execution's pre-grasp joints touches the clutter (physics) where the map says it is blocked."""
    from acevis.core.geometry import CameraIntrinsics, task_frame_for_bbox
    from acevis.core.grasp import W_MAX
    from acevis.core.imagine import ModelGraspDetector
    from acevis.core.views import view_direction
    from acevis.sim import SimConfig, SimSource
    from acevis.sim.contacts import touching_pairs
    from acevis.train.oracle import ring_views

    src = SimSource(SimConfig(width=160, height=120))
    table = np.zeros((2, 2), dtype=int)  # [physics contact][map blocked]
    try:
        for seed in (3_000_000, 3_000_001):  # the first one's pre-grasps are clear, the second one's are not
            setup = src.reset(seed)
            w = src.world
            state = w.save_state()
            intr = CameraIntrinsics.from_fov(640, 480, src.config.fov_y_deg)
            T = ring_views(setup.target_bbox.center, 60.0, 1, 0.5, 1.0)[0]
            vol = TSDFVolume(task_frame_for_bbox(setup.target_bbox))
            for Tc in (setup.T_world_cam0, T):
                vol.integrate(w.render_depth(Tc, intr, noise=True), intr, Tc)
            grasps = ModelGraspDetector().detect(vol, setup.target_bbox, view_direction(T),
                                                 torch.Generator().manual_seed(0))
            check_ids, _ = src.executor._ids()
            for i in np.argsort(-grasps.qualities)[:20]:
                g = grasps[int(i)]
                plan = src.executor.plan(np.asarray(g.pose, dtype=np.float64))
                if plan is None:
                    continue
                blocked = not arm_clear(vol, src.pregrasp_points(g))
                w.restore_state(state)
                w.robot.set_qpos(plan[0], W_MAX)
                w.step(1)
                table[int(bool(touching_pairs(w.scene, check_ids))), int(blocked)] += 1
                w.restore_state(state)
    finally:
        src.close()
    assert table[1].sum() > 0 and table[0].sum() > 0, table  # both kinds occur in this instance
    assert table[1, 1] >= 0.8 * table[1].sum(), table  # contacts the map sees
    assert table[0, 0] >= 0.9 * table[0].sum(), table  # clear by the map, clear in physics
