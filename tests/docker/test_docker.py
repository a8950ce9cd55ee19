"""The deployment files: lint the images, check the compose file's promises."""

from __future__ import annotations

import re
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


def _torch_pin(lock: Path) -> str:
    pins = [line for line in lock.read_text().splitlines() if line.startswith("torch==")]
    assert len(pins) == 1, f"{lock.name}: {pins}"
    return pins[0].removeprefix("torch==")


def test_one_torch_version_everywhere() -> None:
    """The images and `make setup` install from the lock files, which pin one torch, the
    release pyproject.toml's range starts at."""
    root = DOCKER.parent
    runtime = _torch_pin(root / "requirements.lock")
    dev = _torch_pin(root / "requirements-dev.lock")
    assert runtime == dev
    assert f'"torch>={".".join(runtime.split(".")[:2])},<' in (root / "pyproject.toml").read_text()
    for dockerfile in DOCKERFILES:
        text = dockerfile.read_text()
        assert "-r requirements.lock" in text, dockerfile.name
        assert not re.search(r"torch==\d", text) and "pytorch/pytorch" not in text, dockerfile.name
    # The API never trains: PyTorch's CPU index; the worker: PyPI's CUDA build.
    assert "download.pytorch.org/whl/cpu" in (DOCKER / "api.Dockerfile").read_text()
    assert "download.pytorch.org" not in (DOCKER / "worker.Dockerfile").read_text()
    makefile = (root / "Makefile").read_text()
    assert "LOCK   := requirements-dev.lock" in makefile and "-r $(LOCK)" in makefile
    assert not re.search(r"torch==\d", makefile), "the Makefile names a torch version"


def test_dev_lock_holds_every_runtime_package() -> None:
    root = DOCKER.parent

    def pins(lock: str) -> dict[str, str]:
        out = {}
        for line in (root / lock).read_text().splitlines():
            if line and not line.startswith("#"):
                name, version = line.split("==")
                out[name.lower().replace("_", "-")] = version
        return out

    runtime, dev = pins("requirements.lock"), pins("requirements-dev.lock")
    assert runtime, "requirements.lock is empty"
    assert {k: dev.get(k) for k in runtime} == runtime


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
    assert "--requirepass ${SOAC_REDIS_PASSWORD" in redis_cmd
    workers = [name for name in services if name.startswith("worker")]
    assert workers
    gpus = []
    for name in workers:
        svc = services[name]
        devices = svc["deploy"]["resources"]["reservations"]["devices"]
        assert devices[0]["capabilities"] == ["gpu"]
        gpus += devices[0]["device_ids"]
        url = svc["environment"]["SOAC_REDIS_URL"]
        assert url.startswith("redis://:${SOAC_REDIS_PASSWORD") and url.endswith("@redis:6379/0")
        assert "soac-data:/data" in svc["volumes"]
    assert len(gpus) == len(set(gpus)), "two workers reserve the same GPU"
    assert "soac-data:/data" in services["api"]["volumes"]
    # Uploads are validated by their own service, on the same data and Redis.
    validator = services["validator"]
    assert validator["command"] == ["soac", "worker", "--validation"]
    assert "soac-data:/data" in validator["volumes"]
    assert validator["environment"]["SOAC_REDIS_URL"].endswith("@redis:6379/0")
    assert services["api"]["environment"]["SOAC_VALIDATION_WORKERS"] == "0"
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
