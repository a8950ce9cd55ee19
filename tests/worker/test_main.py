"""``soac worker``: a SpawnWorker whose work horses see only the GPU it was given."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from redis import Redis
from rq import Queue
from rq.serializers import JSONSerializer

pytestmark = pytest.mark.slow


def _run_burst(
    redis_url: str, tmp_path: Path, queue: str, *flags: str, **env_extra: str
) -> dict[str, str | None]:
    conn = Redis.from_url(redis_url)
    q = Queue(queue, connection=conn, serializer=JSONSerializer)
    job = q.enqueue("tests.worker.probe.environment", job_timeout=120)
    env = {k: v for k, v in os.environ.items() if k != "CUDA_VISIBLE_DEVICES"}
    env.update({"SOAC_QUEUE_NAME": queue, **env_extra})
    proc = subprocess.run(
        [sys.executable, "-m", "soac.cli.main", "worker", "--burst", "--redis-url", redis_url,
         "--data-dir", str(tmp_path), *flags],
        env=env, capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    job.refresh()
    assert job.get_status() == "finished", proc.stderr
    value = job.return_value()
    assert value["pid"] != str(os.getpid())
    return value


def test_gpu_flag_pins_the_work_horse(redis_url: str, tmp_path: Path) -> None:
    seen = _run_burst(redis_url, tmp_path, "probe-gpu", "--gpu", "3")
    assert seen["CUDA_VISIBLE_DEVICES"] == "3"
    assert seen["SOAC_DATA_DIR"] == str(tmp_path.resolve())


def test_no_gpu_flag_hides_every_gpu(redis_url: str, tmp_path: Path) -> None:
    # The worker's own environment exposes two GPUs; without --gpu its horses see none.
    seen = _run_burst(redis_url, tmp_path, "probe-cpu", CUDA_VISIBLE_DEVICES="0,1")
    assert seen["CUDA_VISIBLE_DEVICES"] == ""
    import torch

    if torch.cuda.is_available():
        # Only where this process sees a GPU does the horse's count of 0 say anything.
        assert seen["cuda_devices"] == "0"


def test_gpu_flag_overrides_the_inherited_devices(redis_url: str, tmp_path: Path) -> None:
    seen = _run_burst(
        redis_url, tmp_path, "probe-gpu-env", "--gpu", "1", CUDA_VISIBLE_DEVICES="0,1"
    )
    assert seen["CUDA_VISIBLE_DEVICES"] == "1"


def test_threads_flag_sets_the_work_horses_torch_threads(redis_url: str, tmp_path: Path) -> None:
    # Over what the worker itself inherited: the flag is what the horse gets (torch takes
    # no more threads than there are cores, hence one).
    seen = _run_burst(redis_url, tmp_path, "probe-threads", "--threads", "1", OMP_NUM_THREADS="2")
    assert seen["OMP_NUM_THREADS"] == "1"
    assert seen["threads"] == "1"


def test_worker_needs_redis(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "SOAC_REDIS_URL"}
    proc = subprocess.run(
        [sys.executable, "-m", "soac.cli.main", "worker", "--burst", "--data-dir", str(tmp_path)],
        env=env, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 1
    assert "SOAC_REDIS_URL" in proc.stderr
