"""The calibration configuration: one pydantic model, a docstring per field, three presets.

``paper`` holds the supplementary material's values (Tab. 5: 20 epochs, calibration lr 1e-3
to 1e-4, visibility grid 20, batches of 100 patches of 15x15, loss weights 1 / 1 / 0.1 / 1 /
1e-4, bounds 2 m and 500 ms); ``cpu`` is sized for a 2-core machine and ``gpu`` for a CUDA
worker. Any field can be overridden from a JSON file or a job request.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator


class CalibConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True, frozen=True)

    method: Literal["soac", "moisst"] = "soac"
    """SOAC (one NeRF per camera, alternating) or the MOISST baseline (one NeRF, joint)."""
    epochs: int = Field(20, ge=1)
    """Epochs of training; schedules (delays, grid rebuilds, lr decay) count in epochs."""
    steps_per_epoch: int = Field(200, ge=1)
    """Mini-batches per epoch."""
    patch_size: int = Field(15, ge=3)
    """Side of the square pixel patches (DSSIM and depth smoothness need patches)."""
    patches_per_camera: int = Field(100, ge=1)
    """Patches drawn from each camera per mini-batch."""
    lidar_rays: int = Field(4096, ge=0)
    """LiDAR rays drawn per LiDAR per mini-batch."""
    downscale: int | None = Field(1, ge=1)
    """Integer image downscale factor (area average); the paper uses 4 on KITTI-360.
    ``None`` takes it from the log (:func:`soac.calib.budget.image_downscale`): the smallest
    factor that brings the reference camera to at most ``focal_px``."""
    focal_px: float = Field(100.0, gt=0)
    """With ``downscale`` ``None``: the focal length, in pixels per radian, that images are
    brought down to, so that a preset sees the same angle per pixel in every log (a pixel
    of it is what a rotation resolves to before sub-pixel fitting)."""

    encoding: Literal["triplane", "triplane-sum", "hashgrid"] = "triplane"
    """Spatial encoding of the radiance fields."""
    resolutions: tuple[int, ...] = (64, 128, 256, 512)
    """Tri-plane cells along the longest axis of the inner box, per level."""
    features: int = Field(8, ge=1)
    """Channels per tri-plane level."""
    hidden: int = Field(64, ge=8)
    """Width of the field MLPs."""
    proposal_resolutions: tuple[tuple[int, ...], ...] = ((64, 128), (128, 256))
    """Tri-plane resolutions of each proposal stage's density field."""
    proposal_samples: tuple[int, ...] = (256, 96)
    """Samples per ray of each proposal stage (nerfacto: 256 then 96)."""
    fine_samples: int = Field(48, ge=4)
    """Samples per ray of the radiance field (the paper's nerfacto setting is 48)."""
    proposal_warmup_steps: int = Field(300, ge=0)
    """Steps over which proposal sampling goes from uniform to fully importance-driven."""
    near_m: float = Field(1.0, gt=0)
    """Nearest sample distance."""
    far_m: float = Field(1000.0, gt=0)
    """Farthest sample distance; the contraction maps it close to the box boundary."""
    unit_m: float = Field(10.0, gt=0)
    """Samples are linear in distance up to here and linear in disparity beyond."""
    box_margin_m: tuple[float, float, float] = (30.0, 30.0, 12.0)
    """The inner box is the trajectory's bounding box grown by this much per axis."""

    coarse_to_fine_epochs: tuple[float, float] | None = None
    """``(start, end)`` epochs over which the radiance fields' encoding levels join one by
    one, coarsest first (BARF's coarse-to-fine, Lin et al. 2021); until ``start`` only the
    coarsest level is on. ``None`` keeps every level on from the start (the paper).
    Registered against fine detail, a camera whose prior is far off can stop behind a
    barrier between it and the truth; a smooth field has none. On the bench log (cpu
    preset, one thread) the front-left camera, which stops about 1 m off on seeds 3 and 4
    (against the reference NeRF at the end of seed 4, its photometric loss along the
    reference's x axis, all else at the truth, is 0.011 at the truth, 0.044 at +0.8 m and
    0.030 at +1.2 m: a second minimum behind a barrier), came to 12.6 and 12.0 cm with
    ``(1, 4)`` and 3 levels at first; but on seeds 0 and 1 the cameras ended at 6.7-14.8
    cm (without it 1.5-9.2 cm) and seed 1's LiDAR 65 cm off in height, so no preset turns
    it on."""
    coarse_to_fine_levels: int = Field(1, ge=1)
    """Levels on (coarsest first) until ``coarse_to_fine_epochs`` starts; more than
    ``resolutions`` has means all of them (a preset's value then fits smaller fields)."""

    lr_field: float = Field(1e-2, gt=0)
    """Adam learning rate of the fields, decayed tenfold over the run."""
    lr_calib_start: float = Field(1e-3, gt=0)
    """Calibration learning rate at the start."""
    lr_calib_end: float = Field(1e-4, gt=0)
    """Calibration learning rate at the end (exponential decay)."""
    lr_translation_scale: float = Field(1.0, gt=0)
    """Factor on the calibration learning rate for translation corrections. Adam moves a
    parameter by about its learning rate per step, whatever the gradient's size; one unit of
    the bounded translation parameter is about a metre, one of rotation a radian (57°), so
    at equal rates a 0.5 m error takes six times the steps of a 5° one."""
    lr_time_scale: float = Field(1.0, gt=0)
    """Factor on the calibration learning rate for time-offset corrections."""
    w_photo: float = 1.0
    """Weight of the photometric L2 loss (L_C and L_Cam)."""
    w_dssim: float = 0.1
    """Weight of the patch DSSIM loss."""
    w_depth: float = 1.0
    """Weight of the LiDAR depth L1 loss (L_D), in metres."""
    w_depth_scene: float | None = Field(None, ge=0)
    """Weight of the LiDAR depth loss when it trains the NeRFs (scene step); ``None`` uses
    ``w_depth``. Below it, the cameras' photometric consistency keeps more say over the
    NeRFs' geometry, which a LiDAR with a wrong extrinsic would otherwise bend to fit it."""
    w_line_of_sight: float = Field(0.0, ge=0)
    """Weight of a line-of-sight loss on LiDAR rays in the scene step (no weight before the
    measured range, all of it near it); 0 is the paper's expected-depth L1 alone."""
    w_smooth: float = 1e-4
    """Weight of the depth smoothness loss."""
    w_interlevel: float = 1.0
    """Weight of the proposal (interlevel) loss."""
    w_distortion: float = Field(0.0, ge=0)
    """Weight of Mip-NeRF 360's distortion loss on camera rays while the NeRFs train (in the
    sampler's normalised spacing; nerfacto uses 0.002): it pulls each ray's weight into one
    surface. 0 is the paper's losses alone."""

    translation_bound_m: float = Field(2.0, gt=0)
    """Translation corrections are bounded by a scaled sigmoid to this (per axis)."""
    time_bound_s: float = Field(0.5, gt=0)
    """Time-offset corrections are bounded to this."""
    learn_time: bool = True
    """Learn time offsets; off, the prior's offsets are kept."""
    unobservable_time: Literal["keep-prior", "learn"] = "keep-prior"
    """What to do with a sensor whose time offset the drive cannot tell from its
    translation (straight line, near-constant speed; Sec. 4.3): keep the prior's offset and
    calibrate space only, or learn it anyway."""
    min_time_signature_mps: float = Field(0.3, ge=0)
    """A time offset is observable when the part of its effect that no constant correction
    absorbs (the time signature, m/s) reaches this."""
    visibility_resolution: int = Field(20, ge=2)
    """Cells per axis of each NeRF's boolean visibility grid (contracted space)."""
    visibility_rebuild_epochs: int = Field(2, ge=1)
    """Visibility grids are emptied and refilled this often, as the calibration moves."""
    visibility_min_fraction: float = Field(0.5, ge=0, le=1)
    """A registration ray is kept when this share of its weight lies in seen space."""
    min_pair_overlap: float = Field(0.05, ge=0, le=1)
    """A camera is registered against another camera's NeRF only if, at the priors, at
    least this share of its view is seen by that camera (the visibility grids then pick
    the rays)."""
    delay_epochs: dict[str, int] | None = None
    """Per-sensor NeRF delay (cameras: when their NeRF joins registration; LiDARs: when they
    are first used). Sensors not named get a delay derived from measured overlap."""
    lidar_depth_delay_epochs: int = Field(0, ge=0)
    """Epochs, after a LiDAR is first used, during which it is only registered against the
    NeRFs (Eq. 7) and does not yet train them (Eq. 5): depth cast from a badly wrong
    extrinsic would bend every NeRF's geometry towards it, and the cameras registering
    against that geometry with it. 0 is the paper's schedule."""
    lidar_nerfs: Literal["all", "unshared", "reference"] = "all"
    """Which NeRFs each LiDAR trains (Eq. 5) and is registered against (Eq. 7): every
    camera's (the paper), or only those no camera is registered against (with three
    cameras, the two diagonals' NeRFs; every NeRF where there are none). Depth cast from a
    LiDAR whose extrinsic is still wrong bends the geometry it teaches, and a camera
    registered against that NeRF follows it; ``unshared`` keeps the cameras' registration
    targets photometric while the LiDAR is calibrated through the others; ``reference``,
    only the reference camera's NeRF, the one whose place no estimate decides (a camera
    still off bends its own NeRF, and a LiDAR registered against it follows)."""
    lidar_registration_loss: Literal["depth", "surface"] = "depth"
    """What registers a LiDAR against a NeRF (Eq. 7): ``depth``, the L1 of the expected
    depth to the measured range (the paper's); ``surface``, one minus the share of the ray's
    weight at the measured range (:func:`soac.nerf.losses.surface_miss`), which keeps its
    minimum at the true pose on NeRFs fitted to images alone."""
    lidar_teaches: bool = True
    """Whether the LiDARs' depth trains the NeRFs (Eq. 5, the paper). Off, a LiDAR is only
    registered against NeRFs the cameras built: it cannot bend the geometry it is measured
    against, nor fit its own wrong pose."""
    lidar_seen_only: bool = False
    """Register a LiDAR (Eq. 7) through each NeRF's density only where that NeRF's camera
    has seen (its visibility grid): elsewhere the density is what the initialisation left,
    and a LiDAR ray from behind and above the cameras crosses metres of it before the
    surface it measured."""
    train_idle_nerfs: bool = True
    """SOAC: train every camera's NeRF (the paper), also one no sensor is registered
    against. Off, such an idle NeRF is not trained: it would decide nothing but its own
    camera's ``own_fit_rmse`` evidence (then absent). With three cameras and the LiDAR
    registered through the reference's NeRF alone (``lidar_nerfs``), the two front
    diagonals' NeRFs are idle (they share no view with each other): two thirds of each
    step's scene training. With side cameras, which overlap the diagonals, none is."""
    w_lidar_scan: float = Field(0.0, ge=0)
    """Weight of the LiDAR scan-to-scan consistency (:mod:`soac.calib.scan_match`) in each
    LiDAR's registration: its scans, placed by its calibration along the reference
    trajectory, must agree with each other. Not in the paper (0): it constrains the
    translation along the street and the time offset, which camera NeRFs hardly do."""
    lidar_scan_gap_frames: int = Field(15, ge=1)
    """Scans paired for the consistency lie 1 to this many frames apart: the further, the
    more the vehicle turned between them (what makes translation observable)."""
    lidar_scan_targets: int = Field(2048, ge=16)
    """Points per scan with a plane normal that the consistency matches against."""
    lidar_scan_gate_m: float = Field(1.0, gt=0)
    """A point farther than this from every target of its partner scan is left out."""
    lidar_scan_scale_m: float = Field(0.05, gt=0)
    """Scale of the Cauchy loss on point-to-plane distances."""
    lidar_delay_fraction: float = Field(0.3, ge=0, lt=1)
    """Default LiDAR delay as a fraction of the epochs (the paper's 6 of 20 on KITTI-360);
    until then the LiDAR is not used at all."""
    polish_steps: int = Field(0, ge=0)
    """SOAC: after the last epoch, each non-reference camera is registered this many steps
    more against the final NeRFs, frozen (``soac/calib/polish.py``): during training it
    trails NeRFs that every step changes. 0 ends with the last training step."""
    polish_lidar_height_m: float = Field(0.0, ge=0, le=1.5)
    """SOAC: after the cameras' polish, each LiDAR is moved along the axis the drive turns
    about (its height, which its scans cannot see) to where its registration loss through
    its final NeRFs, frozen, is lowest within this many metres (``soac/calib/
    lidar_height.py``): the surfaces' basin is narrow, and a LiDAR outside it stays there.
    Where it registers against the reference's and that is drawn more than once
    (``polish_reference_draws``), searched again over the loss summed over the draws,
    which places it. 0: none (the paper)."""
    polish_lidar_rays: int = Field(2048, ge=8)
    """LiDAR rays on which the height search compares its offsets, the same for all."""
    polish_w_dssim: float | None = Field(None, ge=0)
    """DSSIM weight of the polish's registration loss; ``None``: ``w_dssim``. Structure,
    not the NeRFs' blurred or view-dependent colour, is what places a camera."""
    polish_reference_draws: int = Field(1, ge=1)
    """SOAC: how many reference NeRFs the polish registers each camera against, one after
    another from the same start (the cameras registered against the reference camera's
    NeRF): the run's, and fresh ones trained on the reference images alone. Their ends are
    combined (``soac/calib/draws.py``) and their spread enters the uncertainty: where the
    reference's NeRF is the only one a camera registers against, the draw of that NeRF
    sets where the polish ends. Each draw costs one NeRF's training and one polish."""
    polish_outlier_deg: float = Field(1.0, gt=0)
    """An end whose rotation lies this far from the central one of the draws' ends is left
    out of their mean: it settled in another minimum (bench seed 3's, 4.9° off). The
    central end is their medoid, or, where the medoid leaves one out, the end of lowest
    registration loss over every draw's NeRF (``soac.calib.polish.centre_by_loss``)."""
    polish_outlier_cm: float = Field(20.0, gt=0)
    """An end whose translation lies this far from the central end is left out likewise."""
    polish_draws_beside: bool = True
    """Train the polish's fresh reference NeRF draws from the run's start, in a process of
    their own beside it, where the run is on a CPU with two threads or more (it lends that
    process one: ``soac/calib/background.py``). Off, the polish trains them in turn. The
    draws are the same either way but for how one thread's float sums differ from two's."""
    hop_fraction: float | None = Field(None, gt=0, lt=1)
    """SOAC only. After this share of the epochs (rounded; at least one, and never the
    last) each non-reference camera is also registered, fields frozen, from starts
    ``hop_distances_m`` from its estimate in the reference camera's horizontal plane; a
    start that ends at a registration loss clearly lower than the estimate's
    (``hop_min_gain``) replaces it, and training goes on from there. ``None``: no hop (the
    paper). A camera that shares a repeated or weakly parallaxed view with the reference
    can settle in a second minimum a metre off; its prior's direction does not say where
    the right one lies."""
    hop_distances_m: tuple[float, ...] = (0.5, 1.0)
    """Distances of the starts from the estimate, each tried in eight directions of the
    reference camera's horizontal (x, z) plane."""
    hop_steps: int = Field(40, ge=1)
    """Registration steps from each start."""
    hop_probe_patches: int = Field(200, ge=4)
    """Fixed patches on which the estimate and each start's end are compared."""
    hop_min_gain: float = Field(0.2, ge=0, lt=1)
    """A start replaces the estimate only if it ends with a registration loss this share
    below the estimate's on the probe patches."""
    warmup_epochs: int = Field(0, ge=0)
    """Epochs during which only the NeRFs train and every calibration stays at its prior:
    registering against a NeRF that has seen a few hundred rays only adds noise."""
    quality: bool = True
    """After calibrating, compute each sensor's evidence, uncertainty and verdict."""
    quality_patches: int = Field(1024, ge=4)
    """Patches per camera in the quality probes. More shrink the probe's spread and its
    optimum's offset, but not towards the error of a sensor settled in a wrong minimum:
    that is what the restarts are for. With 96 patches and 2,048 LiDAR rays (the default
    until 2026-12-17) the probe's spread alone was 4-7 cm on every sensor of the trust
    bench's good runs, so no sensor could be `ok` at a 10 cm tolerance. On `soac bench
    --trust` (cpu preset, 12 runs reassessed) 1024 and 16,384 left every bad run flagged
    and made 2 of the 4 good and nearly-right runs `ok` on every sensor; a camera among
    unmasked moving cars, 6.5 cm off, was then `ok` at 1σ 1.4 cm (README, "Can the result
    be trusted?"). Before the restarts the same sizes made a side camera 52.7 cm off `ok`."""
    quality_lidar_rays: int = Field(16384, ge=32)
    """Rays per LiDAR in the quality probes (see ``quality_patches``)."""
    quality_restart_distances_m: tuple[float, ...] = (0.5, 1.0)
    """Cameras: after the run each is registered again, NeRFs frozen, from starts this far
    from its estimate in eight directions of the reference camera's horizontal plane
    (:mod:`soac.trust.restarts`); ends the loss cannot tell from the estimate enter its
    uncertainty. Empty: no restarts, the uncertainty is the probe's alone."""
    quality_restart_steps: int = Field(40, ge=1)
    """Registration steps from each restart."""
    quality_restart_patches: int = Field(200, ge=4)
    """Fixed probe patches on which each restart's end is compared with the estimate."""
    quality_restart_sigmas: float = Field(3.0, gt=0)
    """A restart's end is a rival of the estimate when its probe loss lies within this
    many standard deviations of the estimate's (the mean over the probe patches read as a
    likelihood); its distance divided by this, times ``sqrt(quality_restart_patches /
    quality_patches)`` to state it for the quality probe's patches, is a lower bound on one
    standard deviation."""
    rotation_prior_sigma_deg: float = Field(5.0, ge=0)
    """How far (one standard deviation) a prior's rotation may be off: an estimate the
    restarts find not localised is known to no better than its change from the prior plus
    this. 5° is the paper's perturbation per axis (and the bench's)."""
    translation_prior_sigma_cm: float = Field(50.0, ge=0)
    """The same for translation: 50 cm, the paper's perturbation per axis."""
    ok_tolerance: tuple[float, float, float] = (1.0, 10.0, 10.0)
    """Rotation (deg), translation (cm), time (ms): a sensor is ``ok`` only when three
    standard deviations of each lie within these."""
    time_prior_sigma_ms: float = Field(100.0, ge=0)
    """How far (one standard deviation) the prior's time offset may be off. For a sensor
    whose offset the drive cannot observe and the run kept, the space-only calibration
    absorbs that error as speed times it (Sec. 4.3), so it enters the rotation and
    translation uncertainty. 100 ms is an unsynchronised rig's error (the paper's and the
    bench's perturbation); a hardware-synchronised rig can say less. An estimate that is not
    localised (``rotation_prior_sigma_deg``) falls back on it for its time too."""
    uncertainty_scale: float = Field(1.0, gt=0)
    """Factor on the combined uncertainty (the larger of the statistical spread and the
    distance to the probe optimum, last-epoch movement, with a kept time offset what it
    may hide, the restarts' rivals and, for an estimate not localised, the prior's bound)."""
    seed: int = 0
    """Seeds ray sampling and field initialisation."""
    device: str = "auto"
    """``auto`` (CUDA when available), ``cpu``, ``cuda`` or ``cuda:N``."""

    @model_validator(mode="after")
    def _schedule_fits(self) -> CalibConfig:
        if self.coarse_to_fine_epochs is not None:
            start, end = self.coarse_to_fine_epochs
            if not 0 <= start < end <= self.epochs:
                raise ValueError(
                    f"coarse_to_fine_epochs: need 0 <= start < end <= epochs ({self.epochs}), "
                    f"got ({start}, {end})"
                )
        return self

    @property
    def polishes(self) -> bool:
        """Whether SOAC polishes some sensor after its last epoch."""
        return self.polish_steps > 0 or self.polish_lidar_height_m > 0

    @property
    def hop_epoch(self) -> int | None:
        """The epoch (counted from 0) at whose end the basin hop comes; ``None``: none (no
        ``hop_fraction``, or a single epoch, which leaves nothing to train after it)."""
        if self.hop_fraction is None or self.epochs < 2:
            return None
        after = min(max(1, math.floor(self.hop_fraction * self.epochs + 0.5)), self.epochs - 1)
        return after - 1

    def training_json(self) -> str:
        """The config as JSON without the fields that only the assessment after training
        reads: a checkpoint then resumes (or, at its last step, reassesses) a run whose
        quality settings changed, as the optimization it holds is the same."""
        return self.model_dump_json(exclude=set(ASSESSMENT_FIELDS))

    @property
    def depth_weight_scene(self) -> float:
        return self.w_depth if self.w_depth_scene is None else self.w_depth_scene

    @property
    def total_steps(self) -> int:
        return self.epochs * self.steps_per_epoch


ASSESSMENT_FIELDS = (
    "quality",
    "quality_patches",
    "quality_lidar_rays",
    "ok_tolerance",
    "quality_restart_distances_m",
    "quality_restart_steps",
    "quality_restart_patches",
    "quality_restart_sigmas",
    "rotation_prior_sigma_deg",
    "translation_prior_sigma_cm",
    "time_prior_sigma_ms",
    "uncertainty_scale",
)
"""Fields read only after training, by :func:`soac.trust.assess.assess`."""


# Sized for a 2-core machine; the gpu preset takes its LiDAR handling.
_CPU_PRESET: dict[str, Any] = {
    # Bench seeds 0 and 1 (one thread each): after 12 epochs the cameras' translation was
    # still falling along the reference camera's z by 2-4 cm an epoch (front-left 10.1 and
    # 14.0 cm, front-right 5.3 and 3.6 cm at the end); after 18, 1.2 / 4.9 and 4.5 / 3.0 cm.
    # A run, its assessment included, took 547-667 s alone on two AMD EPYC cores (the
    # draws trained beside it, the idle NeRFs untrained; bench, 2026-12-17).
    "epochs": 18,
    # 80 steps an epoch brought every bench median under 3.3 cm, but the front-left camera
    # settled a metre off in a second minimum in 3 of 7 runs (README, "Tried and not kept").
    "steps_per_epoch": 60,
    "patch_size": 4,
    "patches_per_camera": 48,
    "lidar_rays": 512,
    "lr_field": 3e-2,
    "warmup_epochs": 1,
    "proposal_warmup_steps": 100,
    # What the registration sees is the NeRFs' sharpness. One camera's NeRF at the
    # ground truth, 720 steps on the bench log, held-out PSNR: 19.9 dB with levels 64 to
    # 256 and a 30 m margin (the inner box then fills half of each plane: 72 cm cells);
    # 21.0 dB with a 15 m margin, 22.9 dB adding levels 32 and 512 (at 1.27x the
    # time), 27.2 dB at half the image size (the pixel it fits is 2x2 of the log's;
    # rotation still resolves to 0.6° per pixel before sub-pixel fitting).
    # Taken from the log: 2 on the bench log (focal length 191 px, where the figures above
    # were measured at 2), 6 on KITTI-360's 552 px (the paper uses 4, Tab. 9: 4 and 8 give
    # 0.2° / 4.6 cm and 0.4° / 12.3 cm there).
    "downscale": None,
    "focal_px": 100.0,
    "box_margin_m": (15.0, 15.0, 8.0),
    "resolutions": (32, 64, 128, 256, 512),
    "features": 8,
    "hidden": 32,
    "proposal_resolutions": ((32, 64), (64, 128)),
    "proposal_samples": (48, 24),
    "fine_samples": 16,
    # Each Adam step moves a parameter by about the learning rate, so 720 steps at the
    # paper's 1e-3 cannot carry a 0.5 m or 100 ms correction. Over 5 seeds, 8e-3 beat 4e-3
    # (3 seeds) and 1.5e-2 (which let some sensors run away) on the overall medians.
    "lr_calib_start": 8e-3,
    "lr_calib_end": 8e-4,
    # On seed 0 of the bench (3 cameras + LiDAR, 5° / 0.5 m / 100 ms), translation still
    # fell steadily at the last epoch at the rotation's rate; three times it converged
    # further without noise at the end.
    "lr_translation_scale": 3.0,
    "lr_time_scale": 1.5,
    # A LiDAR 0.5 m / 5° off bends the geometry of every NeRF it teaches, and cameras
    # registered against those NeRFs follow it (bench seed 1: from 0.75° / 23.5 cm and
    # 0.07° / 7.8 cm when it joined to 0.22° / 40.6 cm and 0.58° / 24.8 cm); taught only
    # to NeRFs no camera registers against, it fits its own wrong pose (seed 1: 2.9° /
    # 170 cm). So it does not teach, and is registered against the cameras' NeRFs by
    # whether its points fall on their surfaces, through their seen space only. Those
    # NeRFs, 720 steps at the truth, put a third of a LiDAR ray's weight at its range and
    # the rest on half-transparent surfaces and behind: their expected depth is 8 to 12 m
    # off (L1) and has no minimum at the truth (registered by it, the LiDAR walked from
    # the truth to 10° / 137 cm), while the surface share fell for every 1-3° and 10-30
    # cm move across the street and in height. Seed 1: LiDAR 8.5° / 87 cm / 100 ms to
    # 0.4° / 16 cm / 10 ms, the cameras within 0.15° / 2.7 cm.
    "lidar_teaches": False,
    # Which NeRFs: at the end of bench seed 0 (18 epochs), the LiDAR's surface miss through
    # the reference camera's NeRF, along each axis from the truth, was lowest at the truth
    # (to 4 cm) across the street and in height; through the two other cameras' NeRFs, whose
    # geometry their own estimates place and their own single views shape, it was lowest
    # 4-20 cm off (the right camera's pulling 20 cm across the street). Registered through
    # all three the LiDAR ended 6.2 and 11.0 cm off on seeds 0 and 1; through the
    # reference's alone, 4.0 and 4.2 cm.
    "lidar_nerfs": "reference",
    "lidar_registration_loss": "surface",
    "lidar_seen_only": True,
    # Against those NeRFs alone the LiDAR's position along the street stayed where the
    # prior put it (seeds 0 and 4, one thread: 65 and 47 cm at the end). Its own scans,
    # asked to agree with each other, fix it and its time offset; the NeRFs keep its
    # height, which the scans cannot see on a flat road. Weight 1: 6.0 / 6.6 cm; 3: 6.1 /
    # 6.7 cm; 10: 2.7 / 8.5 cm and 0.03° / 0.01°; 30: the height, left to the NeRFs among
    # the scans' noise, was still 34 cm off on seed 0 (all measured with 12 epochs and
    # every camera's NeRF).
    "w_lidar_scan": 10.0,
    # The scans cannot see the LiDAR's height and the NeRF surfaces' basin in it is narrow:
    # on a 2-core Intel Xeon, bench seed 0's LiDAR ended the training 47 cm above the
    # truth. Searched along the turn axis against the final reference NeRF and its two
    # draws, combined, seeds 0-4 went from 47.15 / 9.08 / 3.05 / 4.83 / 4.24 cm to 3.80 /
    # 2.52 / 2.54 / 2.67 / 3.30 cm. Searched over the loss summed over five draws rather
    # than averaged from each draw's minimum (2026-12-21, AMD EPYC; soac/calib/
    # lidar_height.py): seed 1's draws' standard error 4.1 to 1.9 cm in a study of its curves.
    "polish_lidar_height_m": 0.75,
    # The front diagonals' NeRFs are registered against by no camera (they share no view)
    # and by no LiDAR (the reference's alone, above): not trained.
    "train_idle_nerfs": False,
    "visibility_resolution": 32,
    # The front-left camera settled about 1 m off on bench seeds 3 and 4 (77 and 113 cm),
    # in a second photometric minimum. Hopping after epoch 7, seed 4's found a start 1 m
    # along -x ending with a fifth less loss (0.0287 to 0.0227) and ended 2.5 cm off;
    # seed 3's, 18° off as well, found none; no other seed's camera hopped. (All with 12
    # epochs. With 18, seed 4's camera hopped 110 cm after epoch 11, loss 0.0314 to
    # 0.0202, and ended the training 1.6 cm off; no other camera of the five seeds hopped.
    # A hop at the last epoch, before the polish, found nothing on seeds 0 and 3, seed 3's
    # camera then 4.6° / 56 cm off: 58 s for nothing.)
    # 7 of 12 epochs (now after 11 of 18): the NeRFs are sharp, and a third of the run
    # remains to settle after a hop.
    "hop_fraction": 7 / 12,
    # The cameras trail NeRFs that every step changes, and the front-left camera of bench
    # seed 3 ended in a second minimum (4.6° / 56 cm) that the hop did not leave. 400 steps
    # against the frozen final NeRFs, the learning rate falling from the run's first to its
    # last (five seeds, the same training): front-left 8.2 / 4.9 / 6.8 / 55.7 / 1.6 cm to
    # 9.4 / 4.6 / 5.7 / 8.9 / 3.7 cm (seed 3's at 0.12°), front-right 7.0 / 3.2 / 0.7 / 4.3
    # / 2.2 cm to 4.0 / 3.3 / 1.0 / 3.9 / 0.8 cm.
    "polish_steps": 400,
    # The same five trained runs polished with DSSIM at 0.5 instead of the run's 0.1:
    # front-left 9.4 / 4.6 / 5.7 / 8.9 / 3.7 cm to 8.3 / 4.2 / 5.1 / 8.2 / 4.4 cm,
    # front-right 4.0 / 3.3 / 1.0 / 3.9 / 0.8 cm to 3.8 / 3.1 / 1.3 / 4.0 / 0.7 cm. Over
    # 8 x 8 patches, or at 1.0 for 800 steps, the front-left camera of seed 2 or 3 fared worse.
    # Neither a lower last rate for the polish, averaging its last steps, more patches in
    # it, nor a refinement on 4x the patches after it helped (README, "Tried and not kept").
    "polish_w_dssim": 0.5,
    # Polished against one reference NeRF, the front-left camera's end was mostly the draw
    # of that NeRF (1.1-10.5 cm over redraws of the same five trained runs; README). Five
    # rather than three (2026-12-20, Intel Xeon, the five bench seeds each polished against
    # its run's NeRF and four draws, the ends combined as the polish combines them): the
    # front-left camera's median 5.13 to 4.36 cm, the front-right's 2.97 to 1.77 cm, the
    # LiDAR's 2.45 to 2.16 cm; the front-left ends lay -7.4 to +7.4 cm along the reference
    # camera's z (seed 3's in a second minimum aside), and their mean cancels part of it.
    "polish_reference_draws": 5,
}

PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "cpu": _CPU_PRESET,
    "gpu": {
        "epochs": 20,
        "steps_per_epoch": 300,
        "patch_size": 15,
        "patches_per_camera": 40,
        "lidar_rays": 4096,
        "lr_calib_start": 2e-3,
        "lr_calib_end": 2e-4,
        # What the cpu preset measured about the LiDAR is about the scene, not the batch:
        # depth from a wrong extrinsic bends the NeRFs the cameras register against, their
        # expected depth has no minimum at the truth, and a street looks the same shifted
        # along itself, and the scans cannot see its height. Not yet measured on a GPU.
        **{k: v for k, v in _CPU_PRESET.items() if k.startswith("lidar_") and k != "lidar_rays"},
        "w_lidar_scan": _CPU_PRESET["w_lidar_scan"],
        "polish_lidar_height_m": _CPU_PRESET["polish_lidar_height_m"],
    },
}


class ConfigError(ValueError):
    pass


def make_config(preset: str = "cpu", overrides: dict[str, Any] | None = None) -> CalibConfig:
    """A preset with ``overrides`` applied; errors name the offending field."""
    if preset not in PRESETS:
        raise ConfigError(f"preset {preset!r}: choose one of {', '.join(PRESETS)}")
    values = {**PRESETS[preset], **(overrides or {})}
    try:
        return CalibConfig(**values)
    except ValidationError as exc:
        lines = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
        raise ConfigError(f"calibration config: {lines}") from exc


def read_overrides_file(path: Path) -> dict[str, Any]:
    """The JSON object of config overrides in ``path``; errors name the file."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path}: not a readable JSON file ({exc})") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: must hold a JSON object")
    return data


def load_config_file(path: Path, preset: str = "cpu") -> CalibConfig:
    """A JSON file of overrides on top of ``preset`` (``"preset"`` inside the file wins)."""
    data = read_overrides_file(path)
    return make_config(data.pop("preset", preset), data)
