"""viser's message buffers woken safely from the threads that build and update the GUI.

viser runs connect handlers and GUI callbacks in worker threads; each GUI update pushes a
message into the client's ``AsyncMessageBuffer`` and calls ``message_event.set()`` right there,
in that thread, besides scheduling the same call on the event loop. ``asyncio.Event.set`` is
not thread-safe: while the loop adds or removes the websocket task's waiter, the worker's loop
over the waiters fails with "deque mutated during iteration", and the tab being built loses the
rest of its panels (seen once in a fresh clone's test run, a tab opening as the app was stopped).
``install`` gives every buffer created afterwards an event whose ``set`` from another thread is
handed to the loop (``call_soon_threadsafe``); nothing in viser reads the flag synchronously, and
it schedules the loop-side call itself anyway, so the first wake-up is not delayed.
"""

from __future__ import annotations

import asyncio
import functools

from viser.infra import _async_message_buffer as buffers


class LoopEvent(asyncio.Event):
    """An ``asyncio.Event`` whose ``set`` runs on ``loop`` whichever thread calls it."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__()
        self._owner = loop

    def set(self) -> None:
        try:
            on_loop = asyncio.get_running_loop() is self._owner
        except RuntimeError:  # no loop in this thread: a worker
            on_loop = False
        if on_loop:
            super().set()
            return
        try:
            self._owner.call_soon_threadsafe(super().set)
        except RuntimeError:  # the loop has closed (teardown): nothing waits any more
            pass


def install() -> None:
    """Give every ``AsyncMessageBuffer`` created from now on a ``LoopEvent`` (idempotent)."""
    cls = buffers.AsyncMessageBuffer
    if getattr(cls, "_loop_events", False):
        return
    init = cls.__init__

    @functools.wraps(init)
    def __init__(self, *args, **kwargs) -> None:
        init(self, *args, **kwargs)
        self.message_event = LoopEvent(self.event_loop)

    cls.__init__ = __init__
    cls._loop_events = True
