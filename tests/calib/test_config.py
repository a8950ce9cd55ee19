"""Presets, overrides and the MOISST baseline's own settings."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from soac.calib.config import (
    MOISST_FOCAL_FACTOR,
    MOISST_SETTINGS,
    PRESETS,
    load_config_file,
    make_config,
)


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_moisst_runs_with_its_papers_rates_in_every_preset(preset: str) -> None:
    soac = make_config(preset)
    moisst = make_config(preset, {"method": "moisst"})
    assert moisst.method == "moisst"
    for name, value in MOISST_SETTINGS.items():
        assert getattr(moisst, name) == value, name
    assert (moisst.lr_calib_start, moisst.lr_calib_end) == (5e-4, 5e-4)
    assert moisst.focal_px == MOISST_FOCAL_FACTOR * soac.focal_px
    # The budget is the preset's, whichever method spends it.
    for name in ("epochs", "steps_per_epoch", "patches_per_camera", "lidar_rays", "downscale"):
        assert getattr(moisst, name) == getattr(soac, name), name


def test_the_cpu_presets_soac_rates_are_its_own() -> None:
    cpu = make_config("cpu")
    assert (cpu.lr_calib_start, cpu.lr_calib_end) == (8e-3, 8e-4)
    assert (cpu.lr_translation_scale, cpu.lr_time_scale) == (3.0, 1.5)
    assert cpu.focal_px == 100.0


def test_a_jobs_or_files_overrides_win_over_moissts_settings(tmp_path: Path) -> None:
    cfg = make_config("cpu", {"method": "moisst", "lr_calib_start": 1e-3, "focal_px": 50.0})
    assert (cfg.lr_calib_start, cfg.lr_calib_end, cfg.focal_px) == (1e-3, 5e-4, 50.0)
    path = tmp_path / "cfg.json"
    path.write_text(json.dumps({"preset": "cpu", "method": "moisst", "lr_calib_end": 2e-4}))
    from_file = load_config_file(path)
    assert (from_file.lr_calib_start, from_file.lr_calib_end) == (5e-4, 2e-4)
    # A command line's method wins over the file's, and brings its settings.
    path.write_text(json.dumps({"epochs": 3}))
    assert load_config_file(path, extra={"method": "moisst"}).lr_calib_start == 5e-4
    assert load_config_file(path, extra={"method": "soac"}).lr_calib_start == 8e-3
