"""SOAC: spatio-temporal overlap-aware multi-sensor calibration with neural radiance fields."""

__version__ = "0.1.0"
