"""The optimizer's loop: progress, stop, checkpoints and resume, both methods."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from soac.calib import CalibrationStopped, calibrate
from soac.calib.checkpoint import CHECKPOINT_NAME
from soac.calib.config import ConfigError, make_config
from soac.log import DriveLog
from tests.calib.conftest import tiny_config


@pytest.mark.parametrize("method", ["soac", "moisst"])
def test_runs_and_reports(small_log: DriveLog, method: str) -> None:
    events = []
    result = calibrate(small_log, tiny_config(method=method), progress=events.append)
    assert result.method == method
    assert set(result.sensors) == {s.id for s in small_log.manifest.sensors}
    assert result.sensors[small_log.reference].translation == [0.0, 0.0, 0.0]
    phases = [e.phase for e in events]
    assert phases[0] == "setup" and phases[-1] == "done"
    assert events[-1].step == events[-1].steps == 6
    assert events[-1].fraction == 1.0
    assert set(events[-1].estimates) == {"cam_front_left", "cam_front_right", "lidar_top"}
    assert any(k.startswith("nerf/") for k in events[-1].losses)
    moved = [r.change_from_prior for sid, r in result.sensors.items() if sid != small_log.reference]
    assert any(c.rotation_deg > 0 for c in moved)


def test_stop_is_honoured_and_resume_continues(small_log: DriveLog, tmp_path: Path) -> None:
    cfg = tiny_config(epochs=3)
    calls = {"n": 0}

    def stop_after_four() -> bool:
        calls["n"] += 1
        return calls["n"] > 4

    with pytest.raises(CalibrationStopped) as exc:
        calibrate(small_log, cfg, should_stop=stop_after_four, checkpoint_dir=tmp_path)
    assert exc.value.step == 4
    saved = torch.load(tmp_path / CHECKPOINT_NAME, weights_only=True)
    assert saved["step"] == 4
    events = []
    resumed = calibrate(
        small_log, cfg, checkpoint_dir=tmp_path, resume=True, progress=events.append
    )
    steps_run = [e.step for e in events if e.phase in ("train", "checkpoint")]
    assert min(steps_run) > 4
    straight = calibrate(small_log, cfg)
    for sid, r in straight.sensors.items():
        a = resumed.sensors[sid]
        assert a.translation == pytest.approx(r.translation, abs=1e-5)
        assert a.time_offset_s == pytest.approx(r.time_offset_s, abs=1e-6)


def test_checkpoint_of_another_run_is_ignored(small_log: DriveLog, tmp_path: Path) -> None:
    calibrate(small_log, tiny_config(), checkpoint_dir=tmp_path)
    events = []
    calibrate(
        small_log, tiny_config(seed=5), checkpoint_dir=tmp_path, resume=True, progress=events.append
    )
    assert min(e.step for e in events) == 0


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ConfigError, match="epochs"):
        make_config("cpu", {"epochs": 0})
    with pytest.raises(ConfigError, match="no_such_field"):
        make_config("cpu", {"no_such_field": 1})
    with pytest.raises(ConfigError, match="preset"):
        make_config("fast")


def test_unknown_delay_sensor_is_refused(small_log: DriveLog) -> None:
    with pytest.raises(ValueError, match="delay_epochs"):
        calibrate(small_log, tiny_config(delay_epochs={"cam_back": 2}))
