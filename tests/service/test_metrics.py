"""Metrics from counters, against a Redis of these tests' own: an ending counts once however
many notice it, and a scrape reads Redis, not the job records."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime, timedelta

import pytest
from prometheus_client import generate_latest
from prometheus_client.registry import CollectorRegistry
from redis import Redis

from service.metrics import ServiceCollector, count_ending
from service.records import JobRecord, JobRequestRecord, JobState
from service.redis_server import RedisServer
from service.tenant_limits import active_key

T0 = datetime(2026, 12, 23, 12, 0, tzinfo=UTC)


@pytest.fixture(scope="module")
def own_redis(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    server = RedisServer(tmp_path_factory.mktemp("metrics-redis")).start()
    yield server.url
    server.stop()


@pytest.fixture
def conn(own_redis: str) -> Iterator[Redis]:
    c = Redis.from_url(own_redis)
    yield c
    c.flushdb()
    c.close()


def _rec(job_id: str, state: JobState, took_s: float | None = None) -> JobRecord:
    return JobRecord(
        id=job_id,
        tenant="acme",
        drive_log_id="log_1",
        vehicle_id=None,
        request=JobRequestRecord(drive_log_id="log_1"),
        state=state,
        started_at=T0,
        finished_at=None if took_s is None else T0 + timedelta(seconds=took_s),
    )


def _scrape(conn: Redis) -> dict[str, float]:
    registry = CollectorRegistry()
    registry.register(ServiceCollector(conn, "soac-test-queue"))
    text = generate_latest(registry).decode()
    return {
        k: float(v)
        for k, v in (line.rsplit(" ", 1) for line in text.splitlines() if line[:1] != "#")
    }


def test_an_ending_counts_once_with_its_duration(conn: Redis) -> None:
    done = _rec("job_a", JobState.succeeded, took_s=45.0)
    assert count_ending(conn, done) is True
    assert count_ending(conn, done) is False  # a second notice of the same ending
    assert count_ending(conn, _rec("job_b", JobState.failed, took_s=5.0)) is True
    assert count_ending(conn, _rec("job_c", JobState.running)) is False
    m = _scrape(conn)
    assert m['soac_jobs_ended_total{state="succeeded"}'] == 1
    assert m['soac_jobs_ended_total{state="failed"}'] == 1
    assert m['soac_jobs_ended_total{state="cancelled"}'] == 0
    # Only the succeeded job has a duration: 45 s falls in every bucket from 60 s up.
    assert m['soac_job_duration_seconds_bucket{le="30.0"}'] == 0
    assert m['soac_job_duration_seconds_bucket{le="60.0"}'] == 1
    assert m['soac_job_duration_seconds_bucket{le="+Inf"}'] == 1
    assert m["soac_job_duration_seconds_count"] == 1
    assert m["soac_job_duration_seconds_sum"] == pytest.approx(45.0)


def test_jobs_queued_are_the_tenants_active_sets(conn: Redis) -> None:
    conn.sadd(active_key("acme"), "job_1", "job_2")
    conn.sadd(active_key("other"), "job_3")
    conn.sadd("soac:uploads:acme", "not-a-job")  # other keys are not counted
    m = _scrape(conn)
    assert m['soac_jobs{state="queued"}'] == 3
    assert m['soac_jobs{state="running"}'] == 0
    assert m["soac_uploads_total"] == 0
