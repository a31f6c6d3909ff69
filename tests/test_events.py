"""The event bus: sequence numbers, bounded drop-oldest queues, replay after reconnect."""

from __future__ import annotations

import asyncio

import pytest

from rog_cell.cell.events import EventBus


def test_sequence_numbers_are_monotonic_and_delivered_in_order() -> None:
    async def scenario() -> None:
        bus = EventBus()
        sub = bus.subscribe()
        for i in range(5):
            bus.publish("phase", {"i": i})
        got = [await sub.get(timeout_s=1) for _ in range(5)]
        assert [e.seq for e in got] == [1, 2, 3, 4, 5]
        assert [e.data["i"] for e in got] == list(range(5))
        assert bus.last_seq == 5
        assert got[0].to_json()["kind"] == "phase"

    asyncio.run(scenario())


def test_slow_subscriber_drops_oldest_and_never_blocks_publisher() -> None:
    bus = EventBus()
    slow = bus.subscribe(maxsize=3)
    fast = bus.subscribe(maxsize=100)
    for i in range(10):
        bus.publish("tick", {"i": i})
    assert slow.dropped == 7 and len(slow) == 3
    assert [slow.get_nowait().data["i"] for _ in range(3)] == [7, 8, 9]
    assert fast.dropped == 0 and len(fast) == 10


def test_reconnect_with_last_seq_replays_what_was_missed() -> None:
    bus = EventBus(history=4)
    for i in range(6):
        bus.publish("e", {"i": i})
    assert [e.seq for e in bus.since(3)] == [4, 5, 6]
    sub = bus.subscribe(after_seq=4)
    bus.publish("e", {"i": 6})
    assert [sub.get_nowait().seq for _ in range(3)] == [5, 6, 7]
    assert sub.get_nowait() is None
    # History is bounded: seq 1 and 2 are gone.
    assert bus.oldest_retained_seq == 4


def test_waiting_get_wakes_on_publish_and_on_unsubscribe() -> None:
    async def scenario() -> None:
        bus = EventBus()
        sub = bus.subscribe()
        waiter = asyncio.create_task(sub.get(timeout_s=2))
        await asyncio.sleep(0)
        bus.publish("state", {"state": "Idle"})
        assert (await waiter).data == {"state": "Idle"}
        waiter = asyncio.create_task(sub.get(timeout_s=2))
        await asyncio.sleep(0)
        bus.unsubscribe(sub)
        with pytest.raises(asyncio.CancelledError):
            await waiter
        assert bus.subscriber_count == 0
        with pytest.raises(TimeoutError):
            await bus.subscribe().get(timeout_s=0.01)

    asyncio.run(scenario())


def test_first_seq_continues_a_persisted_sequence() -> None:
    bus = EventBus(first_seq=101)
    assert bus.last_seq == 100
    assert bus.publish("x").seq == 101
    with pytest.raises(ValueError):
        EventBus(history=0)
