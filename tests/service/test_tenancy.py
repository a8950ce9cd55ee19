"""API keys and tenants: no key 401, another tenant's things 404."""

from __future__ import annotations

from typing import Any

import pytest

from tests.service.conftest import Service, start_job, wait_state

pytestmark = pytest.mark.slow


def test_keys_are_required(service: Service, drive_log: dict[str, Any]) -> None:
    with service.client(None) as anon:
        for method, path in [
            ("GET", "/v1/drive-logs"),
            ("POST", "/v1/drive-logs"),
            ("GET", f"/v1/drive-logs/{drive_log['id']}"),
            ("GET", "/v1/jobs"),
            ("POST", "/v1/jobs"),
            ("GET", "/v1/webhook-secret"),
            ("GET", "/v1/vehicles/synth-0002/calibrations"),
        ]:
            resp = anon.request(method, path)
            assert resp.status_code == 401, (method, path, resp.text)
            assert resp.headers["www-authenticate"] == "Bearer"
        bad = anon.get("/v1/jobs", headers={"Authorization": "Bearer soac_0000_nope"})
        assert bad.status_code == 401
        forged = service.keys["acme"][:-4] + "AAAA"
        assert (
            anon.get("/v1/jobs", headers={"Authorization": f"Bearer {forged}"}).status_code == 401
        )
        # Health and metrics are for orchestrators: no key.
        assert anon.get("/healthz").status_code == 200


def test_other_tenant_sees_nothing(service: Service, drive_log: dict[str, Any]) -> None:
    with service.client() as a:
        job = start_job(a, drive_log["id"])
        wait_state(a, job["id"], ("succeeded", "failed"))
    with service.client("other") as b:
        jid, lid = job["id"], drive_log["id"]
        for method, path in [
            ("GET", f"/v1/drive-logs/{lid}"),
            ("DELETE", f"/v1/drive-logs/{lid}"),
            ("GET", f"/v1/jobs/{jid}"),
            ("GET", f"/v1/jobs/{jid}/result"),
            ("GET", f"/v1/jobs/{jid}/previews"),
            ("GET", f"/v1/jobs/{jid}/previews/cam_front.png"),
            ("GET", f"/v1/jobs/{jid}/events"),
            ("POST", f"/v1/jobs/{jid}:cancel"),
            ("POST", f"/v1/jobs/{jid}:accept"),
            ("GET", "/v1/vehicles/synth-0002/calibrations"),
        ]:
            resp = b.request(method, path)
            assert resp.status_code == 404, (method, path, resp.text)
        assert b.get("/v1/jobs").json()["items"] == []
        assert b.get("/v1/drive-logs").json()["items"] == []
        assert b.get("/v1/webhook-secret").json()["tenant"] == "other"
    with service.client() as a:
        assert a.get(f"/v1/drive-logs/{lid}").status_code == 200
