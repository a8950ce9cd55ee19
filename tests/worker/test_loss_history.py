"""The losses kept per job: every report of a short run, evenly thinned for a long one, a
resumed attempt's repeated steps replacing the old ones."""

from __future__ import annotations

import itertools
import json

import pytest

from worker.loss_history import LossHistory


def _event(step: int, phase: str = "train", **losses: float) -> dict[str, object]:
    return {
        "phase": phase,
        "step": step,
        "epoch": step // 10,
        "elapsed_s": step * 0.1,
        "losses": losses or {"nerf/cam": 1.0 / (step + 1)},
    }


def test_keeps_training_reports_and_skips_the_rest() -> None:
    h = LossHistory()
    h.add(_event(0, "setup"))
    for step in (1, 2, 3):
        h.add(_event(step))
    h.add(_event(4, "checkpoint"))
    h.add(_event(4, "assess"))
    h.add({"phase": "train", "step": 5, "losses": {}})
    assert [p["step"] for p in h.points] == [1, 2, 3, 4]
    assert h.points[0]["losses"] == {"nerf/cam": 0.5}


def test_a_long_run_is_thinned_evenly_below_the_cap() -> None:
    h = LossHistory(max_points=100)
    for step in range(1, 10_001):
        h.add(_event(step))
    steps = [p["step"] for p in h.points]
    assert 50 <= len(steps) < 100
    gaps = {b - a for a, b in itertools.pairwise(steps)}
    assert gaps == {h.stride}
    assert steps[-1] > 9_700  # the end of the run is there, not only its start


def test_a_resumed_attempt_replaces_the_steps_it_repeats() -> None:
    first = LossHistory()
    for step in range(1, 9):
        first.add(_event(step, a=float(step)))
    again = LossHistory.from_json(first.to_json())
    again.add(_event(5, a=50.0))  # resumed from the checkpoint at step 4
    assert [p["step"] for p in again.points] == [1, 2, 3, 4, 5]
    assert again.points[-1]["losses"] == {"a": 50.0}


def test_non_finite_losses_are_left_out_of_the_json() -> None:
    h = LossHistory()
    h.add(_event(1, a=float("nan"), b=2.0))
    assert json.loads(h.to_json())["points"][0]["losses"] == {"b": 2.0}


def test_a_cap_below_two_is_refused() -> None:
    with pytest.raises(ValueError, match="max_points"):
        LossHistory(max_points=1)
