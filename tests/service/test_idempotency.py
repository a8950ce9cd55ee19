"""``Idempotency-Key``: the same key and body give the same job; another body is refused."""

from __future__ import annotations

from typing import Any

import pytest

from tests.service.conftest import TINY, Service, wait_state

pytestmark = pytest.mark.slow


def test_same_key_same_job_other_body_422(service: Service, drive_log: dict[str, Any]) -> None:
    body = {"drive_log_id": drive_log["id"], "preset": "paper", "config": TINY}
    before = len(service.storage.jobs())
    with service.client() as c:
        first = c.post("/v1/jobs", json=body, headers={"Idempotency-Key": "run-42"})
        again = c.post("/v1/jobs", json=body, headers={"Idempotency-Key": "run-42"})
        assert first.status_code == again.status_code == 202
        assert first.json()["id"] == again.json()["id"]
        assert again.headers["location"] == first.headers["location"]

        other = c.post(
            "/v1/jobs",
            json={**body, "config": {**TINY, "epochs": 3}},
            headers={"Idempotency-Key": "run-42"},
        )
        assert other.status_code == 422
        assert "Idempotency-Key" in other.text

        # Another tenant's identical key is its own.
        with service.client("other") as o:
            log_b = o.post("/v1/jobs", json=body, headers={"Idempotency-Key": "run-42"})
            assert log_b.status_code == 422  # acme's log is not theirs
            assert "drive_log_id" in log_b.text

        plain = c.post("/v1/jobs", json=body)
        assert plain.json()["id"] != first.json()["id"]
        assert len(service.storage.jobs()) == before + 2
        for job_id in (first.json()["id"], plain.json()["id"]):
            assert wait_state(c, job_id, ("succeeded", "failed"))["state"] == "succeeded"
