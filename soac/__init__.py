"""SOAC: spatio-temporal overlap-aware multi-sensor calibration with neural radiance fields.

``soac.calibrate`` is :func:`soac.pipeline.calibrate`, imported on first use so that the data
layer (``soac.log``) and the service's API do not load torch's optimizer stack up front.
"""

from typing import Any

__version__ = "0.1.0"
__all__ = ["__version__", "calibrate"]


def __getattr__(name: str) -> Any:
    if name == "calibrate":
        from soac.pipeline import calibrate

        return calibrate
    raise AttributeError(f"module 'soac' has no attribute {name!r}")
