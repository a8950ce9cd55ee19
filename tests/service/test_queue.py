"""The event streams' Redis connection: a blocking read on a quiet stream waits its whole
block and returns nothing, rather than timing the socket out."""

from __future__ import annotations

import asyncio

import pytest

from service import queue as jobqueue

pytestmark = pytest.mark.slow


def test_a_quiet_stream_blocks_past_the_clients_default_read_timeout(redis_url: str) -> None:
    block_s = 6.5  # past redis-py's default 5 s socket timeout

    async def read() -> object:
        conn = jobqueue.aconnect(redis_url, block_s)
        try:
            return await conn.xread({"soac:test:quiet-stream": "0-0"}, block=int(block_s * 1000))
        finally:
            await conn.aclose()

    assert asyncio.run(read()) in ([], {}, None)
