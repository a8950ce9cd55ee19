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
    """The inner box is the trajectory's bounding box grown by this much: the first two on
    the horizontal world axes, the third on the world axis nearest the reference's up."""

    coarse_to_fine_epochs: tuple[float, float] | None = None
    """``(start, end)`` epochs over which the radiance fields' encoding levels join one by
    one, coarsest first (BARF's coarse-to-fine, Lin et al. 2021); until ``start`` only the
    coarsest level is on. ``None`` keeps every level on from the start (the paper). A smooth
    field has no barrier between a far prior and the truth, but on the bench it made the
    other seeds worse (docs/optimizer.md), so no preset turns it on."""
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
    more against the final NeRFs, frozen (``soac/calib/frozen_registration.py``): during training it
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
    combined (``soac/calib/reference_draws.py``) and their spread enters the uncertainty: where the
    reference's NeRF is the only one a camera registers against, the draw of that NeRF
    sets where the polish ends. Each draw costs one NeRF's training and one polish."""
    polish_outlier_deg: float = Field(1.0, gt=0)
    """An end whose rotation lies this far from the central one of the draws' ends is left
    out of their mean: it settled in another minimum. The
    central end is their medoid, or, where the medoid leaves one out, the end of lowest
    registration loss over every draw's NeRF
    (``soac.calib.frozen_registration.centre_by_loss``)."""
    polish_outlier_cm: float = Field(20.0, gt=0)
    """An end whose translation lies this far from the central end is left out likewise."""
    polish_draws_beside: bool = True
    """Train the polish's fresh reference NeRF draws from the run's start, in a process of
    their own beside it, where the run is on a CPU with two threads or more (it lends that
    process one: ``soac/calib/draw_process.py``). Off, or where there is no such process (a
    GPU, one thread), the registration against the frozen fields trains them all at once
    as one ensemble (``soac/nerf/ensemble.py``), which draws their sampling jitter together:
    then they are other draws of the same NeRFs."""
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
    that is what the restarts are for. With 96 patches the probe's spread alone was 4-7 cm,
    too wide for any sensor to be ``ok`` at a 10 cm tolerance (docs/trust.md)."""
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


# Sized for two CPU cores; each departure from the paper and the evidence for it is in
# docs/optimizer.md ("Departures from the paper").
_CPU_PRESET: dict[str, Any] = {
    # 12 epochs left the cameras' translation still falling by 2-4 cm an epoch.
    "epochs": 18,
    # More steps an epoch put the front-left camera in a second minimum more often.
    "steps_per_epoch": 60,
    "patch_size": 4,
    "patches_per_camera": 48,
    "lidar_rays": 512,
    "lr_field": 3e-2,
    "warmup_epochs": 1,
    "proposal_warmup_steps": 100,
    # Registration reads the NeRFs' sharpness: a smaller image and finer levels give a
    # sharper field in the same steps. The scale comes from the log (soac/calib/budget.py).
    "downscale": None,
    "focal_px": 100.0,
    "box_margin_m": (15.0, 15.0, 8.0),
    "resolutions": (32, 64, 128, 256, 512),
    "features": 8,
    "hidden": 32,
    "proposal_resolutions": ((32, 64), (64, 128)),
    "proposal_samples": (48, 24),
    "fine_samples": 16,
    # Adam moves a parameter by about its rate a step: 1e-3 cannot carry 0.5 m or 100 ms
    # in this preset's steps.
    "lr_calib_start": 8e-3,
    "lr_calib_end": 8e-4,
    "lr_translation_scale": 3.0,
    "lr_time_scale": 1.5,
    # A LiDAR still off bends every NeRF it teaches, and the cameras follow it; it is
    # registered by surface share through the reference NeRF, whose expected depth has no
    # minimum at the truth but whose surfaces do.
    "lidar_teaches": False,
    "lidar_nerfs": "reference",
    "lidar_registration_loss": "surface",
    "lidar_seen_only": True,
    # Its own scans fix the LiDAR along the street and in time, which the NeRFs do not.
    "w_lidar_scan": 10.0,
    # The scans cannot see height on a level drive, and the NeRFs' basin in it is narrow.
    "polish_lidar_height_m": 0.75,
    # With three cameras no sensor registers against the diagonals' NeRFs.
    "train_idle_nerfs": False,
    "visibility_resolution": 32,
    # A camera can settle in a second minimum about a metre from the truth.
    "hop_fraction": 7 / 12,
    # The cameras trail NeRFs that every step changes; against the frozen ones they settle.
    "polish_steps": 400,
    "polish_w_dssim": 0.5,
    # Against one NeRF a camera's end is mostly that NeRF's draw; five average it out.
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
        # The cpu preset's LiDAR handling answers the scene, not the batch size
        # (docs/optimizer.md). Not yet measured on a GPU.
        **{k: v for k, v in _CPU_PRESET.items() if k.startswith("lidar_") and k != "lidar_rays"},
        "w_lidar_scan": _CPU_PRESET["w_lidar_scan"],
        "polish_lidar_height_m": _CPU_PRESET["polish_lidar_height_m"],
    },
}


MOISST_SETTINGS: dict[str, Any] = {
    # SOAC's supplementary (Technical Details, Hyperparameters): MOISST's spatial and temporal
    # learning rate, fine-tuned to 5e-4, one rate for all (no per-group scaling).
    "lr_calib_start": 5e-4,
    "lr_calib_end": 5e-4,
    "lr_translation_scale": 1.0,
    "lr_time_scale": 1.0,
}
"""What MOISST runs with in every preset, in place of the preset's SOAC-tuned values; a
job's or a file's overrides still win. Epochs, steps and rays stay the preset's budget."""

MOISST_FOCAL_FACTOR = 3.0
"""With the image scale taken from the log (``downscale`` ``None``), MOISST gets this many
times the preset's ``focal_px``: the paper ran it at 3-4 times SOAC's resolution (KITTI-360
undownscaled against 4, nuScenes 2 against 6), where it does better."""


class ConfigError(ValueError):
    pass


def make_config(preset: str = "cpu", overrides: dict[str, Any] | None = None) -> CalibConfig:
    """A preset with ``overrides`` applied; errors name the offending field. For
    ``method="moisst"``, :data:`MOISST_SETTINGS` and :data:`MOISST_FOCAL_FACTOR` come
    between the two: the baseline runs with its own paper's rates, not SOAC's."""
    if preset not in PRESETS:
        raise ConfigError(f"preset {preset!r}: choose one of {', '.join(PRESETS)}")
    values = dict(PRESETS[preset])
    if (overrides or {}).get("method", values.get("method")) == "moisst":
        focal = values.get("focal_px", CalibConfig.model_fields["focal_px"].default)
        values.update(MOISST_SETTINGS, focal_px=MOISST_FOCAL_FACTOR * focal)
    values.update(overrides or {})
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


def load_config_file(
    path: Path, preset: str = "cpu", extra: dict[str, Any] | None = None
) -> CalibConfig:
    """A JSON file of overrides on top of ``preset`` (``"preset"`` inside the file wins),
    then ``extra`` (a command line's) on top of the file's."""
    data = read_overrides_file(path)
    return make_config(data.pop("preset", preset), {**data, **(extra or {})})
