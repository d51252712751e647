"""viser's message buffer loses a wake-up when a GUI update from another thread lands while the
event loop is between "the event is clear" and "wait for it" (acevis.viewer.wakeups): forced here
with a hook at exactly that point, on viser's real buffer and window generator."""

from __future__ import annotations

import asyncio
import contextlib
import sys
import threading

from acevis.viewer.wakeups import LoopSafeEvent, install


def deliver_with_a_push_inside_wait(safe: bool) -> int:
    """Run a buffer's window generator on a loop; when it first parks on ``message_event`` (after
    finding it clear, before its waiter is registered) push one message from another thread.
    A second message follows from another thread 0.3 s later. Returns how many messages the
    generator yielded within 1 s."""
    from viser import _messages as M
    from viser.infra._async_message_buffer import AsyncMessageBuffer

    loop = asyncio.new_event_loop()
    buf = AsyncMessageBuffer(loop, persistent_messages=True)
    buf.message_event = LoopSafeEvent(loop) if safe else asyncio.Event()
    make_future = loop.create_future
    armed = [True]

    def create_future():  # called by Event.wait between its flag check and its waiter registration
        caller = sys._getframe(1)
        if armed[0] and caller.f_code.co_name == "wait" and caller.f_locals.get("self") is buf.message_event:
            armed[0] = False
            t = threading.Thread(target=buf.push, args=(M.GuiRemoveMessage(uuid="pushed-from-a-thread"),))
            t.start()
            t.join()
        return make_future()

    loop.create_future = create_future  # type: ignore[method-assign]
    got: list = []

    async def consume() -> None:
        async for window in buf.window_generator(0):
            got.extend(window)

    async def main() -> None:
        task = asyncio.ensure_future(consume())
        await asyncio.sleep(0.3)
        later = threading.Thread(target=buf.push, args=(M.GuiRemoveMessage(uuid="a-later-update"),))
        later.start()
        later.join()
        await asyncio.sleep(0.7)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task  # the generator's own clean-up (its flush waiter) runs before the loop closes

    try:
        loop.run_until_complete(main())
    finally:
        loop.close()
    assert not armed[0], "the hook never ran: viser's window generator no longer waits on message_event"
    return len(got)


def test_a_push_from_another_thread_inside_wait_is_lost_with_asyncio_event():
    # the race this module fixes is real, and it is permanent: the later update is never sent either
    assert deliver_with_a_push_inside_wait(safe=False) == 0


def test_a_push_from_another_thread_inside_wait_is_delivered_with_the_loop_safe_event():
    assert deliver_with_a_push_inside_wait(safe=True) == 2


def test_install_gives_new_buffers_the_loop_safe_event():
    from viser.infra._async_message_buffer import AsyncMessageBuffer

    assert install() and install()  # idempotent
    loop = asyncio.new_event_loop()
    try:
        buf = AsyncMessageBuffer(loop, persistent_messages=False)
        assert isinstance(buf.message_event, LoopSafeEvent)
    finally:
        loop.close()


def test_the_viewer_server_streams_through_loop_safe_events():
    from acevis.viewer.access import gated_viser_server

    server = gated_viser_server(None, host="127.0.0.1", port=0, verbose=False)
    try:
        assert isinstance(server._websock_server._broadcast_buffer.message_event, LoopSafeEvent)
    finally:
        server.stop()


def test_a_set_after_the_loop_closed_is_ignored():
    loop = asyncio.new_event_loop()
    ev = LoopSafeEvent(loop)
    loop.close()
    ev.set()  # from this (non-loop) thread, on a closed loop: nothing to wake, no error
    assert not ev.is_set()
