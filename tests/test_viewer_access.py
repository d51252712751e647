"""The viewer's token gate over real HTTP and WebSocket connections (no browser): refused without
the token, the page and its cookie with it, the WebSocket only with the cookie; `acevis view`
token options."""

from __future__ import annotations

import urllib.error
import urllib.request

import pytest
from browser import free_port

from acevis.viewer.access import TokenGate, check_token, is_loopback, new_token


@pytest.fixture(scope="module")
def app():
    from acevis.viewer.app import ViewerApp

    a = ViewerApp([], port=free_port(), warm_up=False, scorers=[], token="unit-test-token-1")
    yield a
    a.close()


def _ws(url: str, headers: dict[str, str] | None = None):
    import viser
    from websockets.sync.client import connect

    return connect(url, subprotocols=[f"viser-v{viser.__version__}"], additional_headers=headers or {},
                   open_timeout=20)


def test_http_needs_the_token_and_the_page_sets_a_cookie(app):
    base = app.url.split("/?")[0]
    for url in (base + "/", base + "/?token=unit-test-token-2", base + "/index.html"):
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(url, timeout=20)
        assert e.value.code == 403 and b"needs its token" in e.value.read()
    r = urllib.request.urlopen(app.url, timeout=20)
    assert r.status == 200 and b"<html" in r.read().lower()
    cookie = r.headers["Set-Cookie"]
    assert cookie.startswith(app.gate.cookie + "=unit-test-token-1;") and "HttpOnly" in cookie
    req = urllib.request.Request(base + "/", headers={"Cookie": f"other=1; {app.gate.cookie}=unit-test-token-1"})
    assert urllib.request.urlopen(req, timeout=20).status == 200
    req = urllib.request.Request(base + "/", headers={"Authorization": "Bearer unit-test-token-1"})
    assert urllib.request.urlopen(req, timeout=20).status == 200


def test_websocket_is_refused_without_the_token(app):
    from websockets.exceptions import InvalidStatus

    ws = app.url.split("/?")[0].replace("http://", "ws://")
    for headers in (None, {"Cookie": f"{app.gate.cookie}=wrong-token-xx"}):
        with pytest.raises(InvalidStatus) as e, _ws(ws, headers):
            pass
        assert e.value.response.status_code == 403
    assert app.server.get_clients() == {}
    with _ws(ws, {"Cookie": f"{app.gate.cookie}=unit-test-token-1"}) as c:
        assert len(c.recv(timeout=20)) > 0  # viser's scene/GUI messages start arriving


def test_no_token_serves_everyone():
    from acevis.viewer.app import ViewerApp

    a = ViewerApp([], port=free_port(), warm_up=False, scorers=[])
    try:
        assert a.gate is None and "token" not in a.url
        assert urllib.request.urlopen(a.url + "/", timeout=20).status == 200
    finally:
        a.close()


def test_tokens_and_hosts():
    t = new_token()
    assert check_token(t) == t and len(t) >= 16 and new_token() != t
    for bad in ("", "short", "has space in it", "x" * 129, "semi;colon;here"):
        with pytest.raises(ValueError, match="--token must be"):
            check_token(bad)
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and not is_loopback("0.0.0.0")
    gate = TokenGate("abcdefgh")
    assert gate.carries_token("/?token=abcdefgh", {}) == (True, True)
    assert gate.carries_token("/?token=abcdefg", {}) == (False, False)


def test_view_rejects_a_bad_token_in_one_line(capsys):
    from acevis.cli import main

    assert main(["view", "--no-model", "--token", "abc"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("acevis view: error: --token must be") and "\n" not in err
