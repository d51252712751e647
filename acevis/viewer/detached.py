"""A viser client with no browser behind it: the app's *home* session draws into it.

Every browser tab gets its own session (:mod:`acevis.viewer.session`) built on its own
``client.gui`` and ``client.scene``. Scripts, benchmarks and tests drive the app without any
browser, so the app also keeps one session on :func:`detached_client`: a real
:class:`viser.ClientHandle` whose outgoing messages are dropped. Its GUI handles keep their values
and run their callbacks when set from Python, and its scene handles can be looked up by name,
exactly as a connected client's, so the same session code serves both. Its camera is never read
or written (no browser reports one).
"""

from __future__ import annotations

import itertools
from typing import Any

_ids = itertools.count(1)


def detached_client(server: Any) -> Any:
    """A :class:`viser.ClientHandle` of ``server`` that sends nothing anywhere (see module
    docstring); client ids are negative, so they never collide with a browser's."""
    from viser._viser import ClientHandle
    from viser.infra._async_message_buffer import AsyncMessageBuffer
    from viser.infra._infra import WebsockClientConnection, _ClientHandleState

    class _Dropped(AsyncMessageBuffer):
        def push(self, message: Any) -> None:
            pass

    loop = server._event_loop
    conn = WebsockClientConnection(-next(_ids), _ClientHandleState(_Dropped(event_loop=loop, persistent_messages=False),
                                                                   loop))
    return ClientHandle(conn, server)
