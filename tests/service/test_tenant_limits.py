"""Per-tenant caps on active jobs and uploads in flight: 429 with Retry-After, and the
slots come back when jobs end and uploads finish."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from service.auth import create_key
from service.storage import Storage
from soac.log import pack_directory, unpack_archive
from tests.service.cluster import Cluster, wait_for
from tests.service.conftest import TINY, post_log, upload

pytestmark = pytest.mark.slow


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[Cluster]:
    # No worker: jobs stay queued, so the cap is what decides.
    limits = {"SOAC_MAX_ACTIVE_JOBS_PER_TENANT": "2", "SOAC_MAX_CONCURRENT_UPLOADS_PER_TENANT": "1"}
    c = Cluster(tmp_path / "cluster", limits)
    try:
        yield c.start(workers=0)
    finally:
        c.stop()


def _start(http: httpx.Client, log_id: str) -> httpx.Response:
    return http.post("/v1/jobs", json={"drive_log_id": log_id, "preset": "paper", "config": TINY})


def test_active_jobs_are_capped_per_tenant(cluster: Cluster, log_archive: Path) -> None:
    with cluster.client() as http:
        log_id = upload(http, log_archive)["id"]
        first, second = _start(http, log_id), _start(http, log_id)
        assert first.status_code == second.status_code == 202
        refused = _start(http, log_id)
        assert refused.status_code == 429, refused.text
        assert int(refused.headers["retry-after"]) > 0
        assert "limit" in refused.json()["detail"]
        # The refused request left no job behind.
        assert http.get("/v1/jobs").json()["total"] == 2
        # An ended job gives its place back.
        assert http.post(f"/v1/jobs/{first.json()['id']}:cancel").status_code == 200
        assert _start(http, log_id).status_code == 202
        assert _start(http, log_id).status_code == 429


def test_uploads_in_flight_are_capped_per_tenant(cluster: Cluster, log_archive: Path) -> None:
    data = log_archive.read_bytes()
    started = threading.Event()
    results: list[int] = []

    def slow() -> Iterator[bytes]:
        for i in range(0, len(data), 4096):
            yield data[i : i + 4096]
            started.set()
            time.sleep(0.01)

    def send_slowly() -> None:
        with cluster.client(timeout_s=120) as http:
            resp = http.post(
                "/v1/drive-logs", content=slow(), headers={"Content-Type": "application/gzip"}
            )
            results.append(resp.status_code)

    t = threading.Thread(target=send_slowly)
    t.start()
    try:
        assert started.wait(30)
        time.sleep(0.3)
        with cluster.client() as http:
            refused = http.post(
                "/v1/drive-logs", content=data, headers={"Content-Type": "application/gzip"}
            )
        assert refused.status_code == 429, refused.text
        assert int(refused.headers["retry-after"]) > 0
    finally:
        t.join(120)
    assert results == [202]
    # Its slot is back once it finished.
    with cluster.client() as http:
        wait_for(lambda: upload(http, log_archive)["id"], 30, "a second upload")


def test_stored_bytes_are_capped_per_tenant(tmp_path: Path, log_archive: Path) -> None:
    root = unpack_archive(log_archive, tmp_path / "unpacked")
    size = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    # The same log with one more (unnamed, ignored) file: larger than the cap by itself.
    (root / "extra.bin").write_bytes(bytes(64 << 10))
    bigger = pack_directory(root, tmp_path / "bigger.tar.gz").read_bytes()
    # Exactly one log fits.
    c = Cluster(tmp_path / "cluster", {"SOAC_MAX_STORED_BYTES_PER_TENANT": str(size)})
    other_key = create_key(Storage(c.data_dir), "other")
    try:
        c.start(workers=0)
        with c.client() as http:
            first = upload(http, log_archive)
            assert first["stored_bytes"] == size
            assert first["size_bytes"] == log_archive.stat().st_size
            # At the cap: refused before anything is stored.
            refused = http.post(
                "/v1/drive-logs",
                content=log_archive.read_bytes(),
                headers={"Content-Type": "application/gzip"},
            )
            assert refused.status_code == 429, refused.text
            assert refused.json()["type"] == "/problems/limit-reached"
            assert refused.headers["retry-after"] == "3600"
            assert "SOAC_MAX_STORED_BYTES_PER_TENANT" in refused.json()["detail"]
            assert http.get("/v1/drive-logs").json()["total"] == 1
            assert list((c.data_dir / "uploads").iterdir()) == []
            with httpx.Client(
                base_url=c.url, headers={"Authorization": f"Bearer {other_key}"}, timeout=30.0
            ) as other:
                # A log that passes the cap only once unpacked ends invalid, keeping nothing.
                over = post_log(other, bigger)
                assert over["state"] == "invalid", over
                assert "SOAC_MAX_STORED_BYTES_PER_TENANT" in over["problems"][0]["message"]
                # The cap is the tenant's own: this tenant still has its room.
                assert upload(other, log_archive)["stored_bytes"] == size
            # Deleting a log frees its room.
            assert http.delete(f"/v1/drive-logs/{first['id']}").status_code == 204
            assert upload(http, log_archive)["stored_bytes"] == size
    finally:
        c.stop()
