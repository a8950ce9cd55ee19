from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers import write_tiny_log


@pytest.fixture
def tiny_log(tmp_path: Path) -> Path:
    return write_tiny_log(tmp_path / "log")
