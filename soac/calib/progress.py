"""What the optimizer reports while it runs, and how it is told to stop."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


@dataclass
class ProgressEvent:
    phase: str
    """``setup``, ``train``, ``checkpoint``, ``trained`` (the optimizer's last step),
    ``assess`` (the quality assessment after it) and ``done``."""
    epoch: int
    epochs: int
    step: int
    steps: int
    elapsed_s: float
    losses: dict[str, float] = field(default_factory=dict)
    estimates: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per sensor: ``translation``, ``rotation`` (w, x, y, z) and ``time_offset_s`` now."""
    message: str = ""

    @property
    def fraction(self) -> float:
        return self.step / self.steps if self.steps else 0.0

    @property
    def eta_s(self) -> float | None:
        if self.step <= 0 or self.steps <= 0:
            return None
        return self.elapsed_s / self.step * (self.steps - self.step)

    def as_dict(self) -> dict[str, Any]:
        return {
            "phase": self.phase,
            "epoch": self.epoch,
            "epochs": self.epochs,
            "step": self.step,
            "steps": self.steps,
            "fraction": self.fraction,
            "elapsed_s": self.elapsed_s,
            "eta_s": self.eta_s,
            "losses": self.losses,
            "estimates": self.estimates,
            "message": self.message,
        }


ProgressCallback = Callable[[ProgressEvent], None]
StopCallback = Callable[[], bool]


class CalibrationStopped(Exception):
    """Raised when ``should_stop`` asked to stop; the last checkpoint is kept for resuming."""

    def __init__(self, step: int) -> None:
        super().__init__(f"calibration stopped at step {step}")
        self.step = step
