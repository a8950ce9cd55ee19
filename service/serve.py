"""``soac serve``: the API and N workers on one machine, with a private Redis if none is set."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable

import uvicorn

from service import queue as jobqueue
from service.app import create_app
from service.redis_server import RedisServer, check_policy
from service.settings import ServiceSettings


def gpu_count() -> int:
    """GPUs the workers can be spread over; asked of torch only when CUDA may exist."""
    if os.environ.get("CUDA_VISIBLE_DEVICES") == "":
        return 0
    try:
        import torch

        return torch.cuda.device_count() if torch.cuda.is_available() else 0
    except Exception:
        return 0


def worker_threads(settings: ServiceSettings, gpus: int, cores: int | None) -> int | None:
    """Torch threads of each worker's jobs: the setting where given, else, for several CPU
    workers, each its share of the cores (rounded down, at least one); ``None`` leaves a
    lone worker, or GPU workers, the default of every core."""
    if settings.worker_threads is not None:
        return settings.worker_threads
    if gpus or settings.workers < 2:
        return None
    return max(1, (cores or 1) // settings.workers)


def worker_command(index: int, gpus: int) -> list[str]:
    cmd = [sys.executable, "-m", "soac.cli.main", "worker"]
    if gpus:
        cmd += ["--gpu", str(index % gpus)]
    return cmd


VALIDATION_COMMAND = [
    sys.executable,
    "-m",
    "soac.cli.main",
    "worker",
    "--validation",
    "--die-with-parent",
]
"""A validator ends with the ``soac serve`` that started it, even one killed outright: it
holds nothing a restart would lose (RQ retries a validation it abandoned)."""


def serve(settings: ServiceSettings, say: Callable[[str], None] = print) -> int:
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    redis: RedisServer | None = None
    if not settings.redis_url:
        redis = RedisServer(settings.data_dir / "redis").start()
        settings = settings.model_copy(update={"redis_url": redis.url})
        say(f"private redis-server on {redis.public_url} (data and password in {redis.data_dir})")
    for warning in check_policy(jobqueue.connect(settings.redis_url_or_fail())):
        say(f"warning: {warning}")
    env = {
        **os.environ,
        "SOAC_REDIS_URL": settings.redis_url_or_fail(),
        "SOAC_DATA_DIR": str(settings.data_dir.resolve()),
        "SOAC_QUEUE_NAME": settings.queue_name,
        "SOAC_VALIDATION_QUEUE_NAME": settings.validation_queue_name,
        # Read by workers started with --die-with-parent (the validators).
        "SOAC_SERVE_PID": str(os.getpid()),
        "SOAC_JOB_TIMEOUT_S": str(settings.job_timeout_s),
    }
    gpus = gpu_count() if settings.workers else 0
    threads = worker_threads(settings, gpus, os.cpu_count())
    if threads is not None:
        env["SOAC_WORKER_THREADS"] = str(threads)
    workers: list[subprocess.Popen[bytes]] = []
    commands: list[list[str]] = []
    stopping = threading.Event()
    try:
        for i in range(settings.workers):
            commands.append(worker_command(i, gpus))
            workers.append(subprocess.Popen(commands[-1], env=env, start_new_session=True))
            where = f"GPU {i % gpus}" if gpus else "CPU"
            share = "" if threads is None else f", {threads} thread{'s' if threads > 1 else ''}"
            say(f"worker {i + 1}/{settings.workers} on {where}{share}")
        for i in range(settings.validation_workers):
            commands.append(VALIDATION_COMMAND)
            workers.append(subprocess.Popen(commands[-1], env=env, start_new_session=True))
            say(f"validation worker {i + 1}/{settings.validation_workers}")
        if workers:
            threading.Thread(
                target=_supervise, args=(workers, commands, env, stopping, say), daemon=True
            ).start()
        config = uvicorn.Config(
            create_app(settings),
            host=settings.host,
            port=settings.port,
            log_level="warning",
            timeout_graceful_shutdown=5,
        )
        server = uvicorn.Server(config)
        # uvicorn re-raises the signal that stopped it once it is done; a handler of ours
        # turns that into SystemExit so that the workers and Redis below are stopped too.
        signal.signal(signal.SIGTERM, _exit_on_signal)
        say(f"API on http://{settings.host}:{settings.port} (data in {settings.data_dir})")
        server.run()
        return 0
    finally:
        stopping.set()
        stop_workers(workers)
        if redis is not None:
            redis.stop()


def wait_ready(
    url: str, proc: subprocess.Popen[bytes], timeout_s: float = 120.0, workers: int = 1
) -> None:
    """Block until ``GET url/readyz`` answers 200 (Redis and storage usable) and it counts at
    least ``workers`` live workers (0 for an API whose workers come later)."""
    import httpx

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"soac serve exited with status {proc.returncode}")
        try:
            resp = httpx.get(f"{url}/readyz", timeout=2.0)
            alive = int(resp.json().get("checks", {}).get("workers", "0").split()[0])
            if resp.status_code == 200 and alive >= workers:
                return
        except (httpx.HTTPError, ValueError, AttributeError):
            pass
        time.sleep(0.2)
    raise RuntimeError(f"service at {url} not ready after {timeout_s:.0f} s")


def _supervise(
    workers: list[subprocess.Popen[bytes]],
    commands: list[list[str]],
    env: dict[str, str],
    stopping: threading.Event,
    say: Callable[[str], None],
    poll_s: float = 1.0,
) -> None:
    """Restart a worker that died (killed, lost its Redis for too long): its job, if any, is
    retried by the API's reaper from its checkpoint."""
    while not stopping.wait(poll_s):
        for i, w in enumerate(workers):
            if w.poll() is not None and not stopping.is_set():
                say(f"worker {i + 1} exited with {w.returncode}; restarting it")
                workers[i] = subprocess.Popen(commands[i], env=env, start_new_session=True)


def _exit_on_signal(signum: int, frame: object) -> None:
    raise SystemExit(128 + signum)


def stop_workers(workers: list[subprocess.Popen[bytes]], grace_s: float = 3.0) -> None:
    """SIGTERM asks rq for a warm shutdown (finish the job); a second one is rq's cold
    shutdown, which kills the work horse: the job's checkpoint lets a retry resume."""
    for w in workers:
        if w.poll() is None:
            w.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for w in workers:
        try:
            w.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            w.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 15.0
    for w in workers:
        try:
            w.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            os.killpg(w.pid, signal.SIGKILL)
            w.wait()
