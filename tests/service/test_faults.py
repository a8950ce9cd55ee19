"""Faults: workers SIGKILLed mid-job, Redis and the API restarted, all while jobs run."""

from __future__ import annotations

import json
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from soac.client import SoacClient
from tests.service.cluster import Cluster, alive, wait_for
from tests.service.conftest import TINY, upload
from tests.service.test_webhooks import Receiver

pytestmark = pytest.mark.slow

# Long enough that a kill at step 8 or a Redis or API restart lands mid-job.
LONG = {**TINY, "epochs": 16, "steps_per_epoch": 4}
FAST_FAULTS = {
    "SOAC_WORKER_HEARTBEAT_S": "2",
    "SOAC_REAPER_INTERVAL_S": "0.5",
    "SOAC_JOB_RETRY_DELAYS_S": "[0]",
}


@pytest.fixture
def cluster(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Cluster]:
    retries = getattr(request, "param", 3)
    c = Cluster(tmp_path / "cluster", {**FAST_FAULTS, "SOAC_JOB_RETRIES": str(retries)})
    try:
        yield c.start(workers=0)
    finally:
        c.stop()


def _job(c: Cluster, log_id: str, config: dict[str, Any] | None = None) -> str:
    with c.client() as http:
        resp = http.post(
            "/v1/jobs", json={"drive_log_id": log_id, "preset": "paper", "config": config or LONG}
        )
        assert resp.status_code == 202, resp.text
        return str(resp.json()["id"])


def _get(c: Cluster, job_id: str) -> dict[str, Any]:
    with c.client() as http:
        return dict(http.get(f"/v1/jobs/{job_id}").json())


def _step(c: Cluster, job_id: str) -> int:
    return int((_get(c, job_id)["progress"] or {}).get("step", 0))


def _ends(c: Cluster, job_id: str) -> list[str]:
    return c.end_events(job_id, settle_s=0.5)


def _worker_of_horse(c: Cluster) -> int:
    (worker,) = wait_for(c.busy_workers, 30, "a worker with a work horse")
    return worker


@pytest.fixture
def log_id(cluster: Cluster, log_archive: Path) -> str:
    with cluster.client() as http:
        return str(upload(http, log_archive)["id"])


def test_killed_worker_is_detected_in_seconds_and_the_job_resumes_elsewhere(
    cluster: Cluster, log_id: str
) -> None:
    cluster.start_worker()
    cluster.start_worker()
    job = _job(cluster, log_id)
    wait_for(lambda: _step(cluster, job) >= 8, 90, "two checkpoints")
    victim = _worker_of_horse(cluster)
    killed_at = time.monotonic()
    cluster.kill_worker(victim)
    # Abandonment is noticed and the job handed on within seconds, not RQ's minutes.
    wait_for(lambda: _get(cluster, job)["attempts"] >= 2, 60, "the second attempt")
    detected_s = time.monotonic() - killed_at
    assert detected_s < 30, detected_s
    done = wait_for(lambda: (j := _get(cluster, job))["state"] in ("succeeded", "failed") and j,
                    120, "the end")  # fmt: skip
    assert done["state"] == "succeeded", done
    assert done["attempts"] == 2
    events = cluster.events(job)
    starts = [i for i, (e, d) in enumerate(events) if e == "state" and d["state"] == "running"]
    resumed = next(d for e, d in events[starts[-1] :] if e == "progress")
    assert resumed["step"] >= 8, resumed
    assert _ends(cluster, job) == ["succeeded"]

    # The resumed result matches an uninterrupted run of the same job.
    clean = _job(cluster, log_id)
    again = wait_for(lambda: (j := _get(cluster, clean))["state"] in ("succeeded", "failed") and j,
                     120, "the clean run")  # fmt: skip
    assert again["state"] == "succeeded"
    with cluster.client() as http:
        a = http.get(f"/v1/jobs/{job}/result").json()["sensors"]
        b = http.get(f"/v1/jobs/{clean}/result").json()["sensors"]
    for sid in a:
        for x, y in zip(a[sid]["translation"], b[sid]["translation"], strict=True):
            assert abs(x - y) < 5e-3, (sid, a[sid], b[sid])
        assert abs(a[sid]["time_offset_s"] - b[sid]["time_offset_s"]) < 5e-4


def test_a_worker_killed_alone_takes_its_horse_with_it(cluster: Cluster, log_id: str) -> None:
    cluster.start_worker()
    job = _job(cluster, log_id)
    wait_for(lambda: _step(cluster, job) >= 4, 90, "progress")
    (horse,) = cluster.horses()
    victim = _worker_of_horse(cluster)
    cluster.kill_worker_only(victim)
    # By pid: orphaned, it is no longer any of this cluster's workers' horses.
    wait_for(lambda: not alive(horse), 10, "the orphaned horse to die")
    cluster.start_worker()
    done = wait_for(lambda: (j := _get(cluster, job))["state"] in ("succeeded", "failed") and j,
                    120, "the end")  # fmt: skip
    assert done["state"] == "succeeded" and done["attempts"] == 2
    assert _ends(cluster, job) == ["succeeded"]


@pytest.mark.parametrize("cluster", [0], indirect=True)
def test_without_retries_a_lost_worker_fails_the_job_clearly(cluster: Cluster, log_id: str) -> None:
    cluster.start_worker()
    job = _job(cluster, log_id)
    wait_for(lambda: _step(cluster, job) >= 4, 90, "progress")
    cluster.kill_worker(_worker_of_horse(cluster))
    done = wait_for(lambda: (j := _get(cluster, job))["state"] in ("succeeded", "failed") and j,
                    60, "the failure")  # fmt: skip
    assert done["state"] == "failed"
    assert "worker lost" in done["error"]
    assert _ends(cluster, job) == ["failed"]


@pytest.mark.parametrize("crash", [False, True], ids=["restart", "crash"])
def test_queued_and_running_jobs_survive_a_redis_restart(
    cluster: Cluster, log_id: str, crash: bool
) -> None:
    cluster.start_worker()
    running = _job(cluster, log_id)
    queued = _job(cluster, log_id, {**TINY})
    wait_for(lambda: _step(cluster, running) >= 4, 90, "progress")
    assert _get(cluster, queued)["state"] == "queued"
    cluster.restart_redis(crash=crash)
    for job in (running, queued):
        done = wait_for(lambda j=job: (g := _get(cluster, j))["state"] in ("succeeded", "failed")
                        and g, 180, f"{job} to end")  # fmt: skip
        assert done["state"] == "succeeded", done
        assert _ends(cluster, job) == ["succeeded"]


def test_clients_ride_out_an_api_restart(cluster: Cluster, log_id: str) -> None:
    cluster.start_worker()
    job = _job(cluster, log_id)
    wait_for(lambda: _step(cluster, job) >= 2, 90, "progress")
    client = SoacClient(cluster.url, cluster.key)
    cluster.stop_api(kill=True)
    import threading

    got: dict[str, Any] = {}
    waiter = threading.Thread(target=lambda: got.update(client.wait(job, timeout_s=180)))
    waiter.start()
    time.sleep(2.0)
    cluster.start_api()
    waiter.join(200)
    assert got.get("state") == "succeeded", got
    assert _ends(cluster, job) == ["succeeded"]


@pytest.fixture
def lone_cluster(tmp_path: Path) -> Iterator[Cluster]:
    """No retries, webhooks to this machine allowed."""
    extra = {**FAST_FAULTS, "SOAC_JOB_RETRIES": "0", "SOAC_WEBHOOK_ALLOWED_HOSTS": '["127.0.0.1"]',
             "SOAC_WEBHOOK_BACKOFF_S": "0.3", "SOAC_WEBHOOK_ALLOW_HTTP": "true",
             "SOAC_WEBHOOK_ALLOW_PRIVATE_ADDRESSES": "true"}  # fmt: skip
    c = Cluster(tmp_path / "cluster", extra)
    try:
        yield c.start(workers=1)
    finally:
        c.stop()


def _metric(c: Cluster, state: str) -> float:
    """Jobs queued or running in ``state``, or ended in it, as ``/metrics`` says."""
    name = "soac_jobs" if state in ("queued", "running") else "soac_jobs_ended_total"
    text = httpx.get(f"{c.url}/metrics").text
    line = next(x for x in text.splitlines() if x.startswith(f'{name}{{state="{state}"}}'))
    return float(line.split()[-1])


def test_a_horse_killed_with_no_retries_left_ends_the_job_without_anyone_reading_it(
    lone_cluster: Cluster, log_archive: Path
) -> None:
    c = lone_cluster
    receiver = Receiver(fail_first=0)
    try:
        with c.client() as http:
            log = upload(http, log_archive)
            resp = http.post(
                "/v1/jobs",
                json={"drive_log_id": log["id"], "preset": "paper", "config": LONG,
                      "callback_url": receiver.url},
            )  # fmt: skip
            assert resp.status_code == 202, resp.text
            job = resp.json()["id"]
        # From here on nobody reads the job: its events, its webhook and the metrics must
        # show the ending by themselves (a read would reconcile the record).
        wait_for(lambda: any(e == "progress" for e, _ in c.events(job)), 90, "progress")
        (horse,) = wait_for(c.horses, 30, "the work horse")
        os.kill(horse, signal.SIGKILL)  # the kernel's OOM killer, or a segfault
        killed = time.monotonic()
        assert c.end_events(job, wait_s=30) == ["failed"]
        wait_for(lambda: receiver.deliveries, 30, "the job.failed webhook")
        assert time.monotonic() - killed < 30
        assert _metric(c, "failed") == 1 and _metric(c, "running") == 0
        (headers, body, _), *more = receiver.deliveries
        payload = json.loads(body)
        assert payload["type"] == "job.failed" and payload["data"]["job_id"] == job
        error = payload["data"]["error"]
        assert "work horse died" in error and "signal 9" in error, error
        # Reading the job now finds it ended and changes nothing: one ending, one webhook.
        with c.client() as http:
            got = http.get(f"/v1/jobs/{job}").json()
        assert got["state"] == "failed" and got["error"] == payload["data"]["error"]
        time.sleep(2)
        assert c.end_events(job) == ["failed"]
        assert not more and len(receiver.deliveries) == 1
        assert [w["event"] for w in got["webhooks"]] == ["job.failed"]
        assert headers["webhook-id"] == got["webhooks"][0]["delivery_id"]
    finally:
        receiver.close()


def test_readiness_follows_redis_not_the_workers(cluster: Cluster) -> None:
    ready = httpx.get(f"{cluster.url}/readyz")
    assert ready.status_code == 200 and ready.json()["checks"]["workers"] == "0 alive"
    cluster.redis.stop()
    try:
        ready = httpx.get(f"{cluster.url}/readyz", timeout=30)
        assert ready.status_code == 503
        assert ready.json()["checks"]["redis"].startswith("unreachable")
        # Liveness is the process's alone: an orchestrator must not restart the API for it.
        live = httpx.get(f"{cluster.url}/healthz", timeout=30)
        assert live.status_code == 200
        assert live.json()["checks"]["workers"].startswith("unknown")
    finally:
        cluster.redis.start()
    wait_for(lambda: httpx.get(f"{cluster.url}/readyz", timeout=30).status_code == 200, 60, "ready")
