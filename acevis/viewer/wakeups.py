"""Thread-safe wake-ups for viser's message buffers (a lost-wake-up race in viser 1.1).

viser's ``AsyncMessageBuffer.push`` runs on whatever thread updates a GUI handle or scene node (our
panels redraw from viser's callback threads and the Evaluation tab's worker thread) and calls
``asyncio.Event.set()`` on the buffer's ``message_event`` directly, then again through
``loop.call_soon_threadsafe``. ``asyncio.Event`` is not thread-safe: when the direct ``set()`` lands
while the event loop's window generator is inside ``Event.wait()`` -- after it found the event
clear, before it registered its waiter -- the flag becomes true with nobody to wake, the
thread-safe ``set()`` that follows is then a no-op (the flag is already true), and the generator
waits forever: that page is never sent another message (the page freezes; a reload gets a fresh
stream). :func:`install` makes the buffers' events set themselves on their own loop only.
"""

from __future__ import annotations

import asyncio
import functools
from typing import Any


class LoopSafeEvent(asyncio.Event):
    """An ``asyncio.Event`` of ``loop`` whose :meth:`set` from another thread is handed to the loop
    (``call_soon_threadsafe``) instead of touching the waiters from that thread."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__()
        self._owner_loop = loop

    def set(self) -> None:
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is self._owner_loop:
            super().set()
            return
        try:
            self._owner_loop.call_soon_threadsafe(super().set)
        except RuntimeError:
            pass  # the loop is closed (server stopped): nobody is left to wake


def install() -> bool:
    """Give every viser ``AsyncMessageBuffer`` created from now on a :class:`LoopSafeEvent` as its
    ``message_event``; idempotent. Returns False (and changes nothing) when this viser has no such
    buffer (a version this fix does not know)."""
    try:
        from viser.infra._async_message_buffer import AsyncMessageBuffer
    except ImportError:
        return False
    init: Any = AsyncMessageBuffer.__init__
    if getattr(init, "_acevis_loop_safe", False):
        return True
    if "message_event" not in getattr(AsyncMessageBuffer, "__dataclass_fields__", {}):
        return False

    @functools.wraps(init)
    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        init(self, *args, **kwargs)
        self.message_event = LoopSafeEvent(self.event_loop)

    __init__._acevis_loop_safe = True  # type: ignore[attr-defined]
    AsyncMessageBuffer.__init__ = __init__  # type: ignore[method-assign]
    return True
