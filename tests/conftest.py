from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.helpers import write_tiny_log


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
