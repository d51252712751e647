"""The viewer behind a token, in real headless Chromium: a page opened without the token gets a
403 and never connects (no scene, no imagine); the printed URL with ?token= connects, shows the
episode and answers "imagine"."""

from __future__ import annotations

import pytest
from browser import chromium_available, chromium_page, free_port, viewer_episode, wait_until

from acevis.viewer.headless import open_tab

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not chromium_available(), reason="needs /usr/bin/chromium and playwright (make setup-browser)"),
]


def test_without_the_token_nothing_is_served_and_with_it_imagine_works():
    from acevis.viewer.app import ViewerApp
    from acevis.viewer.scoring import InformationGainScorer

    app = ViewerApp([viewer_episode(t_max=2)], port=free_port(), scorers=[InformationGainScorer()],
                    token="browser-test-token", warm_up=False)
    try:
        assert app.url.endswith("/?token=browser-test-token")
        bare = app.url.split("/?")[0] + "/"
        with chromium_page() as page:
            response = page.goto(bare)
            assert response is not None and response.status == 403
            assert "needs its token" in page.content()
            assert page.locator("canvas").count() == 0  # no viser client, so no scene
            page.goto(bare + "?token=wrong-token-value")
            assert "needs its token" in page.content()
            assert app.server.get_clients() == {} and app.gate.refused >= 2 and app.gate.allowed == 0

        app.imagine.last_query = None
        with chromium_page(app.url) as page:
            assert app.wait_for_client(60), "the browser with the token never connected"
            page.get_by_text("test episode").first.wait_for()
            page.reload()  # the cookie set by the first load lets the page's own requests in
            assert wait_until(lambda: len(app.server.get_clients()) >= 1, 60)
            open_tab(page, "Imagine")
            button = page.get_by_role("button", name="imagine", exact=True)
            button.wait_for()
            button.click()
            assert wait_until(lambda: app.imagine.last_query is not None, 60), "imagine never answered"
            assert app.imagine.last_query.views[0].score >= 0.0
    finally:
        app.close()
