"""The stage timer: how it splits a run's events, and a whole tiny run through it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks.stage_times import FROZEN, MULTISTART, Mark, main, split
from soac.log import DriveLog
from tests.calib.conftest import TINY_OVERRIDES


def test_the_events_split_the_run_into_its_stages() -> None:
    marks = [
        Mark("setup", "soac on cpu", 0.5),
        Mark("train", "", 2.0),
        Mark("checkpoint", "", 10.0),
        Mark("train", f"{MULTISTART} each camera registered again", 10.0),
        Mark("train", "", 14.0),
        Mark("checkpoint", "", 30.0),
        Mark("train", f"{FROZEN} each camera", 30.0),
        Mark("trained", "", 45.0),
        Mark("assess", "checking the result", 45.0),
        Mark("done", "", 60.0),
    ]
    got = split(marks, total_s=62.0)
    assert got["multistart_s"] == pytest.approx(4.0)
    assert got["scene_training_s"] == pytest.approx(30.0 - 0.5 - 4.0)
    assert got["frozen_registration_s"] == pytest.approx(15.0)
    assert got["assessment_s"] == pytest.approx(15.0)
    # What lies outside the events: reading the log, building the calibrator, the result.
    assert got["setup_s"] == pytest.approx(62.0 - 60.0 + 0.5)
    parts = [v for k, v in got.items() if k != "total_s"]
    assert sum(parts) == pytest.approx(got["total_s"])


def test_a_run_without_a_multistart_or_an_assessment_has_none_of_them() -> None:
    marks = [Mark("setup", "", 0.0), Mark("trained", "", 8.0), Mark("done", "", 8.0)]
    got = split(marks, total_s=9.0)
    assert got["multistart_s"] == 0.0 and got["assessment_s"] == 0.0
    assert got["frozen_registration_s"] == 0.0
    assert got["scene_training_s"] == pytest.approx(8.0)


def test_the_command_times_a_tiny_run_and_writes_its_figures(
    small_log: DriveLog, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "tiny.json"
    overrides = {**TINY_OVERRIDES, "epochs": 3, "hop_fraction": 0.5, "polish_steps": 2}
    config.write_text(json.dumps({"preset": "paper", **overrides}))
    out = tmp_path / "stages.json"
    args = [str(small_log.root), "--config", str(config), "--device", "cpu", "--json", str(out)]
    assert main(args) == 0
    figures = json.loads(out.read_text())
    stages = figures["stages"]
    assert stages["multistart_s"] > 0 and stages["frozen_registration_s"] > 0
    assert stages["assessment_s"] > 0 and stages["scene_training_s"] > 0
    assert set(figures["errors"]) == {"cam_front_left", "cam_front_right", "lidar_top"}
    printed = capsys.readouterr().out
    assert "multistart" in printed and "frozen registration" in printed
