from __future__ import annotations

from typing import Any

from soac.trust.schema import Residual, Spread, worst
from soac.trust.verdict import Tolerance, against_unreliable, combine, judge, probe_spread

TOL = Tolerance(1.0, 10.0, 10.0)


def spread(r: float | None, t: float | None, dt: float | None) -> Spread:
    return Spread(rotation_deg=r, translation_cm=t, time_ms=dt)


def case(**changes: Any) -> tuple[str, list[str]]:
    args: dict[str, Any] = dict(
        residual=Residual(before=0.2, after=0.05, samples=1000),
        residual_name="photometric RMSE",
        overlap_fraction=0.8,
        uncertainty=spread(0.05, 0.5, 0.5),
        last_epoch_change=spread(0.01, 0.1, 0.1),
        change_from_prior=spread(5.0, 50.0, 100.0),
        at_bound=[],
        time_kept=False,
        time_note="time offset unobservable",
        open_scene=None,
        tolerance=TOL,
    )
    args.update(changes)
    return judge(**args)


def test_well_constrained_settled_improved_is_ok() -> None:
    verdict, reasons = case()
    assert verdict == "ok"
    assert "0.2" in reasons[0] and "0.05" in reasons[0]


def test_uncertainty_beyond_tolerance_needs_review() -> None:
    verdict, reasons = case(uncertainty=spread(0.05, 4.0, 0.5))
    assert verdict == "review"
    assert "translation 12 cm > 10 cm" in reasons[0]


def test_far_beyond_tolerance_is_unreliable() -> None:
    verdict, reasons = case(uncertainty=spread(2.0, 0.5, 0.5))
    assert verdict == "unreliable"
    assert reasons[0].startswith("poorly constrained")


def test_worse_fit_after_moving_is_unreliable() -> None:
    verdict, reasons = case(residual=Residual(before=0.1, after=0.2, samples=10))
    assert verdict == "unreliable"
    assert "got worse" in reasons[0]
    # Without moving, an equal-or-slightly-worse residual says nothing against the prior.
    verdict, _ = case(
        residual=Residual(before=0.1, after=0.103, samples=10),
        change_from_prior=spread(0.01, 0.1, 0.1),
    )
    assert verdict == "ok"


def test_bound_no_evidence_and_drive_limits() -> None:
    assert case(at_bound=["translation x"])[0] == "unreliable"
    verdict, reasons = case(residual=None, uncertainty=spread(None, None, None))
    assert verdict == "unreliable" and reasons[0].startswith("no evidence")
    verdict, reasons = case(time_kept=True, uncertainty=spread(0.05, 0.5, None))
    assert verdict == "review" and reasons == ["time offset unobservable"]
    verdict, reasons = case(open_scene="open scene (lidar_top: ...)")
    assert verdict == "review" and reasons[0].startswith("open scene")
    verdict, reasons = case(overlap_fraction=0.02)
    assert verdict == "review" and reasons[0].startswith("thin evidence")
    verdict, reasons = case(last_epoch_change=spread(0.5, 0.1, 0.1))
    assert verdict == "review" and reasons[0].startswith("not settled")
    verdict, reasons = case(self_trained=True)
    assert verdict == "review" and reasons[0].startswith("no independent evidence")


def test_an_unobservable_time_that_leaves_space_unconstrained_comes_first() -> None:
    verdict, reasons = case(time_kept=True, uncertainty=spread(0.05, 90.0, None))
    assert verdict == "unreliable"
    assert reasons[0] == "time offset unobservable"
    assert reasons[1].startswith("poorly constrained") and len(reasons) == 2


def test_combine_and_worst() -> None:
    c = combine(spread(3.0, 4.0, None), spread(4.0, 3.0, 1.0), scale=2.0)
    assert c.rotation_deg == 10.0 and c.translation_cm == 10.0 and c.time_ms is None
    assert worst(["ok", "unreliable", "review"]) == "unreliable"
    assert worst(["ok", "review"]) == "review"
    assert worst([]) == "ok"


def test_probe_spread_counts_the_probes_noise_once() -> None:
    # An estimate at the probe's optimum but for the probe's own noise: the distance is
    # that noise, not more evidence of error on top of it.
    noise_only = probe_spread(spread(0.2, 5.0, 3.0), spread(0.19, 5.1, 2.0))
    assert noise_only.rotation_deg == 0.2 and noise_only.translation_cm == 5.1
    assert noise_only.time_ms == 3.0
    far = probe_spread(spread(0.1, 1.0, None), spread(0.5, 12.0, None))
    assert far.rotation_deg == 0.5 and far.translation_cm == 12.0 and far.time_ms is None
    unknown = probe_spread(spread(None, None, None), spread(0.5, 12.0, None))
    assert unknown.rotation_deg is None and unknown.translation_cm is None


def test_scans_that_agree_less_than_at_the_prior_are_unreliable() -> None:
    worse = Residual(before=0.30, after=0.45, samples=2048)
    verdict, reasons = case(scan=worse)
    assert verdict == "unreliable"
    assert "scans agree less" in reasons[0] and "0.3" in reasons[0]
    better = Residual(before=0.45, after=0.30, samples=2048)
    assert case(scan=better)[0] == "ok"
    # Barely moved from the prior: its scans' agreement is no test of a change.
    assert case(scan=worse, change_from_prior=spread(0.1, 1.0, 1.0))[0] == "ok"


def test_a_fit_to_an_unreliable_sensors_scene_is_at_best_review() -> None:
    assert against_unreliable("ok", ["3σ within tolerance"], []) == (
        "ok",
        ["3σ within tolerance"],
    )
    verdict, reasons = against_unreliable("ok", ["3σ within tolerance"], ["cam_a"])
    assert verdict == "review" and len(reasons) == 1 and "cam_a" in reasons[0]
    verdict, reasons = against_unreliable("unreliable", ["not localised"], ["cam_a", "cam_b"])
    assert verdict == "unreliable" and reasons[0] == "not localised"
    assert "cam_a, cam_b" in reasons[1]
