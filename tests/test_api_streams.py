"""The status broadcaster: fixed rate on absolute deadlines, bounded queues, slow clients evicted."""

from __future__ import annotations

import asyncio
import json

import pytest

from rog_cell.server.streams import SlowClient, StatusBroadcaster


def test_a_slow_client_is_evicted_and_never_slows_the_others() -> None:
    async def go() -> tuple[int, int, int]:
        b = StatusBroadcaster(
            lambda tick: {"seq": tick}, json.dumps, rate_hz=50.0, queue_size=4, slow_client_timeout_s=0.2
        )
        fast = b.subscribe()
        slow = b.subscribe()  # never reads
        b.start()
        got = []
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        while loop.time() - t0 < 0.6:
            got.append(json.loads(await fast.get()))
        await b.close()
        assert slow.evicted and slow.dropped > 0 and len(slow.queue) <= 4
        with pytest.raises(SlowClient):
            while True:
                await slow.get()
        return len(got), fast.dropped, b.client_count

    n, fast_dropped, clients = asyncio.run(go())
    assert 20 <= n <= 35 and fast_dropped == 0 and clients == 0
