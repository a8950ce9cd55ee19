"""The step profiler that benchmarks/gpu_check.sh runs: its figures on a CPU."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks.step_profile import first_full_step, main, profile_steps
from soac.calib.soac_method import SoacCalibrator
from soac.log import DriveLog
from tests.calib.conftest import TINY_OVERRIDES, tiny_config


def test_it_times_full_steps_and_counts_the_known_host_syncs(small_log: DriveLog) -> None:
    cal = SoacCalibrator(small_log, tiny_config(quality=False, warmup_epochs=1))
    start = first_full_step(cal)
    assert start == cal.cfg.steps_per_epoch * max(1, *cal.delays.values())
    figures = profile_steps(cal, steps=2, warmup=1, profiled=5)
    assert figures["steps"] == 2 and figures["from_step"] == start + 1
    assert figures["profiled_steps"] == 2  # at most the timed steps
    assert figures["ms_per_step"] > 0
    # The SOAC step's known selections (tests/calib/test_host_sync.py) are what it counts.
    assert figures["host_syncs_per_step"] >= 1
    assert set(figures["by_operator"]) <= {"aten::_local_scalar_dense", "aten::nonzero"}
    with pytest.raises(ValueError, match="steps >= 1"):
        profile_steps(cal, steps=0, warmup=0)
    with pytest.raises(ValueError, match="profiled >= 1"):
        profile_steps(cal, steps=1, warmup=0, profiled=0)


def test_the_command_prints_and_writes_its_figures(
    small_log: DriveLog, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "profile.json"
    # The paper preset's fields, made tiny; the log is the calibration tests' perturbed one.
    config = tmp_path / "tiny.json"
    config.write_text(json.dumps({"preset": "paper", **TINY_OVERRIDES}))
    assert main([str(small_log.root), "--config", str(config), "--steps", "1", "--warmup", "0",
                 "--device", "cpu", "--json", str(out)]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert "ms per step" in printed and "host syncs per step" in printed
    assert json.loads(out.read_text())["steps"] == 1
