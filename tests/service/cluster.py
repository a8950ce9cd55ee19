"""A whole service on one machine whose parts can be killed and restarted one by one.

Redis (a real ``redis-server`` with AOF on a fixed port, so that a restart keeps its URL),
the API (``soac serve --workers 0``) and any number of ``soac worker`` processes, each in its
own session so that SIGKILL to its process group takes the worker and its horse, as losing
the machine would. Used by the fault tests and by ``benchmarks/chaos.py``.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import httpx
from redis import Redis

from service.auth import create_key
from service.redis_server import RedisServer, free_port
from service.serve import wait_ready
from service.storage import Storage

T = TypeVar("T")
TERMINAL = ("succeeded", "failed", "cancelled")


@dataclass
class Cluster:
    root: Path
    env_extra: dict[str, str] = field(default_factory=dict)
    redis: RedisServer = field(init=False)
    api: subprocess.Popen[bytes] | None = field(init=False, default=None)
    workers: dict[int, subprocess.Popen[bytes]] = field(init=False, default_factory=dict)
    port: int = field(init=False)
    key: str = field(init=False)
    _next_worker: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        self.redis = RedisServer(self.root / "redis")
        self.port = free_port()
        self.key = create_key(Storage(self.data_dir), "acme")

    @property
    def data_dir(self) -> Path:
        return self.root / "data"

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def env(self) -> dict[str, str]:
        return {
            **os.environ,
            "SOAC_REDIS_URL": self.redis.url,
            "SOAC_DATA_DIR": str(self.data_dir),
            **self.env_extra,
        }

    def client(self, timeout_s: float = 30.0) -> httpx.Client:
        return httpx.Client(
            base_url=self.url,
            headers={"Authorization": f"Bearer {self.key}"},
            timeout=timeout_s,
        )

    # -- parts ---------------------------------------------------------------------------
    def start(self, workers: int = 1) -> Cluster:
        self.redis.start()
        self.start_api()
        for _ in range(workers):
            self.start_worker()
        return self

    def start_api(self) -> None:
        log = (self.root / "api.log").open("ab")
        cmd = [sys.executable, "-m", "soac.cli.main", "serve", "--workers", "0"]
        self.api = subprocess.Popen(
            [*cmd, "--port", str(self.port)], env=self.env(), stdout=log, stderr=subprocess.STDOUT
        )
        try:
            wait_ready(self.url, self.api, 90.0, workers=0)
        except RuntimeError as exc:
            raise RuntimeError(f"{exc}; see {self.root}/api.log") from exc

    def stop_api(self, kill: bool = False) -> None:
        if self.api is None:
            return
        self.api.send_signal(signal.SIGKILL if kill else signal.SIGTERM)
        self.api.wait(30)
        self.api = None

    def start_worker(self) -> int:
        i = self._next_worker
        self._next_worker += 1
        log = (self.root / f"worker{i}.log").open("ab")
        self.workers[i] = subprocess.Popen(
            [sys.executable, "-m", "soac.cli.main", "worker", "--name", f"chaos-{i}-{os.getpid()}"],
            env=self.env(),
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        return i

    def kill_worker(self, i: int) -> None:
        """SIGKILL to the worker's whole process group: the worker and its horse."""
        proc = self.workers.pop(i)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)

    def kill_worker_only(self, i: int) -> None:
        """SIGKILL to the worker process alone; its horse must follow it by itself."""
        proc = self.workers.pop(i)
        proc.kill()
        proc.wait(10)

    def restart_redis(self, crash: bool = False) -> None:
        if crash:
            self.redis.kill()
        else:
            self.redis.stop()
        self.redis.start()

    def stop(self) -> None:
        for i in list(self.workers):
            self.kill_worker(i)
        self.stop_api()
        self.redis.stop()

    def horses(self) -> list[int]:
        """The work horses of this cluster's workers: not another cluster's on the same
        machine (the tests run in parallel processes)."""
        return horses_of([p.pid for p in self.workers.values()])

    def events(self, job_id: str) -> list[tuple[str, dict[str, Any]]]:
        """The job's event stream as ``(event, data)`` pairs, oldest first."""
        with Redis.from_url(self.redis.url) as r:
            entries = r.xrange(f"soac:events:{job_id}")
        return [(f[b"event"].decode(), json.loads(f[b"data"])) for _, f in entries]

    def end_events(self, job_id: str, wait_s: float = 30.0, settle_s: float = 0.0) -> list[str]:
        """The states of the job's end events, once the first is there (``[]`` if none
        comes within ``wait_s``): the worker writes the record (the truth a poll reads)
        before it publishes the event, so a poll that saw the end can read the stream a
        moment too early on a loaded machine (CI saw ``[]``). ``settle_s`` gives a second
        end event, which would be a bug, a moment to show as well."""
        deadline = time.monotonic() + wait_s
        while not (ends := self._end_events(job_id)) and time.monotonic() < deadline:
            time.sleep(0.2)
        if ends and settle_s:
            time.sleep(settle_s)
            ends = self._end_events(job_id)
        return ends

    def _end_events(self, job_id: str) -> list[str]:
        return [d["state"] for e, d in self.events(job_id)
                if e == "state" and d["state"] in TERMINAL]  # fmt: skip

    def busy_workers(self) -> list[int]:
        """This cluster's workers (their indices) that have a work horse: running a job."""
        return [i for i, p in self.workers.items() if horses_of([p.pid])]


def wait_for(predicate: Callable[[], T], timeout_s: float, what: str, poll_s: float = 0.2) -> T:
    """``predicate()``'s first truthy value, polled until ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(poll_s)


def horses_of(parents: list[int]) -> list[int]:
    """Pids of RQ work horses whose parent is one of ``parents``."""
    if not parents:
        return []
    # pgrep filters by parent itself (-P): no ps per process. A horse's command line names
    # main_work_horse, unless setproctitle is installed: rq then retitles it.
    ids = ",".join(str(p) for p in parents)
    pattern = "main_work_horse|rq:worker:.*: Processing "
    out = subprocess.run(["pgrep", "-P", ids, "-f", pattern], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def alive(pid: int) -> bool:
    """Whether ``pid`` is a process that has not exited (a zombie has)."""
    ps = subprocess.run(["ps", "-o", "stat=", "-p", str(pid)], capture_output=True, text=True)
    state = ps.stdout.strip()
    return bool(state) and not state.startswith("Z")
