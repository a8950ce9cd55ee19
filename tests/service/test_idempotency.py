"""``Idempotency-Key``: the same key and body give the same job; another body is refused."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from tests.service.conftest import TINY, Service, upload, wait_state, wait_validated

pytestmark = pytest.mark.slow


def test_same_key_same_job_other_body_422(
    service: Service, drive_log: dict[str, Any], log_archive: Path
) -> None:
    body = {"drive_log_id": drive_log["id"], "preset": "paper", "config": TINY}
    before = len([j for j in service.storage.scan_jobs() if j.tenant == "acme"])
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
        with service.new_tenant("idem-jobs") as o:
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
        assert len([j for j in service.storage.scan_jobs() if j.tenant == "acme"]) == before + 2
        for job_id in (first.json()["id"], plain.json()["id"]):
            assert wait_state(c, job_id, ("succeeded", "failed"))["state"] == "succeeded"


def _post_log(c: Any, body: bytes, key: str) -> Any:
    headers = {"Content-Type": "application/gzip", "Idempotency-Key": key}
    return c.post("/v1/drive-logs", content=body, headers=headers)


def test_an_upload_retried_with_its_key_is_stored_once(
    service: Service, log_archive: Path, tmp_path: Path
) -> None:
    body = log_archive.read_bytes()
    logs_before = {r.id for r in service.storage.scan_drive_logs() if r.tenant == "acme"}
    with service.client() as c:
        first = _post_log(c, body, "upload-7")
        assert first.status_code == 202, first.text
        again = _post_log(c, body, "upload-7")
        # The same log, validating still (202) or validated since (200).
        assert again.status_code in (200, 202), again.text
        assert again.json()["id"] == first.json()["id"]
        assert again.headers["idempotent-replayed"] == "true"
        assert wait_validated(c, first.json()["id"])["state"] == "ready"
        replayed = _post_log(c, body, "upload-7")
        assert replayed.status_code == 200 and replayed.json()["state"] == "ready"
        # Another body under the same key is refused and stores nothing.
        other = _post_log(c, body + b"\0" * 1024, "upload-7")
        assert other.status_code == 422 and "Idempotency-Key" in other.text
        # The key is the tenant's: another tenant's same key is its own upload.
        with service.new_tenant("idem-uploads") as o:
            theirs = _post_log(o, body, "upload-7")
            assert theirs.status_code == 202 and theirs.json()["id"] != first.json()["id"]
            wait_validated(o, theirs.json()["id"])
    added = {r.id for r in service.storage.scan_drive_logs() if r.tenant == "acme"} - logs_before
    assert added == {first.json()["id"]}
    assert list((service.data_dir / "uploads").iterdir()) == []


def test_a_refused_upload_frees_its_key_and_an_invalid_one_keeps_it(
    service: Service, log_archive: Path
) -> None:
    with service.client() as c:
        # Refused before it is stored (nothing sent): the key is free for the real upload.
        empty = _post_log(c, b"", "upload-8")
        assert empty.status_code == 422
        good = _post_log(c, log_archive.read_bytes(), "upload-8")
        assert good.status_code == 202, good.text
        assert "idempotent-replayed" not in good.headers
        # Stored, then found invalid: the key names that log, as a retry must see it.
        bad = _post_log(c, b"not an archive" * 50, "upload-9")
        assert bad.status_code == 202
        assert wait_validated(c, bad.json()["id"])["state"] == "invalid"
        again = _post_log(c, b"not an archive" * 50, "upload-9")
        assert again.status_code == 200 and again.json()["state"] == "invalid"
        assert again.json()["id"] == bad.json()["id"]
        wait_validated(c, good.json()["id"])
