from __future__ import annotations

import numpy as np
import pytest

from soac.log import DriveLog
from soac.log.observability import (
    FAR_RANGE_M,
    MIN_TIME_SIGNATURE_MPS,
    scene_structure,
    structure_of,
    time_observability,
)


def test_straight_constant_speed_leaves_time_unobservable(straight_log: DriveLog) -> None:
    obs = time_observability(straight_log)
    assert set(obs) == {s.id for s in straight_log.manifest.sensors} - {straight_log.reference}
    for o in obs.values():
        assert not o.observable
        assert o.signature_mps < 1e-3
        assert "unobservable" in o.describe()


def test_a_straight_drive_still_says_how_far_a_time_error_moves_a_sensor(
    straight_log: DriveLog,
) -> None:
    for o in time_observability(straight_log).values():
        # Constant speed: nothing tells the offset apart, yet every millisecond of it
        # moves the sensor by the speed; on a straight line it turns nothing.
        assert o.speed_mps > 1.0
        rot, tr = o.hidden_by_time(0.1)
        assert tr == pytest.approx(10 * o.speed_mps)
        assert rot < 0.05
        assert o.hidden_by_time(0.0) == (0.0, 0.0)


def test_weaving_drive_makes_time_observable(curve_log: DriveLog) -> None:
    for o in time_observability(curve_log).values():
        assert o.observable
        assert o.signature_mps > 2 * MIN_TIME_SIGNATURE_MPS
        assert o.speed_std_mps > 0.1
        assert o.angular_rate_std_dps > 1.0


def test_threshold_decides(curve_log: DriveLog) -> None:
    obs = time_observability(curve_log, threshold_mps=1e6)
    assert not any(o.observable for o in obs.values())


def test_street_is_not_an_open_scene(curve_log: DriveLog) -> None:
    (s,) = scene_structure(curve_log).values()
    assert s.returns > 1000
    assert s.median_range_m < FAR_RANGE_M
    assert not s.open_scene


def test_mostly_far_returns_make_an_open_scene() -> None:
    rng = np.random.default_rng(0)
    far = structure_of(np.concatenate([rng.uniform(40, 90, 800), rng.uniform(2, 20, 200)]))
    assert far.open_scene and abs(far.far_fraction - 0.8) < 1e-9
    assert "open scene" in far.describe()
    near = structure_of(rng.uniform(2, 25, 1000))
    assert not near.open_scene and near.far_fraction == 0.0
    assert structure_of(np.zeros(0)).open_scene
