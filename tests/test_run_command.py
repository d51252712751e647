"""`acevis run` end to end (what `make demo` runs): one short ace-nbv episode on the SAPIEN scene
into a folder, then the .mcap and the .rrd read back: steps, camera poses, the chosen view."""

from __future__ import annotations

import json

import numpy as np
import pytest

import acevis.record as record
from acevis.cli import main
from acevis.record import layout as L


@pytest.mark.sim
@pytest.mark.slow
def test_run_writes_an_episode_that_reads_back(tmp_path, capsys):
    out = tmp_path / "demo"
    # q_max 2 is never reached and t_max is 2: exactly two views, so step 0 chooses the second
    rc = main(["run", "--policy", "ace-nbv", "--seed", "3", "--out", str(out), "--t-max", "2", "--q-max", "2.0",
               "--sim-width", "160", "--sim-height", "120", "--quiet"])
    assert rc == 0
    summary = capsys.readouterr().out
    assert "ace-nbv" in summary and str(out / "episode.mcap") in summary

    cfg = json.loads((out / "config.json").read_text())
    assert cfg["policy"] == "ace-nbv" and cfg["seed"] == 3 and cfg["loop"]["t_max"] == 2

    ep = record.open(out / "episode.mcap")
    assert ep.complete and ep.start.policy == "ace-nbv" and ep.start.setup.seed == 3 and ep.start.source == "sim"
    assert [s.step for s in ep.steps] == [0, 1] and ep.end.n_views == 2
    assert ep.steps[-1].stop_reason.value == "max_views"
    first, second = ep.steps
    assert first.observation.depth.shape == (120, 160) and len(first.candidates) > 0
    chosen = first.chosen_view
    assert chosen is not None and chosen.reachable
    # the camera went where step 0 chose (IK lands within a fraction of a millimetre)
    np.testing.assert_allclose(second.observation.T_world_cam[:3, 3], chosen.T_world_cam[:3, 3], atol=1e-3)
    np.testing.assert_allclose(second.observation.T_world_cam[:3, 2], chosen.T_world_cam[:3, 2], atol=1e-2)

    rrd = record.read_rrd(out / "episode.rrd")
    assert rrd.recording_id == ep.start.episode_id and rrd.steps() == [0, 1]
    cam = dict(rrd.entities[L.RR_CAMERA].rows["Transform3D:translation"])
    for s in ep.steps:
        np.testing.assert_allclose(cam[s.step], s.observation.T_world_cam[:3, 3], atol=1e-6)
    chosen_rrd = dict(rrd.entities[L.RR_CHOSEN].rows["Transform3D:translation"])
    np.testing.assert_allclose(chosen_rrd[0], chosen.T_world_cam[:3, 3], atol=1e-6)
    assert rrd.scalars(L.RR_BEST_QUALITY) == pytest.approx({s.step: s.best_quality for s in ep.steps})
