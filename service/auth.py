"""API keys: created once by ``soac keys create``, stored as SHA-256 hashes, each bound to a
tenant; requests send ``Authorization: Bearer KEY``.

A key is ``soac_<key id>_<secret>``; the key id finds the stored hash without scanning, the
secret (256 random bits) makes a plain SHA-256 as safe as a slow hash would be for it.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import re
import secrets
from pathlib import Path

from pydantic import TypeAdapter

from service.records import ApiKeyRecord, TenantRecord, utcnow
from service.storage import Storage, locked, write_json_atomic

TENANT_PATTERN = re.compile(r"^[A-Za-z0-9._-]{1,64}$")
_KEYS = TypeAdapter(list[ApiKeyRecord])


class AuthError(Exception):
    pass


def _hash(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def new_webhook_secret() -> str:
    return "whsec_" + base64.b64encode(secrets.token_bytes(32)).decode()


def rotate_webhook_secret(storage: Storage, tenant: str) -> TenantRecord:
    """A new signing secret for ``tenant``; the old one keeps signing beside it for the
    overlap (``SOAC_WEBHOOK_ROTATION_OVERLAP_S``), as Standard Webhooks allows several
    signatures in one header."""

    def rotate(rec: TenantRecord) -> None:
        rec.previous_webhook_secret = rec.webhook_secret
        rec.webhook_secret = new_webhook_secret()
        rec.rotated_at = utcnow()

    return storage.update_tenant(tenant, rotate)


def read_keys(path: Path) -> list[ApiKeyRecord]:
    try:
        return _KEYS.validate_json(path.read_text())
    except FileNotFoundError:
        return []


def create_key(storage: Storage, tenant: str) -> str:
    """A new key for ``tenant`` (created if new); only its hash is stored."""
    if not TENANT_PATTERN.match(tenant) or tenant in (".", ".."):
        raise ValueError(f"tenant {tenant!r}: use 1 to 64 of [A-Za-z0-9._-]")
    storage.ensure_tenant(
        tenant, lambda: TenantRecord(tenant=tenant, webhook_secret=new_webhook_secret())
    )
    key_id = secrets.token_hex(6)
    key = f"soac_{key_id}_{secrets.token_urlsafe(32)}"
    path = storage.keys_file
    with locked(path):
        keys = read_keys(path)
        keys.append(ApiKeyRecord(key_id=key_id, tenant=tenant, sha256=_hash(key)))
        write_json_atomic(path, json.dumps(_KEYS.dump_python(keys, mode="json"), indent=2))
    return key


def revoke_key(storage: Storage, key_id: str) -> ApiKeyRecord:
    """Remove the key ``key_id`` (the part after ``soac_`` that ``soac keys list`` shows);
    the API refuses it as soon as it sees ``keys.json`` change."""
    path = storage.keys_file
    with locked(path):
        keys = read_keys(path)
        gone = [k for k in keys if k.key_id == key_id]
        if not gone:
            raise KeyError(f"no API key with id {key_id!r}")
        kept = [k for k in keys if k.key_id != key_id]
        write_json_atomic(path, json.dumps(_KEYS.dump_python(kept, mode="json"), indent=2))
    return gone[0]


class KeyRing:
    """The stored keys, re-read when ``keys.json`` changes (keys made while serving work)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._stamp: tuple[int, int] | None = None
        self._by_id: dict[str, ApiKeyRecord] = {}

    def _refresh(self) -> None:
        try:
            st = self.path.stat()
            stamp = (st.st_mtime_ns, st.st_size)
        except FileNotFoundError:
            stamp = (0, 0)
        if stamp != self._stamp:
            self._by_id = {k.key_id: k for k in read_keys(self.path)}
            self._stamp = stamp

    def tenant_of(self, key: str) -> str:
        parts = key.split("_")
        if len(parts) < 3 or parts[0] != "soac":
            raise AuthError("malformed API key")
        self._refresh()
        rec = self._by_id.get(parts[1])
        if rec is None or not hmac.compare_digest(rec.sha256, _hash(key)):
            raise AuthError("unknown API key")
        return rec.tenant
