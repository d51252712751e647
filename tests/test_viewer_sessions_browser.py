"""Two Chromium pages on one viewer: each is its own session. Moving the step slider of one page
(arrow keys, as a user; they move the step, not the 3D camera) and switching the recording of one
leaves the other page where it was."""

from __future__ import annotations

import re

import numpy as np
import pytest
from browser import chromium_available, chromium_page, viewer_episode, wait_until

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not chromium_available(), reason="needs /usr/bin/chromium and playwright (make setup-browser)"),
]


def visible(page, text):
    return page.get_by_text(text).locator("visible=true").first


def test_two_pages_do_not_share_step_or_recording():
    from acevis.viewer.app import ViewerApp

    with ViewerApp([viewer_episode(t_max=3, label="first"), viewer_episode(t_max=2, seed=1, label="second")],
                   port=0, scorers=[], warm_up=False) as app, chromium_page(app.url) as one:
        assert app.wait_for_client(60)
        a = app.session
        two = one.context.new_page()
        two.goto(app.url)
        assert wait_until(lambda: len(app.sessions) == 2, 60), "the second page never got a session"
        b = app.session
        assert a is not b
        visible(one, re.compile(r"step 0 of 0–2")).wait_for()
        visible(two, re.compile(r"step 0 of 0–2")).wait_for()
        cam = a.client.camera
        before = np.array(cam.position)
        slider = one.get_by_role("slider").first
        slider.focus()
        slider.press("ArrowRight")  # arrow keys move the step (and, left to viser, the camera)
        slider.press("ArrowRight")
        visible(one, re.compile(r"step 2 of 0–2")).wait_for()
        assert a.state.step == 2 and b.state.step == 0
        # the key guard took both presses before viser's camera listener saw them
        assert one.evaluate("window.acevisKeysKept") == 2
        np.testing.assert_allclose(cam.position, before, atol=1e-9)
        visible(two, re.compile(r"step 0 of 0–2")).wait_for()
        assert two.get_by_text(re.compile(r"step 2 of 0–2")).locator("visible=true").count() == 0
        b.set_episode(1)  # the second page switches the recording
        visible(two, re.compile(r"step 0 of 0–1")).wait_for()
        assert a.episode.label == "first" and a.state.step == 2
        visible(one, re.compile(r"step 2 of 0–2")).wait_for()
        assert one.get_by_text(re.compile(r"step \d of 0–1")).locator("visible=true").count() == 0
        two.close()
        assert wait_until(lambda: len(app.sessions) == 1, 60) and app.session is a
