"""The viewer answers only its own origin, in real headless Chromium: a page from another origin
(another local port) opens a WebSocket to the app and is refused, so it never receives the scene;
a name that resolves to 127.0.0.1 (DNS rebinding, made with Chromium's resolver rules) gets a 403
page; the app's own address still connects."""

from __future__ import annotations

import http.server
import threading

import pytest
import viser
from browser import chromium_available, chromium_page, free_port, viewer_episode, wait_until

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not chromium_available(), reason="needs /usr/bin/chromium and playwright (make setup-browser)"),
]


@pytest.fixture(scope="module")
def app():
    from acevis.viewer.app import ViewerApp
    from acevis.viewer.scoring import InformationGainScorer

    a = ViewerApp([viewer_episode(t_max=2)], port=free_port(), scorers=[InformationGainScorer()], warm_up=False)
    yield a
    a.close()


def attacker_page(app_port: int) -> str:
    """A page that tries to stream the app's scene and press its buttons over a WebSocket."""
    return f"""<!doctype html><title>waiting</title><script>
const ws = new WebSocket("ws://127.0.0.1:{app_port}/", "viser-v{viser.__version__}");
let got = 0;
ws.onmessage = () => {{ got += 1; document.title = "streamed " + got; }};
ws.onclose = () => {{ if (!got) document.title = "refused"; }};
</script>"""


@pytest.fixture()
def attacker_origin(app):
    body = attacker_page(app.server.get_port()).encode()

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 - http.server's name
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: object) -> None:
            pass

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", free_port()), Handler)
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    yield f"http://127.0.0.1:{srv.server_address[1]}/"
    srv.shutdown()
    srv.server_close()


def test_a_page_from_another_origin_gets_no_websocket(app, attacker_origin):
    refused_before = app.gate.refused
    with chromium_page(attacker_origin) as page:
        page.wait_for_function("document.title !== 'waiting'")  # the socket's close event, not a timer
        assert page.title() == "refused", (page.title(), app.gate.last_refusal)
    assert app.gate.refused > refused_before and "Origin 'http://127.0.0.1:" in app.gate.last_refusal
    assert app.server.get_clients() == {}


def test_a_rebound_name_gets_a_403_and_the_own_address_connects(app):
    port = app.server.get_port()
    rule = "--host-resolver-rules=MAP evil.example 127.0.0.1"
    with chromium_page(extra_args=[rule]) as page:
        response = page.goto(f"http://evil.example:{port}/")
        assert response is not None and response.status == 403
        assert "only its own origin" in page.content() and "evil.example" in page.content()
        assert page.locator("canvas").count() == 0
    assert app.server.get_clients() == {}
    with chromium_page(app.url) as page:
        assert app.wait_for_client(60), "the app's own page never connected"
        page.get_by_text("test episode").first.wait_for()
    assert wait_until(lambda: app.server.get_clients() == {}, 60)
