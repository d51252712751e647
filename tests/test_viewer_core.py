"""The viewer without a browser: geometry and colour helpers, loading recordings (and the errors
for files it cannot read), the app's state against a real viser server, the scorers, live mode
and the `acevis view` command's messages."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from browser import (
    ImaginingTestPolicy,
    SceneSpheres,
    free_port,
    untrained_model_scorer,
    viewer_episode,
    wait_until,
    write_recording,
)

from acevis.core.geometry import look_at, rotation_about_axis, transform_points
from acevis.core.gripper import PANDA_GRIPPER
from acevis.core.loop import LoopConfig, run_episode
from acevis.viewer import colormaps as cm
from acevis.viewer.episodes import RecordingError, ViewerEpisode, load_recording, sniff
from acevis.viewer.shapes import (
    BOXES_PER_GRASP,
    gripper_boxes,
    gripper_mesh,
    matrix_to_wxyz,
    pose_to_viser,
    viser_to_pose,
    wxyz_to_matrix,
)


@pytest.fixture(scope="module")
def episode() -> ViewerEpisode:
    return viewer_episode(t_max=3)


@pytest.fixture(scope="module")
def model_scorer():
    return untrained_model_scorer()


# -- geometry and colours ---------------------------------------------------------------------------

def test_quaternions_round_trip_including_half_turns():
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(200, 3))
    angles = rng.uniform(-np.pi, np.pi, 200)
    angles[:4] = np.pi  # the branches of Shepperd's method where the trace is -1
    axes[:4] = np.eye(3)[[0, 1, 2, 0]]
    R = rotation_about_axis(axes, angles)
    q = matrix_to_wxyz(R)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(wxyz_to_matrix(q), R, atol=1e-9)
    T = look_at([0.2, 0.1, 0.4], [0.5, 0.0, 0.0])
    np.testing.assert_allclose(viser_to_pose(*pose_to_viser(T)), T, atol=1e-12)


def test_gripper_boxes_sit_where_the_gripper_geometry_says():
    T = look_at([0.5, 0.0, 0.3], [0.5, 0.0, 0.0])  # +z down: a top-down grasp pose
    boxes = gripper_boxes(np.stack([T, np.eye(4)]), np.array([0.06, 0.2]))  # the second width is clamped
    assert len(boxes) == 2 * BOXES_PER_GRASP and list(boxes.owner[:4]) == [0, 0, 0, 0]
    g = PANDA_GRIPPER
    local = transform_points(np.linalg.inv(T), boxes.positions[:2])
    np.testing.assert_allclose(np.abs(local[:, 1]), 0.03 + g.finger_thickness / 2, atol=1e-12)
    np.testing.assert_allclose(local[:, 2], g.tip_offset - g.finger_length / 2, atol=1e-12)
    wide = np.abs(boxes.positions[4:6, 1])  # clamped to max_width in the identity frame
    np.testing.assert_allclose(wide, g.max_width / 2 + g.finger_thickness / 2, atol=1e-12)
    v, f = gripper_mesh(T, 0.06)
    assert v.shape == (32, 3) and f.shape == (48, 3) and f.max() == 31
    tips_z = transform_points(np.linalg.inv(T), v)[:, 2].max()
    assert tips_z == pytest.approx(g.tip_offset, abs=1e-6)


def test_colour_maps_mark_missing_values_and_unreachable_views():
    d = np.array([[0.0, 0.3], [0.5, 0.7]], np.float32)
    img = cm.depth_rgb(d, 0.3, 0.7, min_height=6)
    assert img.shape == (6, 6, 3) and img.dtype == np.uint8
    np.testing.assert_array_equal(img[0, 0], cm.MISSING_RGB)
    assert not np.array_equal(img[0, 5], img[5, 5])  # near and far differ
    q = cm.quality_rgb(np.array([[np.nan, 1.0]], np.float32))
    np.testing.assert_array_equal(q[0, 0], cm.MISSING_RGB)
    np.testing.assert_array_equal(q[0, 1], cm.quality_colors(np.array([1.0]))[0])  # the grippers' colour of q = 1
    s = cm.score_colors(np.array([1.0, 2.0, 50.0]), np.array([True, True, False]))
    np.testing.assert_array_equal(s[2], cm.UNREACHABLE_RGB)
    np.testing.assert_array_equal(s[1], cm.lut("viridis")[255])  # range from reachable views only
    g = cm.quality_colors(np.array([0.0, 0.5, 1.0])).astype(int)
    assert g[0, 0] > 200 > g[0, 1] and g[1, 0] > 200 and g[1, 1] > 200 and g[2, 1] > 200 > g[2, 0]  # red, yellow, green
    lo, hi = cm.score_range(np.array([0.4, 0.4]), np.array([True, True]))
    assert lo < 0.4 < hi  # equal scores still get a usable range


# -- recordings --------------------------------------------------------------------------------------

def test_a_recording_round_trips_into_the_viewer(tmp_path, episode):
    p = write_recording(tmp_path / "ep.mcap", t_max=3)
    ep = load_recording(p)
    assert ep.n_steps == episode.n_steps == 3 and ep.problem == ""
    assert ep.end is not None and ep.end.outcome == episode.end.outcome
    assert ep.label == "ep · test-imagine · seed 0"
    np.testing.assert_allclose(ep.steps[1].tsdf.tsdf, episode.steps[1].tsdf.tsdf)
    assert [len(s.candidates) for s in ep.steps] == [16, 16, 0]
    assert len(ep.start.setup.scene) == 2


def test_a_run_folder_opens_its_episode_mcap_and_names_it(tmp_path):
    run = tmp_path / "ace-nbv-seed7"
    run.mkdir()
    write_recording(run / "episode.mcap", t_max=2)
    ep = load_recording(run)
    assert ep.n_steps == 2 and ep.path == run / "episode.mcap"
    assert ep.label == "ace-nbv-seed7 · test-imagine · seed 0"  # the folder names it, not "episode.mcap"


def test_a_truncated_recording_opens_with_a_warning(tmp_path):
    p = write_recording(tmp_path / "ep.mcap", t_max=3)
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.8)])
    ep = load_recording(cut)
    assert 1 <= ep.n_steps <= 3
    assert "incomplete" in ep.problem


@pytest.mark.parametrize("make, reason", [
    (lambda d: d / "missing.mcap", "no such file"),
    (lambda d: (d / "notes.mcap").write_text("hello") and d / "notes.mcap", "not an MCAP file"),
    (lambda d: (d / "empty.mcap").write_bytes(b"") or d / "empty.mcap", "empty"),
    (lambda d: (d / "ep.rrd").write_bytes(b"RRF2....") and d / "ep.rrd", "Rerun viewer"),
    (lambda d: (d / "run").mkdir() or d / "run", "folder without an episode.mcap"),
])
def test_files_it_cannot_read_are_named_with_the_reason(tmp_path, make, reason):
    p = make(tmp_path)
    with pytest.raises(RecordingError) as e:
        load_recording(p)
    assert str(p) in str(e.value) and reason in str(e.value)


def test_an_mcap_without_an_episode_and_a_ros2_bag_are_told_apart(tmp_path):
    from mcap.writer import Writer

    for name, profile in (("other.mcap", ""), ("bag.mcap", "ros2")):
        with open(tmp_path / name, "wb") as f:
            w = Writer(f)
            w.start(profile=profile, library="test")
            sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
            ch = w.register_channel("/chatter", "cdr", sid)
            w.add_message(ch, log_time=1, data=b"\x00\x01\x00\x00\x01\x00\x00\x00a\x00", publish_time=1)
            w.finish()
    assert sniff(tmp_path / "bag.mcap") == "ros2-bag" and sniff(tmp_path / "other.mcap") == "mcap"
    with pytest.raises(RecordingError, match="recorded session"):
        load_recording(tmp_path / "bag.mcap")
    with pytest.raises(RecordingError, match="not an acevis episode"):
        load_recording(tmp_path / "other.mcap")


def _samples(bag: bool) -> list:
    from acevis.viewer.episodes import is_bag, sample_recordings

    return [p for p in sample_recordings() if is_bag(p) == bag]


def test_the_bundled_sample_episode_opens():
    from acevis.viewer.episodes import open_path

    found = _samples(bag=False)
    assert found, "recordings/ ships a sample episode (regenerate: recordings/make_samples.py)"
    ep = open_path(found[0])
    assert ep.n_steps >= 1 and ep.end is not None and ep.problem == ""
    assert ep.start.setup.scene, "the sim sample carries its ground-truth objects"


def test_the_bundled_session_bag_replays_through_the_engine():
    from acevis.viewer.episodes import open_path

    found = _samples(bag=True)
    assert found, "recordings/ ships a recorded session (regenerate: recordings/make_samples.py)"
    session = open_path(found[0], policy="fixed-traj")
    assert session.n_steps >= 2 and session.start.source.startswith("bag:")
    assert session.end.outcome.value in ("not_executable", "aborted")  # a recording executes nothing
    first = session.steps[0].observation
    assert first.depth.shape == (first.intrinsics.height, first.intrinsics.width)


# -- the app's state (a real viser server, no browser) -------------------------------------------------

@pytest.fixture(scope="module")
def app(episode, model_scorer):
    from acevis.viewer.app import ViewerApp
    from acevis.viewer.scoring import InformationGainScorer

    a = ViewerApp([episode], port=free_port(), scorers=[model_scorer, InformationGainScorer()], warm_up=False)
    yield a
    a.close()


def test_the_step_changes_what_the_scene_shows(app, episode):
    app.set_step(0)
    d0 = {k: dict(v) for k, v in app.layers.drawn.items()}
    mesh0 = app.scene.get_handle_by_name("/tsdf_mesh/surface").vertices.copy()
    app.set_step(2)
    d2 = app.layers.drawn
    assert d0["cameras"]["count"] == 1 and d2["cameras"]["count"] == 3
    np.testing.assert_allclose(d2["cameras"]["current_position"], episode.steps[2].observation.T_world_cam[:3, 3])
    mesh2 = app.scene.get_handle_by_name("/tsdf_mesh/surface").vertices
    assert mesh2.shape != mesh0.shape or not np.allclose(mesh2, mesh0)
    assert d0["candidates"]["count"] == 16 and d2["candidates"]["count"] == 0  # the last step plans nothing
    assert d2["executed"]["outcome"] == episode.end.outcome.value
    assert app.scene.get_handle_by_name("/candidates/view_00") is None
    assert app.playback.step.value == 2
    app.set_step(99)
    assert app.state.step == 2  # clamped


def test_selecting_a_candidate_shows_its_maps_and_outlines_it(app, episode):
    app.set_step(0)
    rec = episode.steps[0]
    k = (rec.chosen + 3) % len(rec.candidates)
    app.select_candidate(k)
    assert app.views.shown["candidate"] == k and app.views.shown["quality_map"]
    assert app.views.shown["score"] == pytest.approx(rec.candidates[k].score)
    assert app.views.candidate.value.startswith(f"{k} · ")
    assert app.scene.get_handle_by_name(f"/candidates/view_{k:02d}").variant == "filled"
    app.views.candidate.value = "(none)"  # as if picked in the dropdown
    assert app.state.selected is None and app.views.shown["candidate"] == rec.chosen


def test_layers_toggle_their_root_node(app):
    box = app.layer_panel.boxes["tsdf_mesh"]
    box.value = False
    assert app.scene.get_handle_by_name("/tsdf_mesh").visible is False
    box.value = True
    assert app.scene.get_handle_by_name("/tsdf_mesh").visible is True


def test_imagine_scores_the_query_view(app, episode):
    app.set_step(1)
    app.imagine.set_query(episode.steps[1].candidates[2].T_world_cam)
    first = app.imagine.imagine()  # encodes this step's TSDF
    res = app.imagine.imagine()  # reuses it (latency: acevis bench --only viewer)
    assert first.encoded and not res.encoded
    v = res.views[0]
    assert v.quality_map is not None and v.quality_map.shape == (45, 60)
    assert np.isfinite(v.quality_map).any() and 0.0 <= v.score <= 1.0
    assert v.score == pytest.approx(float(np.nanmax(v.quality_map)), abs=1e-6)
    assert v.best_grasp is not None and v.best_grasp.quality == pytest.approx(v.score)
    assert "score" in app.imagine.result.content and "test episode · step 1" in app.imagine.result.content
    assert wait_until(lambda: app.scene.get_handle_by_name("/query/best_grasp") is not None, 10)


def test_a_result_is_cleared_when_the_step_changes_naming_where_it_came_from(app, episode):
    app.set_step(1)
    app.imagine.set_query(episode.steps[1].candidates[2].T_world_cam)
    app.imagine.imagine()
    assert not np.all(app.imagine.quality_img.image == app.imagine.quality_img.image[0, 0])
    app.set_step(0)
    text = app.imagine.result.content
    assert "cleared" in text and "test episode · step 1" in text and "test episode · step 0" in text
    assert np.all(app.imagine.quality_img.image == app.imagine.quality_img.image[0, 0])  # the placeholder
    assert app.scene.get_handle_by_name("/query/best_grasp") is None
    assert app.imagine.shown_key is None


def test_the_browser_camera_pose_is_taken_as_is_in_opencv_axes(app):
    T = look_at([0.3, -0.2, 0.35], [0.5, 0.0, 0.03])
    q, t = pose_to_viser(T)

    class Cam:  # the two attributes viser's CameraHandle exposes
        wxyz, position = q, t

    class Client:
        camera = Cam()

    class Event:
        client = Client()

    app.set_step(0)
    app.imagine.auto.value = False
    app.imagine._on_use_camera(Event())
    np.testing.assert_allclose(app.imagine.query_T, T, atol=1e-9)
    np.testing.assert_allclose(app.imagine.gizmo.position, T[:3, 3])
    # the query sits at the eye: no gizmo or frustum drawn there (they covered the page)
    assert app.imagine.gizmo.visible is False and app.imagine.frustum.visible is False
    assert app.imagine.frustum.variant == "wireframe"
    app.set_step(1)  # the next step starts again from its chosen view, gizmo shown
    np.testing.assert_allclose(app.imagine.query_T, app.record.chosen_view.T_world_cam)
    assert app.imagine.gizmo.visible is True and app.imagine.frustum.visible is True
    app.imagine.auto.value = True


def test_score_all_candidates_compares_scorers_and_recolours_the_frustums(app, episode):
    app.set_step(0)
    res = app.imagine.score_candidates()
    rec = episode.steps[0]
    assert res is not None and len(res.rows) == len(rec.candidates)
    assert set(res.units) == {"ace-nbv", "breyer-ig"}  # the test policy is neither: both are other columns
    assert [r.recorded for r in res.rows] == pytest.approx([c.score for c in rec.candidates])
    assert all(0.0 <= r.scores["ace-nbv"] <= 1.0 and r.scores["breyer-ig"] >= 0 for r in res.rows)
    assert any(r.scores["breyer-ig"] > 0 for r in res.rows)  # the target's far side is unobserved
    assert "unknown policy 'test-imagine'" in res.method  # not a registry policy: it cannot be re-run
    assert "<table" in app.imagine.table.content and "white-space:nowrap" in app.imagine.table.content
    assert "test episode · step 0" in app.imagine.summary.content
    # the frustums now show the first scorer's scores, and the legend says so
    assert app.layers.drawn["candidates"]["coloured_by"] == "ace-nbv"
    colours = cm.score_colors(np.array([r.scores["ace-nbv"] for r in res.rows]),
                              np.array([r.reachable for r in res.rows]))
    k = next(i for i in range(len(res.rows)) if i != rec.chosen)
    assert tuple(app.scene.get_handle_by_name(f"/candidates/view_{k:02d}").color) == tuple(colours[k])
    assert "ace-nbv" in app.views.colorbar_text.content
    app.set_step(2)  # another step: the scores and colours are cleared, not left looking current
    assert app.imagine.last_rescore is None and app.imagine.table.content == ""
    assert "cleared" in app.imagine.summary.content and app.recoloured is None
    res = app.imagine.score_candidates()
    assert res.rows == [] and "no candidate views" in app.imagine.summary.content


# -- live mode -------------------------------------------------------------------------------------------

def test_live_viewer_streams_a_running_episode(model_scorer):
    from acevis.core.protocols import MultiSink, Sink
    from acevis.viewer.live import LiveViewer

    live = LiveViewer(port=free_port(), scorers=[model_scorer], hold=False)
    try:
        assert isinstance(live, Sink) and live.url.startswith("http://127.0.0.1:")
        drawn_on = []
        changed = live.app.episode_changed

        def spy(ep):  # where the app redraws: must be the viewer's worker, never the loop's thread
            drawn_on.append(threading.current_thread().name)
            return changed(ep)

        live.app.episode_changed = spy

        res = run_episode(SceneSpheres(), ImaginingTestPolicy(), 1, MultiSink([live]),
                          LoopConfig(t_max=3, q_max=1.01, q_min=0.0))
        assert live.wait_idle(30)
        ep = live.app.episode
        assert ep is not None and ep.n_steps == 3 and ep.end is not None and not ep.live
        assert ep.end.outcome == res.end.outcome
        assert live.app.state.step == 2  # followed the run to its last step
        assert live.app.playback.follow.visible
        assert live.app.layers.drawn["cameras"]["count"] == 3
        assert drawn_on and set(drawn_on) == {"acevis-live-viewer"}  # queued, never drawn on the loop's thread
    finally:
        live.close()
    assert live.app._closed


# -- the command -------------------------------------------------------------------------------------------

def test_view_names_an_unreadable_file_and_fails(tmp_path, capsys):
    from acevis.cli import main

    bad = tmp_path / "broken.mcap"
    bad.write_text("not mcap")
    assert main(["view", str(bad), "--port", str(free_port())]) == 2
    err = capsys.readouterr().err
    assert f"cannot open {bad}: it is not an MCAP file" in err


def test_view_without_a_path_says_when_no_sample_is_bundled(tmp_path, monkeypatch, capsys):
    import acevis.viewer.episodes as episodes
    from acevis.commands.view import resolve_paths

    monkeypatch.setattr(episodes, "sample_recordings", lambda root=None: [])
    paths, note = resolve_paths([])
    assert paths == [] and "no sample episode is bundled" in note
    monkeypatch.setattr(episodes, "sample_recordings", lambda root=None: [tmp_path / "s.mcap"])
    write_recording(tmp_path / "s.mcap", t_max=2)
    paths, note = resolve_paths([])
    assert paths == [tmp_path / "s.mcap"] and "sample recording" in note


def test_network_binding_lists_the_real_addresses():
    from acevis.viewer.app import ViewerApp

    local = ViewerApp([], port=free_port(), warm_up=False)
    try:
        assert local.url.startswith("http://127.0.0.1:") and local.network_urls == []
    finally:
        local.close()
    lan = ViewerApp([], host="0.0.0.0", port=free_port(), warm_up=False)
    try:
        port = lan.server.get_port()
        assert all(u.endswith(f":{port}") and "127.0.0." not in u for u in lan.network_urls)
    finally:
        lan.close()


def test_view_on_all_interfaces_warns_on_the_command_line():
    import subprocess
    import sys
    import time

    port = free_port()
    p = subprocess.Popen([sys.executable, "-c", "from acevis.cli import entrypoint; entrypoint()", "view", "--no-model",
                          "--host", "0.0.0.0", "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    try:
        t0, err = time.time(), ""
        while "warning" not in err and time.time() - t0 < 60 and p.poll() is None:
            err += p.stderr.readline()
        assert "--host 0.0.0.0 serves the app" in err and "without a token made for this start are refused" in err, err
        out = p.stdout.readline()
        assert "acevis viewer at http://" in out and "/?token=" in out, out  # the printed URL carries the token
    finally:
        p.terminate()
        p.wait(10)
