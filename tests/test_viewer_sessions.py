"""Per-browser sessions without a browser: each viser client (here detached clients handed to the
app's connect callback, as viser hands it a browser's) has its own episode, step, selection,
layer toggles and imagine results; the follow mode links only the sessions that share."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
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


def test_compare_labels_both_scenes_in_3d_and_names_the_side_the_camera_sees():
    from acevis.core.geometry import look_at
    from acevis.viewer.compare import screen_side

    offset = np.array([0.0, 0.75, 0.0])
    # from -x looking along +x (z up) the screen's right is -y: a scene moved to +y is on the left
    assert screen_side(offset, look_at([-1.0, 0.0, 0.5], [0.0, 0.0, 0.0])) == "left"
    assert screen_side(offset, look_at([1.0, 0.0, 0.5], [0.0, 0.0, 0.0])) == "right"
    assert screen_side(offset, look_at([0.0, -1.0, 0.5], [0.0, 0.0, 0.0])) == "beside"  # looking along it
    assert screen_side(offset, None) == "beside"


def test_the_compared_episode_and_the_main_one_carry_their_labels_in_3d(app):
    from acevis.viewer.compare import MAIN_TITLE

    s = connect(app)
    main, other = app.episodes
    s.compare.show(other, 0, main=main)
    assert s.scene.get_handle_by_name("/compare/title").text == "compared: second"
    assert s.scene.get_handle_by_name(MAIN_TITLE).text == "main: first"
    assert "beside the main one: **second** (labelled in 3D)" in s.compare.text.content  # no camera: no side
    s.compare.close()
    assert s.scene.get_handle_by_name("/compare/title") is None
    assert s.scene.get_handle_by_name(MAIN_TITLE) is None


def test_the_page_gets_the_key_guard_first_in_its_head_gzip_or_not():
    import dataclasses
    import gzip

    from websockets.datastructures import Headers
    from websockets.http11 import Response

    from acevis.viewer.page_keys import KEY_GUARD_JS, inject
    from acevis.viewer.plot_clicks import PLOT_CLICK_JS

    page = b"<!doctype html><html><head><title>x</title></head><body></body></html>"
    for zipped in (False, True):
        body = gzip.compress(page) if zipped else page
        r = Response(200, "OK", Headers({"Content-Type": "text/html; charset=utf-8", "Content-Length": str(len(body)),
                                         "Content-Encoding": "gzip" if zipped else "identity"}), body)
        out = inject(r)
        got = gzip.decompress(out.body) if zipped else out.body
        assert got.startswith(b"<!doctype html><html><head>" + KEY_GUARD_JS.encode() + PLOT_CLICK_JS.encode())
        assert int(out.headers["Content-Length"]) == len(out.body)
        assert inject(out).body == out.body  # once only
    js = Response(200, "OK", Headers({"Content-Type": "application/javascript"}), b"<head>")
    assert inject(js) is js
    assert inject(dataclasses.replace(js, status_code=404)).body == b"<head>"


@pytest.mark.skipif(shutil.which("node") is None, reason="needs node to parse the script")
def test_the_page_scripts_are_valid_javascript(tmp_path):
    from acevis.viewer.page_keys import KEY_GUARD_JS
    from acevis.viewer.plot_clicks import PLOT_CLICK_JS

    for name, script in (("guard", KEY_GUARD_JS), ("clicks", PLOT_CLICK_JS)):
        js = tmp_path / f"{name}.js"
        js.write_text(script.removeprefix("<script>").removesuffix("</script>"))
        subprocess.run(["node", "--check", str(js)], check=True, capture_output=True)


def test_sessions_share_the_step_geometry_they_compute(app):
    a, b = connect(app), connect(app)
    a.set_step(2)
    keys = set(app.geometry)
    assert any(k[1] == 2 and k[2] == "mesh" for k in keys)
    b.set_step(2)  # the same step in another tab: drawn from the shared cache, nothing new computed
    assert set(app.geometry) == keys
    assert b.layers.drawn["tsdf_mesh"] == a.layers.drawn["tsdf_mesh"]
