"""``GET /metrics``: Prometheus text from counters in Redis, so a scrape costs a few Redis
reads whatever the number of jobs, every API replica reports the same numbers, and nothing
is lost when one restarts.

Endings are counted where every ending passes once (:func:`service.endings.announce`), and a
marker per job keeps a second notice of the same ending from counting twice. Jobs queued or
running are the tenants' active sets (:mod:`service.tenant_limits`), running ones RQ's
started registry.
"""

from __future__ import annotations

from collections.abc import Iterator

from prometheus_client.core import (
    CounterMetricFamily,
    GaugeMetricFamily,
    HistogramMetricFamily,
    Metric,
)
from prometheus_client.registry import Collector
from redis import Redis
from rq.registry import StartedJobRegistry

from service import queue as jobqueue
from service.records import JobRecord, JobState
from service.tenant_limits import active_key

UPLOADED_BYTES_KEY = "soac:metrics:uploaded_bytes"
UPLOADS_KEY = "soac:metrics:uploads"
ENDED_KEY = "soac:metrics:ended"
"""Hash: ended state to the number of jobs that ended so."""
DURATION_KEY = "soac:metrics:duration"
"""Hash: each bucket bound (and ``+Inf``) to its count of succeeded jobs, and ``sum``."""
COUNTED_PREFIX = "soac:metrics:counted:"
COUNTED_TTL_S = 30 * 86400
"""A job's marker outlives any second notice of its ending (those come within seconds)."""
DURATION_BUCKETS = (10.0, 30.0, 60.0, 120.0, 300.0, 600.0, 900.0, 1800.0, 3600.0, 7200.0)
ENDED = (JobState.succeeded, JobState.failed, JobState.cancelled)

_COUNT_ENDING = """
if redis.call('SET', KEYS[1], ARGV[1], 'NX', 'EX', ARGV[2]) then
  redis.call('HINCRBY', KEYS[2], ARGV[1], 1)
  if ARGV[3] ~= '' then
    redis.call('HINCRBYFLOAT', KEYS[3], 'sum', ARGV[3])
    for i = 4, #ARGV do redis.call('HINCRBY', KEYS[3], ARGV[i], 1) end
  end
  return 1
end
return 0
"""


def count_upload(conn: Redis, size: int) -> None:
    with conn.pipeline() as pipe:
        pipe.incrby(UPLOADED_BYTES_KEY, size)
        pipe.incr(UPLOADS_KEY)
        pipe.execute()


def count_ending(conn: Redis, rec: JobRecord) -> bool:
    """Count ``rec``'s ending (and a succeeded job's duration) once; whether this call did."""
    if not rec.state.terminal:
        return False
    args: list[str | int | float] = [rec.state.value, COUNTED_TTL_S, ""]
    if rec.state is JobState.succeeded and rec.started_at and rec.finished_at:
        took = max(0.0, (rec.finished_at - rec.started_at).total_seconds())
        args[2] = repr(took)
        args += [repr(b) for b in DURATION_BUCKETS if took <= b] + ["+Inf"]
    keys = [COUNTED_PREFIX + rec.id, ENDED_KEY, DURATION_KEY]
    return bool(conn.eval(_COUNT_ENDING, len(keys), *keys, *args))


def _number(raw: bytes | str | None) -> float:
    return float(raw) if raw is not None else 0.0


class ServiceCollector(Collector):
    def __init__(self, conn: Redis, queue_name: str) -> None:
        self.conn = conn
        self.queue_name = queue_name

    def collect(self) -> Iterator[Metric]:
        q = jobqueue.queue(self.conn, self.queue_name)
        running = StartedJobRegistry(queue=q).count
        active = sum(
            int(self.conn.scard(k)) for k in self.conn.scan_iter(active_key("*"), count=1000)
        )
        g = GaugeMetricFamily(
            "soac_jobs", "Jobs queued (retries included) or running", labels=["state"]
        )
        g.add_metric([JobState.queued.value], max(0, active - running))
        g.add_metric([JobState.running.value], running)
        yield g

        ended = self.conn.hgetall(ENDED_KEY)
        e = CounterMetricFamily("soac_jobs_ended", "Jobs that ended, by how", labels=["state"])
        for state in ENDED:
            e.add_metric([state.value], _number(ended.get(state.value.encode())))
        yield e

        depth = GaugeMetricFamily("soac_queue_depth", "Jobs waiting for a worker")
        depth.add_metric([], q.count)
        yield depth

        workers = GaugeMetricFamily("soac_workers", "Workers registered on the queue")
        workers.add_metric([], len(jobqueue.live_workers(self.conn, self.queue_name)))
        yield workers

        hist = self.conn.hgetall(DURATION_KEY)
        buckets = [(repr(b), _number(hist.get(repr(b).encode()))) for b in DURATION_BUCKETS]
        buckets.append(("+Inf", _number(hist.get(b"+Inf"))))
        yield HistogramMetricFamily(
            "soac_job_duration_seconds",
            "Wall time of succeeded jobs, first start to finish",
            buckets=buckets,
            sum_value=_number(hist.get(b"sum")),
        )

        uploaded = CounterMetricFamily("soac_uploaded_bytes", "Bytes of accepted drive logs")
        uploaded.add_metric([], int(self.conn.get(UPLOADED_BYTES_KEY) or 0))
        yield uploaded
        uploads = CounterMetricFamily("soac_uploads", "Accepted drive-log uploads")
        uploads.add_metric([], int(self.conn.get(UPLOADS_KEY) or 0))
        yield uploads
