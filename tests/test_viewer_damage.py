"""Damaged and empty inputs say what is wrong and where: a cut or noisy .mcap names the reader's
reason (the byte offset where it has one) and `acevis recover PATH`, on the page as on the
command line; a bad file opened with good ones is named on every page; an empty episodes.csv and
a seed outside the evaluation's range say so."""

from __future__ import annotations

import os
import re

import pytest
from browser import viewer_episode, write_recording

from acevis.viewer.episodes import RecordingError, load_recording


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return write_recording(tmp_path_factory.mktemp("rec") / "ep.mcap", t_max=3).read_bytes()


def damaged(tmp_path, data: bytes, how: str):
    p = tmp_path / f"{how}.mcap"
    n = len(data)
    if how == "cut-2%":
        p.write_bytes(data[: n // 50])
    elif how == "cut-10%":
        p.write_bytes(data[: n // 10])
    elif how == "noise-10%":
        i = n // 10
        p.write_bytes(data[:i] + os.urandom(4096) + data[i + 4096:])
    elif how == "cut-50%":
        p.write_bytes(data[: n // 2])
    return p


@pytest.mark.parametrize("how, reason", [
    ("cut-2%", r"incomplete \(the file ends"),
    ("cut-10%", r"incomplete \(the file ends mid-record"),
    ("noise-10%", r"corrupt \(corrupt near byte \d+ of \d+"),
])
def test_a_damaged_file_without_a_step_names_the_reason_and_acevis_recover(tmp_path, recording, how, reason):
    p = damaged(tmp_path, recording, how)
    with pytest.raises(RecordingError) as e:
        load_recording(p)
    text = e.value.reason
    assert re.search(reason, text), text
    assert f"`acevis recover {p}`" in text
    assert "has no steps" not in text and "not an acevis episode recording" not in text.split("(")[0]


def test_a_damaged_file_with_steps_opens_saying_what_and_what_to_do(tmp_path, recording):
    p = damaged(tmp_path, recording, "cut-50%")
    ep = load_recording(p)
    assert ep.n_steps == 1
    assert ep.problem.startswith("the recording is incomplete (the file ends mid-record")
    assert "showing the 1 step before the damage" in ep.problem and f"`acevis recover {p}`" in ep.problem


def test_a_bad_file_opened_with_good_ones_is_named_on_every_page(tmp_path, recording):
    from acevis.viewer.app import ViewerApp
    from acevis.viewer.detached import detached_client

    bad = damaged(tmp_path, recording, "cut-10%")
    try:
        load_recording(bad)
    except RecordingError as e:
        problem = (str(bad), e.reason)
    with ViewerApp([viewer_episode(t_max=2)], port=0, scorers=[], warm_up=False, problems=[problem]) as app:
        client = detached_client(app.server)
        app._connect(client)
        for s in (app.home, app.session_of(client)):
            text = s.status.content
            assert f"**not opened:** `{bad}`: the recording is incomplete" in text
            assert f"acevis recover {bad}" in text


def test_an_empty_episodes_csv_says_so(tmp_path):
    from acevis.eval.store import COLUMNS
    from acevis.viewer.evaluation import EvalFolder, EvalFolderError

    (tmp_path / "episodes.csv").write_text(",".join(COLUMNS) + "\n")
    with pytest.raises(EvalFolderError, match=r"episodes.csv: no episodes in it"):
        EvalFolder(tmp_path)


def test_a_seed_outside_the_evaluation_says_where_its_seeds_are(tmp_path):
    from acevis.eval.store import EpisodeStore
    from acevis.viewer.evaluation import EvalFolder

    store = EpisodeStore(tmp_path / "episodes.csv")
    for seed in (1000000, 1000001, 1000002):
        store.append({"policy": "ace-nbv", "seed": seed, "episode": seed - 1000000, "outcome": "success",
                      "n_views": 2, "best_quality": 0.9, "episode_time": 1.0, "stop_reason": "quality_reached"})
    store.close()
    folder = EvalFolder(tmp_path)
    page = folder.query("5")
    assert page.total == 0
    assert page.problems == ["no episode has seed 5: this evaluation's 3 seeds run from 1000000 to 1000002"]
    assert folder.query("seed>2000000").problems == [
        "no episode has seed>2000000: this evaluation's 3 seeds run from 1000000 to 1000002"]
    assert folder.query("1000001").problems == []
