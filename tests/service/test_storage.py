"""Storage: tenant-scoped records, ids that cannot walk out, atomic updates."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest

from service.auth import AuthError, KeyRing, create_key, read_keys
from service.records import JobRecord, JobRequestRecord, JobState
from service.storage import NotFound, Storage


def _job(job_id: str, tenant: str = "acme") -> JobRecord:
    return JobRecord(
        id=job_id,
        tenant=tenant,
        drive_log_id="log_1",
        vehicle_id="veh-1",
        request=JobRequestRecord(drive_log_id="log_1"),
    )


def test_jobs_are_scoped_to_their_tenant(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    st.create_job(_job("job_a"))
    assert st.job("job_a", "acme").id == "job_a"
    with pytest.raises(NotFound):
        st.job("job_a", "other")
    assert [j.id for j in st.jobs("other")] == []
    with pytest.raises(FileExistsError):
        st.create_job(_job("job_a"))


@pytest.mark.parametrize("bad", ["..", "../x", "a/b", "", "x" * 65, "a b"])
def test_ids_cannot_name_paths(tmp_path: Path, bad: str) -> None:
    st = Storage(tmp_path)
    with pytest.raises(NotFound):
        st.job(bad)
    with pytest.raises(NotFound):
        st.drive_log_dir(bad)


def test_concurrent_updates_are_not_lost(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    st.create_job(_job("job_c"))

    def bump() -> None:
        for _ in range(25):
            st.update_job("job_c", lambda r: setattr(r, "attempts", r.attempts + 1))

    threads = [threading.Thread(target=bump) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    rec = st.job("job_c")
    assert rec.attempts == 100 and rec.state is JobState.queued
    assert not list((tmp_path / "jobs" / "job_c").glob(".job.json.*"))


def test_keys_are_stored_hashed_and_resolve_to_their_tenant(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    ring = KeyRing(st.keys_file)
    key_a = create_key(st, "acme")
    key_b = create_key(st, "beta")
    assert key_a not in st.keys_file.read_text()
    assert [k.tenant for k in read_keys(st.keys_file)] == ["acme", "beta"]
    assert ring.tenant_of(key_a) == "acme"
    assert ring.tenant_of(key_b) == "beta"
    key_c = create_key(st, "acme")  # made while "serving": the ring re-reads the file
    assert ring.tenant_of(key_c) == "acme"
    for bad in ("nope", key_a[:-1] + ("A" if key_a[-1] != "A" else "B"), "soac_zz_top"):
        with pytest.raises(AuthError):
            ring.tenant_of(bad)
    assert st.tenant("acme").webhook_secret.startswith("whsec_")
    with pytest.raises(ValueError, match="tenant"):
        create_key(st, "../evil")


@pytest.mark.parametrize("vehicle_id", [".", "..", "...", ".hidden"])
def test_every_vehicle_id_the_format_allows_is_stored_inside_its_tenant(
    tmp_path: Path, vehicle_id: str
) -> None:
    st = Storage(tmp_path)
    st.update_vehicle("acme", vehicle_id, lambda v: v.history.clear())
    folder = tmp_path / "vehicles" / "acme"
    assert [p.parent for p in folder.iterdir() if p.suffix == ".json"] == [folder]
    assert st.vehicle("acme", vehicle_id).vehicle_id == vehicle_id
    # Distinct ids keep distinct files: "." and ".." are not one vehicle.
    other = "." if vehicle_id != "." else ".."
    assert st.vehicle_path("acme", other) != st.vehicle_path("acme", vehicle_id)
    with pytest.raises(NotFound):
        st.vehicle_path("acme", "../acme")


def test_staging_left_by_unfinished_uploads_is_swept(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    old = st.uploads_dir / "upload-old"
    fresh = st.uploads_dir / "upload-fresh"
    for folder in (old, fresh):
        folder.mkdir()
        (folder / "archive.part").write_bytes(b"x" * 10)
    day_ago = time.time() - 2 * 24 * 3600
    os.utime(old, (day_ago, day_ago))
    assert st.sweep_uploads(24 * 3600) == [old]
    assert not old.exists() and (fresh / "archive.part").exists()
