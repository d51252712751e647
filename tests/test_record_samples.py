"""The sample recordings shipped in recordings/ still open with this version's readers."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import acevis.bag as bag
import acevis.record as record

SAMPLES = Path(__file__).resolve().parent.parent / "recordings"


def test_sample_episode_opens():
    ep = record.open(SAMPLES / "sim-episode")
    assert ep.complete and ep.start.source == "sim" and len(ep.steps) >= 1
    s = ep.steps[0]
    assert s.observation.depth.shape == (s.observation.intrinsics.height, s.observation.intrinsics.width)
    assert (s.tsdf.weight > 0).any() and ep.end is not None
    rrd = record.read_rrd(SAMPLES / "sim-episode" / "episode.rrd")
    assert rrd.steps() == [st.step for st in ep.steps] and rrd.has_blueprint


def test_sample_session_bag_replays():
    src = bag.BagSource(SAMPLES / "session.mcap")  # target bbox from the bag's metadata
    views = src.recorded_views()
    assert len(views) >= 4 and src.encoding == "16UC1"
    o = src.observe(views[-1])
    assert o.depth.shape == (480, 640) and (o.depth > 0).mean() > 0.5
    assert np.all(np.isfinite(o.depth))
