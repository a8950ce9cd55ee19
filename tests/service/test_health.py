"""Health, readiness and Prometheus metrics."""

from __future__ import annotations

from typing import Any

import httpx
import pytest

from tests.service.conftest import Service

pytestmark = pytest.mark.slow


def test_health_and_readiness(service: Service) -> None:
    assert httpx.get(f"{service.url}/healthz").json()["status"] == "ok"
    ready = httpx.get(f"{service.url}/readyz")
    assert ready.status_code == 200
    assert ready.json()["checks"]["redis"] == "ok"
    assert ready.json()["checks"]["workers"] == "1 alive"


def test_metrics(service: Service, drive_log: dict[str, Any]) -> None:
    text = httpx.get(f"{service.url}/metrics").text
    lines = dict(
        line.rsplit(" ", 1) for line in text.splitlines() if line and not line.startswith("#")
    )
    for state in ("queued", "running"):
        assert f'soac_jobs{{state="{state}"}}' in lines
    for state in ("succeeded", "failed", "cancelled"):
        assert f'soac_jobs_ended_total{{state="{state}"}}' in lines
    assert "soac_queue_depth" in lines
    assert float(lines["soac_workers"]) == 1.0
    assert float(lines["soac_uploaded_bytes_total"]) >= drive_log["size_bytes"]
    assert 'soac_job_duration_seconds_bucket{le="+Inf"}' in lines
    assert "soac_job_duration_seconds_sum" in lines


def test_openapi_is_complete(service: Service) -> None:
    spec = httpx.get(f"{service.url}/openapi.json").json()
    paths = spec["paths"]
    for path in (
        "/v1/drive-logs",
        "/v1/drive-logs/{log_id}",
        "/v1/jobs",
        "/v1/jobs/{job_id}",
        "/v1/jobs/{job_id}:cancel",
        "/v1/jobs/{job_id}:accept",
        "/v1/jobs/{job_id}/events",
        "/v1/jobs/{job_id}/result",
        "/v1/jobs/{job_id}/previews",
        "/v1/jobs/{job_id}/previews/{sensor}.png",
        "/v1/vehicles/{vehicle_id}/calibrations",
        "/healthz",
        "/readyz",
        "/metrics",
    ):
        assert path in paths, path
    upload = paths["/v1/drive-logs"]["post"]
    assert "application/gzip" in upload["requestBody"]["content"]
    assert {"202", "413", "422"} <= set(upload["responses"])
    schemas = spec["components"]["schemas"]
    assert schemas["JobCreate"]["examples"]
    assert schemas["JobOut"]["examples"]
    assert spec["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
