"""Checkpoints: the whole optimizer state once an epoch, written atomically.

Saved with ``torch.save`` and read back with ``weights_only=True``: a checkpoint holds only
tensors, numbers and strings, and loading it never runs code.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path
from typing import Any

import torch

CHECKPOINT_NAME = "checkpoint.pt"


def run_key(log_digest: str, config_json: str, priors_json: str) -> str:
    """Identifies a run: a checkpoint only resumes the same log content
    (:func:`soac.log.digest.log_digest`), config and priors."""
    return hashlib.sha256(f"{log_digest}\n{config_json}\n{priors_json}".encode()).hexdigest()[:16]


def save_checkpoint(directory: Path, state: dict[str, Any]) -> Path:
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / CHECKPOINT_NAME
    # A unique temporary name (two writers never share one), flushed to disk before the
    # rename and the folder after it, so a power cut leaves the old checkpoint or the new.
    fd, tmp_name = tempfile.mkstemp(prefix=f".{CHECKPOINT_NAME}.", dir=directory)
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(state, fh)
            fh.flush()
            os.fsync(fh.fileno())
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    dir_fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return path


class CheckpointError(ValueError):
    """A checkpoint file that cannot be read (truncated, corrupt, not ours); names the file."""


def load_checkpoint(directory: Path, key: str) -> dict[str, Any] | None:
    """The checkpoint in ``directory`` if it belongs to the run ``key``, else ``None``.

    Raises:
        CheckpointError: the file is there but cannot be read as a checkpoint.
    """
    path = Path(directory) / CHECKPOINT_NAME
    if not path.is_file():
        return None
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several kinds for a damaged file
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__})") from exc
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: not a readable checkpoint (no state in it)")
    if state.get("key") != key:
        return None
    return state
