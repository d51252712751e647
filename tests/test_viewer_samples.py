"""The shipped samples reproduce themselves: each sample episode was recorded with a shipped
checkpoint, "score all candidates" (the recording's own policy, config and checkpoint, replayed)
gives its recorded scores to 1e-5 and its chosen views, and "imagine" on it uses the recording's
checkpoint and map size. A recording whose checkpoint is not shipped says so."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from acevis.viewer.checkpoints import recording_checkpoint, shipped_checkpoints
from acevis.viewer.episodes import is_bag, load_recording, sample_recordings

REPO = Path(__file__).resolve().parents[1]
SAMPLES = [p for p in sample_recordings(REPO / "recordings") if not is_bag(p)]


def test_there_is_a_sample_episode():
    assert SAMPLES, "recordings/ ships no sample episode"


@pytest.mark.parametrize("path", SAMPLES, ids=lambda p: p.parent.name)
def test_score_all_on_a_shipped_sample_equals_the_recording(path):
    from acevis.viewer.replay import PolicyReplay

    ep = load_recording(path)
    if ep.start.checkpoint_hash:
        assert ep.start.checkpoint_hash in shipped_checkpoints(), "regenerate it: recordings/make_samples.py"
    replay = PolicyReplay(ep.start, ep.steps)
    assert not [n for n in replay.notes if "checkpoint" in n], replay.notes
    planned = [i for i, s in enumerate(ep.steps) if s.candidates]
    assert planned
    for i in planned:
        got = replay.step(i)
        rec = np.array([c.score for c in ep.steps[i].candidates])
        np.testing.assert_allclose(got.scores, rec, rtol=0, atol=1e-5, err_msg=f"step {i}")
        assert got.chosen == ep.steps[i].chosen


@pytest.mark.parametrize("path", SAMPLES[:1], ids=lambda p: p.parent.name)
def test_imagine_on_a_sample_uses_its_checkpoint_and_map_size(path):
    from acevis.viewer.scoring import ModelScorer, load_default_model

    ep = load_recording(path)
    if ep.start.policy not in ("ace-nbv", "ace-nbv-no-geo-ray", "ace-nbv-no-nvs"):
        pytest.skip("not a learned policy's recording")
    cfg = ep.start.config["policy_config"]
    scorer = ModelScorer(model=load_default_model())
    i = next(i for i, s in enumerate(ep.steps) if s.chosen_view is not None)
    rec = ep.steps[i]
    res = scorer.score((ep.key, i), rec, ep.start.setup.target_bbox, rec.chosen_view.T_world_cam[None], start=ep.start)
    assert res.notes == []
    assert res.views[0].quality_map.shape == (cfg["map_height"], cfg["map_width"])
    model, sha, note = scorer.model_for(ep.start)
    assert sha == ep.start.checkpoint_hash and note == ""


def test_a_checkpoint_that_is_not_shipped_is_named():
    sha = "ab" * 32
    m = recording_checkpoint(sha)
    assert m.path is None and m.note.startswith("the recording's checkpoint abababab")
    for name in ("ace_nbv.pt", "ace_nbv_no_nvs.pt"):
        assert name in m.note
    shipped = shipped_checkpoints()
    h, p = next(iter(shipped.items()))
    assert recording_checkpoint(h).path == p and recording_checkpoint(h).note == ""
    assert recording_checkpoint("").path is None and recording_checkpoint("").note == ""


def test_a_replay_of_a_recording_with_an_unshipped_checkpoint_says_so():
    from acevis.viewer.replay import PolicyReplay

    ep = load_recording(SAMPLES[0])
    start = dataclasses.replace(ep.start, checkpoint_hash="cd" * 32)
    replay = PolicyReplay(start, ep.steps)
    assert any(n.startswith("the recording's checkpoint cdcdcdcdcd is not among the shipped ones") for n in replay.notes)
    assert not any(n.startswith("recorded with checkpoint") for n in replay.notes)  # said once


@pytest.mark.parametrize("detector,then", [("model", 1.0), ("checked", 1.0), ("6dof", 0.5), ("geometric", 1.0)])
def test_a_config_recorded_before_the_centre_mask_replays_as_it_ran(detector, then):
    """Recordings made before ``centre_free_tsdf`` existed replay with the mask those runs had (the
    6-DoF detector 0.5, the ACE network none), not today's default; a recorded value is kept."""
    from acevis.core.policies import get_spec
    from acevis.viewer.replay import config_from_record

    cls = get_spec("ace-nbv").config_cls
    cfg, notes = config_from_record(cls, {"detector": detector, "n_centres": 256})
    assert cfg.centre_free_tsdf == then and cfg.n_centres == 256
    assert any("centre_free_tsdf" in n and repr(then) in n for n in notes)
    cfg, notes = config_from_record(cls, {"detector": detector, "centre_free_tsdf": -0.25})
    assert cfg.centre_free_tsdf == -0.25 and not any("centre_free_tsdf" in n for n in notes)
    assert config_from_record(cls, {})[0].centre_free_tsdf == cls().centre_free_tsdf == 0.0  # nothing recorded
