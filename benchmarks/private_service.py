"""A private ``soac serve`` for the benchmarks: its own redis-server, data directory and key."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import aiohttp
import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from service.auth import create_key
from service.redis_server import RedisServer, free_port
from service.serve import wait_ready
from service.storage import Storage
from soac.log import copy_log, pack_directory, read_log
from soac.perturb import perturb_manifest
from soac.synth import SynthConfig, generate


@dataclass
class Served:
    url: str
    key: str
    proc: subprocess.Popen[bytes]

    def client(self, timeout_s: float = 60.0) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers=self.auth, timeout=timeout_s)

    def async_client(self, connections: int, timeout_s: float) -> aiohttp.ClientSession:
        """One pooled client for many concurrent coroutines, a connection each. aiohttp, not
        httpx: httpx's pool spends milliseconds of CPU per request once dozens are in
        flight, so on a shared machine a benchmark measured its own client's queueing."""
        return aiohttp.ClientSession(
            self.url,
            headers=self.auth,
            connector=aiohttp.TCPConnector(limit=connections),
            timeout=aiohttp.ClientTimeout(total=timeout_s),
        )

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.key}"}


def upload_ready(client: httpx.Client, archive: bytes, timeout_s: float = 120.0) -> dict:
    """``archive`` uploaded (202, ``validating``) and waited for until the validation queue
    made it ``ready``; raises where it ended ``invalid`` or took longer than ``timeout_s``."""
    resp = client.post(
        "/v1/drive-logs", content=archive, headers={"Content-Type": "application/gzip"}
    )
    resp.raise_for_status()
    log = resp.json()
    deadline = time.monotonic() + timeout_s
    while log["state"] == "validating":
        if time.monotonic() > deadline:
            raise TimeoutError(f"drive log {log['id']} still validating")
        time.sleep(0.1)
        log = client.get(f"/v1/drive-logs/{log['id']}").json()
    if log["state"] != "ready":
        raise RuntimeError(f"drive log {log['id']} is {log['state']}: {log['problems']}")
    return log


def percentile(values: list[float], q: float) -> float:
    """The nearest-rank ``q``-th percentile of a non-empty list."""
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q / 100 * (len(s) - 1))))]


def small_log(root: Path) -> Path:
    """A folder log: 3 cameras + LiDAR, 6 frames of 64x40, perturbed priors."""
    cfg = SynthConfig(cameras=3, lidar=True, frames=6, width=64, height=40, supersample=1)
    clean = read_log(generate(root / "clean", cfg).root)
    return copy_log(clean, root / "log", perturb_manifest(clean.manifest, 5, 0.5, 100, 0))


def small_archive(root: Path) -> tuple[Path, bytes]:
    folder = small_log(root)
    return folder, pack_directory(folder, root / "log.tar.gz").read_bytes()


@contextlib.contextmanager
def serve(root: Path, workers: int) -> Iterator[Served]:
    """``soac serve --workers N`` on a free port; ready when ``/readyz`` answers 200 and
    counts the N workers alive."""
    redis = RedisServer(root / "redis").start()
    data = root / "data"
    key = create_key(Storage(data), "bench")
    port = free_port()
    env = {**os.environ, "SOAC_REDIS_URL": redis.url, "SOAC_DATA_DIR": str(data)}
    cmd = [sys.executable, "-m", "soac.cli.main", "serve", "--port", str(port)]
    proc = subprocess.Popen(
        [*cmd, "--workers", str(workers)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    served = Served(f"http://127.0.0.1:{port}", key, proc)
    try:
        wait_ready(served.url, proc, workers=workers)
        yield served
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)
        redis.stop()
