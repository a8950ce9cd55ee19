"""The summed height search's arithmetic: where a sum of losses is lowest, and how much
leaving one draw out moves it."""

from __future__ import annotations

import math

import pytest

from soac.calib.lidar_height import SummedHeight, _vertex


def _table(curvatures: list[float], minima: list[float]) -> dict[float, list[float]]:
    """Quadratic losses, one a draw, every centimetre over ±30 cm."""
    return {
        x: [c * (x - m) ** 2 for c, m in zip(curvatures, minima, strict=True)]
        for x in (k / 100 for k in range(-30, 31))
    }


def test_the_summed_minimum_weighs_each_draw_by_its_curvature() -> None:
    # A flat draw far off moves the sum's minimum little: the mean of the minima would lie
    # at 4 cm, the curvature-weighted mean at 0.5 cm.
    table = _table([10.0, 10.0, 1.0], [-0.01, 0.01, 0.105])
    assert _vertex(table, [0, 1, 2]) == pytest.approx(0.005, abs=1e-9)
    assert _vertex(table, [2]) == pytest.approx(0.105, abs=1e-9)


def test_the_vertex_lies_between_grid_points_and_not_beyond_the_neighbours() -> None:
    table = {x: [(x - 0.013) ** 2] for x in (-0.02, -0.01, 0.0, 0.01, 0.02, 0.05)}
    assert _vertex(table, [0]) == pytest.approx(0.013, abs=1e-9)
    # At the grid's edge there is no neighbour beyond: the edge itself.
    edge = {x: [(x - 0.5) ** 2] for x in (-0.1, 0.0, 0.1)}
    assert _vertex(edge, [0]) == pytest.approx(0.1)
    # Infinite where no ray crossed seen space: those offsets are passed over.
    holes = {-0.01: [math.inf], 0.0: [1.0], 0.01: [0.5], 0.02: [0.7]}
    assert 0.0 < _vertex(holes, [0]) < 0.02


def test_the_jackknife_standard_error() -> None:
    # Two draws: half their distance. One: none.
    assert SummedHeight(0.0, [0, 1], [0.02, -0.02]).standard_error_m == pytest.approx(0.02)
    assert SummedHeight(0.0, [0], []).standard_error_m == 0.0
    # n draws alike in curvature: the jackknife of their mean is the mean's standard error.
    minima = [-0.03, 0.0, 0.01, 0.05]
    table = _table([1.0] * 4, minima)
    loo = [_vertex(table, [i for i in range(4) if i != j]) for j in range(4)]
    mean = sum(minima) / 4
    se = math.sqrt(sum((m - mean) ** 2 for m in minima) / 3 / 4)
    assert SummedHeight(mean, [0, 1, 2, 3], loo).standard_error_m == pytest.approx(se, rel=1e-6)
