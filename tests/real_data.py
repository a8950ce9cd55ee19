"""The real data samples beside the checkout (``../shared/data``): where a test finds them.

CI has them; a checkout without them skips these tests locally, but a CI run without them
fails, so that a missing sample is never a silent pass.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
KITTI360 = DATA / "kitti360-sample"
KITTI360_SEQUENCE = "2013_05_28_drive_0000_sync"
KITTI360_FRAMES = (3000, 3024)


def require(path: Path) -> Path:
    if not path.is_dir():
        if os.environ.get("CI"):
            pytest.fail(f"real data sample {path} is missing on CI")
        pytest.skip(f"real data sample {path} not here")
    return path
