"""``soac.calibrate()``: the one call the CLI, the benches and the workers make.

It sits above the optimizer (:mod:`soac.calib`) and the assessment (:mod:`soac.trust`) and runs
their stages in order (:func:`run_stages`): scene training, registration against the frozen
fields, then, with ``config.quality``, the assessment of the result.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from soac.calib.config import CalibConfig, make_config
from soac.calib.frozen_registration import register_frozen
from soac.calib.moisst import MoisstCalibrator
from soac.calib.progress import ProgressCallback, StopCallback
from soac.calib.run_control import RunControl
from soac.calib.scene_training import train_scene
from soac.calib.soac_method import SoacCalibrator
from soac.calib.trainer import Calibrator
from soac.calibration import build_result
from soac.log.drivelog import DriveLog
from soac.log.schema import CalibrationResult, SensorPose
from soac.trust.assess import assess


def calibrator_for(
    log: DriveLog, config: CalibConfig, priors: dict[str, SensorPose] | None = None
) -> Calibrator:
    """The optimizer of ``config.method`` set up on ``log`` (``priors`` override its own)."""
    cls = SoacCalibrator if config.method == "soac" else MoisstCalibrator
    return cls(log, config, priors)


def calibrate(
    log: DriveLog,
    config: CalibConfig | None = None,
    *,
    priors: dict[str, SensorPose] | None = None,
    progress: ProgressCallback | None = None,
    should_stop: StopCallback | None = None,
    checkpoint_dir: Path | None = None,
    resume: bool = False,
) -> CalibrationResult:
    """Calibrate every sensor of ``log`` against its reference camera.

    ``priors`` overrides the log's priors; ``progress`` receives a :class:`ProgressEvent`
    about once a second and at every epoch; ``should_stop`` is asked before every step, and
    a ``True`` raises :class:`CalibrationStopped` after saving a checkpoint; with
    ``checkpoint_dir`` a checkpoint is written every epoch, and ``resume`` continues from
    the one there if it belongs to the same log, config and priors. With
    ``config.quality`` each sensor's ``quality`` holds its evidence, uncertainty and verdict,
    and the result's ``verdict``, ``observability`` and ``warnings`` summarise the run.
    """
    calibrator = calibrator_for(log, config or make_config("cpu"), priors)
    control = RunControl(progress, should_stop, checkpoint_dir)
    return run_stages(calibrator, control, resume=resume)


def run_stages(
    calibrator: Calibrator,
    control: RunControl | None = None,
    *,
    resume: bool = False,
    assessment: bool = True,
) -> CalibrationResult:
    """The calibration's stages on ``calibrator``, in order; ``assessment`` off skips the
    third whatever ``config.quality`` says (for a caller that assesses it itself)."""
    control = control or RunControl()
    config = calibrator.cfg
    note = ""
    if resume and control.checkpoint_dir is not None:
        note = calibrator.resume_from(control.checkpoint_dir)
    control.emit(calibrator, "setup", calibrator.setup_message(note))
    # SOAC's reference NeRF draws train beside scene training, for the second stage.
    with calibrator.draws_beside():
        train_scene(calibrator, control)  # 1. soac.calib.scene_training
        register_frozen(calibrator, control)  # 2. soac.calib.frozen_registration
    control.emit(calibrator, "trained")
    quality: dict[str, dict[str, Any]] = {}
    trust: dict[str, Any] = {}
    if assessment and config.quality:  # 3. soac.trust.assess
        # The assessment's restarts take a minute or two on a CPU; say what is going on.
        control.emit(calibrator, "assess", "checking the result: probes and restarts")
        quality, trust = assess(calibrator, control.should_stop)
    control.emit(calibrator, "done")
    return build_result(
        calibrator.log,
        calibrator.calib.estimate(),
        method=config.method,
        runtime_s=control.elapsed_s(),
        device=str(calibrator.device),
        prior=calibrator.priors,
        delays=calibrator.delays,
        overlaps=calibrator.overlaps,
        steps=config.total_steps,
        quality=quality,
        **trust,
    )
