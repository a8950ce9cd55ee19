"""What a poll reads of RQ: status, progress and queue position in one round trip, the same
on the event loop as off it, for a queued, a reporting, a failed and an unknown job."""

from __future__ import annotations

import asyncio
import uuid

from redis import Redis
from rq.job import JobStatus

from service import queue as jobqueue


def test_live_reads_what_rq_holds(redis: Redis, redis_url: str) -> None:
    name = f"test-live-{uuid.uuid4().hex[:8]}"
    first, second = (f"job_{uuid.uuid4().hex[:8]}" for _ in range(2))
    for job_id in (first, second):
        jobqueue.enqueue(redis, name, job_id, timeout_s=60, retries=0)
    job = jobqueue.fetch(redis, second)
    assert job is not None
    job.meta["progress"] = {"phase": "train", "step": 3}
    job.save_meta()

    async def on_the_loop(job_id: str) -> jobqueue.Live:
        conn = jobqueue.aconnect(redis_url, 1.0)
        try:
            return await jobqueue.alive(conn, name, job_id)
        finally:
            await conn.aclose()

    for read in (lambda i: jobqueue.live(redis, name, i), lambda i: asyncio.run(on_the_loop(i))):
        assert read(first) == jobqueue.Live(JobStatus.QUEUED, None, 0)
        assert read(second) == jobqueue.Live(JobStatus.QUEUED, {"phase": "train", "step": 3}, 1)
        assert read("job_unknown") == jobqueue.Live(None, None, None)
    jobqueue.queue(redis, name).remove(second)
    job.set_status(JobStatus.FAILED)
    assert jobqueue.live(redis, name, second).status is JobStatus.FAILED
    assert jobqueue.live(redis, name, second).position is None
