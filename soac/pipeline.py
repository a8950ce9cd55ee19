"""``soac.calibrate()``: the one call the CLI, the benches and the workers make.

It sits above the optimizer (:mod:`soac.calib`) and the assessment (:mod:`soac.trust`) and runs
them in order: the calibration, then, with ``config.quality``, the assessment of its result.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from soac.calib.config import CalibConfig, make_config
from soac.calib.moisst import MoisstCalibrator
from soac.calib.progress import ProgressCallback, StopCallback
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
    config = config or make_config("cpu")
    start = time.perf_counter()
    calibrator = calibrator_for(log, config, priors)
    estimate = calibrator.run(progress, should_stop, checkpoint_dir, resume)
    quality: dict[str, dict[str, Any]] = {}
    trust: dict[str, Any] = {}

    def emit(phase: str, message: str) -> None:
        if progress is not None:
            progress(calibrator.progress_event(phase, time.perf_counter() - start, message))

    if config.quality:
        # The assessment's restarts take a minute or two on a CPU; say what is going on.
        emit("assess", "checking the result: probes and restarts")
        quality, trust = assess(calibrator, should_stop)
    emit("done", "")
    return build_result(
        log,
        estimate,
        method=config.method,
        runtime_s=time.perf_counter() - start,
        device=str(calibrator.device),
        prior=calibrator.priors,
        delays=calibrator.delays,
        overlaps=calibrator.overlaps,
        steps=config.total_steps,
        quality=quality,
        **trust,
    )
