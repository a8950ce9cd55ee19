"""The event streams' Redis connection: a blocking read on a quiet stream waits its whole
block and returns nothing, rather than timing the socket out."""

from __future__ import annotations

import asyncio
import time

import pytest

from service import queue as jobqueue

pytestmark = pytest.mark.slow


def test_a_quiet_stream_blocks_past_the_clients_default_read_timeout(redis_url: str) -> None:
    block_s = 6.5  # past redis-py's default 5 s socket timeout

    async def read() -> tuple[object, float]:
        conn = jobqueue.aconnect(redis_url, block_s)
        try:
            start = time.monotonic()
            got = await conn.xread({"soac:test:quiet-stream": "0-0"}, block=int(block_s * 1000))
            return got, time.monotonic() - start
        finally:
            await conn.aclose()

    got, waited = asyncio.run(read())
    assert got in ([], {}, None)
    # It waited out its block on one connection: not cut short, not retried past it.
    assert block_s - 0.1 <= waited < block_s + jobqueue.READ_MARGIN_S


def test_a_blocking_read_wakes_on_an_event(redis_url: str) -> None:
    block_s = 6.5
    stream = "soac:test:woken-stream"

    async def read() -> tuple[object, float]:
        conn = jobqueue.aconnect(redis_url, block_s)
        writer = jobqueue.aconnect(redis_url, block_s)
        try:
            start = time.monotonic()
            reading = asyncio.create_task(conn.xread({stream: "$"}, block=int(block_s * 1000)))
            await asyncio.sleep(5.5)  # past redis-py's default 5 s socket timeout
            await writer.xadd(stream, {"event": "progress", "data": "{}"})
            got = await reading
            return got, time.monotonic() - start
        finally:
            await conn.aclose()
            await writer.aclose()

    got, waited = asyncio.run(read())
    assert got and got[0][1][0][1] == {b"event": b"progress", b"data": b"{}"}
    assert 5.5 <= waited < block_s
