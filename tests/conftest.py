from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.helpers import write_tiny_log


def pytest_configure(config: pytest.Config) -> None:
    # Under pytest-xdist each worker would take every core for torch's threads: n workers
    # on n cores would then fight over them. One share each instead. The accuracy tests'
    # bounds hold on one thread as on two (tests/calib/test_accuracy.py).
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers > 1:
        import torch

        share = max(1, (os.cpu_count() or 1) // workers)
        torch.set_num_threads(share)
        # And the processes the tests start (the service's workers and their work horses,
        # the CLI) take the same share. Oversubscribed, torch's threads wait on each other:
        # a fault test's 64-step job ran 1.25 s a step in its work horse beside the other
        # pytest process, 0.19 s in-process; two threads beside a busy core took 42.9 s for
        # what one thread did in 9.8 s (AMD EPYC, 2 cores, 2026-12-21).
        os.environ["OMP_NUM_THREADS"] = str(share)


@pytest.fixture
def tiny_log(tmp_path: Path) -> Path:
    return write_tiny_log(tmp_path / "log")


@pytest.fixture(scope="session")
def redis_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A real, private redis-server on a free port (AOF on, noeviction), for the session."""
    from service.redis_server import RedisServer

    server = RedisServer(tmp_path_factory.mktemp("redis")).start()
    yield server.url
    server.stop()
