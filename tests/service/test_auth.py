"""API keys and webhook secrets in-process: what is stored, what a key must look like, what
revoking and rotating change."""

from __future__ import annotations

import base64
import hashlib
import json
import os
import re
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from pydantic import ValidationError

from service.auth import (
    AuthError,
    KeyRing,
    create_key,
    new_webhook_secret,
    read_keys,
    revoke_key,
    rotate_webhook_secret,
)
from service.records import ApiKeyRecord
from service.storage import Storage

KEY_SHAPE = re.compile(r"^soac_([0-9a-f]{12})_([A-Za-z0-9_-]{43})$")


def _store_key(st: Storage, key_id: str, tenant: str, key: str) -> None:
    """A keys.json holding one key of a chosen shape (a generated key's secret is random)."""
    rec = ApiKeyRecord(
        key_id=key_id, tenant=tenant, sha256=hashlib.sha256(key.encode()).hexdigest()
    )
    st.keys_file.write_text(json.dumps([rec.model_dump(mode="json")]))


def test_a_key_is_stored_as_its_sha256_only(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    key = create_key(st, "acme")
    m = KEY_SHAPE.match(key)
    assert m, key
    (rec,) = read_keys(st.keys_file)
    assert rec.key_id == m.group(1) and rec.tenant == "acme"
    assert rec.sha256 == hashlib.sha256(key.encode()).hexdigest()
    assert m.group(2) not in st.keys_file.read_text()
    assert (tmp_path / "keys.json.lock").exists()


def test_keys_accumulate_and_a_tenant_is_created_once(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    create_key(st, "acme")
    secret = st.tenant("acme").webhook_secret
    create_key(st, "acme")
    create_key(st, "beta")
    assert [k.tenant for k in read_keys(st.keys_file)] == ["acme", "acme", "beta"]
    assert len({k.key_id for k in read_keys(st.keys_file)}) == 3
    # A second key does not replace the tenant's signing secret.
    assert st.tenant("acme").webhook_secret == secret
    assert st.tenant("beta").webhook_secret != secret


@pytest.mark.parametrize("tenant", [".", "..", "", "x" * 65, "a b", "a/b", "é"])
def test_a_tenant_name_that_could_not_be_a_file_is_refused(tmp_path: Path, tenant: str) -> None:
    st = Storage(tmp_path)
    with pytest.raises(ValueError, match="1 to 64"):
        create_key(st, tenant)
    assert read_keys(st.keys_file) == []


@pytest.mark.parametrize("tenant", ["x" * 64, "a", "A.b_c-9", "..."])
def test_every_tenant_name_the_pattern_allows_gets_a_key(tmp_path: Path, tenant: str) -> None:
    st = Storage(tmp_path)
    key = create_key(st, tenant)
    assert KeyRing(st.keys_file).tenant_of(key) == tenant


def test_no_keys_file_means_no_keys(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    assert read_keys(st.keys_file) == []
    with pytest.raises(AuthError, match=r"^unknown API key$"):
        KeyRing(st.keys_file).tenant_of("soac_abc_def")


def test_a_corrupt_keys_file_is_an_error_not_an_empty_ring(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    st.keys_file.write_text('[{"key_id": "x"}]')
    with pytest.raises(ValidationError):
        read_keys(st.keys_file)


@pytest.mark.parametrize(
    "key",
    ["", "soac", "soac_abc123", "soac-abc123-secret", "saoc_abc123_secret", "abc123_secret_x"],
)
def test_a_key_not_of_the_form_soac_id_secret_is_malformed(tmp_path: Path, key: str) -> None:
    st = Storage(tmp_path)
    _store_key(st, "abc123", "acme", "soac_abc123_secret")
    with pytest.raises(AuthError, match=r"^malformed API key$"):
        KeyRing(st.keys_file).tenant_of(key)


def test_a_secret_may_hold_underscores(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    ring = KeyRing(st.keys_file)
    _store_key(st, "abc123", "acme", "soac_abc123_secret")
    assert ring.tenant_of("soac_abc123_secret") == "acme"
    _store_key(st, "abc124", "beta", "soac_abc124_sec_r_et")
    assert ring.tenant_of("soac_abc124_sec_r_et") == "beta"
    # The whole key is hashed, not its secret part alone.
    with pytest.raises(AuthError, match=r"^unknown API key$"):
        ring.tenant_of("soac_abc124_sec_r")


def test_a_known_id_with_another_secret_is_unknown(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    key = create_key(st, "acme")
    key_id = KEY_SHAPE.match(key).group(1)  # type: ignore[union-attr]
    ring = KeyRing(st.keys_file)
    with pytest.raises(AuthError, match=r"^unknown API key$"):
        ring.tenant_of(f"soac_{key_id}_{'A' * 43}")
    with pytest.raises(AuthError, match=r"^unknown API key$"):
        ring.tenant_of(f"soac_{'0' * 12}_{key.split('_', 2)[2]}")


def test_the_ring_sees_new_and_revoked_keys_while_serving(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    ring = KeyRing(st.keys_file)
    first = create_key(st, "acme")
    assert ring.tenant_of(first) == "acme"
    second = create_key(st, "beta")
    assert ring.tenant_of(second) == "beta"
    gone = revoke_key(st, KEY_SHAPE.match(first).group(1))  # type: ignore[union-attr]
    assert gone.tenant == "acme"
    with pytest.raises(AuthError):
        ring.tenant_of(first)
    assert ring.tenant_of(second) == "beta"
    assert [k.tenant for k in read_keys(st.keys_file)] == ["beta"]
    # keys.json stays as an operator reads it, indented, after a revoke as after a create.
    stored = json.loads(st.keys_file.read_text())
    assert st.keys_file.read_text() == json.dumps(stored, indent=2)
    create_key(st, "gamma")
    stored = json.loads(st.keys_file.read_text())
    assert st.keys_file.read_text() == json.dumps(stored, indent=2) and len(stored) == 2


def test_the_ring_reads_keys_json_only_when_it_changes(tmp_path: Path) -> None:
    """Every request asks the ring; it re-reads the file when its time or size changes."""
    st = Storage(tmp_path)
    key = create_key(st, "acme")
    ring = KeyRing(st.keys_file)
    assert ring.tenant_of(key) == "acme"
    before = st.keys_file.stat()
    text = st.keys_file.read_text()
    st.keys_file.write_text("x" * len(text))  # unreadable, same size, same time
    os.utime(st.keys_file, ns=(before.st_atime_ns, before.st_mtime_ns))
    assert ring.tenant_of(key) == "acme"
    os.utime(st.keys_file, ns=(before.st_atime_ns, before.st_mtime_ns + 1))
    with pytest.raises(ValueError):
        ring.tenant_of(key)


def test_revoking_an_unknown_id_changes_nothing(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    key = create_key(st, "acme")
    before = st.keys_file.read_text()
    with pytest.raises(KeyError, match="no API key with id 'nope'"):
        revoke_key(st, "nope")
    assert st.keys_file.read_text() == before
    assert KeyRing(st.keys_file).tenant_of(key) == "acme"


def test_a_webhook_secret_is_32_random_bytes() -> None:
    secrets = {new_webhook_secret() for _ in range(5)}
    assert len(secrets) == 5
    for s in secrets:
        assert s.startswith("whsec_")
        assert len(base64.b64decode(s.removeprefix("whsec_"), validate=True)) == 32


def test_rotation_keeps_the_old_secret_beside_the_new(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    create_key(st, "acme")
    old = st.tenant("acme").webhook_secret
    before = datetime.now(UTC)
    rec = rotate_webhook_secret(st, "acme")
    assert rec.previous_webhook_secret == old
    assert rec.webhook_secret.startswith("whsec_") and rec.webhook_secret != old
    assert rec.rotated_at is not None
    assert before <= rec.rotated_at <= datetime.now(UTC) + timedelta(seconds=1)
    assert st.tenant("acme") == rec
    again = rotate_webhook_secret(st, "acme")
    assert again.previous_webhook_secret == rec.webhook_secret
