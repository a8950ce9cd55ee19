"""The bounds a job request's config is held to, derived from the presets."""

from __future__ import annotations

import pytest

from service.config_bounds import BOUND_FACTOR, ConfigBoundError, bounds, check_overrides
from soac.calib.config import PRESETS, make_config


def test_every_preset_is_inside_the_bounds() -> None:
    for name in PRESETS:
        cfg = make_config(name)
        check_overrides(cfg.model_dump(exclude={"device"}), cfg, max_steps=10**9)


def test_bounds_follow_the_largest_preset() -> None:
    largest = max(make_config(p).epochs for p in PRESETS)
    assert bounds()["epochs"][0] == BOUND_FACTOR * largest
    assert "seed" not in bounds() and "lr_calib_start" not in bounds()


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"hidden": 10_000}, "config.hidden"),
        ({"proposal_samples": [16, 100_000]}, "config.proposal_samples"),
        ({"proposal_resolutions": [[8, 16]] * 9}, "config.proposal_resolutions"),
        ({"device": "cpu"}, "config.device"),
    ],
)
def test_out_of_bounds_names_the_field(overrides: dict[str, object], field: str) -> None:
    cfg = make_config("cpu", {k: v for k, v in overrides.items() if k != "device"})
    with pytest.raises(ConfigBoundError) as err:
        check_overrides(overrides, cfg, max_steps=10**9)
    assert err.value.field == field


def test_the_total_steps_are_bounded_whatever_sets_them() -> None:
    cfg = make_config("cpu")
    steps = cfg.epochs * cfg.steps_per_epoch
    check_overrides({}, cfg, max_steps=steps)
    with pytest.raises(ConfigBoundError, match="SOAC_MAX_JOB_STEPS"):
        check_overrides({}, cfg, max_steps=steps - 1)
