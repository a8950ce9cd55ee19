"""``Idempotency-Key`` on uploads: a client that retries an upload cut off by a proxy gets
the log its first attempt stored, not a second copy.

The key is claimed once the body is in (its digest, with the request's options, is what a
retry must match) and names the log id the upload will be stored under; a refused upload
gives the key up, so a corrected retry with the same key goes through.
"""

from __future__ import annotations

import hashlib
import json

from redis import Redis


class KeyReused(ValueError):
    """The key was used before with another body or other options."""


def _key(tenant: str, idempotency_key: str) -> str:
    return f"soac:idem-upload:{tenant}:{hashlib.sha256(idempotency_key.encode()).hexdigest()}"


def request_digest(body_sha256: str, options: object) -> str:
    return hashlib.sha256(
        f"{body_sha256}:{json.dumps(options, sort_keys=True)}".encode()
    ).hexdigest()


def claim(
    conn: Redis, tenant: str, idempotency_key: str, digest: str, log_id: str, ttl_s: int
) -> str | None:
    """``None`` when this request now owns the key (and will store ``log_id``); else the
    log id of the earlier request with the same key and digest. Raises :class:`KeyReused`."""
    key = _key(tenant, idempotency_key)
    mine = json.dumps({"digest": digest, "log_id": log_id})
    if conn.set(key, mine, nx=True, ex=ttl_s):
        return None
    earlier = json.loads(conn.get(key) or b"{}")
    if earlier.get("digest") != digest:
        raise KeyReused("Idempotency-Key was used before with a different upload")
    return str(earlier["log_id"])


def give_up(conn: Redis, tenant: str, idempotency_key: str, log_id: str) -> None:
    """Free the key after a refused upload, if it is still this request's."""
    key = _key(tenant, idempotency_key)
    held = conn.get(key)
    if held is not None and json.loads(held).get("log_id") == log_id:
        conn.delete(key)
