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
