"""Checkpoint files: written whole or not at all, read back only for their own run."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
import torch

from soac.calib.checkpoint import (
    CHECKPOINT_NAME,
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)


def _state(key: str, step: int) -> dict[str, object]:
    return {"key": key, "step": step, "weights": torch.full((4,), float(step))}


def test_a_checkpoint_is_read_back_for_its_own_run_only(tmp_path: Path) -> None:
    save_checkpoint(tmp_path, _state("run-a", 3))
    got = load_checkpoint(tmp_path, "run-a")
    assert got is not None and got["step"] == 3
    assert torch.equal(got["weights"], torch.full((4,), 3.0))
    assert load_checkpoint(tmp_path, "run-b") is None
    assert load_checkpoint(tmp_path / "none", "run-a") is None


def test_a_failed_write_keeps_the_last_checkpoint_and_leaves_nothing(tmp_path: Path) -> None:
    save_checkpoint(tmp_path, _state("run", 1))
    with pytest.raises(Exception):  # noqa: B017 - whatever torch.save raises
        save_checkpoint(tmp_path, {"key": "run", "bad": threading.Lock()})
    assert [p.name for p in tmp_path.iterdir()] == [CHECKPOINT_NAME]
    got = load_checkpoint(tmp_path, "run")
    assert got is not None and got["step"] == 1


def test_writers_never_share_a_temporary_file(tmp_path: Path) -> None:
    errors: list[BaseException] = []

    def write(step: int) -> None:
        try:
            for _ in range(5):
                save_checkpoint(tmp_path, _state("run", step))
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=write, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert [p.name for p in tmp_path.iterdir()] == [CHECKPOINT_NAME]
    got = load_checkpoint(tmp_path, "run")
    assert got is not None and torch.equal(got["weights"], torch.full((4,), float(got["step"])))


def test_a_damaged_file_names_itself(tmp_path: Path) -> None:
    (tmp_path / CHECKPOINT_NAME).write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=CHECKPOINT_NAME):
        load_checkpoint(tmp_path, "run")
