"""Restarts around a trained camera's estimate (real tiny runs)."""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest
import torch

from soac.calib.progress import CalibrationStopped
from soac.calib.soac_method import SoacCalibrator
from soac.log import DriveLog
from soac.pipeline import run_stages
from soac.trust.assess import _better_minimum, assess
from soac.trust.restarts import Restarts, is_rival, restart_spread
from soac.trust.schema import SensorQuality, Spread
from soac.trust.verdict import per_group
from tests.calib.conftest import tiny_config

RESTARTS = {"quality_restart_distances_m": (0.25, 0.5), "quality_restart_steps": 3}


@pytest.fixture(scope="module")
def run_once(curve_log: DriveLog) -> SoacCalibrator:
    cal = SoacCalibrator(curve_log, tiny_config(epochs=3, **RESTARTS))
    run_stages(cal, assessment=False)
    return cal


@pytest.fixture
def trained(run_once: SoacCalibrator) -> Iterator[SoacCalibrator]:
    """The module's run, its configuration as trained whatever a test set (``_with``)."""
    cfg = run_once.cfg
    yield run_once
    run_once.cfg = cfg


def _with(cal: SoacCalibrator, **update: object) -> SoacCalibrator:
    cal.cfg = cal.cfg.model_copy(update=update)
    return cal


def test_restarts_leave_the_calibration_and_the_generators_as_they_were(
    trained: SoacCalibrator,
) -> None:
    calib = {k: v.clone() for k, v in trained.calib.state_dict().items()}
    rng = torch.get_rng_state()
    r = restart_spread(trained, "cam_front_left")
    assert r is not None
    assert 0 < r.starts <= 16 and 0 <= r.far_rivals <= r.rivals <= r.starts
    assert r.spread.translation_cm is not None and r.spread.translation_cm >= 0
    assert r.loss > 0 and r.best_loss > 0
    for k, v in trained.calib.state_dict().items():
        assert torch.equal(v, calib[k]), k
    assert torch.equal(torch.get_rng_state(), rng)
    assert all(p.requires_grad for r in trained.renderers.values() for p in r.parameters())


def test_the_reference_and_a_run_without_restarts_get_none(curve_log: DriveLog) -> None:
    cal = SoacCalibrator(curve_log, tiny_config(epochs=1, quality_restart_distances_m=()))
    assert restart_spread(cal, "cam_front_left") is None
    cal2 = SoacCalibrator(curve_log, tiny_config(epochs=1, **RESTARTS))
    assert restart_spread(cal2, curve_log.reference) is None


def test_a_rival_lies_inside_the_estimates_sigma_region() -> None:
    # 200 patches, 3 sigma: up to 9/200 = 4.5% above the estimate's loss.
    assert is_rival(0.0104, 0.01, 200, 3.0)
    assert not is_rival(0.0105, 0.01, 200, 3.0)
    assert is_rival(0.009, 0.01, 200, 3.0)
    assert is_rival(0.0105, 0.01, 100, 3.0)


def test_rivals_bound_the_uncertainty_from_below(trained: SoacCalibrator) -> None:
    wide = restart_spread(_with(trained, quality_restart_sigmas=1e4), "cam_front_left")
    strict = restart_spread(_with(trained, quality_restart_sigmas=1e-3), "cam_front_left")
    assert wide is not None and strict is not None
    assert wide.rivals == wide.starts and wide.far_rivals == 8 and not wide.localised
    assert strict.rivals <= wide.rivals
    # Divided by sigmas: a rival at distance d says one sigma is at least d / sigmas.
    assert strict.spread.translation_cm is not None and wide.spread.translation_cm is not None
    assert wide.spread.translation_cm < 0.1


def test_a_rivals_bound_is_stated_for_the_quality_probes_patches(
    trained: SoacCalibrator,
) -> None:
    # Every end a rival: the farthest of them, 0.5 m starts and all, bounds sigma.
    cfg = trained.cfg
    few = restart_spread(
        _with(trained, quality_restart_sigmas=1e3, quality_patches=4 * cfg.quality_restart_patches),
        "cam_front_left",
    )
    same = restart_spread(
        _with(trained, quality_restart_sigmas=1e3, quality_patches=cfg.quality_restart_patches),
        "cam_front_left",
    )
    assert few is not None and same is not None and few.rivals == few.starts
    assert few.farthest == same.farthest and few.patches == cfg.quality_restart_patches
    for group in ("rotation_deg", "translation_cm"):
        far = getattr(few.farthest, group)
        assert far > 0
        # Four times the restarts' patches in the quality probe: half the sigma.
        assert getattr(same.spread, group) == pytest.approx(far / 1e3, rel=1e-12)
        assert getattr(few.spread, group) == pytest.approx(far / 1e3 / 2, rel=1e-12)
    assert f"on {cfg.quality_restart_patches} patches" in few.describe()


def test_an_estimate_not_localised_is_unreliable_with_the_priors_bound(
    trained: SoacCalibrator,
) -> None:
    cfg = trained.cfg
    quality, _ = assess(_with(trained, quality_restart_sigmas=1e4))
    for cid in ("cam_front_left", "cam_front_right"):
        q = SensorQuality.model_validate(quality[cid])
        assert q.verdict == "unreliable" and q.reasons[0].startswith("not localised")
        assert q.prior_bound is not None and q.prior_bound.rotation_deg is not None
        assert q.prior_bound.rotation_deg >= cfg.rotation_prior_sigma_deg
        assert q.uncertainty.translation_cm is not None
        assert q.uncertainty.translation_cm >= cfg.translation_prior_sigma_cm
    # The LiDAR has no restarts: a bound there comes from its own verdict alone.
    lidar = SensorQuality.model_validate(quality["lidar_top"])
    assert not any(r.startswith("not localised") for r in lidar.reasons)
    assert (lidar.prior_bound is None) == (lidar.verdict != "unreliable"), lidar.reasons


def test_a_localised_estimate_gets_no_priors_bound(
    trained: SoacCalibrator, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The tiny run's NeRFs are too flat for any estimate to be localised, so the restarts'
    real result is given its far rivals' count of zero: what the assessment then makes of a
    localised camera is the subject."""
    import dataclasses

    import soac.trust.assess as assess_module

    real = assess_module.restart_spread

    def localised(cal: SoacCalibrator, sid: str, should_stop: object = None) -> Restarts | None:
        r = real(cal, sid, should_stop)  # type: ignore[arg-type]
        if r is None:
            return None
        none = per_group(lambda v: 0.0 * v, r.farthest)
        return dataclasses.replace(r, rivals=0, far_rivals=0, farthest=none)

    monkeypatch.setattr(assess_module, "restart_spread", localised)
    quality, _ = assess(trained)
    for cid in ("cam_front_left", "cam_front_right"):
        q = SensorQuality.model_validate(quality[cid])
        assert q.restart_spread is not None and q.restart_spread.translation_cm == 0
        assert not any(r.startswith("not localised") for r in q.reasons), q.reasons
        assert (q.prior_bound is None) == (q.verdict != "unreliable"), q.reasons


def test_every_unreliable_sensor_reports_the_priors_bound_in_its_uncertainty(
    trained: SoacCalibrator,
) -> None:
    # Without restarts no estimate is found not localised: any bound is the verdict's.
    cfg = _with(trained, quality_restart_distances_m=()).cfg
    # The tolerance is read only by the verdict, so the same evidence is judged twice: a
    # huge one holds even a tiny run's σ (kilometres), a tiny one makes it "poorly
    # constrained".
    before, _ = assess(_with(trained, ok_tolerance=(1e9, 1e9, 1e9)))
    after, _ = assess(_with(trained, ok_tolerance=(1e-4, 1e-4, 1e-4)))
    scale = cfg.uncertainty_scale
    widened = 0
    for sid in ("cam_front_left", "cam_front_right", "lidar_top"):
        was = SensorQuality.model_validate(before[sid])
        now = SensorQuality.model_validate(after[sid])
        assert now.verdict == "unreliable", (sid, now.reasons)
        assert now.prior_bound is not None and now.prior_bound.translation_cm is not None
        assert any("prior's bound" in r for r in now.reasons), now.reasons
        if was.verdict == "unreliable":
            assert now.prior_bound == was.prior_bound
            continue
        assert was.prior_bound is None
        for group in ("rotation_deg", "translation_cm", "time_ms"):
            old, new = getattr(was.uncertainty, group), getattr(now.uncertainty, group)
            bound = getattr(now.prior_bound, group)
            assert new == pytest.approx(math.hypot(old, scale * bound), rel=1e-9), (sid, group)
        # Its σ now holds at least the prior's own.
        assert now.uncertainty.rotation_deg >= scale * cfg.rotation_prior_sigma_deg
        widened += 1
    assert widened, "no sensor was judged other than unreliable with the huge tolerance"


def test_a_restart_that_fits_clearly_better_makes_the_camera_unreliable() -> None:
    spread = Spread(rotation_deg=1.0, translation_cm=20.0, time_ms=5.0)
    common = dict(
        distances_m=(0.5, 1.0),
        starts=16,
        rivals=3,
        far_rivals=0,
        farthest=spread,
        sigmas=3.0,
        patches=200,
        quality_patches=1024,
        loss=0.03,
    )
    worse = Restarts(**common, best_loss=0.028, best_cm=60.0)  # type: ignore[arg-type]
    assert _better_minimum(worse, 0.2) is None
    better = Restarts(**common, best_loss=0.02, best_cm=95.0)  # type: ignore[arg-type]
    note = _better_minimum(better, 0.2)
    assert note is not None and "95 cm away fits clearly better" in note


def test_a_stop_during_the_restarts_is_honoured_with_the_run_as_it_was(
    trained: SoacCalibrator,
) -> None:
    calib = {k: v.clone() for k, v in trained.calib.state_dict().items()}
    asked = [0]

    def stop() -> bool:
        asked[0] += 1
        return asked[0] > 3

    with pytest.raises(CalibrationStopped):
        assess(trained, should_stop=stop)
    for k, v in trained.calib.state_dict().items():
        assert torch.equal(v, calib[k]), k
