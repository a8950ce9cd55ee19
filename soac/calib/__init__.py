"""The SOAC optimizer and the MOISST baseline."""

from soac.calib.api import calibrate
from soac.calib.config import CalibConfig, make_config
from soac.calib.progress import CalibrationStopped, ProgressEvent

__all__ = ["CalibConfig", "CalibrationStopped", "ProgressEvent", "calibrate", "make_config"]
