"""The viewer end to end in real headless Chromium (Debian's /usr/bin/chromium via Playwright): the
page connects and is framed, the step slider changes the scene and agrees with the status line,
"imagine" answers and its result is cleared on the next step, the browser-camera query draws
nothing at the eye, "score all" shows a one-line-header table and recolours the frustums, the
legends and plots are there, live mode's slider follows the run, and `acevis view` with no path
opens the sample recording."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from browser import (
    ImaginingTestPolicy,
    SceneSpheres,
    chromium_available,
    chromium_page,
    dismiss_notifications,
    free_port,
    image_stats,
    pixels,
    untrained_model_scorer,
    viewer_episode,
    wait_until,
)

from acevis.viewer.headless import click, open_tab
from acevis.viewer.shapes import viser_to_pose

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not chromium_available(), reason="needs /usr/bin/chromium and playwright (make setup-browser)"),
]

SCENE_CLIP = {"x": 0, "y": 0, "width": 900, "height": 800}
"""The 3D view left of the control panel in a 1280x800 page."""


def scene_shot(page) -> bytes:
    return page.screenshot(clip=SCENE_CLIP)


def wait_for_render(page, min_share: float = 0.02, timeout: float = 20.0) -> bytes:
    """The first scene screenshot in which at least ``min_share`` of pixels are not background."""
    shot = scene_shot(page)
    t_end = time.monotonic() + timeout
    while image_stats(shot)["non_background"] < min_share and time.monotonic() < t_end:
        time.sleep(0.3)
        shot = scene_shot(page)
    return shot


SLIDER_JS = """(label) => {
  for (const s of document.querySelectorAll('[role=slider]')) {
    let e = s;
    for (let k = 0; k < 8 && e; k++) {
      e = e.parentElement;
      const t = e ? e.textContent.trim() : '';
      if (e && e.querySelectorAll('[role=slider]').length === 1 && t.startsWith(label)
          && !/[A-Za-z]/.test(t.charAt(label.length)) && e.offsetParent !== null)
        return Number(s.getAttribute('aria-valuenow'));
    }
  }
  return null;
}"""


def slider_value(page, label: str = "step") -> int | None:
    """The value of the visible slider labelled ``label`` (None: no such slider on the page)."""
    return page.evaluate(SLIDER_JS, label)


def shown(page, text, exact: bool = False):
    """The first *visible* element with ``text`` (a string or a regex): other tabs hold hidden copies."""
    return page.get_by_text(text, exact=exact).locator("visible=true").first


def page_text(page) -> str:
    return page.locator("body").inner_text()


@pytest.fixture(scope="module")
def app():
    from acevis.viewer.app import ViewerApp
    from acevis.viewer.scoring import InformationGainScorer

    a = ViewerApp([viewer_episode(t_max=3)], port=free_port(), scorers=[untrained_model_scorer(),
                  InformationGainScorer()])
    yield a
    a.close()


def test_page_connects_framed_and_the_step_slider_changes_the_scene(app):
    from acevis.viewer.framing import frame_scene, scene_points

    app.set_step(0)
    with chromium_page(app.url) as page:
        assert app.wait_for_client(30), "the browser never connected"
        shown(page, "test episode").wait_for()
        dismiss_notifications(page)
        app.frame(app.episode)
        shot0 = wait_for_render(page)
        stats0 = image_stats(shot0)
        assert stats0["non_background"] > 0.02 and stats0["std"] > 10, stats0
        # framed: the browser camera looks from where frame_scene says, every camera in view
        cam = next(iter(app.server.get_clients().values())).camera
        want = frame_scene(app.episode.start.setup.target_bbox.center, scene_points(app.episode),
                           fov_y=float(cam.fov), aspect=float(cam.aspect), panel=0.25)
        assert wait_until(lambda: np.allclose(cam.position, want.position, atol=1e-3), 60), (cam.position, want)
        assert app.layers.drawn["cameras"]["count"] == 1
        shown(page, re.compile(r"step 0 of 0–2 · best quality \d\.\d{3}")).wait_for()

        slider = page.get_by_role("slider").first
        slider.focus()
        slider.press("End")  # keyboard on the Mantine slider, as a user would
        assert wait_until(lambda: app.shown is not None and app.shown[1] == 2, 60), f"step {app.state.step}"
        assert app.layers.drawn["cameras"]["count"] == 3
        assert app.layers.drawn["candidates"]["count"] == 0
        assert app.scene.get_handle_by_name("/executed/gripper") is not None
        shown(page, re.compile(r"step 2 of 0–2 · best quality .* max_views")).wait_for()
        assert slider_value(page) == 2  # the slider and the status line agree
        time.sleep(1.0)  # let WebGL draw the new frame
        shot2 = scene_shot(page)
        assert image_stats(shot2)["non_background"] > 0.02
        diff = np.abs(pixels(shot2) - pixels(shot0)).sum(-1)
        assert (diff > 30).mean() > 0.002, "the scene looks the same at step 0 and step 2"

        slider.press("Home")
        assert wait_until(lambda: app.shown is not None and app.shown[1] == 0, 60)
        assert app.layers.drawn["candidates"]["count"] == 16
        # the legends of the Views tab and the Layers tab, with units
        for label in ("depth colours", "quality colours", "candidate score"):
            shown(page, label, exact=True).wait_for()
        shown(page, re.compile(r"m \(both depth images")).wait_for()
        open_tab(page, "Layers")
        for label in ("grasp colours", "voxel colours"):
            shown(page, label, exact=True).wait_for()


def test_imagine_answers_and_the_result_is_cleared_on_the_next_step(app):
    app.set_step(1)
    app.imagine.last_query = None
    with chromium_page(app.url) as page:
        assert app.wait_for_client(30)
        open_tab(page, "Imagine")
        button = page.get_by_role("button", name="imagine", exact=True)
        button.wait_for()
        click(button)
        assert wait_until(lambda: app.imagine.last_query is not None, 30), "imagine never answered"
        shown(page, re.compile(r"score 0\.\d+ \(max imagined quality\)")).wait_for()
        shown(page, "test episode · step 1").wait_for()  # the result names where
        v = app.imagine.last_query.views[0]
        assert v.quality_map is not None and np.isfinite(v.quality_map).any()
        assert 0.0 <= v.score <= 1.0 and v.best_grasp is not None
        gizmo = viser_to_pose(app.imagine.gizmo.wxyz, app.imagine.gizmo.position)
        np.testing.assert_allclose(app.imagine.query_T, gizmo, atol=1e-6)  # scored where the gizmo is
        qimg = app.imagine.quality_img.image
        assert qimg.shape[0] >= 180 and not np.all(qimg == qimg[0, 0])
        shown(page, re.compile(r"zoomed to the target")).wait_for()

        slider = page.get_by_role("slider").first
        slider.focus()
        slider.press("ArrowLeft")  # to step 0, in the page
        shown(page, re.compile(r"the result for test episode · step 1 was cleared")).wait_for()
        assert app.scene.get_handle_by_name("/query/best_grasp") is None


def test_the_browser_camera_query_draws_nothing_at_the_eye(app):
    app.set_step(0)
    with chromium_page(app.url) as page:
        assert app.wait_for_client(30)
        dismiss_notifications(page)
        client = next(iter(app.server.get_clients().values()))
        c = app.episode.start.setup.target_bbox.center
        client.camera.position = tuple(c + np.array([-0.05, -0.25, 0.2]))
        client.camera.look_at = tuple(c)
        open_tab(page, "Imagine")
        click(page.get_by_role("button", name="use my browser camera"))
        assert wait_until(lambda: app.imagine.query_from == "browser", 30)
        T_eye = viser_to_pose(client.camera.wxyz, client.camera.position)
        np.testing.assert_allclose(app.imagine.query_T, T_eye, atol=1e-6)
        assert app.imagine.gizmo.visible is False and app.imagine.frustum.visible is False
        shown(page, re.compile(r"query: your browser's view")).wait_for()
        time.sleep(1.0)
        a = pixels(scene_shot(page))
        from acevis.viewer.colormaps import QUERY_RGB

        query = np.abs(a - np.array(QUERY_RGB)).sum(-1) < 60
        assert query.mean() < 0.02, f"{query.mean():.1%} of the view is the query camera's colour"
        app.set_step(1)  # a later step: the query is its chosen view again, the gizmo back
        assert app.imagine.query_from == "chosen" and app.imagine.gizmo.visible is True


def test_score_all_shows_a_readable_table_and_recolours_the_frustums(app):
    app.set_step(0)
    before = tuple(app.scene.get_handle_by_name("/candidates/view_03").color)
    with chromium_page(app.url, width=1400, height=900) as page:
        assert app.wait_for_client(30)
        open_tab(page, "Imagine")
        click(page.get_by_role("button", name="score all candidates"))
        page.locator("table th", has_text="re-scored").first.wait_for(timeout=120000)
        heads = page.locator("table th")
        assert heads.count() >= 6
        for i in range(heads.count()):  # every header on one line
            box = heads.nth(i).bounding_box()
            lh = float(page.evaluate("(e) => parseFloat(getComputedStyle(e).fontSize)", heads.nth(i).element_handle()))
            assert box["height"] < 2.2 * lh, (heads.nth(i).inner_text(), box, lh)
        rows = page.locator("table tbody tr")
        assert rows.count() == 16
        text = page_text(page)
        assert "test episode · step 0" in text and "breyer-ig" in text
        tab = app.session  # this browser's session (the app's own once the page is gone)
    assert tab.layers.drawn["candidates"]["coloured_by"] == "ace-nbv"
    res = tab.imagine.last_rescore
    after = tuple(tab.scene.get_handle_by_name("/candidates/view_03").color)
    if res.rows[3].reachable and 3 != res.chosen:
        assert after != before or np.isclose(res.rows[3].scores["ace-nbv"], res.rows[3].recorded)


def test_the_plot_tab_has_one_axis_charts_and_marks_the_step(app):
    app.set_step(1)
    with chromium_page(app.url) as page:
        assert app.wait_for_client(30)
        open_tab(page, "Plot")
        for title in ("quality over the episode", "candidate scores (reachable views)", "time per stage (ms)",
                      "grasps per step"):
            shown(page, title, exact=True).wait_for()
        assert page.locator(".uplot").count() >= 4
        shown(page, re.compile(r"step 1: best quality \d\.\d{3}, \d+ grasps")).wait_for()
        marker = app.plot.data[-1]
    assert np.isfinite(marker[1]) and np.isnan(marker[0]) and np.isnan(marker[2])  # the shown step only


def test_live_mode_slider_and_step_text_agree():
    from acevis.core.loop import LoopConfig, run_episode
    from acevis.core.protocols import MultiSink
    from acevis.viewer.live import LiveViewer

    live = LiveViewer(port=free_port(), scorers=[untrained_model_scorer()], hold=False)
    try:
        with chromium_page(live.url) as page:
            assert live.app.wait_for_client(30)
            seen: list[tuple[int, int, str]] = []

            def on_step(rec):  # the loop waits here: what the page shows after each new step
                assert live.wait_idle(30)
                want = re.compile(rf"step {rec.step} of 0–{rec.step}")
                shown(page, want).wait_for()
                # one step: no slider (nothing to slide); then the slider shows the newest step
                want_value = rec.step if rec.step > 0 else None
                assert wait_until(lambda: slider_value(page) == want_value, 30), (rec.step, slider_value(page))
                seen.append((rec.step, slider_value(page), live.app.playback.step_text.content))

            run_episode(SceneSpheres(), ImaginingTestPolicy(), 2, MultiSink([live]),
                        LoopConfig(t_max=3, q_max=1.01, q_min=0.0), on_step=on_step)
            assert live.wait_idle(30)
            shown(page, re.compile(r"step 2 of 0–2 · best quality .* max_views")).wait_for()
            assert slider_value(page) == 2
            assert page.get_by_text(re.compile(r"live · test-imagine · seed 2")).count() >= 1
        assert [(s, v) for s, v, _ in seen] == [(0, None), (1, 1), (2, 2)], seen
        assert "live, more to come" in seen[0][2]
    finally:
        live.close()


def _read_url(proc: subprocess.Popen, timeout: float) -> tuple[str | None, list[str]]:
    lines: list[str] = []
    found: list[str] = []

    def reader() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            m = re.search(r"acevis viewer at (http://\S+?):? ", line)
            if m:
                found.append(m.group(1))
                return

    t = threading.Thread(target=reader, daemon=True)
    t.start()
    t.join(timeout)
    return (found[0] if found else None), lines


def test_the_sample_recording_opens_with_no_path_given():
    from acevis.viewer.episodes import is_bag, sample_recordings

    repo = Path(__file__).resolve().parents[1]
    assert [p for p in sample_recordings(repo / "recordings") if not is_bag(p)], "recordings/ ships a sample episode"
    port = free_port()
    exe = shutil.which("acevis", path=str(Path(sys.executable).parent)) or "acevis"
    proc = subprocess.Popen([exe, "view", "--port", str(port), "--no-model"], cwd=repo, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        url, lines = _read_url(proc, 60)
        assert url == f"http://127.0.0.1:{port}", f"no URL printed: {lines} / {proc.poll()}"
        with chromium_page(url) as page:
            shown(page, "sim-episode · ace-nbv · seed 3").wait_for()  # named by its folder
            dismiss_notifications(page)
            shot = wait_for_render(page)
            assert image_stats(shot)["non_background"] > 0.02
    finally:
        proc.send_signal(signal.SIGINT)
        try:  # a clean exit is what is checked, not how fast (a fresh venv on a busy machine is slow)
            proc.wait(90)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    err = proc.stderr.read() if proc.stderr else ""
    assert "sample recording" in err, err
    assert proc.returncode in (0, 130), err
