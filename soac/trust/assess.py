"""The quality block of every sensor of a finished run, and the run's trust summary."""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Any

import torch

from soac.calib.dataset import LidarBatch, sample_lidar, sample_patches
from soac.calib.probes import (
    Evidence,
    Probe,
    camera_probe,
    delta_to,
    evaluate,
    lidar_probe,
    scan_fit,
    scan_probe,
    spread_of,
)
from soac.calib.progress import StopCallback
from soac.calib.scan_match import partner_frames
from soac.calibration import pose_difference
from soac.log.observability import TimeObservability, scene_structure
from soac.log.schema import SensorPose
from soac.trust.restarts import Restarts, restart_spread
from soac.trust.schema import ReferenceDraws, Residual, SensorQuality, Spread, worst
from soac.trust.verdict import Tolerance, against_unreliable, combine, judge, probe_spread

if TYPE_CHECKING:
    from soac.calib.config import CalibConfig
    from soac.calib.trainer import Calibrator

PROBE_SEED_OFFSET = 7_654_321
"""Probes are drawn apart from the training batches, and the same on resume."""


def _between(a: SensorPose, b: SensorPose, with_time: bool = True) -> Spread:
    rot, tr, dt = pose_difference(a, b)
    return Spread(
        rotation_deg=rot, translation_cm=100 * tr, time_ms=1e3 * dt if with_time else None
    )


def _last_epoch_change(cal: Calibrator, sid: str, with_time: bool) -> Spread:
    hist = cal.epoch_estimates
    if not hist or sid not in hist[-1]:
        return Spread(rotation_deg=None, translation_cm=None, time_ms=None)
    # After a single epoch, all of the movement so far happened in the last one.
    a = SensorPose.model_validate(hist[-2][sid]) if len(hist) > 1 else cal.priors[sid]
    return _between(a, SensorPose.model_validate(hist[-1][sid]), with_time)


def _hidden_by_time(obs: TimeObservability | None, sigma_ms: float) -> Spread | None:
    """What an unverified prior time offset may hide in the space-only estimate."""
    if obs is None:
        return None
    rot, tr = obs.hidden_by_time(sigma_ms / 1e3)
    return Spread(rotation_deg=rot, translation_cm=tr, time_ms=None)


def _restarts(cal: Calibrator, sid: str, should_stop: StopCallback | None) -> Restarts | None:
    from soac.calib.soac_method import SoacCalibrator

    # MOISST has no other camera's NeRF to register a camera against.
    if sid not in cal.cameras or not isinstance(cal, SoacCalibrator):
        return None
    return restart_spread(cal, sid, should_stop)


_BOUND_REASON = (
    "its uncertainty is the prior's bound (its change from the prior plus the prior's own "
    "σ): an estimate judged unreliable tells nothing more of its error"
)


def _prior_bound(change: Spread, cfg: CalibConfig, with_time: bool) -> Spread:
    """What is known of an estimate's error when the loss does not localise it, or the
    evidence speaks against it: its change from the prior plus how far the prior may be
    off (triangle inequality); no time where the offset was kept."""
    time_ms = (change.time_ms or 0.0) + cfg.time_prior_sigma_ms if with_time else None
    return Spread(
        rotation_deg=(change.rotation_deg or 0.0) + cfg.rotation_prior_sigma_deg,
        translation_cm=(change.translation_cm or 0.0) + cfg.translation_prior_sigma_cm,
        time_ms=time_ms,
    )


def _reference_draws(cal: Calibrator, sid: str, learn_time: bool) -> ReferenceDraws | None:
    d = cal.draws.get(sid)
    if d is None:
        return None
    error = Spread(
        rotation_deg=d.rotation_deg,
        translation_cm=d.translation_cm,
        time_ms=d.time_ms if learn_time else None,
    )
    # Leaving one stray end out is what the outlier test is for; most of them left out
    # means the kept end is one placement among several (on a 12-frame log one camera
    # kept 1 of 5, ended 68 cm off and claimed 3σ 26 cm without this:
    # benchmarks/results/2026-12-23-cpu-preset-small-logs/).
    most_left_out = 2 * len(d.left_out) > d.draws and d.centred_by != "summed"
    sigmas = cal.cfg.quality_restart_sigmas
    disagreement = (
        Spread(
            rotation_deg=d.farthest_deg / sigmas,
            translation_cm=d.farthest_cm / sigmas,
            time_ms=0.0 if learn_time else None,
        )
        if most_left_out
        else None
    )
    run_end = _run_end(cal, sid)
    return ReferenceDraws(
        draws=d.draws,
        left_out=d.left_out,
        standard_error=error,
        run_end_offset=None
        if run_end is None
        else Spread(**spread_of(run_end, learn_time, covariance=False)),
        centre=d.centre,
        centred_by=d.centred_by,
        optimum_over="run-nerf" if d.summed_probe_step is None else "draws",
        disagreement=disagreement,
    )


def _run_end(cal: Calibrator, sid: str) -> torch.Tensor | None:
    """``(7,)`` draw 0's end relative to the drawn estimate
    (:attr:`soac.calib.reference_draws.DrawSpread.run_end_delta`), where one was kept."""
    d = cal.draws.get(sid)
    if d is None or d.run_end_delta is None:
        return None
    return torch.tensor(d.run_end_delta, dtype=torch.float64)


def _summed_step(cal: Calibrator, sid: str) -> torch.Tensor | None:
    """The drawn camera's probe step summed over the kept draws (the polish's), if kept."""
    d = cal.draws.get(sid)
    if d is None or d.summed_probe_step is None:
        return None
    return torch.tensor(d.summed_probe_step, dtype=torch.float64)


def _optimum_offset(cal: Calibrator, sid: str, ev: Evidence, learn_time: bool) -> Spread:
    """How far the probe's optimum lies from the estimate, measured as the estimate was made.

    Where the estimate is the mean of the polish's ends over reference NeRF draws and the
    polish kept the optimum of the quality probe summed over the kept draws' NeRFs
    (:mod:`soac.calib.reference_draws`), that step's size. A probe through one NeRF measures how far
    that draw's end lies from what its probe prefers, about that draw's deviation from the
    mean, which the draws' standard error already counts at the mean's size.

    Otherwise the distance from where the sensor's registration ended against the NeRFs
    the probe renders through: for a drawn sensor without the summed step (a LiDAR, a
    checkpoint from before it was kept), from draw 0's end, the run's own NeRF's, since
    the distance from the mean would count draw 0's deviation again beside the draws'
    standard error, and at its full size rather than the mean's."""
    summed = _summed_step(cal, sid)
    if summed is not None:
        return Spread(**spread_of(summed, learn_time, covariance=False))
    step, run_end = ev.step, _run_end(cal, sid)
    if step is not None and run_end is not None:
        step = step - run_end[: step.numel()].to(step.dtype)
    return Spread(**spread_of(step, learn_time, covariance=False))


def _not_localised(restarts: Restarts | None, bound: Spread | None) -> str | None:
    if restarts is None or bound is None:
        return None
    return (
        f"not localised: {restarts.far_rivals} of the restarts {restarts.distances_m[-1]:g} m "
        f"away end inside its {restarts.sigmas:g}σ loss region ({restarts.rivals} of "
        f"{restarts.starts} in all), so the registration does not tell it from poses a "
        f"metre off; its error is known only to within its change from the prior plus the "
        f"prior's own σ ({bound.rotation_deg:.3g}°, {bound.translation_cm:.3g} cm"
        + ("" if bound.time_ms is None else f", {bound.time_ms:.3g} ms")
        + "), which the uncertainty includes"
    )


def _better_minimum(restarts: Restarts | None, gain: float) -> str | None:
    """Words for a restart that fitted clearly better (by the basin hop's margin)."""
    if restarts is None or restarts.best_loss >= (1.0 - gain) * restarts.loss:
        return None
    return (
        f"a restart {restarts.best_cm:.0f} cm away fits clearly better (loss "
        f"{restarts.loss:.4g} → {restarts.best_loss:.4g}): the estimate is not the best "
        "minimum nearby"
    )


def _time_state(cal: Calibrator, sid: str) -> str:
    return "estimated" if cal.calib.learns_time(sid) else "kept-prior"


def _own_fit(cal: Calibrator, cid: str, patches: Any) -> float | None:
    own = cal.own_target(cid)
    if own is None:
        return None
    p = camera_probe(cal.calib, cal.cameras[cid], own, patches, cal.cfg.visibility_min_fraction)
    if p.clusters.numel() == 0:
        return None
    return float(p.at_zero().pow(2).mean().sqrt())


def _scan_evidence(
    cal: Calibrator,
    lid: str,
    batch: LidarBatch,
    probes: list[Probe],
    back: torch.Tensor,
    gen: torch.Generator,
) -> tuple[list[Probe], Residual]:
    """The LiDAR's scan consistency as a support probe, and its fit at the prior (``back``
    leads there) and now.

    The probes are weighted as the registration weighs its terms (each a weighted mean over
    its rays), so the covariance is that of the loss the estimate minimised."""
    cfg = cal.cfg
    lidar = cal.lidars[lid]
    targets = cal.scan_targets[lid]
    partner = partner_frames(batch.frame, len(lidar.t_rel), cfg.lidar_scan_gap_frames, gen)
    gate, scale = cfg.lidar_scan_gate_m, cfg.lidar_scan_scale_m
    probe = scan_probe(cal.calib, lidar, targets, batch, partner, gate, scale)
    probe.weight = cfg.w_lidar_scan / max(probe.clusters.numel(), 1)
    for p in probes:
        p.weight = cfg.w_depth / max(p.clusters.numel(), 1)
    zero = torch.zeros(7, dtype=torch.float64, device=lidar.points.device)
    back = back.to(zero.device)
    fit = Residual(
        before=scan_fit(cal.calib, lidar, targets, batch, partner, back, gate, scale),
        after=scan_fit(cal.calib, lidar, targets, batch, partner, zero, gate, scale),
        samples=int(batch.frame.shape[0]),
    )
    return [probe], fit


def assess(
    cal: Calibrator, should_stop: StopCallback | None = None
) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """Per-sensor ``quality`` dicts and run-level extras (``verdict``, ``observability``,
    ``warnings``) for a calibrator that has finished its run; ``should_stop`` is asked
    through the restarts (:mod:`soac.trust.restarts`), the part that takes minutes."""
    cfg = cal.cfg
    tol = Tolerance(*cfg.ok_tolerance)
    gen = torch.Generator().manual_seed(cfg.seed + PROBE_SEED_OFFSET)
    structure = scene_structure(cal.log)
    open_scene = next(
        (f"open scene ({lid}: {s.describe()})" for lid, s in structure.items() if s.open_scene),
        None,
    )
    estimate = cal.calib.estimate()
    hops = {h.camera: h for h in cal.multistart_moves}
    out: dict[str, dict[str, Any]] = {
        cal.reference: {
            "verdict": "ok",
            "reasons": ["the reference sensor defines the frame; it is not calibrated"],
        }
    }
    checked_against: dict[str, set[str]] = {}
    """Per calibrated sensor, the NeRFs (named by their cameras) its evidence comes from."""
    for sid in cal.priors:
        if sid == cal.reference:
            continue
        learn_time = cal.calib.learns_time(sid)
        own: float | None = None
        probes: list[Probe] = []
        support: list[Probe] = []
        scan: Residual | None = None
        back = delta_to(cal.calib, sid, cal.priors[sid])
        targets = cal.registration_targets(sid)
        checked_against[sid] = {t.name for t in targets}
        if sid in cal.cameras:
            cam = cal.cameras[sid]
            patches = sample_patches(cam, cfg.quality_patches, cfg.patch_size, gen)
            probes = [
                camera_probe(cal.calib, cam, t, patches, cfg.visibility_min_fraction)
                for t in targets
            ]
            own = _own_fit(cal, sid, patches)
            kind, name = "photometric", "photometric RMSE"
        else:
            lidar = cal.lidars[sid]
            batch = sample_lidar(lidar, cfg.quality_lidar_rays, gen)
            kind, seen_only = cal.lidar_check()
            probes = [
                lidar_probe(cal.calib, lidar, t, batch, cal.box, kind, seen_only) for t in targets
            ]
            name = "LiDAR depth L1 (m)" if kind == "depth" else "LiDAR surface miss"
            if sid in cal.scan_targets:
                support, scan = _scan_evidence(cal, sid, batch, probes, back, gen)
        # A drawn camera's offset is the step summed over the draws (_optimum_offset).
        with_step = _summed_step(cal, sid) is None
        ev: Evidence = evaluate(probes, back, learn_time, support, with_step=with_step)
        residual = (
            Residual(before=ev.before, after=ev.after, samples=ev.samples)
            if ev.samples and math.isfinite(ev.after) and math.isfinite(ev.before)
            else None
        )
        statistical = Spread(**spread_of(ev.covariance, learn_time, covariance=True))
        offset = _optimum_offset(cal, sid, ev, learn_time)
        moved = _last_epoch_change(cal, sid, learn_time)
        obs = cal.time_observability.get(sid)
        hidden = _hidden_by_time(obs, cfg.time_prior_sigma_ms) if not learn_time else None
        restarts = _restarts(cal, sid, should_stop)
        change = _between(estimate[sid], cal.priors[sid])
        localised = restarts is None or restarts.localised
        bound = None if localised else _prior_bound(change, cfg, learn_time)
        rivals = restarts.spread if restarts is not None else None
        draws = _reference_draws(cal, sid, learn_time)
        drawn = draws.standard_error if draws is not None else None
        apart = draws.disagreement if draws is not None else None
        extra = [t for t in (hidden, rivals, bound, drawn, apart) if t is not None]
        terms = (probe_spread(statistical, offset), moved, *extra)
        uncertainty = combine(*terms, scale=cfg.uncertainty_scale)
        time_note = (
            f"time offset unobservable on this drive ({obs.describe() if obs else ''}); "
            f"kept at the prior's {1e3 * cal.priors[sid].time_offset_s:.1f} ms, unverified"
        )
        if hidden is not None:
            time_note += (
                f"; an error of {cfg.time_prior_sigma_ms:g} ms there moves it "
                f"{hidden.translation_cm:.3g} cm and {hidden.rotation_deg:.3g}°, which the "
                "uncertainty includes"
            )
        verdict, reasons = judge(
            residual=residual,
            residual_name=name,
            scan=scan,
            overlap_fraction=ev.overlap_fraction,
            uncertainty=uncertainty,
            last_epoch_change=moved,
            change_from_prior=change,
            not_localised=_not_localised(restarts, bound),
            at_bound=cal.calib.at_bound(sid),
            time_kept=not learn_time,
            time_note=time_note,
            open_scene=open_scene,
            tolerance=tol,
            self_trained=cal.self_trained(sid),
            better_minimum=_better_minimum(restarts, cfg.hop_min_gain),
        )
        if verdict == "unreliable" and bound is None:
            # The evidence speaks against the estimate, so the curvature and the probes
            # around it say nothing of its error either: what is known is where it went
            # from the prior, and how far the prior may be off. (Before this, the
            # straight drive's LiDAR of the trust bench, 8.2° off, said 3σ 4.8°.)
            bound = _prior_bound(change, cfg, learn_time)
            uncertainty = combine(*terms, bound, scale=cfg.uncertainty_scale)
            reasons = [*reasons, _BOUND_REASON]
        if restarts is not None and restarts.rivals and restarts.localised:
            reasons = [*reasons, restarts.describe()]
        if sid in hops:
            reasons = [*reasons, hops[sid].describe()]
        if sid in cal.draws:
            reasons = [*reasons, cal.draws[sid].describe()]
        if apart is not None:
            reasons = [
                *reasons,
                f"most draws' ends lay elsewhere: the farthest's distance over "
                f"{cfg.quality_restart_sigmas:g} ({apart.rotation_deg:.2g}° / "
                f"{apart.translation_cm:.3g} cm at 1σ) is part of the uncertainty",
            ]
        q = SensorQuality(
            verdict=verdict,  # type: ignore[arg-type]
            reasons=reasons,
            photometric_rmse=residual if sid in cal.cameras else None,
            own_fit_rmse=own,
            depth_l1_m=residual if kind == "depth" else None,
            surface_miss=residual if kind == "surface" else None,
            scan_consistency=scan,
            overlap_fraction=ev.overlap_fraction,
            last_epoch_change=moved,
            statistical=statistical,
            optimum_offset=offset,
            time_compensation=hidden,
            restart_spread=rivals,
            prior_bound=bound,
            reference_draws=draws,
            uncertainty=uncertainty,
            time_offset=_time_state(cal, sid),  # type: ignore[arg-type]
            time_signature_mps=obs.signature_mps if obs else None,
        )
        out[sid] = q.model_dump(mode="json")
    unreliable = {sid for sid, q in out.items() if q["verdict"] == "unreliable"}
    for sid, names in checked_against.items():
        q = out[sid]
        partners = sorted(names & unreliable - {sid})
        q["verdict"], q["reasons"] = against_unreliable(q["verdict"], q["reasons"], partners)
    warnings = [
        f"{sid}: {o.describe()}" for sid, o in cal.time_observability.items() if not o.observable
    ]
    warnings += [f"{lid}: {s.describe()}" for lid, s in structure.items() if s.open_scene]
    extras = {
        "verdict": worst([q["verdict"] for q in out.values()]),
        "observability": {
            # The figures `soac validate` prints, plus what the run did with each offset.
            "time": {
                sid: {**dataclasses.asdict(o), "time_offset": _time_state(cal, sid)}
                for sid, o in cal.time_observability.items()
            },
            "scene": {lid: dataclasses.asdict(s) for lid, s in structure.items()},
        },
        "warnings": warnings,
    }
    return out, extras
