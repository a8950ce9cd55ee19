"""The optimizer's losses over a run, kept small enough to plot and to store per job.

The optimizer reports its losses about once a second and at every epoch's end (phases
``train`` and ``checkpoint``); a history keeps the reports on every ``stride``-th step and
doubles the stride when it holds ``max_points``, so a run of any length keeps at most
``max_points`` points spread over it.
"""

from __future__ import annotations

import json
import math
from typing import Any


class LossHistory:
    def __init__(self, max_points: int = 1000) -> None:
        if max_points < 2:
            raise ValueError("max_points must be at least 2")
        self.max_points = max_points
        self.stride = 1
        self.points: list[dict[str, Any]] = []

    @classmethod
    def from_json(cls, text: str, max_points: int = 1000) -> LossHistory:
        """The history an earlier attempt of the job stored (a retry goes on from it)."""
        history = cls(max_points)
        data = json.loads(text)
        history.stride = max(1, int(data.get("stride", 1)))
        history.points = [p for p in data.get("points", []) if isinstance(p, dict)]
        return history

    def add(self, event: dict[str, Any]) -> None:
        """Record a progress event's losses if it is a training report on the stride."""
        if event.get("phase") not in ("train", "checkpoint") or not event.get("losses"):
            return
        step = int(event["step"])
        # A resumed attempt repeats the steps after its checkpoint: keep the newer ones.
        while self.points and self.points[-1]["step"] >= step:
            self.points.pop()
        if step % self.stride:
            return
        self.points.append(
            {
                "step": step,
                "epoch": int(event.get("epoch", 0)),
                "elapsed_s": float(event.get("elapsed_s", 0.0)),
                "losses": {
                    k: float(v) for k, v in event["losses"].items() if math.isfinite(float(v))
                },
            }
        )
        if len(self.points) >= self.max_points:
            self.stride *= 2
            self.points = [p for p in self.points if p["step"] % self.stride == 0]

    def to_json(self) -> str:
        return json.dumps({"stride": self.stride, "points": self.points})
