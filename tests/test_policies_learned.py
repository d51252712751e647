"""Learned policies (ace-nbv, its ablations, giga-nbv) on the analytic scene with untrained models:
control flow, logging of every candidate's imagination, feature sharing, variant checks."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from analytic_source import AnalyticSource

from acevis.core.grasp import GraspSet, rotation_from_view_angle
from acevis.core.loop import LoopConfig, run_episode
from acevis.core.policies.learned import (
    FEATURES_KEY,
    AceNBV,
    AceNBVConfig,
    GigaNBV,
    GigaNBVConfig,
    VariantMismatchError,
    near_visited,
)
from acevis.core.views import view_direction


def model(**flags):  # type: ignore[no-untyped-def]
    from acevis.core.model import ACENBVModel, ModelConfig

    torch.manual_seed(0)
    return ACENBVModel(ModelConfig(**flags)).eval()


class CountingModel:
    """Wraps a model's encode to count calls (features must be computed once per step)."""

    def __init__(self, m):  # type: ignore[no-untyped-def]
        self.m, self.calls = m, 0
        orig = m.encode

        def encode(grid):  # type: ignore[no-untyped-def]
            self.calls += 1
            return orig(grid)

        m.encode = encode


SMALL = dict(n_centres=64, map_width=16, map_height=12)


def test_ace_nbv_imagines_every_candidate_and_goes_to_the_best_reachable_one():
    m = CountingModel(model())
    src = AnalyticSource(reach_radius=0.62)  # some candidates out of reach
    p = AceNBV(AceNBVConfig(**SMALL), model=m.m)
    res = run_episode(src, p, seed=0, config=LoopConfig(t_max=3, q_min=0.0))
    assert res.end.n_views == 3 and m.calls == 3  # encoded once per step, shared by detect and plan
    for step in res.steps[:-1]:
        cands = step.candidates
        assert len(cands) == 16 and any(not c.reachable for c in cands)
        for c in cands:
            assert c.quality_map is not None and c.quality_map.shape == (12, 16)
            assert c.imagined_depth is not None and c.imagined_depth.shape == (12, 16)
            assert c.imagined_depth.dtype == np.float32 and np.all(c.imagined_depth >= 0)
            q = c.quality_map[np.isfinite(c.quality_map)]
            assert q.size and np.all((q >= 0) & (q <= 1)) and c.score == pytest.approx(float(q.max()), abs=1e-6)
        allowed = [i for i, c in enumerate(cands) if c.reachable and not c.extras["visited"]]
        assert step.chosen == max(allowed, key=lambda i: cands[i].score)
        assert step.info["max_imagined_quality"] == pytest.approx(cands[step.chosen].score)
    observed = [s.observation.T_world_cam for s in res.steps]
    np.testing.assert_allclose(observed[1], res.steps[0].chosen_view.T_world_cam)
    assert res.start.checkpoint_hash == ""  # an untrained model has no checkpoint file


def test_the_loop_stops_on_the_current_quality_before_imagining():
    p = AceNBV(AceNBVConfig(**SMALL), model=model())

    class Sure:
        def detect(self, *a):  # type: ignore[no-untyped-def]
            return GraspSet(np.array([[0.5, 0, 0.03]]), np.eye(3)[None], np.array([0.04]), np.array([0.99]))

    p.detector = Sure()
    p.cfg.detector = "geometric"  # the injected detector is used as is
    res = run_episode(AnalyticSource(), p, seed=0)
    assert res.end.n_views == 1 and res.steps[0].stop_reason.value == "quality_reached"
    assert res.steps[0].candidates == []


def test_stop_on_no_gain_stops_when_no_candidate_is_imagined_better_than_the_current_grasp():
    class Fixed:  # one grasp of a set quality at the target centre
        def __init__(self, q):  # type: ignore[no-untyped-def]
            self.q = q

        def detect(self, *a):  # type: ignore[no-untyped-def]
            return GraspSet(np.array([[0.5, 0, 0.03]]), np.eye(3)[None], np.array([0.04]), np.array([self.q]))

    def episode(q, **kw):  # type: ignore[no-untyped-def]
        p = AceNBV(AceNBVConfig(**SMALL, **kw), model=model())
        p.detector, p.cfg.detector = Fixed(q), "geometric"
        return run_episode(AnalyticSource(), p, seed=0, config=LoopConfig(t_max=3, q_max=0.999, q_min=0.0))

    res = episode(0.9, stop_on_no_gain=True)  # an untrained model imagines ~0.5: nothing beats 0.9
    best_imagined = max(c.score for c in res.steps[0].candidates if c.reachable)
    assert best_imagined <= 0.9
    assert res.end.n_views == 1 and res.steps[0].stop_reason.value == "no_gain"
    assert res.steps[0].info["current_best_quality"] == pytest.approx(0.9)
    assert res.end.executed_grasp is not None and res.end.executed_grasp.quality == pytest.approx(0.9)
    assert episode(0.9).end.n_views == 3  # the paper's rule goes on to T_max
    assert episode(0.0, stop_on_no_gain=True).end.n_views == 3  # a better view is imagined: it goes on


def test_visited_views_are_not_chosen_again():
    poses = np.stack([np.eye(4), np.eye(4)])
    poses[1, :3, 3] = [0.2, 0, 0]
    assert near_visited(poses, [np.eye(4)], 5.0, 0.05).tolist() == [True, False]
    assert near_visited(poses, [], 5.0, 0.05).tolist() == [False, False]


def test_ablation_variants_check_the_model_flags_and_no_nvs_has_no_depth():
    with pytest.raises(VariantMismatchError, match="use_nvs"):
        AceNBV(AceNBVConfig(**SMALL), variant="ace-nbv-no-nvs", model=model())
    with pytest.raises(VariantMismatchError, match="use_geo_ray"):
        AceNBV(AceNBVConfig(**SMALL), variant="ace-nbv-no-geo-ray", model=model())
    p = AceNBV(AceNBVConfig(**SMALL), variant="ace-nbv-no-nvs", model=model(use_nvs=False))
    assert p.name == "ace-nbv-no-nvs"
    res = run_episode(AnalyticSource(), p, seed=0, config=LoopConfig(t_max=2, q_min=0.0))
    c = res.steps[0].candidates[0]
    assert c.imagined_depth is None and c.quality_map is not None  # affordances imagined, no depth
    g = AceNBV(AceNBVConfig(**SMALL), variant="ace-nbv-no-geo-ray", model=model(use_geo_ray=False))
    assert run_episode(AnalyticSource(), g, seed=0, config=LoopConfig(t_max=2, q_min=0.0)).end.n_views == 2


def test_shipped_ablation_checkpoints_carry_their_flags_and_a_missing_one_names_the_file(tmp_path):
    from acevis.core.model.checkpoint import CheckpointError
    from acevis.core.policies.learned import VariantMismatchError, default_checkpoint, load_variant_model

    assert load_variant_model("ace-nbv-no-nvs").cfg.use_nvs is False
    assert load_variant_model("ace-nbv-no-geo-ray").cfg.use_geo_ray is False
    with pytest.raises(VariantMismatchError, match="ace_nbv.pt"):  # the full model is not an ablation
        load_variant_model("ace-nbv-no-nvs", str(default_checkpoint("ace-nbv")))
    with pytest.raises(CheckpointError, match="nothing.pt"):
        load_variant_model("ace-nbv", str(tmp_path / "nothing.pt"))


def test_detector_is_selectable():
    from acevis.core.antipodal import AntipodalDetector
    from acevis.core.imagine import ModelGraspDetector

    assert isinstance(AceNBV(AceNBVConfig(**SMALL), model=model()).detector, ModelGraspDetector)
    assert isinstance(AceNBV(AceNBVConfig(detector="geometric", **SMALL), model=model()).detector, AntipodalDetector)


class TiltedGrasp:
    """One grasp at the target approaching 30 deg from vertical, from +y."""

    def __init__(self, centre):  # type: ignore[no-untyped-def]
        tilt = np.deg2rad(30)
        self.approach = np.array([0.0, -np.sin(tilt), -np.cos(tilt)])
        self.centre = np.asarray(centre, float)

    def detect(self, *a):  # type: ignore[no-untyped-def]
        R = rotation_from_view_angle(self.approach, np.array(0.3))
        return GraspSet(self.centre[None], R[None], np.array([0.04]), np.array([0.5]))


def test_giga_nbv_looks_along_the_best_grasps_approach():
    src = AnalyticSource()
    p = GigaNBV(GigaNBVConfig(detector="geometric", **{k: v for k, v in SMALL.items() if k == "n_centres"}),
                model=model())
    det = TiltedGrasp(src.centers[0])
    p.detector = det
    res = run_episode(src, p, seed=0, config=LoopConfig(t_max=2, q_min=0.0))
    step = res.steps[0]
    chosen = step.chosen_view
    assert chosen.extras["along_grasp"] and step.info["along_grasp_reachable"]
    np.testing.assert_allclose(view_direction(chosen.T_world_cam), det.approach, atol=1e-9)
    # the camera looks at the grasp centre
    to_centre = det.centre - chosen.T_world_cam[:3, 3]
    np.testing.assert_allclose(to_centre / np.linalg.norm(to_centre), det.approach, atol=1e-9)


def test_giga_nbv_snaps_to_the_nearest_reachable_candidate_when_the_axis_is_out_of_reach():
    src = AnalyticSource(reach_radius=0.6)  # the view along the grasp axis is 0.61 m from the base
    p = GigaNBV(GigaNBVConfig(detector="geometric", n_centres=64), model=model())
    det = TiltedGrasp(src.centers[0])
    p.detector = det
    res = run_episode(src, p, seed=0, config=LoopConfig(t_max=2, q_min=0.0))
    step = res.steps[0]
    assert not step.info["along_grasp_reachable"]
    ok = [c for c in step.candidates if c.reachable and not c.extras["visited"]]
    best = max(ok, key=lambda c: float(view_direction(c.T_world_cam) @ det.approach))
    np.testing.assert_allclose(step.chosen_view.T_world_cam, best.T_world_cam)


def test_giga_nbv_with_the_model_scores_a_hemisphere_of_directions():
    p = GigaNBV(GigaNBVConfig(n_centres=64), model=model())
    res = run_episode(AnalyticSource(), p, seed=0, config=LoopConfig(t_max=2, q_min=0.0))
    info = res.steps[0].info
    assert abs(np.linalg.norm(info["grasp_approach"]) - 1) < 1e-9 and info["grasp_approach"][2] < 0
    assert 0 <= info["grasp_quality"] <= 1 and res.end.n_views == 2


def test_features_are_shared_through_the_step_cache():
    m = CountingModel(model())
    p = AceNBV(AceNBVConfig(**SMALL), model=m.m)
    seen = []
    orig = p.plan

    def plan(ctx):  # type: ignore[no-untyped-def]
        seen.append(ctx.cache.get(FEATURES_KEY))
        return orig(ctx)

    p.plan = plan  # type: ignore[method-assign]
    run_episode(AnalyticSource(), p, seed=0, config=LoopConfig(t_max=2, q_min=0.0))
    assert seen and seen[0] is not None and m.calls == 2  # detect filled the cache, plan reused it


def test_run_help_shows_the_learned_policy_parameters(capsys):
    from acevis.cli import main

    with pytest.raises(SystemExit) as e:
        main(["run", "--policy", "ace-nbv", "--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0
    assert "--n-centres" in out and "Grasp centres per view" in out
    assert "--checkpoint" in out and "(default: model)" in out


def test_giga_nbv_without_a_detected_grasp_looks_along_the_networks_best():
    """detector=geometric with no executable grasp (reachable_only can empty a step): GIGA does not
    give up for want of a direction; it looks along the network's best predicted grasp."""

    class NoGrasp:
        def detect(self, *a):  # type: ignore[no-untyped-def]
            return GraspSet.empty()

    p = GigaNBV(GigaNBVConfig(detector="geometric", n_centres=64), model=model())
    p.detector = NoGrasp()
    res = run_episode(AnalyticSource(), p, seed=0, config=LoopConfig(t_max=2, q_min=0.0))
    info = res.steps[0].info
    assert res.steps[0].chosen is not None and res.end.n_views == 2
    assert abs(np.linalg.norm(info["grasp_approach"]) - 1) < 1e-9 and 0 <= info["grasp_quality"] <= 1
