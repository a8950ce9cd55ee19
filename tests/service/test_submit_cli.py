"""``soac submit LOG --wait`` and the Python client against the running service."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from soac.client import ServiceError, SoacClient
from tests.service.conftest import LONG, TINY, Service

pytestmark = pytest.mark.slow


def test_submit_wait_downloads_result_and_previews(
    service: Service, log_archive: Path, tmp_path: Path
) -> None:
    config = tmp_path / "tiny.json"
    config.write_text(__import__("json").dumps(TINY))
    env = {**os.environ, "SOAC_URL": service.url, "SOAC_API_KEY": service.keys["acme"]}
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "soac.cli.main", "submit", str(log_archive), "--preset", "paper",
         "--config", str(config), "--wait", "--out", str(out)],
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "succeeded" in proc.stdout
    assert "lidar_top" in proc.stdout
    assert (out / "result.json").is_file()
    assert sorted(p.name for p in out.glob("preview_*.png")) == [
        "preview_cam_front.png",
        "preview_cam_front_left.png",
        "preview_cam_front_right.png",
    ]


def test_client_reports_service_errors(service: Service, tmp_path: Path) -> None:
    bad = tmp_path / "bad.tar.gz"
    bad.write_bytes(b"\x1f\x8b not really gzip")
    with SoacClient(service.url, service.keys["acme"]) as c:
        with pytest.raises(ServiceError) as info:
            c.upload(bad)
        assert info.value.status == 422
        assert "archive" in str(info.value)
    with SoacClient(service.url, "soac_x_y") as c, pytest.raises(ServiceError) as info:
        c.job("job_0")
    assert info.value.status == 401


def test_submit_without_key_fails_clearly(log_archive: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "SOAC_API_KEY"}
    proc = subprocess.run(
        [sys.executable, "-m", "soac.cli.main", "submit", str(log_archive)],
        env=env, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 1
    assert "SOAC_API_KEY" in proc.stderr


def _log_of_vehicle(log_archive: Path, vehicle_id: str, tmp_path: Path) -> Path:
    """The test log under another vehicle id, so that accepting its result changes no other
    test's vehicle."""
    from soac.log.archive import pack_directory, unpack_archive
    from tests.helpers import edit_manifest

    root = unpack_archive(log_archive, tmp_path / "log")
    edit_manifest(root, lambda d: d.update(vehicle_id=vehicle_id))
    return pack_directory(root, tmp_path / "log.tar.gz")


def test_client_accepts_cancels_and_reads_the_vehicles_history(
    service: Service, log_archive: Path, tmp_path: Path
) -> None:
    with SoacClient(service.url, service.keys["acme"]) as c:
        log = c.upload(_log_of_vehicle(log_archive, "client-veh-1", tmp_path))
        assert log["vehicle_id"] == "client-veh-1"
        # A tolerance nothing meets: the result is unreliable, so accepting needs a reason.
        strict = {**TINY, "ok_tolerance": [1e-9, 1e-9, 1e-9]}
        job = c.submit(log["id"], preset="paper", config=strict)
        done = c.wait(job["id"], timeout_s=180)
        assert done["state"] == "succeeded" and done["verdict"] == "unreliable"
        assert c.vehicle_calibrations("client-veh-1")["current"] is None
        with pytest.raises(ServiceError) as refused:
            c.accept(job["id"])
        assert refused.value.status == 409 and "override" in str(refused.value)
        accepted = c.accept(job["id"], override="checked the overlay by hand")
        assert accepted["accepted_at"] is not None
        history = c.vehicle_calibrations("client-veh-1")
        assert history["current"]["job_id"] == job["id"]
        assert history["current"]["override"] == "checked the overlay by hand"
        assert job["id"] in history["jobs"]

        long = c.submit(log["id"], preset="paper", config=LONG)
        asked = c.cancel(long["id"])
        assert asked["cancel_requested"] or asked["state"] == "cancelled"
        assert c.wait(long["id"], timeout_s=120)["state"] == "cancelled"
        with pytest.raises(ServiceError) as gone:
            c.cancel(long["id"])
        assert gone.value.status == 409
        # The cancelled job's result never became the vehicle's.
        assert c.vehicle_calibrations("client-veh-1")["current"]["job_id"] == job["id"]
