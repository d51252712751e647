"""Per-browser sessions without a browser: each viser client (here detached clients handed to the
app's connect callback, as viser hands it a browser's) has its own episode, step, selection,
layer toggles and imagine results; the follow mode links only the sessions that share."""

from __future__ import annotations

import pytest
from browser import untrained_model_scorer, viewer_episode, wait_until

from acevis.viewer.detached import detached_client


@pytest.fixture()
def app():
    from acevis.viewer.app import ViewerApp

    a = ViewerApp([viewer_episode(t_max=3, label="first"), viewer_episode(t_max=2, seed=1, label="second")],
                  port=0, scorers=[untrained_model_scorer()], warm_up=False)
    yield a
    a.close()


def connect(app):
    """A new client as viser announces it; returns its session."""
    client = detached_client(app.server)
    app._connect(client)
    return app.session_of(client)


def test_two_clients_keep_their_own_episode_step_layers_and_results(app):
    a, b = connect(app), connect(app)
    assert a is not b and app.session is b
    assert a.state.step == b.state.step == 0
    a.set_step(2)
    a.select_candidate(None)
    a.layer_panel.boxes["tsdf_mesh"].value = False
    assert a.state.step == 2 and a.playback.step.value == 2
    assert b.state.step == 0 and b.playback.step.value == 0
    assert a.layers.drawn["cameras"]["count"] == 3 and b.layers.drawn["cameras"]["count"] == 1
    assert a.scene.get_handle_by_name("/tsdf_mesh").visible is False
    assert b.scene.get_handle_by_name("/tsdf_mesh").visible is True
    b.set_step(1)
    b.imagine.set_query(b.record.candidates[0].T_world_cam)
    res = b.imagine.imagine()
    assert res is not None and b.imagine.last_query is res and a.imagine.last_query is None
    assert "first · step 1" in b.imagine.result.content and a.imagine.result.content == ""
    a.set_episode(1)
    assert a.episode.label == "second" and a.playback.recording.value == "second"
    assert b.episode.label == "first" and b.playback.recording.value == "first" and b.state.step == 1
    assert b.imagine.last_query is res  # a's change cleared nothing of b's
    assert app.home.state.step == 0 and app.home.episode.label == "first"


def test_a_new_client_opens_where_the_home_session_is_and_a_closed_one_is_dropped(app):
    app.home.set_step(1)
    a = connect(app)
    assert a.state.step == 1 and a.episode is app.home.episode
    app._disconnect(a.client)
    assert a.closed and app.session is app.home and app.session_of(a.client) is None
    a.set_step(2)  # a late callback of a gone tab changes nothing
    assert a.state.step == 1


def test_follow_mode_links_only_the_sessions_that_share():
    from acevis.viewer.app import ViewerApp

    with ViewerApp([viewer_episode(t_max=3, label="first"), viewer_episode(t_max=2, seed=1, label="second")],
                   port=0, scorers=[], warm_up=False, shared=True) as app:
        a, b, c = connect(app), connect(app), connect(app)
        assert a.share.value and b.share.value
        c.share.value = False
        a.set_step(2)
        assert wait_until(lambda: b.state.step == 2, 10), b.state.step
        b.set_episode(1)
        assert wait_until(lambda: a.episode.label == "second", 10)
        assert c.state.step == 0 and c.episode.label == "first"
        c.set_step(1)  # c does not share: nobody follows it
        assert app.follow_idle(10)
        assert a.state.step == 0 and b.state.step == 0
