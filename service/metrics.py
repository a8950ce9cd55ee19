"""``GET /metrics``: Prometheus text, computed at scrape time from storage and Redis, so every
API replica reports the same numbers and nothing is lost when one restarts."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator

from prometheus_client.core import (
    CounterMetricFamily,
    GaugeMetricFamily,
    HistogramMetricFamily,
    Metric,
)
from prometheus_client.registry import Collector
from redis import Redis

from service import queue as jobqueue
from service.records import JobState
from service.storage import Storage

UPLOADED_BYTES_KEY = "soac:metrics:uploaded_bytes"
UPLOADS_KEY = "soac:metrics:uploads"
DURATION_BUCKETS = (10.0, 30.0, 60.0, 120.0, 300.0, 600.0, 900.0, 1800.0, 3600.0, 7200.0)


def count_upload(conn: Redis, size: int) -> None:
    with conn.pipeline() as pipe:
        pipe.incrby(UPLOADED_BYTES_KEY, size)
        pipe.incr(UPLOADS_KEY)
        pipe.execute()


class ServiceCollector(Collector):
    def __init__(self, storage: Storage, conn: Redis, queue_name: str) -> None:
        self.storage = storage
        self.conn = conn
        self.queue_name = queue_name

    def collect(self) -> Iterator[Metric]:
        jobs = self.storage.jobs()
        by_state = Counter(j.state for j in jobs)
        g = GaugeMetricFamily("soac_jobs", "Jobs by state", labels=["state"])
        for state in JobState:
            g.add_metric([state.value], by_state.get(state, 0))
        yield g

        depth = GaugeMetricFamily("soac_queue_depth", "Jobs waiting for a worker")
        depth.add_metric([], jobqueue.queue(self.conn, self.queue_name).count)
        yield depth

        workers = GaugeMetricFamily("soac_workers", "Workers registered on the queue")
        workers.add_metric([], len(jobqueue.live_workers(self.conn, self.queue_name)))
        yield workers

        durations = [
            (j.finished_at - j.started_at).total_seconds()
            for j in jobs
            if j.state is JobState.succeeded and j.started_at and j.finished_at
        ]
        buckets = []
        for bound in DURATION_BUCKETS:
            buckets.append((repr(bound), sum(1 for d in durations if d <= bound)))
        buckets.append(("+Inf", len(durations)))
        yield HistogramMetricFamily(
            "soac_job_duration_seconds",
            "Wall time of succeeded jobs, first start to finish",
            buckets=buckets,
            sum_value=sum(durations),
        )

        uploaded = CounterMetricFamily("soac_uploaded_bytes", "Bytes of accepted drive logs")
        uploaded.add_metric([], int(self.conn.get(UPLOADED_BYTES_KEY) or 0))
        yield uploaded
        uploads = CounterMetricFamily("soac_uploads", "Accepted drive-log uploads")
        uploads.add_metric([], int(self.conn.get(UPLOADS_KEY) or 0))
        yield uploads
