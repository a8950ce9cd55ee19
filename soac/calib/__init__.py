"""The SOAC optimizer and the MOISST baseline; :func:`soac.calibrate` runs it."""

from soac.calib.config import CalibConfig, make_config
from soac.calib.progress import CalibrationStopped, ProgressEvent

__all__ = ["CalibConfig", "CalibrationStopped", "ProgressEvent", "make_config"]
