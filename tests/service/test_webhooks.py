"""Webhooks reach the test's own receiver, signed per Standard Webhooks, retried on failure."""

from __future__ import annotations

import base64
import hashlib
import hmac
import itertools
import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import pytest

from service.redis_server import free_port
from tests.service.conftest import Service, start_job, wait_state

pytestmark = pytest.mark.slow


class Receiver:
    """Answers 503 to the first ``fail_first`` deliveries, then 204, each after ``delay_s``;
    keeps all of them, and the most it held at once."""

    def __init__(self, fail_first: int, delay_s: float = 0.0) -> None:
        self.fail_first = fail_first
        self.delay_s = delay_s
        self.deliveries: list[tuple[dict[str, str], bytes, float]] = []
        self.open = self.most = 0
        lock = threading.Lock()
        receiver = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                body = self.rfile.read(int(self.headers["Content-Length"]))
                with lock:
                    receiver.open += 1
                    receiver.most = max(receiver.most, receiver.open)
                time.sleep(receiver.delay_s)
                with lock:
                    receiver.open -= 1
                    receiver.deliveries.append(
                        ({k.lower(): v for k, v in self.headers.items()}, body, time.time())
                    )
                    failing = len(receiver.deliveries) <= receiver.fail_first
                self.send_response(503 if failing else 204)
                self.send_header("Content-Length", "0")
                self.end_headers()

            def log_message(self, *args: object) -> None:
                pass

        self.port = free_port()
        self.server = ThreadingHTTPServer(("127.0.0.1", self.port), Handler)
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/hooks/soac"

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


def standard_webhooks_ok(secret: str, headers: dict[str, str], body: bytes) -> bool:
    """The receiver's side of the scheme, written from its text, not from our sender."""
    key = base64.b64decode(secret.split("_", 1)[1])
    signed = f"{headers['webhook-id']}.{headers['webhook-timestamp']}.{body.decode()}"
    expected = base64.b64encode(hmac.new(key, signed.encode(), hashlib.sha256).digest()).decode()
    versions = [s.split(",", 1) for s in headers["webhook-signature"].split(" ")]
    fresh = abs(time.time() - int(headers["webhook-timestamp"])) < 300
    return fresh and any(v == "v1" and hmac.compare_digest(sig, expected) for v, sig in versions)


def test_success_webhook_is_signed_and_retried(service: Service, drive_log: dict[str, Any]) -> None:
    receiver = Receiver(fail_first=2)
    try:
        with service.client() as c:
            secret = c.get("/v1/webhook-secret").json()["secret"]
            job = start_job(c, drive_log["id"], callback_url=receiver.url)
            assert wait_state(c, job["id"], ("succeeded", "failed"))["state"] == "succeeded"
            deadline = time.monotonic() + 30
            while len(receiver.deliveries) < 3:
                assert time.monotonic() < deadline, receiver.deliveries
                time.sleep(0.1)
            deadline = time.monotonic() + 10
            while True:
                hooks = c.get(f"/v1/jobs/{job['id']}").json()["webhooks"]
                if hooks and hooks[0]["delivered"]:
                    break
                assert time.monotonic() < deadline, hooks
                time.sleep(0.1)
        assert hooks[0]["attempts"] == 3 and hooks[0]["last_status"] == 204
        ids = {h["webhook-id"] for h, _, _ in receiver.deliveries}
        assert len(ids) == 1 and ids == {hooks[0]["delivery_id"]}
        from standardwebhooks.webhooks import Webhook

        for headers, body, _ in receiver.deliveries:
            assert standard_webhooks_ok(secret, headers, body)
            assert Webhook(secret).verify(body, headers)["data"]["job_id"] == job["id"]
            assert not standard_webhooks_ok(secret, headers, body.replace(b"succeeded", b"failed"))
            payload = json.loads(body)
            assert payload["type"] == "job.succeeded"
            assert payload["data"]["job_id"] == job["id"]
            assert payload["data"]["state"] == "succeeded"
            # The verdict travels with the event, so a fleet system can act without polling.
            assert payload["data"]["verdict"] in ("ok", "review", "unreliable")
            assert payload["data"]["sensor_verdicts"]["cam_front"] == "ok"
            assert set(payload["data"]["sensor_verdicts"]) == {
                "cam_front",
                "cam_front_left",
                "cam_front_right",
                "lidar_top",
            }
        times = [t for _, _, t in receiver.deliveries]
        gaps = [b - a for a, b in itertools.pairwise(times)]
        # Back-off of 0.3 s doubling (the tests' setting): each gap at least its delay.
        assert gaps[0] >= 0.29 and gaps[1] >= 0.59, gaps
    finally:
        receiver.close()


def test_failure_webhook(service: Service, drive_log: dict[str, Any], log_archive) -> None:
    from tests.service.conftest import upload

    receiver = Receiver(fail_first=0)
    try:
        with service.client() as c:
            log = upload(c, log_archive)
            # The log's images vanish from storage before the job runs: the job must fail,
            # and say so to the webhook.
            for png in (service.storage.drive_log_root(log["id"]) / "sensors").rglob("*.png"):
                png.unlink()
            job = start_job(c, log["id"], callback_url=receiver.url)
            done = wait_state(c, job["id"], ("succeeded", "failed"))
            assert done["state"] == "failed"
            assert done["error"]
            assert done["attempts"] == 2  # one retry, as configured for the tests
            deadline = time.monotonic() + 20
            while not receiver.deliveries:
                assert time.monotonic() < deadline
                time.sleep(0.1)
        headers, body, _ = receiver.deliveries[0]
        assert standard_webhooks_ok(c_secret(service), headers, body)
        payload = json.loads(body)
        assert payload["type"] == "job.failed" and payload["data"]["error"]
        assert len(receiver.deliveries) == 1
    finally:
        receiver.close()


def c_secret(service: Service) -> str:
    with service.client() as c:
        return c.get("/v1/webhook-secret").json()["secret"]


def test_a_tenant_rotates_its_webhook_secret(service: Service) -> None:
    with service.client("other") as c:
        old = c.get("/v1/webhook-secret").json()["secret"]
        resp = c.post("/v1/webhook-secret:rotate")
        assert resp.status_code == 200, resp.text
        new = resp.json()["secret"]
        assert new.startswith("whsec_") and new != old
        assert c.get("/v1/webhook-secret").json()["secret"] == new
    # The other tenant's secret is untouched.
    with service.client() as c:
        assert c.get("/v1/webhook-secret").json()["secret"] not in (old, new)
