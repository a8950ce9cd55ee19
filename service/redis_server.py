"""A private ``redis-server`` for ``soac serve`` (and the tests): AOF on, ``noeviction``,
a password.

Whoever reaches a job queue's Redis can enqueue a function for the workers to run, or forge
cancel flags and webhooks; even on 127.0.0.1 other users of the machine reach it. The
password is made once per data folder and kept there (``password``, mode 0600), so a
restarted server keeps its URL; the URL carries it, and only :attr:`RedisServer.public_url`
is ever printed.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import socket
import subprocess
import time
from pathlib import Path

from redis import Redis
from redis.backoff import NoBackoff
from redis.retry import Retry


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class RedisServer:
    """``redis-server`` found on PATH, listening on 127.0.0.1, data under ``data_dir``."""

    def __init__(self, data_dir: Path, port: int | None = None) -> None:
        self.data_dir = Path(data_dir)
        self.port = port or free_port()
        self.proc: subprocess.Popen[bytes] | None = None
        self.password = _password(self.data_dir)

    @property
    def url(self) -> str:
        return f"redis://:{self.password}@127.0.0.1:{self.port}/0"

    @property
    def public_url(self) -> str:
        """The URL without its password: for logs."""
        return f"redis://127.0.0.1:{self.port}/0"

    def _client(self, **kw: object) -> Redis:
        return Redis(host="127.0.0.1", port=self.port, password=self.password, **kw)  # type: ignore[arg-type]

    def start(self, timeout_s: float = 15.0) -> RedisServer:
        exe = shutil.which("redis-server")
        if exe is None:
            raise RuntimeError(
                "redis-server is not on PATH: install it (apt-get install redis-server; "
                "`make setup` does) or set SOAC_REDIS_URL"
            )
        self.data_dir.mkdir(parents=True, exist_ok=True)
        args = [
            exe,
            "--bind", "127.0.0.1",
            "--port", str(self.port),
            "--dir", str(self.data_dir.resolve()),
            # Jobs and queue state must survive a restart, a crash included (an accepted
            # job must never vanish: fsync on every write, cheap at a job queue's rates),
            # and must never be evicted.
            "--appendonly", "yes",
            "--appendfsync", "always",
            "--maxmemory-policy", "noeviction",
            "--save", "",
            "--protected-mode", "yes",
            "--requirepass", self.password,
            "--logfile", str((self.data_dir / "redis.log").resolve()),
        ]  # fmt: skip
        self.proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.monotonic() + timeout_s
        conn = self._client()
        while True:
            if self.proc.poll() is not None:
                err = self.proc.stderr.read().decode() if self.proc.stderr else ""
                raise RuntimeError(f"redis-server exited: {err.strip()}")
            try:
                conn.ping()
                conn.close()
                return self
            except Exception as exc:
                if time.monotonic() > deadline:
                    self.stop()
                    raise RuntimeError(f"redis-server did not answer on port {self.port}") from exc
                time.sleep(0.05)

    def stop(self) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        # SHUTDOWN flushes the AOF; it closes the connection under us, hence the suppress.
        # No retries: redis-py would take the closed connection for a fault and retry with
        # backoff against the stopped server, 4.8 s before the wait below could begin.
        with contextlib.suppress(Exception):
            self._client(retry=Retry(NoBackoff(), 0)).shutdown(nosave=False)
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def kill(self) -> None:
        """SIGKILL, as a crash would: no final flush."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def _password(data_dir: Path) -> str:
    path = data_dir / "password"
    try:
        return path.read_text().strip()
    except FileNotFoundError:
        pass
    data_dir.mkdir(parents=True, exist_ok=True)
    secret = secrets.token_urlsafe(32)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(secret)
    return secret


def check_policy(conn: Redis) -> list[str]:
    """Warnings about a Redis that could lose jobs (an external one, say)."""
    warnings = []
    try:
        cfg = conn.config_get("maxmemory-policy")
        if cfg.get("maxmemory-policy", "noeviction") != "noeviction":
            warnings.append(f"Redis maxmemory-policy is {cfg['maxmemory-policy']}, not noeviction")
        aof = conn.config_get("appendonly")
        if aof.get("appendonly") != "yes":
            warnings.append("Redis appendonly is off: queued jobs do not survive a restart")
    except Exception:  # CONFIG may be disabled on managed Redis
        pass
    return warnings
