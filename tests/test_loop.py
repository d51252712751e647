"""The closed loop's control flow: stopping rules, the view budget, sinks, abort/execute."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch
from analytic_source import AnalyticSource

from acevis.core.grasp import GraspSet
from acevis.core.loop import LoopConfig, run_episode
from acevis.core.policies import UnknownPolicyError, make_policy
from acevis.core.policies.base import PolicyBase
from acevis.core.protocols import ListSink, MultiSink, ThreadedSink
from acevis.core.records import GraspOutcome, StopReason


class FixedQualityDetector:
    """A grasp at the target centre whose quality follows a schedule over calls."""

    def __init__(self, qualities):
        self.qualities = list(qualities)
        self.calls = 0

    def detect(self, volume, bbox, view_dir, generator: torch.Generator) -> GraspSet:
        q = self.qualities[min(self.calls, len(self.qualities) - 1)]
        self.calls += 1
        return GraspSet(bbox.center[None], np.eye(3)[None], np.array([0.04]), np.array([q]))


def policy_with(name: str, qualities, **kw):
    p = make_policy(name, **kw)
    p.detector = FixedQualityDetector(qualities)
    return p


def test_stops_when_quality_exceeds_q_max_and_executes():
    src = AnalyticSource()
    res = run_episode(src, policy_with("breyer-ig", [0.5, 0.97]), seed=0)
    assert [s.stop_reason for s in res.steps] == [StopReason.CONTINUE, StopReason.QUALITY_REACHED]
    assert res.end.n_views == 2 and len(src.observed) == 2
    assert res.end.outcome is GraspOutcome.SUCCESS and len(src.executed) == 1
    assert res.steps[0].chosen is not None and res.steps[0].candidates


def test_view_budget_then_abort_below_q_min():
    src = AnalyticSource()
    res = run_episode(src, policy_with("breyer-ig", [0.3], min_gain=0.0), seed=0, config=LoopConfig(t_max=3))
    assert res.end.n_views == 3
    assert res.steps[-1].stop_reason is StopReason.MAX_VIEWS
    assert res.end.outcome is GraspOutcome.ABORTED and src.executed == []


def test_budget_reached_with_a_good_enough_grasp_executes_it():
    src = AnalyticSource()
    res = run_episode(src, policy_with("breyer-ig", [0.92], min_gain=0.0), seed=0, config=LoopConfig(t_max=2))
    assert res.end.stop_reason is StopReason.MAX_VIEWS
    assert res.end.outcome is GraspOutcome.SUCCESS


def test_initial_view_takes_one_view():
    src = AnalyticSource()
    res = run_episode(src, policy_with("initial-view", [0.5]), seed=0)
    assert res.end.n_views == 1 and res.steps[0].stop_reason is StopReason.POLICY_DONE
    np.testing.assert_allclose(src.observed[0], src.reset(0).T_world_cam0)


def test_top_view_looks_straight_down():
    src = AnalyticSource()
    res = run_episode(src, policy_with("top-view", [0.5]), seed=0)
    z = res.steps[0].observation.T_world_cam[:3, 2]
    np.testing.assert_allclose(z, [0, 0, -1], atol=1e-9)


class WorkspaceSource(AnalyticSource):
    """The analytic scene with a workspace centre, as the SAPIEN source reports it."""

    def reset(self, seed: int):  # type: ignore[no-untyped-def]
        setup = super().reset(seed)
        setup.info["workspace_center"] = [0.4, 0.05, 0.0]
        return setup


def test_top_view_is_above_the_workspace_centre_or_the_target():
    """The paper's top-view looks down on the workspace centre; over=target above the target; a
    source without a workspace centre gets the target view and one warning."""
    res = run_episode(WorkspaceSource(), policy_with("top-view", [0.5]), seed=0)
    T = res.steps[0].observation.T_world_cam
    np.testing.assert_allclose(T[:3, 3], [0.4, 0.05, 0.5], atol=1e-9)
    src = WorkspaceSource()
    res = run_episode(src, policy_with("top-view", [0.5], over="target", height=0.25), seed=0)
    c = src.reset(0).target_bbox.center
    np.testing.assert_allclose(res.steps[0].observation.T_world_cam[:3, 3], c + [0, 0, 0.25], atol=1e-9)
    pol = policy_with("top-view", [0.5])
    with pytest.warns(UserWarning, match="no workspace centre") as caught:
        for seed in (0, 1):
            res = run_episode(AnalyticSource(), pol, seed=seed)
    assert len(caught) == 1
    np.testing.assert_allclose(res.steps[0].observation.T_world_cam[:3, 3], c + [0, 0, 0.3], atol=1e-9)
    with pytest.raises(ValueError, match="over must be 'workspace' or 'target'"):
        make_policy("top-view", over="table")


def test_fixed_trajectory_takes_all_four_views_even_with_good_grasps():
    src = AnalyticSource()
    res = run_episode(src, policy_with("fixed-traj", [0.99]), seed=0)
    assert res.end.n_views == 4
    pos = np.array([T[:3, 3] for T in src.observed])
    c = src.centers[0]
    d = np.linalg.norm(pos[:, :2] - c[:2], axis=1)
    np.testing.assert_allclose(d, d[0], atol=1e-9)  # on a circle around the target
    assert len({tuple(np.round(p, 4)) for p in pos}) == 4


def test_unreachable_candidates_are_never_chosen():
    # the quality never reaches q_max and no gain is too small to go on (min_gain < 0): the policy
    # chooses a view on every step but the last, so there are t_max - 1 = 2 choices to check
    src = AnalyticSource(reach_radius=0.62)
    res = run_episode(src, policy_with("breyer-ig", [0.3], min_gain=-1.0), seed=0, config=LoopConfig(t_max=3))
    assert res.end.n_views == 3 >= 2 and res.steps[-1].stop_reason is StopReason.MAX_VIEWS
    for step in res.steps[:-1]:
        chosen = step.chosen_view
        assert chosen is not None and chosen.reachable
        assert any(not c.reachable for c in step.candidates)


def test_sinks_receive_everything_in_order_and_do_not_change_results():
    a = ListSink()
    res_logged = run_episode(AnalyticSource(), policy_with("breyer-ig", [0.5, 0.6, 0.97], min_gain=-1.0), seed=1,
                             sinks=MultiSink([a]))
    res_plain = run_episode(AnalyticSource(), policy_with("breyer-ig", [0.5, 0.6, 0.97], min_gain=-1.0), seed=1)
    assert len(a.starts) == 1 and len(a.ends) == 1 and [s.step for s in a.steps] == [0, 1, 2]
    for x, y in zip(res_logged.steps, res_plain.steps, strict=True):
        np.testing.assert_array_equal(x.tsdf.tsdf, y.tsdf.tsdf)
        assert x.chosen == y.chosen
        np.testing.assert_array_equal([c.score for c in x.candidates], [c.score for c in y.candidates])


class BlockingSink(ListSink):
    def __init__(self, gate: threading.Event):
        super().__init__()
        self.gate = gate

    def step(self, record):
        self.gate.wait(timeout=30)
        super().step(record)


def test_a_slow_sink_does_not_stall_the_loop():
    gate = threading.Event()
    inner = BlockingSink(gate)
    sink = ThreadedSink(inner)
    res = run_episode(AnalyticSource(), policy_with("breyer-ig", [0.5, 0.6, 0.97], min_gain=-1.0), seed=0, sinks=sink)
    assert res.end.n_views == 3  # the loop finished while the sink was still blocked on step 0
    assert len(inner.steps) == 0
    gate.set()
    sink.close()
    assert len(inner.steps) == 3 and len(inner.ends) == 1 and inner.closed


def test_unknown_policy_names_the_alternatives():
    with pytest.raises(UnknownPolicyError, match="breyer-ig"):
        make_policy("breyer")


def test_policy_overrides_are_checked():
    with pytest.raises(ValueError, match="no parameter"):
        make_policy("top-view", heigth=0.4)
    assert make_policy("top-view", height=0.4).cfg.height == 0.4


def test_base_policy_is_abstract():
    with pytest.raises(NotImplementedError):
        PolicyBase(FixedQualityDetector([0.1])).plan(None)  # type: ignore[arg-type]


class ScheduleDetector(FixedQualityDetector):
    """Each call: one grasp at the target centre, shifted by the call number along x (so grasps of
    different steps are told apart); ``rescore`` judges grasps by ``rescore_quality(x shift)``."""

    def __init__(self, qualities, rescore_quality):
        super().__init__(qualities)
        self.rescore_quality = rescore_quality
        self.rescored = []

    def detect(self, volume, bbox, view_dir, generator):
        g = super().detect(volume, bbox, view_dir, generator)
        g.centers = g.centers + np.array([0.001 * (self.calls - 1), 0.0, 0.0])
        return g

    def rescore(self, volume, grasps, bbox=None):
        self.rescored.append(len(grasps))
        shift = np.round((grasps.centers[:, 0] - bbox.center[0]) / 0.001).astype(int)
        q = np.array([self.rescore_quality(int(k)) for k in shift])
        out = GraspSet(grasps.centers, grasps.rotations, grasps.widths, q, {"index": np.arange(len(grasps))})
        return out.sorted()


def test_best_seen_executes_the_best_grasp_of_any_step_rechecked_on_the_last_tsdf():
    # step 0 finds q 0.93, step 1 only 0.5, step 2 0.6: the paper's rule aborts (0.6 < q_min)
    det_q = [0.93, 0.5, 0.6]
    src = AnalyticSource()
    latest = run_episode(src, policy_with("breyer-ig", det_q, min_gain=0.0), seed=0, config=LoopConfig(t_max=3))
    assert latest.end.outcome is GraspOutcome.ABORTED
    # best-seen: the re-check on the last TSDF keeps step 0's grasp at 0.91 -> executed
    p = make_policy("breyer-ig", min_gain=0.0)
    p.detector = ScheduleDetector(det_q, {0: 0.91, 1: 0.4, 2: 0.55}.get)
    src = AnalyticSource()
    res = run_episode(src, p, seed=0, config=LoopConfig(t_max=3, execute_grasp="best-seen"))
    assert p.detector.rescored == [3], "one re-check at the end over every step's grasps"
    assert res.end.outcome is GraspOutcome.SUCCESS and len(src.executed) == 1
    assert res.end.info["executed_from_step"] == 0 and res.end.info["best_seen_quality"] == pytest.approx(0.91)
    np.testing.assert_allclose(res.end.executed_grasp.center, res.steps[0].grasps.centers[0])
    # ... and when the re-check finds the old grasp worse now, it is not executed
    p.detector = ScheduleDetector(det_q, {0: 0.3, 1: 0.4, 2: 0.55}.get)
    res = run_episode(AnalyticSource(), p, seed=0, config=LoopConfig(t_max=3, execute_grasp="best-seen"))
    assert res.end.outcome is GraspOutcome.ABORTED and res.end.info["executed_from_step"] == 2
