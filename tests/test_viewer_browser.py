"""The viewer end to end in real headless Chromium (Debian's /usr/bin/chromium via Playwright):
the page connects, the step slider changes the scene, "imagine" answers with a quality map and a
score, and `acevis view` with no path opens the sample recording."""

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


@pytest.fixture(scope="module")
def app():
    from acevis.viewer.app import ViewerApp

    a = ViewerApp([viewer_episode(t_max=3)], port=free_port(), scorers=[untrained_model_scorer()])
    yield a
    a.close()


def test_page_connects_and_the_step_slider_changes_the_scene(app):
    app.set_step(0)
    with chromium_page(app.url) as page:
        assert app.wait_for_client(30), "the browser never connected"
        page.get_by_text("test episode").first.wait_for(timeout=15000)
        dismiss_notifications(page)
        shot0 = wait_for_render(page)
        stats0 = image_stats(shot0)
        assert stats0["non_background"] > 0.02 and stats0["std"] > 10, stats0
        assert app.layers.drawn["cameras"]["count"] == 1

        slider = page.get_by_role("slider").first
        slider.focus()
        slider.press("End")  # keyboard on the Mantine slider, as a user would
        assert wait_until(lambda: app.shown is not None and app.shown[1] == 2, 10), f"step {app.state.step}"
        assert app.layers.drawn["cameras"]["count"] == 3
        assert app.layers.drawn["candidates"]["count"] == 0
        assert app.server.scene.get_handle_by_name("/executed/gripper") is not None
        page.get_by_text("step 2 of 2").first.wait_for(timeout=10000)
        time.sleep(1.0)  # let WebGL draw the new frame
        shot2 = scene_shot(page)
        stats2 = image_stats(shot2)
        assert stats2["non_background"] > 0.02, stats2
        diff = np.abs(pixels(shot2) - pixels(shot0)).sum(-1)
        assert (diff > 30).mean() > 0.002, "the scene looks the same at step 0 and step 2"

        slider.press("Home")
        assert wait_until(lambda: app.shown is not None and app.shown[1] == 0, 10)
        assert app.layers.drawn["candidates"]["count"] == 16


def test_clicking_imagine_returns_a_quality_map_and_a_score(app):
    app.set_step(1)
    app.imagine.last_query = None
    with chromium_page(app.url) as page:
        assert app.wait_for_client(30)
        page.get_by_role("tab", name="Imagine").click()
        button = page.get_by_role("button", name="imagine", exact=True)
        button.wait_for(timeout=15000)
        t0 = time.perf_counter()
        button.click()
        assert wait_until(lambda: app.imagine.last_query is not None, 10), "imagine never answered"
        page.get_by_text(re.compile(r"score 0\.\d+ \(max imagined quality\)")).first.wait_for(timeout=10000)
        dt = time.perf_counter() - t0
        res = app.imagine.last_query
        v = res.views[0]
        assert v.quality_map is not None and np.isfinite(v.quality_map).any()
        assert 0.0 <= v.score <= 1.0 and v.best_grasp is not None
        gizmo = viser_to_pose(app.imagine.gizmo.wxyz, app.imagine.gizmo.position)
        np.testing.assert_allclose(app.imagine.query_T, gizmo, atol=1e-6)  # scored where the gizmo is
        assert dt > 0  # the latency is measured in `acevis bench --only viewer`, never asserted here
        # the quality map image the panel shows is the colour-mapped map (not the placeholder)
        shown = app.imagine.quality_img.image
        assert shown.shape[0] >= 180 and not np.all(shown == shown[0, 0])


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
    cwd = repo
    port = free_port()
    exe = shutil.which("acevis", path=str(Path(sys.executable).parent)) or "acevis"
    proc = subprocess.Popen([exe, "view", "--port", str(port), "--no-model"], cwd=cwd, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        url, lines = _read_url(proc, 60)
        assert url == f"http://127.0.0.1:{port}", f"no URL printed: {lines} / {proc.poll()}"
        with chromium_page(url) as page:
            page.get_by_text(re.compile(r"\.mcap · ")).first.wait_for(timeout=20000)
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
