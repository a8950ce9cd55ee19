"""The deployment files: lint the images, check the compose file's promises."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

DOCKER = Path(__file__).resolve().parents[2] / "docker"
DOCKERFILES = sorted(DOCKER.glob("*.Dockerfile"))


def _hadolint() -> str | None:
    beside = Path(sys.executable).with_name("hadolint")
    return str(beside) if beside.exists() else shutil.which("hadolint")


def test_there_are_api_and_worker_images() -> None:
    assert [p.name for p in DOCKERFILES] == ["api.Dockerfile", "worker.Dockerfile"]
    base = next(
        line
        for line in (DOCKER / "worker.Dockerfile").read_text().splitlines()
        if line.startswith("FROM ")
    )
    assert "cuda" in base, base


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda p: p.name)
def test_hadolint(dockerfile: Path) -> None:
    exe = _hadolint()
    if exe is None:
        pytest.skip("hadolint is not installed")
    proc = subprocess.run([exe, "--no-color", str(dockerfile)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_compose_file_keeps_its_promises() -> None:
    spec = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    services = spec["services"]
    redis_cmd = " ".join(services["redis"]["command"])
    assert "--appendonly yes" in redis_cmd
    assert "--maxmemory-policy noeviction" in redis_cmd
    workers = [name for name in services if name.startswith("worker")]
    assert workers
    gpus = []
    for name in workers:
        svc = services[name]
        devices = svc["deploy"]["resources"]["reservations"]["devices"]
        assert devices[0]["capabilities"] == ["gpu"]
        gpus += devices[0]["device_ids"]
        assert svc["environment"]["SOAC_REDIS_URL"] == "redis://redis:6379/0"
        assert "soac-data:/data" in svc["volumes"]
    assert len(gpus) == len(set(gpus)), "two workers reserve the same GPU"
    assert "soac-data:/data" in services["api"]["volumes"]
    assert {"soac-data", "redis-data"} <= set(spec["volumes"])


def _compose() -> list[str] | None:
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    if shutil.which("docker"):
        probe = subprocess.run(["docker", "compose", "version"], capture_output=True)
        if probe.returncode == 0:
            return ["docker", "compose"]
    return None


def test_docker_compose_config() -> None:
    cmd = _compose()
    if cmd is None:
        pytest.skip("neither docker-compose nor the docker compose plugin is installed")
    proc = subprocess.run(
        [*cmd, "-f", str(DOCKER / "compose.yaml"), "config", "--quiet"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
