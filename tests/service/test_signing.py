"""Standard Webhooks signatures: the sender against an independent HMAC, the verifier."""

from __future__ import annotations

import time

from service.settings import ServiceSettings
from service.webhooks import backoff_s, sign, verify


def test_matches_an_independent_hmac() -> None:
    import base64
    import hashlib
    import hmac

    secret = "whsec_" + base64.b64encode(b"k" * 32).decode()
    body = b'{"type":"job.succeeded"}'
    expected = base64.b64encode(
        hmac.new(b"k" * 32, b"msg_1.1700000000." + body, hashlib.sha256).digest()
    ).decode()
    assert sign(secret, "msg_1", 1700000000, body) == f"v1,{expected}"


# The Standard Webhooks specification's published example (also Svix's).
VECTOR_SECRET = "whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw"
VECTOR_ID = "msg_p5jXN8AQM9LWM0D4loKWxJek"
VECTOR_TS = 1614265330
VECTOR_BODY = b'{"test": 2432232314}'
VECTOR_SIGNATURE = "v1,g0hM9SsE+OTPJTGt/tmIKtSyZlE3uFJELVlNIOLJ1OE="


def test_signs_the_specifications_test_vector() -> None:
    assert sign(VECTOR_SECRET, VECTOR_ID, VECTOR_TS, VECTOR_BODY) == VECTOR_SIGNATURE
    headers = {
        "webhook-id": VECTOR_ID,
        "webhook-timestamp": str(VECTOR_TS),
        "webhook-signature": VECTOR_SIGNATURE,
    }
    # Five years old: refused as stale unless the tolerance reaches back to it.
    assert not verify(VECTOR_SECRET, headers, VECTOR_BODY)
    assert verify(VECTOR_SECRET, headers, VECTOR_BODY, tolerance_s=time.time())
    assert not verify(VECTOR_SECRET, headers, b'{"test": 2432232315}', tolerance_s=time.time())


def test_the_standardwebhooks_package_verifies_what_we_sign() -> None:
    from datetime import UTC, datetime

    from standardwebhooks.webhooks import Webhook, WebhookVerificationError

    lib = Webhook(VECTOR_SECRET)
    assert lib.sign(VECTOR_ID, datetime.fromtimestamp(VECTOR_TS, UTC), VECTOR_BODY) == (
        sign(VECTOR_SECRET, VECTOR_ID, VECTOR_TS, VECTOR_BODY)
    )
    now = int(time.time())
    body = b'{"type":"job.succeeded","data":{"job_id":"job_1"}}'
    headers = {
        "webhook-id": "msg_1",
        "webhook-timestamp": str(now),
        "webhook-signature": sign(VECTOR_SECRET, "msg_1", now, body),
    }
    assert lib.verify(body, headers)["data"]["job_id"] == "job_1"
    try:
        lib.verify(body.replace(b"job_1", b"job_2"), headers)
    except WebhookVerificationError:
        pass
    else:
        raise AssertionError("a tampered body verified")


def test_verify_accepts_good_and_refuses_tampered_or_stale() -> None:
    secret = "whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw"
    body = b'{"a":1}'
    now = int(time.time())
    headers = {
        "webhook-id": "msg_x",
        "webhook-timestamp": str(now),
        "webhook-signature": sign(secret, "msg_x", now, body),
    }
    assert verify(secret, headers, body)
    assert not verify(secret, headers, b'{"a":2}')
    assert not verify(secret, {**headers, "webhook-id": "msg_y"}, body)
    other = "whsec_" + "A" * 44
    assert not verify(other, headers, body)
    stale = now - 3600
    old = {**headers, "webhook-timestamp": str(stale),
           "webhook-signature": sign(secret, "msg_x", stale, body)}  # fmt: skip
    assert not verify(secret, old, body)
    # Several signatures (key rotation) are space separated; any valid one is enough.
    rotated = {**headers, "webhook-signature": "v1,bm9wZQ== " + headers["webhook-signature"]}
    assert verify(secret, rotated, body)
    assert not verify(secret, {}, body)


def test_backoff_doubles_up_to_the_cap() -> None:
    s = ServiceSettings(webhook_backoff_s=2.0, webhook_backoff_max_s=10.0)
    assert [backoff_s(s, n) for n in range(1, 6)] == [2.0, 4.0, 8.0, 10.0, 10.0]
