"""The configuration's epoch arithmetic: a later share of the run with more steps an epoch."""

from __future__ import annotations

import pytest

from soac.calib.config import ConfigError, make_config


def test_late_epochs_take_their_own_step_count() -> None:
    cfg = make_config("cpu", {"epochs": 5, "steps_per_epoch": 4, "late_steps_per_epoch": (3, 10)})
    assert [cfg.epoch_steps(e) for e in range(5)] == [4, 4, 4, 10, 10]
    assert [cfg.epoch_start(e) for e in range(6)] == [0, 4, 8, 12, 22, 32]
    assert cfg.total_steps == 32
    assert [cfg.epoch_of(s) for s in (0, 3, 4, 11, 12, 21, 22, 31, 32)] == [
        0, 0, 1, 2, 3, 3, 4, 4, 5
    ]  # fmt: skip
    # On the schedules a late epoch is as long as an early one.
    assert cfg.schedule_steps == 20
    assert cfg.schedule_step(12) == 12.0
    assert cfg.schedule_step(17) == 14.0
    assert cfg.schedule_step(32) == 20.0


def test_without_late_epochs_the_schedule_is_the_step() -> None:
    cfg = make_config("cpu")
    assert cfg.total_steps == cfg.epochs * cfg.steps_per_epoch == cfg.schedule_steps
    for step in (0, 1, 59, 60, 61, cfg.total_steps - 1, cfg.total_steps):
        assert cfg.schedule_step(step) == step
        assert cfg.epoch_of(step) == step // cfg.steps_per_epoch


@pytest.mark.parametrize("bad", [(0, 100), (18, 100), (25, 100), (5, 0)])
def test_late_epochs_must_fit_the_run(bad: tuple[int, int]) -> None:
    with pytest.raises(ConfigError, match="late_steps_per_epoch"):
        make_config("cpu", {"late_steps_per_epoch": bad})
