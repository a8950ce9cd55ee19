"""Stage 1, scene training: the NeRFs and the calibration trained together.

One method step after another (:meth:`soac.calib.trainer.Calibrator.train_step`: for SOAC the
paper's alternation, Sec. 3.6, of each camera's NeRF trained on its own patches and every
sensor registered against the others' NeRFs), each epoch ended by the method's epoch-end work
(SOAC's multi-start, :mod:`soac.calib.multistart`) and a checkpoint. A resumed run continues
at the step and epoch-end work its checkpoint holds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from soac.calib.run_control import RunControl

if TYPE_CHECKING:
    from soac.calib.multistart import Move
    from soac.calib.trainer import Calibrator

PROGRESS_EVERY_S = 1.0
"""Between epochs, a progress event at most this often."""


@dataclass(frozen=True)
class SceneTraining:
    """What scene training did."""

    steps: int
    """Steps the run has taken, those before a resume included."""
    moves: list[Move]
    """The cameras the multi-start moved to a better minimum (SOAC's ``hop_fraction``)."""


def train_scene(cal: Calibrator, control: RunControl) -> SceneTraining:
    """Train ``cal`` to its last step and the last epoch's end work; stops (checkpoint
    saved, :class:`soac.calib.progress.CalibrationStopped` raised) when ``control`` asks."""
    total = cal.cfg.total_steps
    last = time.perf_counter()
    while True:
        if control.stop_asked():
            control.stop(cal)
        if cal.pending_epoch_end is not None:
            # The schedules are as the epoch's last step left them (load_state sets them so
            # after a resume).
            work = cal.epoch_end_work(cal.pending_epoch_end)
            if work:
                control.emit(cal, "train", work)
            if not cal.after_epoch(cal.pending_epoch_end, control.should_stop):
                continue  # interrupted: the stop check above saves and raises
            cal.pending_epoch_end = None
            if work and cal.step >= total:
                # The last epoch's end work ran once; its checkpoint says so.
                control.save(cal)
        if cal.step >= total:
            if cal.draw_process is not None:
                # At this step whatever the process's speed: see DrawProcess.give_thread_back.
                cal.draw_process.give_thread_back()
            return SceneTraining(cal.step, list(cal.multistart_moves))
        _step(cal)
        if cal.step % cal.cfg.steps_per_epoch == 0:
            cal.end_epoch()
            control.save(cal)
            control.emit(cal, "checkpoint" if control.checkpoint_dir is not None else "train")
            last = time.perf_counter()
        elif time.perf_counter() - last >= PROGRESS_EVERY_S:
            control.emit(cal, "train")
            last = time.perf_counter()


def _step(cal: Calibrator) -> None:
    cal.prepare_step(cal.step)
    with cal.trajectory.deferred_coverage():
        cal.losses = cal.train_step(cal.step)
    cal.step += 1
