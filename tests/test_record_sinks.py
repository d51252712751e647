"""make_sinks with the real closed loop, and export-bag (analytic source; SAPIEN in a sim test)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from analytic_source import AnalyticSource
from record_fixtures import assert_same

import acevis.bag as bag
import acevis.record as record
from acevis.core.grasp import GraspSet
from acevis.core.loop import LoopConfig, run_episode
from acevis.core.policies import make_policy
from acevis.core.protocols import ListSink, MultiSink, ThreadedSink
from acevis.core.records import GraspOutcome


class Centre:
    """A grasp at the target centre whose quality rises with every call."""

    def __init__(self) -> None:
        self.calls = 0

    def detect(self, volume, bbox, view_dir, generator: torch.Generator) -> GraspSet:
        self.calls += 1
        q = min(0.65 + 0.1 * self.calls, 0.99)
        return GraspSet(bbox.center[None] + [[0, 0, 0.0]], np.eye(3)[None], np.array([0.04]), np.array([q]))


def test_make_sinks_records_the_loop_exactly(tmp_path):
    policy = make_policy("breyer-ig")
    keep = ListSink()
    sinks = record.make_sinks(tmp_path / "ep")
    assert all(isinstance(s, ThreadedSink) for s in sinks.sinks)
    try:
        res = run_episode(AnalyticSource(), policy, 3, MultiSink([keep, sinks]), LoopConfig(t_max=3),
                          run_config={"command": "test"}, provenance={"versions": {"x": "1"}, "git_commit": "abc"})
    finally:
        sinks.close()
    ep = record.open(tmp_path / "ep" / "episode.mcap")
    assert ep.complete
    assert_same(res.start, ep.start, "start")
    assert len(ep.steps) == len(res.steps) >= 2
    for a, b in zip(res.steps, ep.steps, strict=True):
        assert_same(a, b, f"step {a.step}")
    assert_same(res.end, ep.end, "end")
    assert any(len(s.candidates) > 0 for s in ep.steps)  # breyer-ig scored candidate views
    rrd = record.read_rrd(tmp_path / "ep" / "episode.rrd")
    assert rrd.steps() == [s.step for s in res.steps]
    assert rrd.depth_image_sizes() == {s.step: (80, 60) for s in res.steps}
    assert record.verify_rrd(tmp_path / "ep" / "episode.rrd").returncode == 0


def test_make_sinks_options(tmp_path):
    s = record.make_sinks(tmp_path, ["mcap"], threaded=False, options={"mcap": {"compression": "lz4"}})
    assert [type(x).__name__ for x in s.sinks] == ["McapSink"] and s.sinks[0].compression == "lz4"
    s.close()
    assert record.make_sinks(tmp_path, []).sinks == []


def test_the_sink_registry_names_its_kinds_and_takes_new_ones(tmp_path, monkeypatch):
    import pytest

    from acevis.config import ConfigError
    from acevis.record import sinks as S

    assert list(S.SINK_KINDS) == ["rrd", "mcap"] and S.DEFAULT_SINKS == ("rrd", "mcap")
    assert [S.SINK_KINDS[k].file_name for k in S.DEFAULT_SINKS] == ["episode.rrd", "episode.mcap"]
    with pytest.raises(ConfigError, match=r"unknown sink 'csv'; the sinks are: rrd \(episode.rrd"):
        record.make_sinks(tmp_path / "x", ["mcap", "csv"])
    with pytest.raises(S.UnknownSinkError, match="unknown sink 'rdd'"):
        record.make_sinks(tmp_path / "x", ["mcap"], options={"rdd": {}})
    assert not (tmp_path / "x").exists()  # nothing made before the names are checked

    monkeypatch.setattr(S, "SINK_KINDS", dict(S.SINK_KINDS))
    made = []

    @S.register_sink_kind("list", "episode.list", "records kept in memory")
    def _list_sink(path, **options):
        made.append((path, options))
        return ListSink()

    sinks = record.make_sinks(tmp_path, ["list"], threaded=False, options={"list": {"a": 1}})
    assert made == [(tmp_path / "episode.list", {"a": 1})] and isinstance(sinks.sinks[0], ListSink)
    with pytest.raises(ValueError, match="registered twice"):
        S.register_sink_kind("list", "episode.list", "again")(lambda path, **o: ListSink())


def test_export_session_writes_a_replayable_bag(tmp_path):
    from acevis.bag.export import export_session

    policy = make_policy("fixed-traj", n_views=3)
    policy.detector = Centre()
    res = export_session(AnalyticSource(), policy, 0, tmp_path / "s.mcap", views="both",
                         loop_config=LoopConfig(t_max=3), record_dir=tmp_path / "rec")
    assert res.n_episode_views == 3 and res.n_frames > 3 and res.outcome == "success"
    src = bag.BagSource(res.path, min_translation=0.0, min_rotation_deg=0.0)  # bbox from the bag
    assert len(src.recorded_views()) == res.n_frames
    ex = src.execute(src.reset(0) and _g(src))
    assert ex.outcome is GraspOutcome.NOT_EXECUTABLE and ex.info["session_outcome"] == "success"
    assert record.open(tmp_path / "rec" / "episode.mcap").complete
    # the episode's first view is the bag's first frame, depth to 1 mm
    ep = record.open(tmp_path / "rec" / "episode.mcap")
    assert np.allclose(src.recorded_views()[0], ep.steps[0].observation.T_world_cam, atol=1e-9)
    assert np.abs(src.depth(0) - ep.steps[0].observation.depth).max() <= 0.0005 + 1e-6


def _g(src):
    from acevis.core.geometry import translation_pose
    from acevis.core.grasp import Grasp

    return Grasp(translation_pose(src.target_bbox.center), 0.04, 0.9)


def test_export_bag_command_help():
    from acevis.cli import main

    with pytest.raises(SystemExit) as e:
        main(["export-bag", "--help"])
    assert e.value.code == 0


@pytest.mark.sim
@pytest.mark.slow
def test_export_bag_command_on_the_sapien_scene(tmp_path, capsys):
    from acevis.cli import main

    out = tmp_path / "session"
    rc = main(["export-bag", "--seed", "0", "--out", str(out), "--views", "episode", "--policy-arg", "n_views=2",
               "--sim-width", "160", "--sim-height", "120", "--t-max", "2"])
    assert rc == 0
    assert (out / "metadata.yaml").exists()
    src = bag.BagSource(out, min_translation=0.0, min_rotation_deg=0.0)
    assert len(src.recorded_views()) == 2 and src.intrinsics.width == 160
    assert src.encoding == "16UC1" and (src.depth(0) > 0).mean() > 0.5
    assert "depth frames" in capsys.readouterr().out
