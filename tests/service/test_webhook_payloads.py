"""What a webhook says and to whom: its body, ids, receiver key, allow-list and secrets."""

from __future__ import annotations

import hashlib
import json
import time
from datetime import timedelta

import pytest

from service import webhooks
from service.records import JobRecord, JobRequestRecord, JobState, TenantRecord, utcnow
from service.webhooks import host_allowed, sign, signing_secrets, verify

SECRET = "whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw"


def _record(**kw: object) -> JobRecord:
    base: dict[str, object] = {
        "id": "job_42",
        "tenant": "acme",
        "drive_log_id": "log_7",
        "vehicle_id": "veh-1",
        "request": JobRequestRecord(drive_log_id="log_7", callback_url="https://h.example/x"),
        "state": JobState.failed,
        "error": "out of memory",
    }
    return JobRecord(**{**base, **kw})  # type: ignore[arg-type]


def test_event_body_is_compact_json_with_every_field() -> None:
    before = utcnow()
    body = webhooks.event_body(_record(), "job.failed", "https://api.example")
    assert b" " not in body.replace(b"out of memory", b"")
    payload = json.loads(body)
    assert payload["type"] == "job.failed"
    assert before <= type(before).fromisoformat(payload["timestamp"]) <= utcnow()
    assert payload["data"] == {
        "job_id": "job_42",
        "state": "failed",
        "drive_log_id": "log_7",
        "vehicle_id": "veh-1",
        "error": "out of memory",
        "result_url": "https://api.example/v1/jobs/job_42/result",
        "verdict": None,
        "sensor_verdicts": {},
    }
    assert sorted(payload) == ["data", "timestamp", "type"]
    relative = json.loads(webhooks.event_body(_record(), "job.failed"))
    assert relative["data"]["result_url"] == "/v1/jobs/job_42/result"


def test_delivery_ids_are_one_per_tenant_job_and_event() -> None:
    rec = _record()
    digest = hashlib.sha256(b"acme:job_42:job.failed").hexdigest()
    assert webhooks.delivery_id_of(rec, "job.failed") == "msg_" + digest[:24]
    ids = {
        webhooks.delivery_id_of(rec, "job.failed"),
        webhooks.delivery_id_of(rec, "job.succeeded"),
        webhooks.delivery_id_of(_record(tenant="other"), "job.failed"),
        webhooks.delivery_id_of(_record(id="job_43"), "job.failed"),
    }
    assert len(ids) == 4
    assert webhooks.delivery_key("msg_1") == "soac:webhook:msg_1"


def test_a_receiver_is_its_scheme_host_and_port() -> None:
    assert webhooks._receiver("https://h.example:8443/a/b?c=1") == "https://h.example:8443"
    assert webhooks._receiver("http://h.example/x") == "http://h.example"
    assert webhooks._receiver("https://h.example/x") != webhooks._receiver("http://h.example/x")


@pytest.mark.parametrize(
    ("url", "allowed", "ok"),
    [
        ("https://hooks.example.com/x", ["hooks.example.com"], True),
        ("https://HOOKS.example.com./x", ["hooks.EXAMPLE.com."], True),
        ("https://other.example.com/x", ["hooks.example.com"], False),
        ("https://a.example.com/x", ["*.example.com"], True),
        ("https://a.b.example.com/x", ["*.Example.com"], True),
        ("https://example.com/x", ["*.example.com"], False),
        ("https://evilexample.com/x", ["*.example.com"], False),
        ("https://hooks.example.com.evil.net/x", ["hooks.example.com"], False),
        ("https://a.example.com/x", ["other.net", "*.example.com"], True),
        ("https://a.example.com/x", [], False),
        ("/no/host", ["*.example.com"], False),
    ],
)
def test_host_allow_list(url: str, allowed: list[str], ok: bool) -> None:
    assert host_allowed(url, allowed) is ok


def _tenant(previous: str | None, rotated_ago_s: float | None) -> TenantRecord:
    rotated = None if rotated_ago_s is None else utcnow() - timedelta(seconds=rotated_ago_s)
    return TenantRecord(
        tenant="acme", webhook_secret="whsec_new", previous_webhook_secret=previous,
        rotated_at=rotated,
    )  # fmt: skip


def test_signing_secrets_overlap_after_a_rotation() -> None:
    assert signing_secrets(_tenant(None, None), 3600) == ["whsec_new"]
    assert signing_secrets(_tenant("whsec_old", 10), 3600) == ["whsec_new", "whsec_old"]
    assert signing_secrets(_tenant("whsec_old", 4000), 3600) == ["whsec_new"]
    assert signing_secrets(_tenant("whsec_old", None), 3600) == ["whsec_new"]
    assert signing_secrets(_tenant(None, 10), 3600) == ["whsec_new"]


def _headers(ts: int, body: bytes = b"{}", msg_id: str = "msg_x") -> dict[str, str]:
    return {
        "Webhook-Id": msg_id,
        "WEBHOOK-TIMESTAMP": str(ts),
        "webhook-signature": sign(SECRET, msg_id, ts, body),
    }


def test_verify_reads_headers_in_any_case_and_checks_the_window() -> None:
    now = int(time.time())
    assert verify(SECRET, _headers(now), b"{}")
    assert verify(SECRET, _headers(now - 250), b"{}")
    assert not verify(SECRET, _headers(now - 400), b"{}")
    assert not verify(SECRET, _headers(now + 400), b"{}")
    assert verify(SECRET, _headers(now - 550), b"{}", tolerance_s=600)
    assert not verify(SECRET, _headers(now - 100), b"{}", tolerance_s=10)


@pytest.mark.parametrize("drop", ["Webhook-Id", "WEBHOOK-TIMESTAMP", "webhook-signature"])
def test_verify_refuses_a_delivery_missing_a_header(drop: str) -> None:
    headers = _headers(int(time.time()))
    del headers[drop]
    assert verify(SECRET, headers, b"{}") is False


def test_verify_refuses_a_timestamp_that_is_not_a_number() -> None:
    headers = {**_headers(int(time.time())), "WEBHOOK-TIMESTAMP": "soon"}
    assert verify(SECRET, headers, b"{}") is False


def test_sign_takes_the_secret_with_or_without_its_prefix() -> None:
    assert sign(SECRET, "m", 1, b"x") == sign(SECRET.removeprefix("whsec_"), "m", 1, b"x")
    assert sign(SECRET, "m", 1, b"x") != sign(SECRET, "m", 2, b"x")
    assert sign(SECRET, "m", 1, b"x") != sign(SECRET, "n", 1, b"x")


def test_verify_accepts_up_to_the_tolerance_and_not_a_second_more(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    now = 1_700_000_000
    monkeypatch.setattr(webhooks.time, "time", lambda: float(now))
    for ts, ok in [(now - 300, True), (now + 300, True), (now - 301, False), (now + 301, False)]:
        assert verify(SECRET, _headers(ts), b"{}") is ok, ts
