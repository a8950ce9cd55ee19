"""What a job request may ask of the optimizer: each sizing field within bounds, the device
left to the worker.

A request's ``config`` overrides a preset's fields, and some of them size the work (epochs,
rays, field resolutions): unbounded, one request could hold a GPU for days or exhaust its
memory. Every integer field, and every integer in a tuple field, may be at most
``BOUND_FACTOR`` times the largest value any preset gives it, a tuple at most twice as long
as any preset's, and a run's total steps at most ``SOAC_MAX_JOB_STEPS``. The device is the
worker's (its ``CUDA_VISIBLE_DEVICES``), never the client's.
"""

from __future__ import annotations

from functools import cache
from typing import Any

from soac.calib.config import PRESETS, CalibConfig, make_config

BOUND_FACTOR = 4
MIN_BOUND = 16
"""A field that every preset leaves at 0 or 1 (a count that is off) may still go up to this."""


class ConfigBoundError(ValueError):
    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


def _ints(value: Any) -> list[int]:
    if isinstance(value, bool):
        return []
    if isinstance(value, int):
        return [value]
    if isinstance(value, tuple | list):
        return [i for v in value for i in _ints(v)]
    return []


@cache
def bounds() -> dict[str, tuple[int, int | None]]:
    """Per integer field: the largest value, and for tuples the longest length, allowed."""
    presets = [make_config(name) for name in PRESETS]
    out: dict[str, tuple[int, int | None]] = {}
    for name, info in CalibConfig.model_fields.items():
        values = [getattr(p, name) for p in presets]
        ints = [i for v in values for i in _ints(v)]
        if not ints and info.annotation is not int:
            continue
        top = max([*ints, 1])
        lengths = [len(v) for v in values if isinstance(v, tuple)]
        longest = 2 * max(lengths) if lengths else None
        if ints or info.annotation is int:
            out[name] = (max(BOUND_FACTOR * top, MIN_BOUND), longest)
    out.pop("seed", None)  # a seed sizes nothing
    return out


def check_overrides(overrides: dict[str, Any], config: CalibConfig, max_steps: int) -> None:
    """Raise :class:`ConfigBoundError` naming the first field out of bounds."""
    if "device" in overrides:
        raise ConfigBoundError(
            "config.device", "is chosen by the worker (its CUDA_VISIBLE_DEVICES), not a request"
        )
    for name in overrides:
        if name not in bounds():
            continue
        top, longest = bounds()[name]
        value = getattr(config, name)
        if longest is not None and isinstance(value, tuple) and len(value) > longest:
            raise ConfigBoundError(f"config.{name}", f"at most {longest} entries")
        big = [i for i in _ints(value) if i > top]
        if big:
            raise ConfigBoundError(f"config.{name}", f"{big[0]} is above this service's {top}")
    steps = config.epochs * config.steps_per_epoch
    if steps > max_steps:
        raise ConfigBoundError(
            "config.epochs",
            f"epochs x steps_per_epoch = {steps} is above this service's {max_steps} "
            "(SOAC_MAX_JOB_STEPS)",
        )
