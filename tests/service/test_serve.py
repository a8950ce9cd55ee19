"""``soac serve``: the share of the cores for the workers it starts, its private Redis, its
readiness."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from redis import Redis
from redis.exceptions import AuthenticationError as RedisAuthError
from redis.exceptions import ConnectionError as RedisConnectionError

from service.redis_server import free_port
from service.serve import wait_ready, worker_threads
from service.settings import ServiceSettings


def _settings(**values: object) -> ServiceSettings:
    return ServiceSettings.model_validate(values)


def test_several_cpu_workers_share_the_cores() -> None:
    assert worker_threads(_settings(workers=2), gpus=0, cores=16) == 8
    assert worker_threads(_settings(workers=3), gpus=0, cores=16) == 5
    # More workers than cores: one thread each, never none.
    assert worker_threads(_settings(workers=4), gpus=0, cores=2) == 1
    assert worker_threads(_settings(workers=2), gpus=0, cores=None) == 1


def test_a_lone_worker_or_gpu_workers_keep_every_core() -> None:
    assert worker_threads(_settings(workers=1), gpus=0, cores=16) is None
    assert worker_threads(_settings(workers=2), gpus=2, cores=16) is None


def test_the_setting_wins() -> None:
    assert worker_threads(_settings(workers=4, worker_threads=6), gpus=0, cores=2) == 6
    assert worker_threads(_settings(workers=1, worker_threads=2), gpus=1, cores=16) == 2


@pytest.mark.slow
def test_serve_starts_its_own_redis_with_a_password_and_is_ready_without_workers(
    tmp_path: Path,
) -> None:
    """Without SOAC_REDIS_URL, ``soac serve`` runs a private redis-server with its data
    under the data directory (AOF on, noeviction); with no worker alive the API is still
    ready (workers are not its dependency) and says so in /readyz and /healthz; on SIGTERM
    the private server stops too."""
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("SOAC_")}
    data = tmp_path / "data"
    log_path = tmp_path / "serve.log"
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "soac.cli.main", "serve", "--port", str(port),
             "--workers", "0", "--data-dir", str(data)],
            env=env, stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    try:
        wait_ready(url, proc, 90.0, workers=0)
        ready = httpx.get(f"{url}/readyz", timeout=10)
        assert ready.status_code == 200, ready.text
        checks = ready.json()["checks"]
        assert checks == {"redis": "ok", "workers": "0 alive", "storage": "ok"}
        assert httpx.get(f"{url}/healthz").json()["checks"]["workers"] == "0 alive"
        said = re.search(r"private redis-server on (redis://\S+)", log_path.read_text())
        assert said, log_path.read_text()
        # It wants its password, which the log never shows; it lies in the data folder.
        with pytest.raises(RedisAuthError):
            Redis.from_url(said.group(1)).ping()
        password = (data / "redis" / "password").read_text()
        assert password not in log_path.read_text()
        assert (data / "redis" / "password").stat().st_mode & 0o077 == 0
        conn = Redis.from_url(said.group(1), password=password)
        assert conn.config_get("appendonly")["appendonly"] == "yes"
        assert conn.config_get("maxmemory-policy")["maxmemory-policy"] == "noeviction"
        assert Path(conn.config_get("dir")["dir"]).resolve() == (data / "redis").resolve()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)
    assert proc.returncode in (0, 128 + signal.SIGTERM), log_path.read_text()
    with pytest.raises(RedisConnectionError):
        Redis.from_url(said.group(1), password=password, socket_connect_timeout=2).ping()


def _validators(pid: int) -> list[int]:
    """Children of ``pid`` that are validation workers."""
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        for kid in map(int, (task / "children").read_text().split()):
            cmdline = Path(f"/proc/{kid}/cmdline").read_bytes().split(b"\0")
            if b"--validation" in cmdline:
                found.append(kid)
    return found


def _wait_for_line(path: Path, text: str, within_s: float = 60.0) -> None:
    import time

    deadline = time.monotonic() + within_s
    while text not in path.read_text(errors="replace"):
        assert time.monotonic() < deadline, f"{text!r} never appeared in {path}"
        time.sleep(0.1)


def _gone(pid: int, within_s: float) -> bool:
    import time

    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
        except FileNotFoundError:
            return True
        if state == "Z":  # exited, not yet reaped by its (dead) parent's successor
            return True
        time.sleep(0.1)
    return False


def test_serve_starts_a_validator_that_ends_with_it_even_killed(
    tmp_path: Path, redis_url: str
) -> None:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("SOAC_")}
    env["SOAC_REDIS_URL"] = redis_url
    log_path = tmp_path / "serve.log"
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "soac.cli.main", "serve", "--port", str(port),
             "--workers", "0", "--data-dir", str(tmp_path / "data")],
            env=env, stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
    try:
        wait_ready(f"http://127.0.0.1:{port}", proc, 90.0, workers=0)
        (validator,) = _validators(proc.pid)
        assert "validation worker 1/1" in log_path.read_text()
        # Killed once it works its queue (and, in the next case, while it still imports).
        _wait_for_line(log_path, "Listening on soac-validation")
    finally:
        proc.kill()  # no chance to stop its children: the kernel must end the validator
        proc.wait(30)
    assert _gone(validator, 15.0), f"validator {validator} outlived its serve"


def test_a_validator_whose_serve_died_while_it_started_ends_at_once(tmp_path: Path) -> None:
    # The parent it was told of is gone before it could ask the kernel: it must notice.
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    env = {**os.environ, "SOAC_SERVE_PID": str(dead.pid), "SOAC_REDIS_URL": "redis://127.0.0.1:1/0"}
    proc = subprocess.run(
        [sys.executable, "-m", "soac.cli.main", "worker", "--validation", "--die-with-parent",
         "--data-dir", str(tmp_path)],
        env=env, capture_output=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == -signal.SIGKILL, proc.stderr
