"""The ``quality`` block of each sensor in a result, and the run-level trust summary."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict

Verdict = Literal["ok", "review", "unreliable"]
VERDICT_ORDER: dict[str, int] = {"ok": 0, "review": 1, "unreliable": 2}


def worst(verdicts: list[str]) -> Verdict:
    """The most severe of ``verdicts`` (``ok`` for none)."""
    return max(verdicts, key=VERDICT_ORDER.__getitem__, default="ok")  # type: ignore[return-value]


class _Model(BaseModel):
    model_config = ConfigDict(extra="allow", allow_inf_nan=False)


class Residual(_Model):
    """A residual of the sensor's data against other sensors' scene, at the prior and now."""

    before: float
    """At the prior (the calibration the run started from)."""
    after: float
    """At the result."""
    samples: int
    """Residual entries it is computed over (pixels x channels, or LiDAR rays)."""


class Spread(_Model):
    """A size per parameter group: rotation (deg), translation (cm), time (ms).

    ``None`` where it is unknown (no evidence) or, for time, where the offset was not estimated.
    """

    rotation_deg: float | None
    translation_cm: float | None
    time_ms: float | None


class ReferenceDraws(_Model):
    """Where the polish ended against each draw of the reference camera's NeRF (the run's
    first), and what their mean, the estimate, is left with."""

    draws: int
    left_out: list[int]
    """Draws whose end lay in another minimum, far from the central one, and were not
    averaged."""
    standard_error: Spread
    """Of the kept ends' mean: the part of the error that the draw of the NeRF leaves."""
    run_end_offset: Spread | None = None
    """How far the end against the run's own NeRF (draw 0), which the probes render
    through, lay from the mean; ``None`` where it was left out. Where ``optimum_over`` is
    ``run-nerf``, ``optimum_offset`` is measured from that end."""
    optimum_over: Literal["draws", "run-nerf"] = "run-nerf"
    """``draws``: ``optimum_offset`` is the step from the mean to the optimum of the
    quality probe summed over the kept draws' NeRFs (:mod:`soac.calib.reference_draws`);
    ``run-nerf``: through the run's own NeRF alone, from draw 0's end (a LiDAR, or a
    checkpoint written before the summed step was kept)."""
    centre: int | None = None
    """The draw whose end the others were measured from (``None``: none was, for a LiDAR's
    summed height, or not recorded, in a result from a checkpoint written before it was
    kept)."""
    centred_by: Literal["medoid", "loss", "summed"] = "medoid"
    """``medoid``: the end nearest the others; ``loss``: the ends disagreed, and the centre
    is the end of lowest registration loss averaged over every draw's NeRF; ``summed``: a
    LiDAR's height searched once over the loss summed over the draws, its standard error
    the leave-one-draw-out jackknife's."""
    disagreement: Spread | None = None
    """Where most draws' ends were left out: the farthest one's distance from the centre
    over ``quality_restart_sigmas``, read as a restart's rival is (a lower bound on one
    standard deviation, part of the uncertainty). Equally good NeRFs then place the sensor
    apart, and the one end kept says nothing of how far. ``None`` while most were kept."""


class SensorQuality(_Model):
    verdict: Verdict
    reasons: list[str]
    """Why, in words; the first reason is the decisive one."""
    photometric_rmse: Residual | None = None
    """Cameras: RMS colour residual (0..1) of its pixels rendered by the other NeRFs, in the
    space those NeRFs were trained on."""
    own_fit_rmse: float | None = None
    """Cameras (SOAC): the same residual of its own NeRF on its own pixels, the floor."""
    depth_l1_m: Residual | None = None
    """LiDARs registered by depth: mean absolute range residual against the NeRFs."""
    surface_miss: Residual | None = None
    """LiDARs registered by surface: mean share (0..1) of each ray's rendering weight that
    misses its measured range, against the NeRFs (in their seen space)."""
    scan_consistency: Residual | None = None
    """LiDARs fitted to their own scans' agreement too (``w_lidar_scan``): mean Cauchy loss
    of point-to-plane distances between scans placed by the calibration (no NeRF in it)."""
    overlap_fraction: float
    """Share of its probe rays that land in space another sensor's NeRF was trained on."""
    last_epoch_change: Spread
    """How far the estimate still moved over the last epoch."""
    statistical: Spread
    """Cluster-robust (per patch or scan) standard deviation of the probe's estimate."""
    optimum_offset: Spread
    """Distance to the local optimum of the probe residual (Gauss-Newton) from the
    estimate; where the estimate is the mean over reference NeRF draws, as
    ``reference_draws.optimum_over`` says."""
    time_compensation: Spread | None = None
    """Time offset kept at the prior: the rotation and translation that the prior's
    assumed time error (``time_prior_sigma_ms``) hides in the space-only estimate."""
    restart_spread: Spread | None = None
    """Cameras (SOAC): the farthest distance from the estimate at which a restart around
    it ended inside its loss's ``quality_restart_sigmas`` region, divided by that many
    sigmas, a lower bound on one standard deviation, stated for the quality probe's
    ``quality_patches`` as ``statistical`` is (:mod:`soac.trust.restarts`); zero where none
    did."""
    prior_bound: Spread | None = None
    """Sensors whose estimate the restarts found not localised, or that are judged
    ``unreliable`` for any other reason: its change from the prior plus the prior's own σ
    (``rotation_prior_sigma_deg`` and the like), all that is then known of its error. It
    joins the uncertainty."""
    reference_draws: ReferenceDraws | None = None
    """Cameras (SOAC) polished against several draws of the reference NeRF
    (``polish_reference_draws``): how their ends spread."""
    uncertainty: Spread
    """One standard deviation per parameter group."""
    time_offset: Literal["estimated", "kept-prior"]
    time_signature_mps: float | None = None
    """How much of a time offset's effect no constant correction can absorb (observability)."""
