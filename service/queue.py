"""The job queue on Redis: RQ 3 with the JSON serializer, only job ids in payloads.

Besides RQ's own keys the service keeps, per job, a cancel flag the worker polls and a
stream of progress and state events (what ``GET /v1/jobs/{id}/events`` relays).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from redis import Redis
from redis import asyncio as aredis
from redis.asyncio.retry import Retry as AsyncRetry
from redis.backoff import ExponentialBackoff, NoBackoff
from redis.retry import Retry as RedisRetry
from rq import Queue, Retry, Worker
from rq.job import Job, JobStatus
from rq.serializers import JSONSerializer

TASK = "worker.tasks.run_calibration"
VALIDATION_TASK = "worker.validation.validate_drive_log"
VALIDATION_TIMEOUT_S = 6 * 3600
"""A validation's hard limit: unpacking 32 GiB and decoding every image of it fits."""
EVENTS_MAXLEN = 20_000
EVENTS_TTL_S = 7 * 24 * 3600
FAILURE_TTL_S = 7 * 24 * 3600
"""How long RQ keeps a failed job (its exception is what a lost job's record reports)."""


def cancel_key(job_id: str) -> str:
    return f"soac:cancel:{job_id}"


def events_key(job_id: str) -> str:
    return f"soac:events:{job_id}"


def connect(url: str) -> Redis:
    """A connection that rides out a Redis restart (AOF reload takes a second or two):
    commands that meet a connection or timeout error (a loading Redis included) are retried
    with a growing back-off for about half a minute.

    Only ``retry`` is set, not ``retry_on_error``: ``SpawnWorker`` rebuilds the connection in
    each horse from the ``repr`` of its keyword arguments, dropping ``retry`` but choking on
    a list of exception classes.
    """
    return Redis.from_url(
        url, health_check_interval=30, retry=RedisRetry(ExponentialBackoff(cap=4.0, base=0.1), 12)
    )


def probe(url: str) -> Redis:
    """A connection that answers at once or fails: for readiness checks, which must not sit
    through :func:`connect`'s half minute of retries while Redis is down."""
    return Redis.from_url(
        url, socket_connect_timeout=2.0, socket_timeout=2.0, retry=RedisRetry(NoBackoff(), 0)
    )


READ_MARGIN_S = 10.0
"""How far above the longest blocking read the socket timeout sits."""


def aconnect(url: str, block_s: float) -> aredis.Redis:
    """The asyncio twin of :func:`connect`, for the event streams, whose ``XREAD`` blocks
    up to ``block_s`` seconds. redis-py (8.2) times a socket read out after 5 s by default:
    a job quiet for longer (its polish, its assessment) cut the stream off with a
    ``TimeoutError`` where it should have sent a keep-alive (seen in ``make demo``)."""
    return aredis.Redis.from_url(
        url,
        socket_timeout=block_s + READ_MARGIN_S,
        retry=AsyncRetry(ExponentialBackoff(cap=4.0, base=0.1), 12),
    )


def queue(conn: Redis, name: str) -> Queue:
    return Queue(name, connection=conn, serializer=JSONSerializer)


def enqueue(
    conn: Redis,
    name: str,
    job_id: str,
    *,
    timeout_s: int,
    retries: int,
    retry_delays_s: list[int] | None = None,
) -> Job:
    delays = retry_delays_s or [0]
    retry = Retry(max=retries, interval=delays[:retries]) if retries else None
    return queue(conn, name).enqueue(
        TASK,
        job_id,
        job_id=job_id,
        job_timeout=timeout_s,
        # Results and failures live in storage; RQ's copies only need to outlast polling.
        result_ttl=24 * 3600,
        failure_ttl=FAILURE_TTL_S,
        retry=retry,
        description=f"calibrate {job_id}",
    )


def enqueue_validation(
    conn: Redis, name: str, log_id: str, bag: dict[str, Any] | None, retries: int
) -> Job:
    """The validation of stored upload ``log_id`` on queue ``name`` (``bag``: the options
    of a recording to convert first); a worker lost mid-way hands it to a retry."""
    return queue(conn, name).enqueue(
        VALIDATION_TASK,
        log_id,
        bag,
        job_id=f"validate-{log_id}",
        job_timeout=VALIDATION_TIMEOUT_S,
        result_ttl=3600,
        failure_ttl=FAILURE_TTL_S,
        retry=Retry(max=retries) if retries else None,
        description=f"validate {log_id}",
    )


def fetch(conn: Redis, job_id: str) -> Job | None:
    try:
        return Job.fetch(job_id, connection=conn, serializer=JSONSerializer)
    except Exception:  # rq raises NoSuchJobError, or a decode error for a foreign key
        return None


def rq_status(job: Job | None, refresh: bool = True) -> JobStatus | None:
    """The job's RQ status; ``refresh=False`` uses what ``fetch`` already read."""
    if job is None:
        return None
    try:
        return job.get_status(refresh=refresh)
    except Exception:
        return None


@dataclass(frozen=True)
class Live:
    """What RQ knows of a job that has not ended, read in one round trip."""

    status: JobStatus | None
    """``None`` where RQ has no such job (gone, or never enqueued)."""
    progress: dict[str, Any] | None
    """The worker's last progress report (the job's meta), if any."""
    position: int | None
    """Its place in the queue, ``None`` when not queued."""


def _live_commands(pipe: Any, queue_name: str, job_id: str) -> None:
    pipe.hmget(Job.key_for(job_id), "status", "meta")
    pipe.lpos(Queue.redis_queue_namespace_prefix + queue_name, job_id)


def _live_of(replies: list[Any]) -> Live:
    (status, meta), position = replies
    try:
        progress = json.loads(meta).get("progress") if meta else None
    except (ValueError, AttributeError):
        progress = None  # a meta this service did not write
    try:
        state = JobStatus(status.decode() if isinstance(status, bytes) else status)
    except ValueError:
        state = None
    return Live(state, progress, None if position is None else int(position))


def live(conn: Redis, queue_name: str, job_id: str) -> Live:
    """A job's RQ status, progress and queue position: two reads in one round trip, where
    ``Job.fetch`` reads and decodes the whole job."""
    pipe = conn.pipeline(transaction=False)
    _live_commands(pipe, queue_name, job_id)
    return _live_of(pipe.execute())


async def alive(aconn: aredis.Redis, queue_name: str, job_id: str) -> Live:
    """:func:`live` on the event loop."""
    pipe = aconn.pipeline(transaction=False)
    _live_commands(pipe, queue_name, job_id)
    return _live_of(await pipe.execute())


def request_cancel(conn: Redis, job_id: str, ttl_s: int) -> None:
    conn.set(cancel_key(job_id), "1", ex=ttl_s)


def cancel_requested(conn: Redis, job_id: str) -> bool:
    return bool(conn.exists(cancel_key(job_id)))


def drop_queued(conn: Redis, job_id: str) -> None:
    """Take a job off the queue, best effort: the worker also re-checks the job record,
    which the API marks cancelled first, so a job dequeued meanwhile never runs."""
    job = fetch(conn, job_id)
    if job is not None and rq_status(job) in (
        JobStatus.QUEUED,
        JobStatus.SCHEDULED,
        JobStatus.DEFERRED,
    ):
        job.cancel()


def publish(conn: Redis, job_id: str, event: str, data: dict[str, Any]) -> str:
    """Append an event to the job's stream; returns its id (the SSE ``id:``)."""
    key = events_key(job_id)
    with conn.pipeline() as pipe:
        pipe.xadd(key, {"event": event, "data": json.dumps(data)}, maxlen=EVENTS_MAXLEN)
        pipe.expire(key, EVENTS_TTL_S)
        res = pipe.execute()
    entry_id = res[0]
    return entry_id.decode() if isinstance(entry_id, bytes) else str(entry_id)


def forget(conn: Redis, job_id: str) -> None:
    """Drop what Redis holds of an ended job: its events, cancel flag and RQ job."""
    conn.delete(events_key(job_id), cancel_key(job_id))
    job = fetch(conn, job_id)
    if job is not None:
        job.delete(remove_from_queue=True)


def live_workers(conn: Redis, name: str, stale_after_s: float = 120.0) -> list[Worker]:
    """Workers of the queue whose last heartbeat is recent: a worker that was killed stays
    registered until its TTL runs out, and must not count as alive meanwhile."""
    now = datetime.now(UTC)
    alive = []
    for w in Worker.all(queue=queue(conn, name)):
        beat = w.last_heartbeat
        if beat is not None and beat.tzinfo is None:
            beat = beat.replace(tzinfo=UTC)
        if beat is not None and (now - beat).total_seconds() <= stale_after_s:
            alive.append(w)
    return alive
