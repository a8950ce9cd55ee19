"""Security: every route walked with another tenant's key, body limits on every route,
webhook URLs on an allow-list, no key or secret in the logs."""

from __future__ import annotations

import re
from typing import Any

import pytest

from tests.service.conftest import Service, start_job, wait_state

pytestmark = pytest.mark.slow

PUBLIC = {"/healthz", "/readyz", "/metrics"}


def _routes(service: Service) -> list[tuple[str, str]]:
    with service.client(None) as anon:
        spec = anon.get("/openapi.json").json()
    return [(m.upper(), p) for p, ops in spec["paths"].items() for m in ops]


def _fill(path: str, ids: dict[str, str]) -> str:
    return re.sub(r"\{(\w+)\}", lambda m: ids[m.group(1)], path)


def test_every_route_hides_another_tenants_things(
    service: Service, drive_log: dict[str, Any]
) -> None:
    with service.client() as a:
        job = wait_state(a, start_job(a, drive_log["id"])["id"], ("succeeded", "failed"))
    ids = {
        "job_id": job["id"],
        "log_id": drive_log["id"],
        "drive_log_id": drive_log["id"],
        "vehicle_id": "synth-0002",
        "sensor": "cam_front",
        "frame": "0",
        "panel": "prior",
    }
    routes = _routes(service)
    assert len(routes) >= 12
    walked = 0
    with service.client("other") as b, service.client(None) as anon:
        for method, path in routes:
            if path in PUBLIC:
                continue
            url = _fill(path, ids)
            # Without a key: 401 everywhere.
            assert anon.request(method, url).status_code == 401, (method, path)
            if "{" not in path:
                continue  # collections: the other tenant's lists are checked below
            resp = b.request(method, url, json={} if method == "POST" else None)
            assert resp.status_code == 404, (method, path, resp.status_code, resp.text)
            walked += 1
        assert walked >= 8
        assert b.get("/v1/jobs").json()["items"] == []
        assert b.get("/v1/drive-logs").json()["items"] == []
    with service.client() as a:
        assert a.get(f"/v1/jobs/{job['id']}").status_code == 200


def test_every_route_caps_its_body(service: Service) -> None:
    big = b"{" + b" " * (2 << 20) + b"}"
    with service.client() as c:
        for method, path in _routes(service):
            if method != "POST" or path == "/v1/drive-logs":
                continue
            url = _fill(path, {"job_id": "job_0000000000000000"})
            resp = c.request(method, url, content=big, headers={"Content-Type": "application/json"})
            assert resp.status_code == 413, (path, resp.status_code)

            def chunks() -> Any:
                for _ in range(3):
                    yield b" " * (1 << 20)

            resp = c.request(method, url, content=chunks(),
                             headers={"Content-Type": "application/json"})  # fmt: skip
            assert resp.status_code == 413, (path, "chunked", resp.status_code)
        # Small bodies still get through to the route.
        ok = c.post("/v1/jobs", json={"drive_log_id": "log_0000000000000000"})
        assert ok.status_code == 422 and "drive_log_id" in ok.text


def test_webhook_urls_must_be_on_the_allow_list(
    service: Service, drive_log: dict[str, Any]
) -> None:
    with service.client() as c:
        for url in (
            "http://169.254.169.254/latest/meta-data",
            "http://localhost:6379/",
            "https://evil.example.com/hook",
            "http://127.0.0.1.evil.example/x",
        ):
            resp = c.post("/v1/jobs", json={"drive_log_id": drive_log["id"], "callback_url": url})
            assert resp.status_code == 422, (url, resp.text)
            assert "callback_url" in resp.text and "allow-list" in resp.text


def test_no_key_or_secret_reaches_the_logs(service: Service, drive_log: dict[str, Any]) -> None:
    with service.client() as c:
        secret = c.get("/v1/webhook-secret").json()["secret"]
        c.get("/v1/jobs", headers={"Authorization": "Bearer soac_deadbeef_notavalidsecret"})
        wait_state(c, start_job(c, drive_log["id"])["id"], ("succeeded", "failed"))
    text = service.log_path.read_text(errors="replace")
    for tenant, key in service.keys.items():
        assert key not in text, tenant
        # soac_<key id>_<secret>: the secret itself may hold underscores.
        assert key.split("_", 2)[2] not in text, tenant
    assert secret not in text and "whsec_" not in text
    assert "notavalidsecret" not in text
