"""The viewer's access gate over real HTTP and WebSocket connections (no browser): refused without
the token, the page and its cookie with it, the WebSocket only with the cookie; only the app's own
origin and (on loopback) this machine's host names, for generated foreign hosts and origins;
`acevis view` token options."""

from __future__ import annotations

import urllib.error
import urllib.request

import pytest
from browser import free_port
from hypothesis import given, settings
from hypothesis import strategies as st

from acevis.viewer.access import AccessGate, check_token, is_loopback, new_token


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
        assert a.gate.token is None and a.gate.loopback_only and "token" not in a.url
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
    gate = AccessGate("abcdefgh")
    assert gate.carries_token("/?token=abcdefgh", {}) == (True, True)
    assert gate.carries_token("/?token=abcdefg", {}) == (False, False)


def test_view_rejects_a_bad_token_in_one_line(capsys):
    from acevis.cli import main

    assert main(["view", "--no-model", "--token", "abc"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("acevis view: error: --token must be") and "\n" not in err


# --- origin and host ------------------------------------------------------------------------------

LABEL = st.text("abcdefghijklmnopqrstuvwxyz0123456789-", min_size=1, max_size=12).filter(
    lambda t: not t.startswith("-") and not t.endswith("-"))
FOREIGN_HOST = st.one_of(
    st.lists(LABEL, min_size=2, max_size=4).map(".".join).filter(lambda h: h != "localhost"),
    st.tuples(*[st.integers(0, 255)] * 4).filter(lambda t: t[0] != 127).map(lambda t: ".".join(map(str, t))),
    st.just("0.0.0.0"), st.just("[::]"), st.just("localhost.evil.example"), st.just("127.0.0.1.evil.example"),
)
PORT = st.integers(1, 65535)


@settings(max_examples=300, deadline=None)
@given(host=FOREIGN_HOST, port=PORT, token=st.sampled_from([None, "abcdefgh-token"]))
def test_a_foreign_host_header_is_refused_on_loopback(host, port, token):
    gate = AccessGate(token, loopback_only=True)
    q = "/?token=abcdefgh-token"
    why, _ = gate.decide(q, {"Host": f"{host}:{port}"})
    assert why is not None and "is not this machine" in why
    assert gate.decide(q, {"Host": f"127.0.0.1:{port}"})[0] is None
    assert gate.decide(q, {"Host": f"localhost:{port}"})[0] is None
    assert gate.decide(q, {"Host": f"[::1]:{port}"})[0] is None
    assert gate.decide(q, {})[0] is not None  # no Host at all (HTTP/1.1 requires one)


@settings(max_examples=300, deadline=None)
@given(other=FOREIGN_HOST, port=PORT, other_port=PORT, scheme=st.sampled_from(["http", "https", "file", "ws"]),
       loopback=st.booleans())
def test_only_the_apps_own_origin_gets_in(other, port, other_port, scheme, loopback):
    gate = AccessGate(None, loopback_only=loopback)
    own = f"127.0.0.1:{port}"
    assert gate.decide("/", {"Host": own, "Origin": f"http://{own}"})[0] is None
    assert gate.decide("/", {"Host": own})[0] is None  # no Origin: not a cross-site browser request
    foreign = [f"{scheme}://{other}:{other_port}", f"{scheme}://{other}", "null", f"http://{own}.{other}"]
    if other_port != port:
        foreign.append(f"http://127.0.0.1:{other_port}")  # another local app is another origin
    for origin in foreign:
        why, _ = gate.decide("/", {"Host": own, "Origin": origin})
        assert why is not None and "Origin" in why, origin


@pytest.fixture(scope="module")
def open_app():
    from acevis.viewer.app import ViewerApp

    a = ViewerApp([], port=free_port(), warm_up=False, scorers=[])
    yield a
    a.close()


def test_no_token_still_refuses_foreign_origins_and_hosts(open_app):
    """The default bind (127.0.0.1, no token): DNS rebinding and cross-site WebSockets are refused
    over real connections, the app's own origin streams the scene."""
    from websockets.exceptions import InvalidStatus

    base = open_app.url.rstrip("/")
    port = open_app.server.get_port()
    req = urllib.request.Request(base + "/", headers={"Host": f"evil.example:{port}"})
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req, timeout=20)
    assert e.value.code == 403 and b"only its own origin" in e.value.read()
    ws = base.replace("http://", "ws://")
    for origin in ("http://evil.example", f"http://localhost:{port + 1 if port < 65535 else 1}", "null"):
        with pytest.raises(InvalidStatus) as e, _ws(ws, {"Origin": origin}):
            pass
        assert e.value.response.status_code == 403 and "Origin" in open_app.gate.last_refusal
    assert open_app.server.get_clients() == {}
    with _ws(ws, {"Origin": f"http://127.0.0.1:{port}"}) as c:
        assert len(c.recv(timeout=20)) > 0
