"""A token in front of the viewer: without it, no page and no WebSocket, so no scene and no imagine.

Viser 1.1 serves its page, its JavaScript and its WebSocket on one port through one
``websockets`` server, whose ``process_request`` hook sees every HTTP request (the WebSocket
upgrade included) before anything is served. :func:`gated_viser_server` builds a
``viser.ViserServer`` whose hook first asks a :class:`TokenGate`:

- a request that carries the token (``?token=TOKEN`` in the URL, a ``Cookie`` the gate set, or an
  ``Authorization: Bearer TOKEN`` header) goes on to viser; a page opened with ``?token=`` gets the
  cookie, so the page's own requests (scripts, the WebSocket, which viser opens without the query
  string) carry it;
- any other request gets ``403 Forbidden`` and a one-line page saying a token is needed; the
  WebSocket handshake is refused, so such a client never receives the scene nor sends a GUI event
  (the "imagine" button is a GUI event: it cannot be pressed without the token).

This is protection by the HTTP layer, not a login panel drawn by the app (every browser would
still receive the scene and could send GUI events over the WebSocket). The token travels in clear
text over plain HTTP: on an untrusted network use an SSH tunnel.

Viser has no public hook for this: the gate wraps ``websockets.asyncio.server.serve`` while the
server is built (viser calls it while the constructor waits for the port to be bound) and checks
that the wrapper was used; a viser that builds its server another way raises
:class:`GateNotInstalled` instead of serving without the check.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import re
import secrets
import threading
from collections.abc import Callable, Iterator
from typing import Any
from urllib.parse import parse_qs, urlsplit

TOKEN_PARAM = "token"
TOKEN_RE = re.compile(r"^[A-Za-z0-9._~-]{8,128}$")
LOOPBACK = ("127.0.0.1", "localhost", "::1")
_PATCH_LOCK = threading.Lock()


class GateNotInstalled(RuntimeError):
    """The token check could not be put in front of viser's server (a viser that changed)."""


def new_token() -> str:
    """A fresh random token (128 bits, URL-safe)."""
    return secrets.token_urlsafe(16)


def is_loopback(host: str) -> bool:
    """Whether ``host`` is reachable from this machine only."""
    return host in LOOPBACK or host.startswith("127.")


def port_number(text: str) -> int:
    """argparse type for ``--port``: 0 (any free port) to 65535, with a one-line error."""
    import argparse

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number 0-65535, got {text!r}") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port number 0-65535, got {v}")
    return v


def check_token(token: str) -> str:
    """``token`` if it is 8-128 URL-safe characters; else ValueError naming the problem."""
    if not TOKEN_RE.match(token):
        raise ValueError(f"--token must be 8 to 128 characters from A-Z a-z 0-9 . _ ~ - (got {len(token)} characters"
                         + (", some of them not allowed" if token and len(token) >= 8 else "") + ")")
    return token


class TokenGate:
    """Decides, per HTTP request, whether it carries ``token`` (see module docstring).

    Counts ``allowed`` and ``refused`` requests (for the tests and the log).
    """

    def __init__(self, token: str) -> None:
        self.token = check_token(token)
        self.cookie = "acevis_token_" + hashlib.sha256(token.encode()).hexdigest()[:8]
        self.allowed = 0
        self.refused = 0

    def _matches(self, value: str | None) -> bool:
        return value is not None and hmac.compare_digest(value.encode(), self.token.encode())

    def _from_query(self, path: str) -> str | None:
        vals = parse_qs(urlsplit(path).query).get(TOKEN_PARAM)
        return vals[0] if vals else None

    def _from_cookie(self, header: str | None) -> str | None:
        for part in (header or "").split(";"):
            name, _, value = part.strip().partition("=")
            if name == self.cookie:
                return value
        return None

    def carries_token(self, path: str, headers: Any) -> tuple[bool, bool]:
        """(allowed, via the query string) for a request to ``path`` with ``headers``."""
        if self._matches(self._from_query(path)):
            return True, True
        cookies = headers.get_all("Cookie") if hasattr(headers, "get_all") else [headers.get("Cookie")]
        if any(self._matches(self._from_cookie(c)) for c in cookies):
            return True, False
        auth = headers.get("Authorization") or ""
        return self._matches(auth[7:].strip() if auth.lower().startswith("bearer ") else None), False

    def wrap(self, process_request: Callable[..., Any] | None) -> Callable[..., Any]:
        """A ``process_request`` for ``websockets.asyncio.server.serve`` that refuses requests
        without the token and passes the rest to ``process_request`` (viser's file server)."""
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        def gated(connection: Any, request: Any) -> Any:
            ok, via_query = self.carries_token(request.path, request.headers)
            if not ok:
                self.refused += 1
                body = (b"<!doctype html><title>acevis viewer: token needed</title><p>This acevis viewer needs its "
                        b"token: open the full address that <code>acevis view</code> printed (it ends in "
                        b"<code>?token=...</code>).</p>\n")
                return Response(403, "Forbidden", Headers({"Content-Type": "text/html; charset=utf-8",
                                                           "Content-Length": str(len(body))}), body)
            self.allowed += 1
            response = process_request(connection, request) if process_request is not None else None
            if via_query and response is not None:
                response.headers["Set-Cookie"] = f"{self.cookie}={self.token}; Path=/; HttpOnly; SameSite=Strict"
            return response

        return gated


@contextlib.contextmanager
def _gated_serve(gate: TokenGate) -> Iterator[list[bool]]:
    """While open, every ``websockets.asyncio.server.serve`` call gets ``gate`` in front of its
    ``process_request``; the list yielded records each call."""
    import websockets.asyncio.server as wss

    original = wss.serve
    used: list[bool] = []

    def serve(*args: Any, **kwargs: Any) -> Any:
        kwargs["process_request"] = gate.wrap(kwargs.get("process_request"))
        used.append(True)
        return original(*args, **kwargs)

    with _PATCH_LOCK:
        wss.serve = serve  # type: ignore[misc,assignment]
        try:
            yield used
        finally:
            wss.serve = original  # type: ignore[misc]


def gated_viser_server(gate: TokenGate | None, **kwargs: Any) -> Any:
    """``viser.ViserServer(**kwargs)``, behind ``gate`` when one is given (see module docstring)."""
    import viser

    from acevis.viewer.wakeups import install

    install()  # before the server makes its message buffers (see acevis.viewer.wakeups)
    if gate is None:
        return viser.ViserServer(**kwargs)
    with _gated_serve(gate) as used:
        server = viser.ViserServer(**kwargs)
    if not used:
        server.stop()
        raise GateNotInstalled(f"viser {viser.__version__} did not build its server through websockets.asyncio."
                               "server.serve, so the token check is not in place: refusing to serve without it")
    return server
