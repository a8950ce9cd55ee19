"""``soac worker``: one RQ ``SpawnWorker`` bound to one GPU (or the CPU), or with
``--validation`` a worker of the validation queue.

The GPU is chosen with ``CUDA_VISIBLE_DEVICES`` before anything imports torch; each job's
work horse is a freshly spawned interpreter that inherits it, so inside a job the chosen GPU
is ``cuda:0`` and ``--device auto`` finds it.
"""

from __future__ import annotations

import logging
import os
import socket

from rq.worker import SpawnWorker, Worker

from service import queue as jobqueue
from service.settings import ServiceSettings


def _worker(
    kind: type[Worker],
    settings: ServiceSettings,
    queue: str,
    gpu: int | None,
    name: str,
    label: str,
) -> Worker:
    """A worker of ``kind`` on ``queue``: the environment its horses read set first (the
    horse reads these, not the flags of this process), then logging and Redis."""
    os.environ["CUDA_VISIBLE_DEVICES"] = "" if gpu is None else str(gpu)
    os.environ["SOAC_DATA_DIR"] = str(settings.data_dir.resolve())
    os.environ["SOAC_REDIS_URL"] = settings.redis_url_or_fail()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    conn = jobqueue.connect(settings.redis_url_or_fail())
    return kind(
        [jobqueue.queue(conn, queue)],
        connection=conn,
        name=name or f"soac-{socket.gethostname()}-{label}-{os.getpid()}",
        serializer="rq.serializers.JSONSerializer",
        worker_ttl=settings.worker_heartbeat_s * 3,
        job_monitoring_interval=min(30, settings.worker_heartbeat_s),
    )


def run_worker(
    settings: ServiceSettings, gpu: int | None, name: str | None = None, burst: bool = False
) -> bool:
    """Work the calibration queue until told to stop; ``gpu=None`` runs on the CPU."""
    if settings.worker_threads is not None:
        # Read by torch as the horse imports it; this process runs no torch work itself.
        os.environ["OMP_NUM_THREADS"] = str(settings.worker_threads)
    device = "cpu" if gpu is None else f"gpu{gpu}"
    worker = _worker(SpawnWorker, settings, settings.queue_name, gpu, name or "", device)
    return worker.work(burst=burst, with_scheduler=True, logging_level="INFO")


def run_validation_worker(
    settings: ServiceSettings, name: str | None = None, burst: bool = False
) -> bool:
    """Work the validation queue until told to stop: uploads unpacked and validated on the
    CPU, each in a forked horse (no CUDA here, so a fork is safe and quick)."""
    worker = _worker(
        Worker, settings, settings.validation_queue_name, None, name or "", "validation"
    )
    # No scheduler: a validation is retried at once, never at a time, and a scheduler
    # would be a child process outliving a validator killed with its serve.
    return worker.work(burst=burst, with_scheduler=False, logging_level="INFO")
