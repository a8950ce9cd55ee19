"""Quality blocks of real (tiny) calibration runs."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from soac.calib.multistart import Move
from soac.calib.soac_method import SoacCalibrator
from soac.log import DriveLog
from soac.log.schema import CalibrationResult
from soac.pipeline import calibrate, run_stages
from soac.trust.assess import assess
from soac.trust.schema import SensorQuality
from tests.calib.conftest import tiny_config


def run(log: DriveLog, **overrides: object) -> CalibrationResult:
    return calibrate(log, tiny_config(**overrides))


def test_every_sensor_gets_evidence_uncertainty_and_a_verdict(curve_log: DriveLog) -> None:
    result = run(curve_log)
    extra = result.model_extra or {}
    verdicts = []
    for sid, r in result.sensors.items():
        q = r.quality
        assert q["verdict"] in ("ok", "review", "unreliable") and q["reasons"]
        verdicts.append(q["verdict"])
        if sid == curve_log.reference:
            continue
        parsed = SensorQuality.model_validate(q)
        assert parsed.time_offset == "estimated"
        assert 0.0 <= parsed.overlap_fraction <= 1.0
        assert parsed.last_epoch_change.rotation_deg is not None
        if sid.startswith("cam"):
            assert parsed.photometric_rmse is not None and parsed.depth_l1_m is None
            assert parsed.own_fit_rmse is not None
        else:
            assert parsed.depth_l1_m is not None and parsed.photometric_rmse is None
            assert parsed.surface_miss is None
    order = {"ok": 0, "review": 1, "unreliable": 2}
    assert extra["verdict"] == max(verdicts, key=order.__getitem__)
    assert all(v["observable"] for v in extra["observability"]["time"].values())
    assert set(extra["observability"]["scene"]) == {"lidar_top"}
    # The quality block is plain JSON (no NaN or infinity), as the spec's result must be.
    json.dumps(result.model_dump(mode="json"), allow_nan=False)


def test_untrained_fields_are_never_trusted(curve_log: DriveLog) -> None:
    result = run(curve_log, epochs=1, steps_per_epoch=1)
    for sid, r in result.sensors.items():
        if sid != curve_log.reference:
            assert r.quality["verdict"] != "ok", (sid, r.quality["reasons"])


def test_straight_drive_keeps_the_prior_time_offsets(straight_log: DriveLog) -> None:
    result = run(straight_log)
    priors = straight_log.priors()
    extra = result.model_extra or {}
    assert any("unobservable" in w for w in extra["warnings"])
    for sid, r in result.sensors.items():
        if sid == straight_log.reference:
            continue
        assert r.time_offset_s == priors[sid].time_offset_s
        q = r.quality
        assert q["time_offset"] == "kept-prior"
        assert q["uncertainty"]["time_ms"] is None
        assert q["verdict"] != "ok"
        assert any("unobservable" in reason for reason in q["reasons"])
        assert extra["observability"]["time"][sid]["time_offset"] == "kept-prior"


def test_a_kept_time_offset_widens_the_space_uncertainty_by_what_it_can_hide(
    straight_log: DriveLog,
) -> None:
    # The assumed prior error is read only by the assessment: both runs train alike.
    loose = run(straight_log, time_prior_sigma_ms=100.0)
    tight = run(straight_log, time_prior_sigma_ms=0.0)
    for sid, r in loose.sensors.items():
        if sid == straight_log.reference:
            continue
        q, t = r.quality, tight.sensors[sid].quality
        hidden = q["time_compensation"]
        assert hidden["time_ms"] is None and hidden["translation_cm"] > 10.0
        assert t["time_compensation"]["translation_cm"] == 0.0
        # Independent terms add in quadrature: the space-only part stays what it was.
        rest = t["uncertainty"]["translation_cm"]
        expect = (rest**2 + hidden["translation_cm"] ** 2) ** 0.5
        assert q["uncertainty"]["translation_cm"] == pytest.approx(expect, rel=1e-6)
        assert any("which the uncertainty includes" in reason for reason in q["reasons"])


def test_learning_time_anyway_is_a_choice(straight_log: DriveLog) -> None:
    result = run(straight_log, unobservable_time="learn")
    priors = straight_log.priors()
    moved = [
        sid
        for sid, r in result.sensors.items()
        if sid != straight_log.reference and r.time_offset_s != priors[sid].time_offset_s
    ]
    assert moved
    assert all(
        r.quality["time_offset"] == "estimated"
        for s, r in result.sensors.items()
        if s != straight_log.reference
    )


def test_quality_can_be_switched_off(curve_log: DriveLog) -> None:
    result = run(curve_log, quality=False)
    assert all(r.quality == {} for r in result.sensors.values())
    assert "verdict" not in (result.model_extra or {})


def test_a_lidar_registered_by_surface_is_checked_by_surface(curve_log: DriveLog) -> None:
    result = run(
        curve_log, lidar_teaches=False, lidar_registration_loss="surface", lidar_seen_only=True
    )
    q = SensorQuality.model_validate(result.sensors["lidar_top"].quality)
    assert q.depth_l1_m is None and q.surface_miss is not None
    assert 0.0 <= q.surface_miss.after <= 1.0 and 0.0 <= q.surface_miss.before <= 1.0
    assert q.surface_miss.samples > 0
    assert q.verdict in ("ok", "review", "unreliable") and q.reasons


def test_a_lidar_fitted_to_its_scans_reports_their_agreement(curve_log: DriveLog) -> None:
    result = run(
        curve_log,
        lidar_teaches=False,
        lidar_registration_loss="surface",
        lidar_seen_only=True,
        w_lidar_scan=1.0,
        lidar_scan_gap_frames=3,
    )
    q = SensorQuality.model_validate(result.sensors["lidar_top"].quality)
    assert q.scan_consistency is not None and q.scan_consistency.samples > 0
    # The perturbed prior scatters the scans; the run has moved towards agreement.
    assert q.scan_consistency.after < q.scan_consistency.before
    assert q.surface_miss is not None
    for sid in ("cam_front_left", "cam_front_right"):
        assert result.sensors[sid].quality["scan_consistency"] is None


def test_a_camera_that_hopped_says_so_among_its_reasons(curve_log: DriveLog) -> None:
    cal = SoacCalibrator(curve_log, tiny_config(epochs=3))
    run_stages(cal, assessment=False)
    cal.multistart_moves = [Move("cam_front_left", 1, (-1.0, 0.0), 0.03, 0.02, 104.0)]
    quality, _ = assess(cal)
    assert any(
        "clearly better registration minimum" in r for r in quality["cam_front_left"]["reasons"]
    )
    assert not any("registration minimum" in r for r in quality["cam_front_right"]["reasons"])


def test_the_spread_of_the_reference_draws_enters_the_uncertainty(curve_log: DriveLog) -> None:
    result = run(curve_log, polish_steps=2, polish_reference_draws=2)
    drawn = 0
    for sid, r in result.sensors.items():
        if sid == curve_log.reference:
            continue
        q = SensorQuality.model_validate(r.quality)
        if q.reference_draws is None:
            assert not any("draws of the reference NeRF" in x for x in q.reasons)
            continue
        drawn += 1
        assert q.reference_draws.draws == 2
        assert any("2 draws of the reference NeRF" in x for x in q.reasons)
        centre = q.reference_draws.centre
        assert centre is not None and 0 <= centre < 2
        by_loss = any("with the lowest registration loss" in x for x in q.reasons)
        assert by_loss == (q.reference_draws.centred_by == "loss")
        # Root-sum-square with the other sources, at uncertainty_scale 1.
        error, sigma = q.reference_draws.standard_error, q.uncertainty
        assert error.translation_cm is not None and sigma.translation_cm is not None
        assert sigma.translation_cm >= error.translation_cm
        assert error.rotation_deg is not None and sigma.rotation_deg is not None
        assert sigma.rotation_deg >= error.rotation_deg
    assert drawn >= 1


def _assessed_with(cal: SoacCalibrator, sid: str, spread: object) -> SensorQuality:
    """``sid``'s quality block with ``spread`` in place of its draws' spread, which is put
    back after."""
    kept = cal.draws[sid]
    cal.draws[sid] = spread  # type: ignore[assignment]
    try:
        return SensorQuality.model_validate(assess(cal)[0][sid])
    finally:
        cal.draws[sid] = kept


@pytest.fixture(scope="module")
def drawn_run(curve_log: DriveLog) -> SoacCalibrator:
    """A finished tiny run whose cameras were polished against two reference NeRF draws."""
    cal = SoacCalibrator(curve_log, tiny_config(polish_steps=2, polish_reference_draws=2))
    run_stages(cal, assessment=False)
    return cal


def test_a_drawn_cameras_optimum_offset_is_the_probe_optimum_over_the_draws(
    drawn_run: SoacCalibrator,
) -> None:
    cal = drawn_run
    cameras = [s for s in cal.draws if s in cal.cameras]
    assert cameras
    for sid in cameras:
        drawn = cal.draws[sid]
        assert drawn.summed_probe_step is not None
        assert len(drawn.summed_probe_step) == (7 if cal.calib.learns_time(sid) else 6)
    sid = cameras[0]
    drawn = cal.draws[sid]
    v = [0.01, -0.02, 0.005, 0.06, 0.0, -0.08, 0.003]
    q = _assessed_with(cal, sid, dataclasses.replace(drawn, summed_probe_step=v))
    # The summed step is the offset whatever draw 0's own end and probe say.
    assert q.reference_draws is not None and q.reference_draws.optimum_over == "draws"
    o = q.optimum_offset
    assert o.rotation_deg == pytest.approx(math.degrees(math.hypot(*v[:3])))
    assert o.translation_cm == pytest.approx(100 * math.hypot(*v[3:6]))
    assert o.time_ms == pytest.approx(1e3 * abs(v[6]))


def test_where_most_draws_ends_were_left_out_their_spread_enters_the_uncertainty(
    drawn_run: SoacCalibrator,
) -> None:
    cal = drawn_run
    sid = next(s for s in cal.draws if s in cal.cameras)
    kept = cal.draws[sid]
    # Five draws: 1 kept, 4 left out up to 6° / 45 cm away; then 4 kept, 1 left out.
    most = dataclasses.replace(
        kept, draws=5, left_out=[1, 2, 3, 4], farthest_deg=6.0, farthest_cm=45.0, centre=0
    )
    one = dataclasses.replace(most, left_out=[3])
    apart, stray = _assessed_with(cal, sid, most), _assessed_with(cal, sid, one)
    assert apart.reference_draws is not None and stray.reference_draws is not None
    assert stray.reference_draws.disagreement is None
    d = apart.reference_draws.disagreement
    assert d is not None and d.rotation_deg == pytest.approx(2.0)
    assert d.translation_cm == pytest.approx(15.0) and d.time_ms == 0.0
    assert any("most draws' ends lay elsewhere" in r for r in apart.reasons)
    assert not any("most draws' ends lay elsewhere" in r for r in stray.reasons)
    # The rest of the evidence is the same, so the term adds in quadrature. (This tiny run's
    # σ is hundreds of metres: the term moves it by a few parts in a billion, hence rel.)
    assert apart.prior_bound == stray.prior_bound
    for group, extra in (("rotation_deg", 2.0), ("translation_cm", 15.0)):
        a, b = getattr(apart.uncertainty, group), getattr(stray.uncertainty, group)
        assert a == pytest.approx(math.hypot(b, extra), rel=1e-13), group
        assert a != pytest.approx(b, rel=1e-13), group


def test_without_the_summed_step_the_offset_is_taken_from_the_run_nerfs_end(
    drawn_run: SoacCalibrator,
) -> None:
    # A LiDAR, or a checkpoint from before the summed step was kept. The probes render
    # through the run's own NeRF: from the mean of the draws' ends, the probe's optimum
    # lies off by draw 0's own deviation, which the draws' standard error already counts.
    # Shifting where draw 0 ended by ±v moves the offset as a vector:
    # |s - v|² + |s + v|² = 2|s|² + 2|v|², s the step from the mean.
    cal = drawn_run
    sid = next(s for s in cal.draws if s in cal.cameras)
    kept = cal.draws[sid]
    drawn = dataclasses.replace(kept, summed_probe_step=None)
    assert drawn.run_end_delta is not None
    v = [0.01, -0.02, 0.005, 0.06, 0.0, -0.08, 0.003]

    def offset(q: SensorQuality) -> tuple[float, float, float]:
        o = q.optimum_offset
        assert o.rotation_deg is not None and o.translation_cm is not None
        assert o.time_ms is not None
        return o.rotation_deg, o.translation_cm, o.time_ms

    def with_delta(delta: list[float] | None) -> SensorQuality:
        return _assessed_with(cal, sid, dataclasses.replace(drawn, run_end_delta=delta))

    shifted = with_delta(v)
    raw, plus = offset(with_delta(None)), offset(with_delta([-x for x in v]))
    minus = offset(shifted)
    sizes = (math.degrees(math.hypot(*v[:3])), 100 * math.hypot(*v[3:6]), 1e3 * abs(v[6]))
    for s, p, m, size in zip(raw, plus, minus, sizes, strict=True):
        assert p**2 + m**2 == pytest.approx(2 * s**2 + 2 * size**2, rel=1e-6)
    reported = shifted.reference_draws
    assert reported is not None and reported.run_end_offset is not None
    assert reported.optimum_over == "run-nerf"
    assert reported.run_end_offset.translation_cm == pytest.approx(100 * math.hypot(*v[3:6]))


@pytest.mark.slow
def test_a_run_far_from_the_truth_is_flagged(tmp_path_factory: pytest.TempPathFactory) -> None:
    """From a 20° / 2 m prior per axis a short run ends metres off (measured: 1.1° /
    313 cm / 5.7 ms): the assessment must call it unreliable, without ground truth."""
    from soac.calibration import calibration_from
    from soac.evaluate import calibration_errors
    from soac.synth import SynthConfig
    from tests.helpers import perturbed_synthetic_log

    cfg = SynthConfig(cameras=1, lidar=True, frames=20, width=64, height=40, supersample=1, seed=1)
    log = perturbed_synthetic_log(tmp_path_factory.mktemp("far"), cfg, (20.0, 2.0, 0.0))
    result = calibrate(
        log,
        tiny_config(
            epochs=6, steps_per_epoch=40, lidar_rays=256, lidar_teaches=False,
            lidar_registration_loss="surface", lidar_seen_only=True, w_lidar_scan=10.0,
            lidar_scan_gap_frames=10, lr_calib_start=8e-3, lr_calib_end=4e-3,
            lr_translation_scale=3.0,
        ),
    )  # fmt: skip
    _, gt = calibration_from("ground-truth", log)
    est = {k: r.pose() for k, r in result.sensors.items()}
    error = calibration_errors(est, gt, log.reference)["lidar_top"]
    assert error.translation_cm > 100, error  # the premise: the run did end far off
    q = SensorQuality.model_validate(result.sensors["lidar_top"].quality)
    assert q.verdict == "unreliable", q.reasons
    assert result.model_extra is not None and result.model_extra["verdict"] == "unreliable"
    # Its reported bound covers the actual error.
    assert q.uncertainty.translation_cm is not None
    assert 3 * q.uncertainty.translation_cm > error.translation_cm
