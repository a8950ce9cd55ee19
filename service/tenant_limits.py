"""Per-tenant caps: jobs queued or running at once, uploads in flight at once, stored bytes.

One tenant must not fill the queue or the upload staging for everyone. Active jobs are a
Redis set per tenant (a job joins it when created and leaves it with its ending,
:mod:`service.endings`); an id left behind by a lost ending is dropped when the set is full
and the job's record says it ended. Uploads in flight are a counter per tenant whose key
expires, so a crashed API cannot hold a tenant's slots for ever.
"""

from __future__ import annotations

from redis import Redis

from service.storage import NotFound, Storage

UPLOAD_SLOT_TTL_S = 6 * 3600
"""An upload slot outlives any upload; a crashed API's slots come back after this."""


class TooMany(Exception):
    """Over a tenant's cap; ``retry_after_s`` is the ``Retry-After`` to answer with."""

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


def active_key(tenant: str) -> str:
    return f"soac:active:{tenant}"


def uploads_key(tenant: str) -> str:
    return f"soac:uploads:{tenant}"


def admit_job(conn: Redis, storage: Storage, tenant: str, job_id: str, limit: int) -> None:
    """Count ``job_id`` among the tenant's active jobs, or raise :class:`TooMany`.

    The id is added before the count is read, so two requests racing for the last place
    cannot both take it (both may be refused, which is safe)."""
    key = active_key(tenant)
    conn.sadd(key, job_id)
    if conn.scard(key) <= limit:
        return
    for member in conn.smembers(key):
        other = member.decode() if isinstance(member, bytes) else str(member)
        if other == job_id:
            continue
        try:
            ended = storage.job(other).state.terminal
        except (NotFound, ValueError):
            ended = True
        if ended:
            conn.srem(key, other)
    if conn.scard(key) > limit:
        conn.srem(key, job_id)
        raise TooMany(
            f"tenant {tenant} has {limit} jobs queued or running, its limit "
            "(SOAC_MAX_ACTIVE_JOBS_PER_TENANT); start more when some have ended",
            retry_after_s=30,
        )


def job_ended(conn: Redis, tenant: str, job_id: str) -> None:
    conn.srem(active_key(tenant), job_id)


def take_upload_slot(conn: Redis, tenant: str, limit: int) -> None:
    """Take one of the tenant's ``limit`` upload slots, or raise :class:`TooMany`; a taken
    slot is given back with :func:`give_upload_slot`."""
    key = uploads_key(tenant)
    with conn.pipeline() as pipe:
        pipe.incr(key)
        pipe.expire(key, UPLOAD_SLOT_TTL_S)
        taken = int(pipe.execute()[0])
    if taken > limit:
        conn.decr(key)
        raise TooMany(
            f"tenant {tenant} has {limit} uploads in flight, its limit "
            "(SOAC_MAX_CONCURRENT_UPLOADS_PER_TENANT)",
            retry_after_s=10,
        )


def give_upload_slot(conn: Redis, tenant: str) -> None:
    conn.decr(uploads_key(tenant))


STORED_RETRY_AFTER_S = 3600
"""Stored bytes come back only when the tenant deletes logs: a long ``Retry-After``."""


def check_stored(tenant: str, used: int, adding: int, limit: int) -> None:
    """Raise :class:`TooMany` where ``used`` bytes and ``adding`` more pass ``limit``."""
    if used + adding > limit:
        more = f" and this log's {adding}" if adding > 1 else ""
        raise TooMany(
            f"tenant {tenant} stores {used} bytes of drive logs{more}, over its limit of "
            f"{limit} (SOAC_MAX_STORED_BYTES_PER_TENANT); delete logs it no longer needs",
            retry_after_s=STORED_RETRY_AFTER_S,
        )
