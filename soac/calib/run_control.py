"""How a run is followed, stopped and checkpointed, whichever stage it is in."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

from soac.calib import checkpoint as ckpt
from soac.calib.progress import CalibrationStopped, ProgressCallback, StopCallback

if TYPE_CHECKING:
    from soac.calib.trainer import Calibrator


@dataclass
class RunControl:
    """What the caller of a run gave it: where progress goes, when to stop, where the
    checkpoints go. Every stage reports, stops and saves through one of these."""

    progress: ProgressCallback | None = None
    """Receives a :class:`soac.calib.progress.ProgressEvent` about once a second and at
    every epoch and stage."""
    should_stop: StopCallback | None = None
    """Asked before every step; ``True`` saves a checkpoint and raises
    :class:`soac.calib.progress.CalibrationStopped`."""
    checkpoint_dir: Path | None = None
    """Where the checkpoint is written every epoch and after each stage; ``None``: nowhere."""
    started: float = field(default_factory=time.perf_counter)
    """``time.perf_counter()`` when the run began: the events' elapsed time counts from it."""

    def elapsed_s(self) -> float:
        return time.perf_counter() - self.started

    def emit(self, cal: Calibrator, phase: str, message: str = "") -> None:
        """Report where ``cal`` is now, in ``phase``."""
        if self.progress is not None:
            self.progress(cal.progress_event(phase, self.elapsed_s(), message))

    def stop_asked(self) -> bool:
        return self.should_stop is not None and self.should_stop()

    def save(self, cal: Calibrator) -> None:
        """``cal``'s whole state written as the checkpoint, where there is a folder for it."""
        if self.checkpoint_dir is not None:
            ckpt.save_checkpoint(self.checkpoint_dir, cal.state())

    def stop(self, cal: Calibrator) -> NoReturn:
        """Save, then end the run: a resume continues from here."""
        self.save(cal)
        raise CalibrationStopped(cal.step)
