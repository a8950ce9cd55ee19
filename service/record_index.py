"""Per-tenant indexes of jobs and drive logs in Redis, so that lists read one page of records.

Storage's record files stay the truth; the index says which ids to read, newest first. Each
list is a sorted set whose score is the record's ``created_at`` in integer microseconds
(exact in a double until the year 2255) and whose members are ids; ties are ordered by id,
as :mod:`service.paging`'s tokens are.

Keys (``P`` is ``soac:index:v1``)::

    P:built                                  set once the index holds every record on disk
    P:<tenant>:jobs                          every job
    P:<tenant>:jobs:state:<state>            jobs by state
    P:<tenant>:jobs:vehicle:<vehicle_id>     jobs by vehicle
    P:<tenant>:jobs:log:<drive_log_id>       jobs by drive log
    P:<tenant>:logs                          every drive log
    P:<tenant>:logs:vehicle:<vehicle_id>     drive logs by vehicle (once validated)
    P:<tenant>:log-bytes                     hash: drive log id -> bytes it keeps in storage

Tenants, vehicle ids and record ids never hold ``:``, so no two keys collide.

Storage writes an entry before the record it names and removes it after the record is gone,
both under the record's lock, so the index may name a record that is not (yet) there or hold
a job under a state it has left, but never misses one. Readers skip such entries and have
:meth:`Storage.repair_job_index` drop them. Redis may lose everything (it need not persist):
a missing ``built`` key makes the next reader rebuild the index from the files.
"""

from __future__ import annotations

import logging
import time
import uuid
from collections.abc import Callable, Iterable, Sequence
from datetime import datetime
from typing import TYPE_CHECKING

from redis import Redis
from redis.client import Pipeline
from redis.exceptions import RedisError

from service.records import DriveLogRecord, DriveLogState, JobRecord, JobState

if TYPE_CHECKING:
    from service.storage import Storage

log = logging.getLogger(__name__)

PREFIX = "soac:index:v1"
REBUILD_LOCK_S = 600
"""How long one rebuild may hold its lock before another reader may take over."""

Position = tuple[int, str]
"""``(score, id)`` of an entry: a page starts strictly after it."""


def score_of(created_at: datetime) -> int:
    """The sort score of a record created at ``created_at`` (integer microseconds)."""
    return round(created_at.timestamp() * 1_000_000)


class RecordIndex:
    """The index's keys and the storage hooks that keep it (see the module docstring)."""

    def __init__(self, conn: Redis, prefix: str = PREFIX) -> None:
        """``prefix`` namespaces the keys: one per data directory that shares a Redis."""
        self.conn = conn
        self.prefix = prefix
        self._built = f"{prefix}:built"
        self._rebuilding = f"{prefix}:rebuilding"

    # -- keys ----------------------------------------------------------------------------
    def jobs_key(
        self,
        tenant: str,
        state: JobState | None = None,
        vehicle_id: str | None = None,
        drive_log_id: str | None = None,
    ) -> list[str]:
        """The keys whose intersection holds the tenant's jobs matching every filter given."""
        base = f"{self.prefix}:{tenant}:jobs"
        keys = [f"{base}:state:{state.value}"] if state is not None else []
        if vehicle_id is not None:
            keys.append(f"{base}:vehicle:{vehicle_id}")
        if drive_log_id is not None:
            keys.append(f"{base}:log:{drive_log_id}")
        return keys or [base]

    def logs_key(self, tenant: str, vehicle_id: str | None = None) -> list[str]:
        """The key of the tenant's drive logs, or of one vehicle's."""
        base = f"{self.prefix}:{tenant}:logs"
        return [base if vehicle_id is None else f"{base}:vehicle:{vehicle_id}"]

    def _bytes_key(self, tenant: str) -> str:
        return f"{self.prefix}:{tenant}:log-bytes"

    def _job_keys(self, rec: JobRecord) -> list[str]:
        base = f"{self.prefix}:{rec.tenant}:jobs"
        keys = [base, f"{base}:log:{rec.drive_log_id}"]
        if rec.vehicle_id is not None:
            keys.append(f"{base}:vehicle:{rec.vehicle_id}")
        return keys

    def _state_key(self, rec: JobRecord, state: JobState) -> str:
        return self.jobs_key(rec.tenant, state=state)[0]

    # -- hooks storage calls -------------------------------------------------------------
    def job_added(self, rec: JobRecord) -> None:
        """Before a job's record is first written (errors propagate: no job without its entry)."""
        score = score_of(rec.created_at)
        pipe = self.conn.pipeline()
        for key in [*self._job_keys(rec), self._state_key(rec, rec.state)]:
            pipe.zadd(key, {rec.id: score})
        pipe.execute()

    def job_entering(self, rec: JobRecord, state: JobState) -> None:
        """Before a record that moves to ``state`` is written."""
        self.conn.zadd(self._state_key(rec, state), {rec.id: score_of(rec.created_at)})

    def job_left(self, rec: JobRecord, state: JobState) -> None:
        """After a record that left ``state`` was written: a failure leaves an entry that
        readers skip, so it is logged, not raised."""
        self._quietly(lambda pipe: pipe.zrem(self._state_key(rec, state), rec.id))

    def job_removed(self, rec: JobRecord) -> None:
        """After a job's record was deleted."""

        def drop(pipe: Pipeline) -> None:
            for key in [*self._job_keys(rec), *(self._state_key(rec, s) for s in JobState)]:
                pipe.zrem(key, rec.id)

        self._quietly(drop)

    def log_added(self, rec: DriveLogRecord) -> None:
        """Before a drive log's record is first written."""
        pipe = self.conn.pipeline()
        pipe.zadd(self.logs_key(rec.tenant)[0], {rec.id: score_of(rec.created_at)})
        pipe.hset(self._bytes_key(rec.tenant), rec.id, self.kept_bytes(rec))
        pipe.execute()

    def log_changed(self, rec: DriveLogRecord) -> None:
        """Before a validated drive log's record is written: its vehicle and its bytes."""
        pipe = self.conn.pipeline()
        if rec.vehicle_id is not None:
            key = self.logs_key(rec.tenant, rec.vehicle_id)[0]
            pipe.zadd(key, {rec.id: score_of(rec.created_at)})
        pipe.hset(self._bytes_key(rec.tenant), rec.id, self.kept_bytes(rec))
        pipe.execute()

    def log_removed(self, rec: DriveLogRecord) -> None:
        """After a drive log's record was deleted."""

        def drop(pipe: Pipeline) -> None:
            pipe.zrem(self.logs_key(rec.tenant)[0], rec.id)
            if rec.vehicle_id is not None:
                pipe.zrem(self.logs_key(rec.tenant, rec.vehicle_id)[0], rec.id)
            pipe.hdel(self._bytes_key(rec.tenant), rec.id)

        self._quietly(drop)

    def forget(self, keys: Sequence[str], item_id: str) -> None:
        """Drop ``item_id`` from ``keys`` (an entry whose record is gone)."""

        def drop(pipe: Pipeline) -> None:
            for key in keys:
                pipe.zrem(key, item_id)

        self._quietly(drop)

    @staticmethod
    def kept_bytes(rec: DriveLogRecord) -> int:
        """Bytes a log keeps in storage: a ready log's unpacked bytes, a validating one's
        upload; an invalid one keeps nothing but its record."""
        if rec.state is DriveLogState.invalid:
            return 0
        return rec.size_bytes if rec.stored_bytes is None else rec.stored_bytes

    def _quietly(self, build: Callable[[Pipeline], object]) -> None:
        pipe = self.conn.pipeline()
        try:
            build(pipe)
            pipe.execute()
        except RedisError:
            log.warning("record index: an entry was left for readers to skip", exc_info=True)

    # -- reads ---------------------------------------------------------------------------
    def after(self, keys: Sequence[str], position: Position | None, count: int) -> list[Position]:
        """Up to ``count`` entries of the intersection of ``keys``, newest first, strictly
        after ``position`` (from the newest without one)."""
        pipe = self.conn.pipeline()
        key = keys[0]
        temp = None
        if len(keys) > 1:
            temp = f"{self.prefix}:tmp:{uuid.uuid4().hex}"
            pipe.zinterstore(temp, list(keys), aggregate="MAX")
            key = temp
        if position is None:
            pipe.zrevrangebyscore(key, "+inf", "-inf", start=0, num=count, withscores=True)
        else:
            score = position[0]
            pipe.zrangebyscore(key, score, score, withscores=True)
            pipe.zrevrangebyscore(key, f"({score}", "-inf", start=0, num=count, withscores=True)
        if temp is not None:
            pipe.delete(temp)
        replies = pipe.execute()
        if temp is not None:
            replies = replies[1:-1]
        found: list[Position] = []
        if position is not None:
            ties = [(int(s), _text(m)) for m, s in replies[0]]
            found = sorted((t for t in ties if t[1] < position[1]), reverse=True)
            replies = replies[1:]
        found += [(int(s), _text(m)) for m, s in replies[0]]
        return found[:count]

    def count(self, keys: Sequence[str]) -> int:
        """How many entries the intersection of ``keys`` holds (stale ones included)."""
        if len(keys) == 1:
            return int(self.conn.zcard(keys[0]))
        return int(self.conn.zintercard(len(keys), list(keys)))

    def ids(self, keys: Sequence[str]) -> list[str]:
        """Every id in the intersection of ``keys``, newest first (for short lists)."""
        out: list[str] = []
        position = None
        while batch := self.after(keys, position, 1000):
            out += [i for _, i in batch]
            position = batch[-1]
        return out

    def stored_bytes(self, tenant: str) -> int:
        """Bytes the tenant's drive logs keep in storage."""
        return sum(int(v) for v in self.conn.hvals(self._bytes_key(tenant)))

    # -- rebuild -------------------------------------------------------------------------
    def ensure_built(self, storage: Storage, wait_s: float = REBUILD_LOCK_S) -> None:
        """Rebuild the index from storage's files unless it is known to be whole. One
        reader rebuilds; the others wait for it (up to ``wait_s``)."""
        if self.conn.exists(self._built):
            return
        deadline = time.monotonic() + wait_s
        while not self.conn.set(self._rebuilding, "1", nx=True, ex=REBUILD_LOCK_S):
            if self.conn.exists(self._built):
                return
            if time.monotonic() > deadline:
                raise TimeoutError("the record index is being rebuilt; try again")
            time.sleep(0.05)
        try:
            if not self.conn.exists(self._built):
                self.rebuild(storage.scan_jobs(), storage.scan_drive_logs())
        finally:
            self.conn.delete(self._rebuilding)

    def rebuild(self, jobs: Iterable[JobRecord], logs: Iterable[DriveLogRecord]) -> None:
        """Add every record given (adds are idempotent: writers may run meanwhile) and mark
        the index whole."""
        started = time.monotonic()
        n = 0
        for rec in jobs:
            self.job_added(rec)
            n += 1
        for lrec in logs:
            self.log_added(lrec)
            self.log_changed(lrec)
            n += 1
        self.conn.set(self._built, "1")
        log.info("record index rebuilt: %d records in %.1f s", n, time.monotonic() - started)


def _text(member: bytes | str) -> str:
    return member.decode() if isinstance(member, bytes) else member
