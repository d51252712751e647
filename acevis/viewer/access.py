"""The viewer's door: only its own origin, and with a token only those who carry it.

Viser 1.1 serves its page, its JavaScript and its WebSocket on one port through one
``websockets`` server, whose ``process_request`` hook sees every HTTP request (the WebSocket
upgrade included) before anything is served. :func:`gated_viser_server` builds a
``viser.ViserServer`` whose hook first asks an :class:`AccessGate`, on every request:

- **Host** (DNS rebinding): on a loopback bind the ``Host`` header must name this machine
  (``127.x.x.x``, ``localhost``, ``[::1]``); a page at ``evil.example`` whose name was made to
  resolve to 127.0.0.1 sends ``Host: evil.example`` and is refused.
- **Origin** (cross-site pages): a request that carries an ``Origin`` header (every browser
  WebSocket does, and every cross-site fetch) must come from the app's own origin, the scheme and
  the ``Host`` it asked for; ``Origin: null`` (sandboxed frames, files) is refused. viser 1.1.1
  itself checks neither, so without this any page open in the user's browser could stream the
  scene and press "imagine".
- **Token** (with ``--token``, or any non-loopback bind): the request carries the token
  (``?token=TOKEN`` in the URL, a ``Cookie`` the gate set, or an ``Authorization: Bearer TOKEN``
  header); a page opened with ``?token=`` gets the cookie, so the page's own requests (scripts,
  the WebSocket, which viser opens without the query string) carry it.

A request that fails any check gets ``403 Forbidden`` with a one-line page naming the check; the
WebSocket handshake is refused, so such a client never receives the scene nor sends a GUI event.
The token travels in clear text over plain HTTP: on an untrusted network use an SSH tunnel.

Viser has no public hook for this: the gate wraps ``websockets.asyncio.server.serve`` while the
server is built (viser calls it while the constructor waits for the port to be bound) and checks
that the wrapper was used; a viser that builds its server another way raises
:class:`GateNotInstalled` instead of serving without the checks.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import html
import ipaddress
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
    """Whether ``host`` (a name or an address, IPv6 with or without brackets) is reachable from
    this machine only: ``localhost``, ``127.0.0.0/8``, ``::1``. A name that merely starts with
    ``127.`` (``127.0.0.1.evil.example``) is not."""
    h = host.strip().lower()
    if h.startswith("[") and h.endswith("]"):
        h = h[1:-1]
    if h in LOOPBACK:
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def check_host(host: str) -> str:
    """``host`` if this machine can bind it (an address or a name that resolves); else a one-line
    :class:`acevis.config.ConfigError` (an unresolvable ``--host`` would otherwise never bind and
    never say so)."""
    import socket

    from acevis.config import ConfigError

    h = host.strip()
    if h.startswith("[") and h.endswith("]"):
        h = h[1:-1]
    if not h:
        raise ConfigError("--host must be an address or a host name, got ''")
    try:
        socket.getaddrinfo(h, None, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError, ValueError) as e:
        raise ConfigError(f"--host {host!r} is not an address or a name this machine resolves ({e})") from None
    return host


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


def _hostname(host_header: str) -> str | None:
    """The name in a ``Host`` header (``127.0.0.1:8080`` -> ``127.0.0.1``, ``[::1]:80`` -> ``::1``);
    None when it does not parse."""
    try:
        name = urlsplit("//" + host_header.strip()).hostname
    except ValueError:
        return None
    return name.lower() if name else None


class AccessGate:
    """Decides, per HTTP request, whether it may reach viser (see module docstring).

    ``token``: the token every request must carry (None: no token check); ``loopback_only``: the
    ``Host`` header must name this machine (set on a loopback bind). Counts ``allowed`` and
    ``refused`` requests, and keeps the ``last_refusal`` reason (for the tests and the log).
    ``rewrite(response) -> response``: applied to every response let through (the app puts its
    key guard into the page, :func:`acevis.viewer.page_keys.inject`); None: served as viser made it.
    """

    def __init__(self, token: str | None = None, loopback_only: bool = True,
                 rewrite: Callable[[Any], Any] | None = None) -> None:
        self.rewrite = rewrite
        self.token = check_token(token) if token is not None else None
        self.loopback_only = loopback_only
        self.cookie = "acevis_token_" + hashlib.sha256((token or "").encode()).hexdigest()[:8]
        self.allowed = 0
        self.refused = 0
        self.last_refusal = ""

    def _matches(self, value: str | None) -> bool:
        return (self.token is not None and value is not None
                and hmac.compare_digest(value.encode(), self.token.encode()))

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
        """(allowed, via the query string) for a request to ``path`` with ``headers``; always
        allowed when the gate has no token."""
        if self.token is None:
            return True, False
        if self._matches(self._from_query(path)):
            return True, True
        cookies = headers.get_all("Cookie") if hasattr(headers, "get_all") else [headers.get("Cookie")]
        if any(self._matches(self._from_cookie(c)) for c in cookies):
            return True, False
        auth = headers.get("Authorization") or ""
        return self._matches(auth[7:].strip() if auth.lower().startswith("bearer ") else None), False

    def foreign(self, headers: Any) -> str | None:
        """Why a request with ``headers`` does not come from the app's own origin (None: it does)."""
        host = (headers.get("Host") or "").strip()
        name = _hostname(host) if host else None
        if self.loopback_only and (name is None or not is_loopback(name)):
            return f"Host {host!r} is not this machine (the app is bound to loopback)"
        origin = headers.get("Origin")
        if origin is None:
            return None
        try:
            parts = urlsplit(origin.strip())
        except ValueError:
            return f"Origin {origin!r} does not parse"
        if parts.scheme not in ("http", "https") or parts.netloc.lower() != host.lower():
            return f"Origin {origin!r} is not the app's own ({host!r})"
        return None

    def decide(self, path: str, headers: Any) -> tuple[str | None, bool]:
        """(why it is refused, or None; whether the token came in the query string)."""
        why = self.foreign(headers)
        if why is not None:
            return why, False
        ok, via_query = self.carries_token(path, headers)
        return (None if ok else "no token"), via_query

    def wrap(self, process_request: Callable[..., Any] | None) -> Callable[..., Any]:
        """A ``process_request`` for ``websockets.asyncio.server.serve`` that refuses what
        :meth:`decide` refuses and passes the rest to ``process_request`` (viser's file server)."""
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        def gated(connection: Any, request: Any) -> Any:
            why, via_query = self.decide(request.path, request.headers)
            if why is not None:
                self.refused += 1
                self.last_refusal = why
                if why == "no token":
                    body = (b"<!doctype html><title>acevis viewer: token needed</title><p>This acevis viewer needs "
                            b"its token: open the full address that <code>acevis view</code> printed (it ends in "
                            b"<code>?token=...</code>).</p>\n")
                else:
                    body = (b"<!doctype html><title>acevis viewer: foreign origin</title><p>This acevis viewer "
                            b"answers only its own origin: open the address that <code>acevis view</code> printed "
                            b"(refused: " + html.escape(why).encode() + b").</p>\n")
                return Response(403, "Forbidden", Headers({"Content-Type": "text/html; charset=utf-8",
                                                           "Content-Length": str(len(body))}), body)
            self.allowed += 1
            response = process_request(connection, request) if process_request is not None else None
            if self.rewrite is not None:
                response = self.rewrite(response)
            if via_query and response is not None:
                response.headers["Set-Cookie"] = f"{self.cookie}={self.token}; Path=/; HttpOnly; SameSite=Strict"
            return response

        return gated


@contextlib.contextmanager
def _gated_serve(gate: AccessGate) -> Iterator[list[bool]]:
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


def gated_viser_server(gate: AccessGate | None = None, **kwargs: Any) -> Any:
    """``viser.ViserServer(**kwargs)`` behind ``gate`` (see module docstring); None: an
    :class:`AccessGate` without a token for ``kwargs["host"]`` (never a server without the checks)."""
    if gate is None:
        gate = AccessGate(None, loopback_only=is_loopback(str(kwargs.get("host", "127.0.0.1"))))
    import viser

    from acevis.viewer.wakeups import install

    install()  # before the server makes its message buffers (see acevis.viewer.wakeups)
    with _gated_serve(gate) as used:
        server = viser.ViserServer(**kwargs)
    if not used:
        server.stop()
        raise GateNotInstalled(f"viser {viser.__version__} did not build its server through websockets.asyncio."
                               "server.serve, so the origin and token checks are not in place: refusing to serve without it")
    return server
