"""The stream broadcaster (backend/api/stream_hub.py), driven batch by batch: no clock, no
server. Fake WebSockets record what they are sent; a stuck one never returns from a send."""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
from typing import Any

import pytest

from backend.api import stream_hub
from backend.api.stream_hub import QUEUE_BATCHES, StreamHub
from backend.control.ring import SampleRing
from backend.control.telemetry import TELEMETRY_FIELDS, TelemetrySample


def sample(seq: int) -> TelemetrySample:
    values: dict[str, Any] = dict.fromkeys(TELEMETRY_FIELDS, 0.0)
    values.update(seq=seq, time_s=seq * 0.01, stuck=False, mode="IDLE", fault_code=None)
    return TelemetrySample(**values)


class FakeUrl:
    hostname = "127.0.0.1"


class FakeWs:
    def __init__(self, stuck: bool = False) -> None:
        self.url = FakeUrl()
        self.stuck = stuck
        self.sent: list[dict[str, Any]] = []
        self.closed_with: int | None = None

    async def send_text(self, text: str) -> None:
        if self.stuck:
            await asyncio.Event().wait()  # a reader that never reads: the send never completes
        self.sent.append(json.loads(text))

    async def close(self, code: int = 1000, reason: str = "") -> None:
        self.closed_with = code

    def seqs(self) -> list[int]:
        return [s["seq"] for m in self.sent if m["type"] == "samples" for s in m["samples"]]


def make_hub(ring: SampleRing, max_clients: int = 500) -> StreamHub:
    return StreamHub(
        ring,
        lambda host: {"mode": "IDLE", "host": host},
        max_clients=max_clients,
        autostart=False,  # batches only when the test says: no clock involved
    )


async def settle() -> None:
    for _ in range(5):  # let every sender task take what is queued
        await asyncio.sleep(0)


def run(coro: Any) -> Any:
    """The coroutine on a fresh event loop in a thread of its own: the session's Playwright
    (browser tests) keeps an event loop running in the main thread."""
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        return pool.submit(asyncio.run, coro).result()


def test_each_sample_is_encoded_once_whatever_the_number_of_clients(monkeypatch):
    calls = {"dumps": 0}
    real_dumps = json.dumps

    def counting_dumps(obj: Any, **kw: Any) -> str:
        calls["dumps"] += 1
        return real_dumps(obj, **kw)

    monkeypatch.setattr(stream_hub.json, "dumps", counting_dumps)

    async def scenario() -> list[FakeWs]:
        ring: SampleRing[TelemetrySample] = SampleRing(1000)
        hub = make_hub(ring)
        hub.status_every = 10**9  # only the join-time status
        clients = [FakeWs() for _ in range(50)]
        joined = [hub.join(ws, 1, None) for ws in clients]
        tasks = [asyncio.create_task(hub.serve(c)) for c in joined if c is not None]
        hub.batches = 1
        joined_dumps = calls["dumps"]  # one status per client at join
        for seq in range(10):
            ring.append(sample(seq))
        hub.publish_once()
        await settle()
        assert calls["dumps"] - joined_dumps == 10  # 10 samples, 50 clients: 10 encodings
        await hub.close()
        await asyncio.gather(*tasks)
        return clients

    clients = run(scenario())
    assert all(ws.seqs() == list(range(10)) for ws in clients)


def test_a_stuck_reader_is_dropped_and_the_others_keep_everything():
    async def scenario() -> tuple[FakeWs, FakeWs, StreamHub]:
        ring: SampleRing[TelemetrySample] = SampleRing(10000)
        hub = make_hub(ring)
        fast, stuck = FakeWs(), FakeWs(stuck=True)
        tasks = [asyncio.create_task(hub.serve(hub.join(ws, 1, None))) for ws in (fast, stuck)]
        for seq in range(QUEUE_BATCHES + 5):
            ring.append(sample(seq))
            hub.publish_once()
            await settle()
        assert stuck not in {c.ws for c in hub.clients}
        tasks[1].cancel()  # its send never returns; the hub has let it go already
        await hub.close()
        await asyncio.gather(tasks[0])
        return fast, stuck, hub

    fast, _, hub = run(scenario())
    assert hub.dropped_slow == 1
    assert fast.seqs() == list(range(QUEUE_BATCHES + 5))  # nothing lost for the reader


def test_decimation_groups_and_the_status_every_n_batches():
    async def scenario() -> tuple[FakeWs, FakeWs]:
        ring: SampleRing[TelemetrySample] = SampleRing(1000)
        hub = make_hub(ring)
        hub.status_every = 4
        every, fifth = FakeWs(), FakeWs()
        tasks = [
            asyncio.create_task(hub.serve(hub.join(every, 1, None))),
            asyncio.create_task(hub.serve(hub.join(fifth, 5, None))),
        ]
        seq = 0
        for _ in range(8):
            for _ in range(3):
                ring.append(sample(seq))
                seq += 1
            hub.publish_once()
            await settle()
        await hub.close()
        await asyncio.gather(*tasks)
        return every, fifth

    every, fifth = run(scenario())
    assert every.seqs() == list(range(24))
    assert fifth.seqs() == list(range(0, 24, 5))
    statuses = [m for m in every.sent if m["type"] == "status"]
    assert len(statuses) == 1 + 2  # at join, then batches 0 and 4


def test_since_catches_up_without_a_hole_or_a_repeat():
    async def scenario() -> FakeWs:
        ring: SampleRing[TelemetrySample] = SampleRing(1000)
        hub = make_hub(ring)
        first = FakeWs()
        t1 = asyncio.create_task(hub.serve(hub.join(first, 1, None)))
        for seq in range(30):
            ring.append(sample(seq))
        hub.publish_once()
        late = FakeWs()
        t2 = asyncio.create_task(hub.serve(hub.join(late, 1, 9)))  # wants seq 10 onwards
        for seq in range(30, 40):
            ring.append(sample(seq))
        hub.publish_once()
        await settle()
        await hub.close()
        await asyncio.gather(t1, t2)
        return late

    late = run(scenario())
    assert late.seqs() == list(range(10, 40))


def test_the_client_cap_refuses_the_next_one():
    async def scenario() -> StreamHub:
        hub = make_hub(SampleRing(10), max_clients=3)
        joined = [hub.join(FakeWs(), 1, None) for _ in range(5)]
        assert sum(c is not None for c in joined) == 3
        await hub.close()
        return hub

    assert run(scenario()).refused_full == 2


@pytest.mark.parametrize("decimation", [1, 7])
def test_the_wire_format_is_the_documented_one(decimation):
    async def scenario() -> FakeWs:
        ring: SampleRing[TelemetrySample] = SampleRing(100)
        hub = make_hub(ring)
        ws = FakeWs()
        task = asyncio.create_task(hub.serve(hub.join(ws, decimation, None)))
        for seq in range(14):
            ring.append(sample(seq))
        hub.publish_once()
        await settle()
        await hub.close()
        await task
        return ws

    ws = run(scenario())
    batch = next(m for m in ws.sent if m["type"] == "samples")
    assert set(batch) == {"type", "samples", "gap", "head_seq"}
    assert batch["head_seq"] == 13 and batch["gap"] == 0
    assert set(batch["samples"][0]) == set(TELEMETRY_FIELDS)
