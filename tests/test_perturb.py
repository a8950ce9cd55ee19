from __future__ import annotations

import math
from pathlib import Path

import pytest

from soac.calibration import pose_difference
from soac.log import Manifest, read_log
from soac.perturb import PerturbError, perturb_manifest
from tests.helpers import manifest_dict


def test_errors_follow_the_protocol(tiny_log: Path) -> None:
    log = read_log(tiny_log)
    m = perturb_manifest(log.manifest, 5.0, 0.5, 100.0, seed=0)
    gt = log.ground_truth()
    assert gt is not None
    for s in m.sensors:
        rot, trans, dt = pose_difference(s.prior, gt[s.id])
        if s.id == m.reference_sensor:
            assert s.prior.is_identity()
            continue
        assert trans == pytest.approx(0.5 * math.sqrt(3), abs=1e-9)
        assert dt == pytest.approx(0.1, abs=1e-12)
        # 5° about each of three axes compose to about 8.5-8.7°, whatever the signs.
        assert 8.4 < rot < 8.8
        per_axis = [
            abs(a - b) for a, b in zip(s.prior.translation, gt[s.id].translation, strict=True)
        ]
        assert per_axis == pytest.approx([0.5, 0.5, 0.5])


def test_seed_decides_the_signs() -> None:
    m = Manifest.model_validate(manifest_dict())
    a = perturb_manifest(m, 5.0, 0.5, 100.0, seed=1)
    b = perturb_manifest(m, 5.0, 0.5, 100.0, seed=1)
    assert a == b
    variants = {
        tuple(
            tuple(s.prior.translation) for s in perturb_manifest(m, 5.0, 0.5, 100.0, seed=k).sensors
        )
        for k in range(8)
    }
    assert len(variants) > 1


def test_needs_ground_truth() -> None:
    d = manifest_dict()
    d.pop("ground_truth")
    with pytest.raises(PerturbError, match=r"ground_truth\.cam_left"):
        perturb_manifest(Manifest.model_validate(d), 5.0, 0.5, 100.0, seed=0)
