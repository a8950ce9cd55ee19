"""A real service for the tests: a private redis-server, ``soac serve`` (uvicorn and one
real RQ worker process) on free ports, a data directory of its own, two tenants."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx
import pytest
from redis import Redis

from service.auth import create_key
from service.records import JobRecord, JobRequestRecord
from service.redis_server import free_port
from service.serve import wait_ready
from service.storage import Storage
from soac.log import copy_log, pack_directory, read_log
from soac.perturb import perturb_manifest
from soac.synth import SynthConfig, generate
from tests.calib.conftest import TINY_OVERRIDES

UPLOAD_CAP = 6 << 20
UNPACK_CAP = 32 << 20

#: Two epochs of three steps with the smallest fields: a job takes about a second.
TINY: dict[str, Any] = dict(TINY_OVERRIDES)
#: The same fields for many epochs: a job that runs until cancelled.
LONG: dict[str, Any] = {**TINY, "epochs": 80, "steps_per_epoch": 25}


@dataclass
class Service:
    url: str
    data_dir: Path
    redis: Redis
    keys: dict[str, str]
    proc: subprocess.Popen[bytes]
    log_path: Path

    def client(self, tenant: str | None = "acme") -> httpx.Client:
        headers = {"Authorization": f"Bearer {self.keys[tenant]}"} if tenant else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=60.0)

    @property
    def storage(self) -> Storage:
        return Storage(self.data_dir, self.redis)

    def new_tenant(self, name: str) -> httpx.Client:
        """A client of a tenant made for one test: what it stores cannot show up in the
        tests that hold ``other`` to seeing nothing (the running API reads new keys)."""
        key = create_key(self.storage, name)
        return httpx.Client(
            base_url=self.url, headers={"Authorization": f"Bearer {key}"}, timeout=60.0
        )


@pytest.fixture
def redis(redis_url: str) -> Iterator[Redis]:
    """A connection to the session's Redis (a storage opened with it keeps its own index)."""
    with Redis.from_url(redis_url) as conn:
        yield conn


def job_record(
    job_id: str,
    tenant: str = "acme",
    created_at: datetime | None = None,
    vehicle_id: str | None = "veh-1",
    drive_log_id: str = "log_1",
) -> JobRecord:
    """A queued job's record as the service writes one (``created_at`` now if not given)."""
    return JobRecord(
        id=job_id,
        tenant=tenant,
        drive_log_id=drive_log_id,
        vehicle_id=vehicle_id,
        request=JobRequestRecord(drive_log_id=drive_log_id),
        **({} if created_at is None else {"created_at": created_at}),
    )


def indexed(root: Path, redis: Redis) -> Storage:
    """Storage whose record index is built before anything is written, as the API's start
    builds it: every entry after that is the storage hooks' own. (A storage read first after
    its writes would rebuild the index from the files and hide a broken hook.)"""
    storage = Storage(root, redis)
    assert storage.index.ids(storage.index.jobs_key("any")) == []
    return storage


@pytest.fixture(scope="session")
def service(tmp_path_factory: pytest.TempPathFactory, redis_url: str) -> Iterator[Service]:
    data_dir = tmp_path_factory.mktemp("service-data")
    storage = Storage(data_dir)
    keys = {t: create_key(storage, t) for t in ("acme", "other")}
    port = free_port()
    env = {
        **os.environ,
        "SOAC_REDIS_URL": redis_url,
        "SOAC_DATA_DIR": str(data_dir),
        "SOAC_MAX_UPLOAD_BYTES": str(UPLOAD_CAP),
        "SOAC_MAX_UNPACKED_BYTES": str(UNPACK_CAP),
        "SOAC_MAX_ARCHIVE_MEMBERS": "2000",
        "SOAC_WEBHOOK_BACKOFF_S": "0.3",
        "SOAC_WEBHOOK_ALLOWED_HOSTS": '["127.0.0.1"]',
        # The tests' receivers are plain-http servers on this machine.
        "SOAC_WEBHOOK_ALLOW_HTTP": "true",
        "SOAC_WEBHOOK_ALLOW_PRIVATE_ADDRESSES": "true",
        "SOAC_JOB_RETRIES": "1",
        "SOAC_JOB_RETRY_DELAYS_S": "[0]",
        "SOAC_SSE_HEARTBEAT_S": "1",
        "SOAC_PREVIEW_FRAMES": "2",
    }
    log_path = data_dir / "serve.log"
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "soac.cli.main", "serve", "--port", str(port), "--workers", "1"],
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    url = f"http://127.0.0.1:{port}"
    try:
        try:
            wait_ready(url, proc, 90.0)
        except RuntimeError as exc:
            raise RuntimeError(f"{exc}:\n{log_path.read_text()}") from exc
        yield Service(url, data_dir, Redis.from_url(redis_url), keys, proc, log_path)
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(40)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="session")
def log_archive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 cameras + LiDAR, 6 frames of 64x40, perturbed priors, packed as .tar.gz."""
    root = tmp_path_factory.mktemp("service-log")
    cfg = SynthConfig(cameras=3, lidar=True, frames=6, width=64, height=40, supersample=1, seed=2)
    clean = read_log(generate(root / "clean", cfg).root)
    manifest = perturb_manifest(clean.manifest, 5.0, 0.5, 100.0, seed=0)
    folder = copy_log(clean, root / "perturbed", manifest)
    return pack_directory(folder, root / "log.tar.gz")


def post_log(client: httpx.Client, body: bytes, **headers: str) -> dict[str, Any]:
    """The upload of ``body``, stored (202, ``validating``), then as the validation queue
    left it: ``ready`` or ``invalid``."""
    resp = client.post(
        "/v1/drive-logs", content=body, headers={"Content-Type": "application/gzip", **headers}
    )
    assert resp.status_code == 202, resp.text
    stored = resp.json()
    assert stored["state"] == "validating" and stored["summary"] is None, stored
    assert resp.headers["location"] == f"/v1/drive-logs/{stored['id']}"
    return wait_validated(client, stored["id"])


def wait_validated(client: httpx.Client, log_id: str, timeout_s: float = 60.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        log = client.get(f"/v1/drive-logs/{log_id}").json()
        if log["state"] != "validating":
            return log
        assert time.monotonic() < deadline, f"drive log {log_id} still validating"
        time.sleep(0.1)


def upload(client: httpx.Client, archive: Path) -> dict[str, Any]:
    """A valid log uploaded and validated."""
    log = post_log(client, archive.read_bytes())
    assert log["state"] == "ready", log
    return log


@pytest.fixture(scope="session")
def drive_log(service: Service, log_archive: Path) -> dict[str, Any]:
    """The test log, uploaded once by tenant ``acme``."""
    with service.client() as c:
        return upload(c, log_archive)


def start_job(client: httpx.Client, log_id: str, **body: Any) -> dict[str, Any]:
    payload = {"drive_log_id": log_id, "preset": "paper", "config": TINY, **body}
    resp = client.post("/v1/jobs", json=payload)
    assert resp.status_code == 202, resp.text
    assert resp.headers["location"] == f"/v1/jobs/{resp.json()['id']}"
    return resp.json()


def wait_state(
    client: httpx.Client, job_id: str, states: tuple[str, ...], timeout_s: float = 90.0
) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        job = client.get(f"/v1/jobs/{job_id}").json()
        if job["state"] in states:
            return job
        assert time.monotonic() < deadline, f"job {job_id} stuck in {job['state']}: {job}"
        time.sleep(0.2)


def wait_until_stepping(client: httpx.Client, job_id: str, timeout_s: float = 90.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        job = client.get(f"/v1/jobs/{job_id}").json()
        if job["state"] == "running" and (job["progress"] or {}).get("step", 0) > 0:
            return
        assert job["state"] in ("queued", "running"), job
        assert time.monotonic() < deadline, f"job {job_id} never started stepping: {job}"
        time.sleep(0.2)
