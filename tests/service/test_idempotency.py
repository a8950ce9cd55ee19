"""``Idempotency-Key``: the same key and body give the same job; another body is refused."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from tests.service.conftest import TINY, Service, upload, wait_state

pytestmark = pytest.mark.slow


def test_same_key_same_job_other_body_422(
    service: Service, drive_log: dict[str, Any], log_archive: Path
) -> None:
    body = {"drive_log_id": drive_log["id"], "preset": "paper", "config": TINY}
    before = len(service.storage.jobs("acme"))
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

        # Another tenant's identical key is its own: with its own copy of the log (acme's is
        # not theirs to use) the same key starts a job of theirs instead of colliding.
        with service.client("other") as o:
            assert o.post("/v1/jobs", json=body).status_code == 422  # acme's log
            their_log = upload(o, log_archive)
            theirs = o.post(
                "/v1/jobs",
                json={**body, "drive_log_id": their_log["id"]},
                headers={"Idempotency-Key": "run-42"},
            )
            assert theirs.status_code == 202, theirs.text
            assert theirs.json()["id"] != first.json()["id"]
            assert o.post(f"/v1/jobs/{theirs.json()['id']}:cancel").status_code in (200, 202)

        plain = c.post("/v1/jobs", json=body)
        assert plain.json()["id"] != first.json()["id"]
        assert len(service.storage.jobs("acme")) == before + 2
        for job_id in (first.json()["id"], plain.json()["id"]):
            assert wait_state(c, job_id, ("succeeded", "failed"))["state"] == "succeeded"
