from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from soac.log import DriveLog
from soac.synth import SynthConfig
from tests.helpers import perturbed_synthetic_log, write_tiny_log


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


# Small perturbed synthetic logs shared by the optimizer, probe, observability and trust tests.
def _log(tmp_path_factory: pytest.TempPathFactory, motion: str) -> DriveLog:
    root = tmp_path_factory.mktemp(f"trust-{motion}")
    cfg = SynthConfig(frames=6, width=64, height=40, supersample=1, seed=3, motion=motion)
    return perturbed_synthetic_log(root, cfg, seed=1)


@pytest.fixture(scope="session")
def curve_log(tmp_path_factory: pytest.TempPathFactory) -> DriveLog:
    """3 cameras + LiDAR on a weaving drive with speed changes, priors perturbed."""
    return _log(tmp_path_factory, "curve")


@pytest.fixture(scope="session")
def straight_log(tmp_path_factory: pytest.TempPathFactory) -> DriveLog:
    """The same rig on a straight line at constant speed, priors perturbed."""
    return _log(tmp_path_factory, "straight")
