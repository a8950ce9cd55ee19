"""Trust without ground truth: observability before optimising, evidence and verdicts after."""

from soac.trust.observability import (
    SceneStructure,
    TimeObservability,
    scene_structure,
    time_observability,
)

__all__ = [
    "SceneStructure",
    "TimeObservability",
    "scene_structure",
    "time_observability",
]
