"""viser's message buffers are woken from worker threads without racing the event loop."""

from __future__ import annotations

import asyncio
import threading

from viser.infra._async_message_buffer import AsyncMessageBuffer

from app.loop_events import LoopEvent, install


def test_buffers_made_after_install_get_a_loop_event_that_worker_threads_can_set():
    install()
    install()  # idempotent
    loop = asyncio.new_event_loop()
    try:
        buffer = AsyncMessageBuffer(loop, persistent_messages=False)
        assert isinstance(buffer.message_event, LoopEvent)
        event = buffer.message_event
        wakes = 0
        stop = threading.Event()

        def worker() -> None:
            while not stop.is_set():
                event.set()  # what viser's push() does from a GUI thread

        async def consumer() -> None:
            nonlocal wakes
            while wakes < 3000:  # the waiter deque changes on every round, as the websocket task's does
                await asyncio.wait_for(event.wait(), timeout=5)
                event.clear()
                wakes += 1

        threads = [threading.Thread(target=worker) for _ in range(3)]
        for t in threads:
            t.start()
        try:
            loop.run_until_complete(consumer())
        finally:
            stop.set()
            for t in threads:
                t.join()
        assert wakes == 3000
        loop.run_until_complete(asyncio.sleep(0))  # the last scheduled set() calls run on the loop
    finally:
        loop.close()
    event.set()  # after the loop has closed (teardown): no error
