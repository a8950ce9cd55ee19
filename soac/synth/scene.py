"""The procedural urban street: axis-aligned boxes over a ground plane, under a sky.

World frame: x along the street, y to the left, z up, ground at z = 0. Building facades
with windows and setbacks line both sides behind sidewalks; parked cars, poles and lane
markings give near structure at several depths; moving cars are optional.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import torch


class Kind(IntEnum):
    GROUND = 0
    SIDEWALK = 1
    FACADE = 2
    CAR_BODY = 3
    CAR_GLASS = 4
    POLE = 5
    SKY = 6


ROAD_HALF_WIDTH = 7.0
SIDEWALK_WIDTH = 3.0
CURB_HEIGHT = 0.15
GROUND_EXTENT = 160.0
"""The ground is cut this far from the vehicle's path: far ground aliases and says nothing."""


@dataclass
class Scene:
    """``M`` boxes with materials; ``velocity`` moves the dynamic ones (m/s, from ``t = 0``)."""

    lo: torch.Tensor
    """``(M, 3)`` lower corners."""
    hi: torch.Tensor
    """``(M, 3)`` upper corners."""
    kind: torch.Tensor
    """``(M,)`` int64 :class:`Kind`."""
    color: torch.Tensor
    """``(M, 3)`` base albedo."""
    seed: torch.Tensor
    """``(M,)`` int64 texture seed."""
    velocity: torch.Tensor
    """``(M, 3)``; zero for static boxes."""
    x_range: tuple[float, float]

    @property
    def dynamic(self) -> torch.Tensor:
        return self.velocity.abs().sum(-1) > 0

    def at(self, t_s: float) -> tuple[torch.Tensor, torch.Tensor]:
        """Box corners at time ``t_s`` (seconds on the scene clock)."""
        shift = self.velocity * float(t_s)
        return self.lo + shift, self.hi + shift


class _Builder:
    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.boxes: list[tuple[list[float], list[float], int, list[float], int, list[float]]] = []

    def add(
        self,
        lo: list[float],
        hi: list[float],
        kind: Kind,
        color: list[float],
        velocity: list[float] | None = None,
    ) -> None:
        seed = int(self.rng.integers(1, 1 << 20))
        self.boxes.append((lo, hi, int(kind), color, seed, velocity or [0.0, 0.0, 0.0]))

    def car(self, x: float, y: float, heading: float, velocity: list[float] | None = None) -> None:
        """A parked or moving car: body and cabin; ``heading`` is +1 (along +x) or -1."""
        rng = self.rng
        length, width = rng.uniform(3.9, 4.8), rng.uniform(1.7, 1.95)
        hue = rng.uniform(0.1, 0.9, 3)
        if rng.random() < 0.4:
            hue = np.full(3, rng.uniform(0.1, 0.9))
        self.add(
            [x - length / 2, y - width / 2, 0.28],
            [x + length / 2, y + width / 2, 1.0],
            Kind.CAR_BODY,
            hue.tolist(),
            velocity,
        )
        cab = length * rng.uniform(0.45, 0.6)
        cx = x - heading * length * 0.05
        self.add(
            [cx - cab / 2, y - width / 2 + 0.1, 1.0],
            [cx + cab / 2, y + width / 2 - 0.1, rng.uniform(1.4, 1.6)],
            Kind.CAR_GLASS,
            [0.12, 0.14, 0.17],
            velocity,
        )


def build_street(
    seed: int, x_min: float, x_max: float, dynamic: bool = False, ego_speed: float = 8.0
) -> Scene:
    """A street from ``x_min`` to ``x_max`` (metres), the same for the same ``seed``."""
    rng = np.random.default_rng(seed)
    b = _Builder(rng)
    edge = ROAD_HALF_WIDTH
    walk = edge + SIDEWALK_WIDTH
    for side in (1.0, -1.0):
        # Sidewalk slab (the curb is its road-facing side).
        y0, y1 = sorted((side * edge, side * walk))
        b.add(
            [x_min - 20, y0, 0.0], [x_max + 20, y1, CURB_HEIGHT], Kind.SIDEWALK, [0.62, 0.61, 0.58]
        )
        # Facades: buildings of varying width, height and setback, with alleys between some.
        x = x_min - 20
        while x < x_max + 20:
            width = rng.uniform(7.0, 18.0)
            setback = rng.uniform(0.0, 2.5)
            height = rng.uniform(7.0, 22.0)
            front = walk + setback
            depth = rng.uniform(8.0, 14.0)
            ylo, yhi = sorted((side * front, side * (front + depth)))
            color = (
                rng.uniform(0.35, 0.85)
                * np.array([1.0, rng.uniform(0.8, 1.0), rng.uniform(0.6, 1.0)])
            ).tolist()
            b.add([x, ylo, 0.0], [x + width, yhi, height], Kind.FACADE, color)
            if rng.random() < 0.5:
                # A set-back upper storey.
                inset = rng.uniform(1.0, 3.0)
                ylo2, yhi2 = sorted((side * (front + inset), side * (front + depth)))
                b.add(
                    [x + 0.5, ylo2, height],
                    [x + width - 0.5, yhi2, height + rng.uniform(3, 6)],
                    Kind.FACADE,
                    (np.array(color) * 0.85).tolist(),
                )
            x += width + (rng.uniform(1.5, 4.0) if rng.random() < 0.3 else 0.0)
        # A continuous back row so that alleys do not open onto empty ground.
        ylo, yhi = sorted((side * (walk + 18.0), side * (walk + 22.0)))
        b.add([x_min - 20, ylo, 0.0], [x_max + 20, yhi, 28.0], Kind.FACADE, [0.55, 0.5, 0.45])
        # Parked cars along the curb, with gaps.
        x = x_min + rng.uniform(0, 5)
        while x < x_max:
            if rng.random() < 0.7:
                b.car(x, side * (edge - 1.1), side)
            x += rng.uniform(5.5, 9.0)
        # Poles and lamp posts on the sidewalk.
        x = x_min + rng.uniform(0, 10)
        while x < x_max:
            py = side * (edge + 0.6)
            h = rng.uniform(3.5, 6.5)
            b.add(
                [x - 0.1, py - 0.1, CURB_HEIGHT],
                [x + 0.1, py + 0.1, h],
                Kind.POLE,
                [0.42, 0.43, 0.45],
            )
            if rng.random() < 0.5:
                # A sign plate.
                b.add(
                    [x - 0.03, py - 0.35, h - 1.6],
                    [x + 0.03, py + 0.35, h - 0.9],
                    Kind.POLE,
                    rng.uniform(0.2, 0.9, 3).tolist(),
                )
            x += rng.uniform(9.0, 18.0)
    # Buildings across both ends close the street.
    b.add([x_max + 20, -60, 0.0], [x_max + 30, 60, 25.0], Kind.FACADE, [0.6, 0.55, 0.5])
    b.add([x_min - 30, -60, 0.0], [x_min - 20, 60, 25.0], Kind.FACADE, [0.5, 0.55, 0.6])
    if dynamic:
        # Oncoming traffic and a car ahead in the next lane, moving all through the log.
        for _ in range(3):
            v = -rng.uniform(6.0, 11.0)
            b.car(rng.uniform(x_min + 40, x_max + 40), 1.75, -1.0, [v, 0.0, 0.0])
        b.car(
            rng.uniform(x_min + 55, x_min + 70),
            -1.75,
            1.0,
            [ego_speed * rng.uniform(0.8, 1.2), 0.0, 0.0],
        )
    lo, hi, kind, color, seeds, vel = zip(*b.boxes, strict=True)
    return Scene(
        lo=torch.tensor(lo, dtype=torch.float32),
        hi=torch.tensor(hi, dtype=torch.float32),
        kind=torch.tensor(kind, dtype=torch.int64),
        color=torch.tensor(color, dtype=torch.float32),
        seed=torch.tensor(seeds, dtype=torch.int64),
        velocity=torch.tensor(vel, dtype=torch.float32),
        x_range=(x_min, x_max),
    )
