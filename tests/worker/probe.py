"""A task for the worker tests: what the work horse sees."""

from __future__ import annotations

import os


def environment() -> dict[str, str | None]:
    import torch

    return {
        "CUDA_VISIBLE_DEVICES": os.environ.get("CUDA_VISIBLE_DEVICES"),
        "SOAC_DATA_DIR": os.environ.get("SOAC_DATA_DIR"),
        "cuda_devices": str(torch.cuda.device_count()),
        "threads": str(torch.get_num_threads()),
        "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"),
        "pid": str(os.getpid()),
    }
