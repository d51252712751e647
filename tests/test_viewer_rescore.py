"""Re-scoring a recording with its own policy and configuration gives the recorded numbers (for a
recording made at the current commit), and says what differs when it cannot; plus the pure
helpers the status line, the legends and the plots use."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from browser import SceneSpheres, free_port, viewer_episode
from test_eval_fixtures import policy_factory

from acevis.config import config_to_dict
from acevis.core.geometry import CameraIntrinsics
from acevis.core.loop import LoopConfig, run_episode
from acevis.core.policies import get_spec, make_policy
from acevis.provenance import provenance
from acevis.viewer.episodes import load_recording


def record(path, name: str, policy, seed: int = 5, t_max: int = 3):
    """``policy`` (named ``name``) on the spheres scene into an MCAP file at ``path``, with the run
    config `acevis run` records; returns the loaded recording."""
    from acevis.record.mcap_sink import McapSink

    cfg = policy.cfg if hasattr(policy, "cfg") else get_spec(name).config_cls()
    sink = McapSink(path)
    try:
        run_episode(SceneSpheres(CameraIntrinsics.from_fov(96, 72, 42.5)), policy, seed, sink,
                    LoopConfig(t_max=t_max, q_max=1.01, q_min=0.0),
                    {"command": "run", "policy": name, "seed": seed, "policy_config": config_to_dict(cfg)}, provenance())
    finally:
        sink.close()
    return load_recording(path)


def app_on(ep):
    from acevis.viewer.app import ViewerApp
    from acevis.viewer.scoring import InformationGainScorer

    return ViewerApp([ep], port=free_port(), scorers=[InformationGainScorer()], warm_up=False)


def test_breyer_ig_rescores_to_its_recorded_gains(tmp_path):
    ep = record(tmp_path / "ig.mcap", "breyer-ig", policy_factory("breyer-ig", get_spec("breyer-ig").config_cls(downsample=8)))
    assert ep.start.config["policy_config"]["downsample"] == 8  # not the default 10: the recorded one must be used
    app = app_on(ep)
    try:
        for i in (0, 1):
            app.set_step(i)
            res = app.imagine.score_candidates()
            rec = [c.score for c in ep.steps[i].candidates]
            assert res.rescored.tolist() == rec  # exactly: information gain is deterministic
            assert "recorded downsample 8" in res.method and res.max_abs_difference == 0.0
            assert "re-scored = recorded for every view" in app.imagine.summary.content
            assert "voxels" in app.imagine.summary.content  # the unit of a breyer-ig score
    finally:
        app.close()


@pytest.mark.slow
def test_ace_nbv_replayed_with_its_recorded_config_gives_the_recorded_scores(tmp_path):
    from acevis.viewer.replay import PolicyReplay

    cfg = get_spec("ace-nbv").config_cls(n_centres=128, map_width=20, map_height=15)
    ep = record(tmp_path / "ace.mcap", "ace-nbv", make_policy("ace-nbv", cfg))
    replay = PolicyReplay(ep.start, ep.steps)
    assert replay.notes == [] and replay.config.n_centres == 128
    for i, rec in enumerate(ep.steps):
        got = replay.step(i)
        assert got.best_quality == rec.best_quality  # the replayed detector drew the same centres
        if rec.candidates:
            np.testing.assert_array_equal(got.scores, [c.score for c in rec.candidates])
            assert got.chosen == rec.chosen
    # a recording that predates a config field, made with other settings: re-scored differs and says why
    old = copy.deepcopy(ep.start)
    del old.config["policy_config"]["centre_sampling"]
    old.config["policy_config"]["n_centres"] = 64
    changed = PolicyReplay(old, ep.steps)
    assert any("no centre_sampling" in n for n in changed.notes)
    assert not np.array_equal(changed.step(0).scores, [c.score for c in ep.steps[0].candidates])


def test_a_policy_that_is_not_registered_is_not_rescored_and_says_why():
    from acevis.viewer.replay import PolicyReplay, ReplayUnavailable

    ep = viewer_episode(t_max=2)
    with pytest.raises(ReplayUnavailable, match="unknown policy 'test-imagine'"):
        PolicyReplay(ep.start, ep.steps)


# -- the pure helpers ------------------------------------------------------------------------------

def test_quality_is_rounded_without_crossing_the_threshold():
    from acevis.viewer.status import format_quality

    assert format_quality(0.94686, 0.95) == "0.947"
    assert format_quality(0.9496, 0.95) == "0.9496"  # "0.950" would read as the stopping quality
    assert format_quality(0.95004, 0.95) == "0.95004"
    assert format_quality(0.5, None) == "0.500"


def test_the_step_status_says_continue_stop_and_aborted():
    from acevis.core.records import GraspOutcome
    from acevis.viewer.status import step_status

    ep = viewer_episode(t_max=3)
    first = step_status(ep.steps[0], 0, 3, ep.start, ep.end)
    assert first.startswith("step **0** of 0–2") and first.endswith("· continue") and "(q_max 0.95)" in first
    end = copy.deepcopy(ep.end)
    end.outcome = GraspOutcome.ABORTED
    last = step_status(ep.steps[2], 2, 3, ep.start, end)
    assert "max_views" in last and "**aborted (best" in last and "< q_min" in last
    assert "live, more to come" in step_status(ep.steps[1], 1, 2, ep.start, None, live=True)


def test_framing_keeps_every_camera_in_view_and_away_from_the_eye():
    from acevis.core.geometry import look_at
    from acevis.viewer.framing import frame_scene, scene_points

    ep = viewer_episode(t_max=3)
    pts = scene_points(ep)
    f = frame_scene(ep.start.setup.target_bbox.center, pts)
    T = look_at(np.array(f.position), np.array(f.look_at))
    cam = (pts - T[:3, 3]) @ T[:3, :3]  # camera frame, +z forward
    assert np.all(cam[:, 2] > 0.1)
    half = np.tan(np.deg2rad(25.0))
    assert np.all(np.abs(cam[:, 1] / cam[:, 2]) <= half + 1e-9)
    assert np.all(np.abs(cam[:, 0] / cam[:, 2]) <= half * 900 / 800 + 1e-9)


def test_a_quality_map_is_cropped_to_its_target():
    from acevis.viewer.legends import crop, target_crop

    m = np.full((30, 40), np.nan, np.float32)
    m[12:15, 20:23] = 0.7
    box = target_crop(m)
    c = crop(m, box)
    assert np.isfinite(c).sum() == 9 and c.shape[0] >= 8
    assert abs(c.shape[1] / c.shape[0] - 40 / 30) < 0.2 and not box.full and "zoomed" in box.describe()
    assert target_crop(np.full((30, 40), np.nan)).full


def test_legend_bars_use_the_images_own_colours():
    from acevis.viewer import colormaps as cm
    from acevis.viewer import legends

    q = legends.quality_map_bar()
    assert q.shape == (legends.BAR_HEIGHT, legends.BAR_WIDTH, 3)
    np.testing.assert_array_equal(q[0, -1], cm.quality_rgb(np.array([[1.0]], np.float32))[0, 0])
    np.testing.assert_array_equal(legends.grasp_bar()[0, 0], cm.quality_colors(np.array([0.0]))[0])
    d = legends.depth_bar(0.3, 0.8)
    np.testing.assert_array_equal(d[0, 0], cm.depth_rgb(np.array([[0.3]], np.float32), 0.3, 0.8)[0, 0])
    assert legends.score_unit("breyer-ig").startswith("information gain") and "voxels" in legends.score_unit("breyer-ig")


def test_episode_series_put_the_chosen_score_on_the_quality_axis():
    from acevis.viewer.plots import STAGES, episode_series

    ep = viewer_episode(t_max=3)
    s = episode_series(ep)
    assert s.score_scale == 1.0  # the test policy's scores are in 0..1
    np.testing.assert_allclose(s.best_quality, [st.best_quality for st in ep.steps])
    assert np.isnan(s.chosen[-1]) and np.all(s.cand_max[:2] >= s.cand_median[:2])
    assert set(s.stage_ms) == set(STAGES) and np.all(s.stage_ms["plan"][:2] > 0)
    assert s.n_grasps.tolist() == [len(st.grasps) for st in ep.steps]
    big = viewer_episode(t_max=3)
    for st in big.steps:
        for c in st.candidates:
            c.score *= 100.0  # voxel counts, as breyer-ig's
    assert episode_series(big).score_scale > 1.0
