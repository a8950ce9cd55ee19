"""Geometry: SE(3) helpers, the pinhole camera and the reference trajectory."""

from soac.geometry.camera import Pinhole
from soac.geometry.trajectory import Trajectory, TrajectoryCoverageError

__all__ = ["Pinhole", "Trajectory", "TrajectoryCoverageError"]
