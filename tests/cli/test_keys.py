"""``soac keys create``, ``list``, ``revoke`` and ``webhook-secret`` as an operator runs them."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from service.auth import AuthError, KeyRing
from service.storage import Storage
from soac.cli.main import main


def _create(capsys: pytest.CaptureFixture[str], tenant: str, data: Path) -> str:
    assert main(["keys", "create", tenant, "--data-dir", str(data)]) == 0
    out = capsys.readouterr()
    assert "shown once" in out.err
    return out.out.strip()


def test_create_prints_a_key_that_authenticates_and_keeps_only_its_hash(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    first = _create(capsys, "fleet-a", tmp_path)
    second = _create(capsys, "fleet-a", tmp_path)
    other = _create(capsys, "fleet-b", tmp_path)
    assert len({first, second, other}) == 3 and first.startswith("soac_")
    storage = Storage(tmp_path)
    ring = KeyRing(storage.keys_file)
    assert [ring.tenant_of(k) for k in (first, second, other)] == ["fleet-a", "fleet-a", "fleet-b"]
    with pytest.raises(AuthError):
        ring.tenant_of(first + "x")
    stored = storage.keys_file.read_text()
    assert first not in stored and hashlib.sha256(first.encode()).hexdigest() in stored


def test_webhook_secret_is_the_tenants_and_stays_put(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _create(capsys, "fleet-a", tmp_path)
    assert main(["keys", "webhook-secret", "fleet-a", "--data-dir", str(tmp_path)]) == 0
    secret = capsys.readouterr().out.strip()
    assert (
        secret.startswith("whsec_") and secret == Storage(tmp_path).tenant("fleet-a").webhook_secret
    )
    # Another key for the same tenant leaves its signing secret as it was.
    _create(capsys, "fleet-a", tmp_path)
    assert main(["keys", "webhook-secret", "fleet-a", "--data-dir", str(tmp_path)]) == 0
    assert capsys.readouterr().out.strip() == secret


def test_bad_tenants_are_refused_clearly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["keys", "create", "no spaces", "--data-dir", str(tmp_path)]) == 1
    assert "no spaces" in capsys.readouterr().err
    assert main(["keys", "webhook-secret", "nobody", "--data-dir", str(tmp_path)]) == 1
    assert "create a key for it first" in capsys.readouterr().err


def test_list_shows_ids_not_secrets_and_revoke_refuses_the_key_at_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    first = _create(capsys, "fleet-a", tmp_path)
    second = _create(capsys, "fleet-a", tmp_path)
    ring = KeyRing(Storage(tmp_path).keys_file)
    assert ring.tenant_of(first) == "fleet-a"  # loaded before the revoke, as a server's is
    first_id = first.split("_")[1]

    assert main(["keys", "list", "--data-dir", str(tmp_path)]) == 0
    listed = capsys.readouterr().out
    assert first_id in listed and second.split("_")[1] in listed and "fleet-a" in listed
    assert first.split("_", 2)[2] not in listed and second.split("_", 2)[2] not in listed

    assert main(["keys", "revoke", first_id, "--data-dir", str(tmp_path)]) == 0
    assert f"revoked key {first_id} of tenant fleet-a" in capsys.readouterr().err
    with pytest.raises(AuthError):
        ring.tenant_of(first)
    assert ring.tenant_of(second) == "fleet-a"

    assert main(["keys", "revoke", first_id, "--data-dir", str(tmp_path)]) != 0
    assert f"no API key with id '{first_id}'" in capsys.readouterr().err


def test_rotate_webhook_secret_prints_the_new_one_and_keeps_the_old_beside_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _create(capsys, "fleet-a", tmp_path)
    old = Storage(tmp_path).tenant("fleet-a").webhook_secret
    assert main(["keys", "rotate-webhook-secret", "fleet-a", "--data-dir", str(tmp_path)]) == 0
    out = capsys.readouterr()
    new = out.out.strip()
    assert new.startswith("whsec_") and new != old and "24 h" in out.err
    rec = Storage(tmp_path).tenant("fleet-a")
    assert rec.webhook_secret == new and rec.previous_webhook_secret == old
    assert main(["keys", "rotate-webhook-secret", "nobody", "--data-dir", str(tmp_path)]) != 0
