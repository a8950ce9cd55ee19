"""``soac submit LOG --wait`` and the Python client against the running service."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from soac.client import ServiceError, SoacClient
from tests.service.conftest import TINY, Service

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
