"""Reference NeRF draws trained in a process beside the run: the same draws as trained in
place, the run's threads lent and given back, a stop and a failure handled."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch

from soac.calib.descent import RegistrationStopped
from soac.calib.draw_process import DrawProcess
from soac.calib.reference_draws import DrawInputs, draw_seeds, train_reference_draw
from soac.calib.run_control import RunControl
from soac.calib.soac_method import SoacCalibrator
from soac.log import DriveLog
from soac.pipeline import run_stages
from tests.calib.conftest import tiny_config


@pytest.fixture(autouse=True)
def two_threads() -> Iterator[None]:
    """Two torch threads, as on the 2-core machines the preset is sized for; restored."""
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(threads)


def _cal(log: DriveLog, **overrides: object) -> SoacCalibrator:
    return SoacCalibrator(
        log, tiny_config(quality=False, polish_steps=3, polish_reference_draws=3, **overrides)
    )


def _one_thread_draw(inputs: DrawInputs, k: int, seed: int) -> dict[str, torch.Tensor]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        renderer, grid = train_reference_draw(inputs, *draw_seeds(seed, k))
    finally:
        torch.set_num_threads(threads)
    return {**renderer.state_dict(), "grid": grid.state()}


def test_the_process_trains_the_draws_the_run_would_train(small_log: DriveLog) -> None:
    cal = _cal(small_log)
    inputs = DrawInputs.of(cal)
    seeds = [draw_seeds(cal.cfg.seed, k) for k in (1, 2)]
    draws = DrawProcess(inputs, seeds)
    try:
        # One thread lent to the process while it runs.
        assert torch.get_num_threads() == 1
        for k in (1, 2):
            got = draws.get(k)
            assert got is not None
            renderer, grid = got
            assert not any(p.requires_grad for p in renderer.parameters())
            want = _one_thread_draw(inputs, k, cal.cfg.seed)
            have = {**renderer.state_dict(), "grid": grid.state()}
            assert have.keys() == want.keys()
            assert all(torch.equal(have[n], want[n]) for n in want), k
        draws.process.join(timeout=30) if draws.process is not None else None
        # The process's end gives nothing back by itself: the run asks, at a set step.
        assert torch.get_num_threads() == 1
        draws.give_thread_back()
        assert torch.get_num_threads() == 2
        draws.give_thread_back()
        assert torch.get_num_threads() == 2
    finally:
        draws.close()
    assert not draws.folder.exists() and torch.get_num_threads() == 2


def test_a_stop_while_waiting_is_raised_and_close_ends_the_process(small_log: DriveLog) -> None:
    cal = _cal(small_log, epochs=200)  # long enough to be still training when asked
    draws = DrawProcess(DrawInputs.of(cal), [draw_seeds(0, 1)])
    process = draws.process
    try:
        try:
            draws.get(1, should_stop=lambda: True)
            raise AssertionError("the stop was not raised")
        except RegistrationStopped:
            pass
    finally:
        draws.close()
    assert process is not None and not process.is_alive()
    assert torch.get_num_threads() == 2 and not draws.folder.exists()


def test_a_failed_process_leaves_the_draw_to_the_caller(small_log: DriveLog) -> None:
    # Patches larger than the images: sampling fails in the process.
    cal = _cal(small_log, patch_size=64)
    draws = DrawProcess(DrawInputs.of(cal), [draw_seeds(0, 1)])
    try:
        assert draws.get(1) is None
        assert draws.failed is not None and "Error" in draws.failed
    finally:
        draws.close()


def test_the_run_trains_its_draws_beside_it_on_a_cpu_with_two_threads(
    small_log: DriveLog,
) -> None:
    cal = _cal(small_log)
    messages: list[str] = []
    training: list[int] = []
    stage_2: list[int] = []

    def progress(event: object) -> None:
        message = event.message  # type: ignore[attr-defined]
        messages.append(message)
        if message.startswith("registration against the frozen NeRFs"):
            stage_2.append(torch.get_num_threads())
        elif event.phase in ("train", "checkpoint"):  # type: ignore[attr-defined]
            training.append(torch.get_num_threads())

    run_stages(cal, RunControl(progress), assessment=False)
    # One thread lent through the whole of scene training, however soon the process ended
    # (a run's sums depend on its thread count), and given back for stage 2.
    assert training and set(training) == {1}
    assert stage_2 == [2]
    assert any("(2 trained beside the run)" in m for m in messages)
    assert cal.draw_process is None and torch.get_num_threads() == 2
    assert {d.draws for d in cal.draws.values()} == {3}

    # Off, or with one thread, the polish trains them itself.
    assert _cal(small_log, polish_draws_beside=False).start_draw_process() is None
    torch.set_num_threads(1)
    assert _cal(small_log).start_draw_process() is None
