"""``soac serve``'s share of the cores for the workers it starts."""

from __future__ import annotations

from service.serve import worker_threads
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
