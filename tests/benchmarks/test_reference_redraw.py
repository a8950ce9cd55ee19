"""The redraw benchmark: what it measures rests on replacing the reference camera's NeRF,
and nothing else, with one that depends on the draw alone."""

from __future__ import annotations

from pathlib import Path

import torch

from benchmarks.reference_redraw import BENCH, redraw_reference, start_log
from soac.bench.protocol import initial_error
from soac.calib.soac_method import SoacCalibrator
from soac.evaluate import calibration_errors
from soac.log import DriveLog
from tests.calib.conftest import tiny_config


def _weights(cal: SoacCalibrator, cid: str) -> dict[str, torch.Tensor]:
    return {n: t.clone() for n, t in cal.renderers[cid].state_dict().items()}


def test_only_the_reference_nerf_is_replaced_and_its_seen_space_rebuilt(
    small_log: DriveLog,
) -> None:
    cal = SoacCalibrator(small_log, tiny_config(quality=False))
    ref = cal.reference
    others = {cid: _weights(cal, cid) for cid in cal.renderers if cid != ref}
    old = cal.renderers[ref]
    calib = {k: v.clone() for k, v in cal.calib.state_dict().items()}
    redraw_reference(cal, 7)
    assert cal.renderers[ref] is not old
    for cid, weights in others.items():
        now = _weights(cal, cid)
        assert all(torch.equal(weights[n], now[n]) for n in weights)
    assert all(torch.equal(calib[k], v) for k, v in cal.calib.state_dict().items())
    assert bool(cal.grids[ref].grid.any())


def test_the_same_draw_gives_the_same_nerf_and_another_draw_another(
    small_log: DriveLog,
) -> None:
    def drawn(draw: int) -> dict[str, torch.Tensor]:
        cal = SoacCalibrator(small_log, tiny_config(quality=False))
        redraw_reference(cal, draw)
        return _weights(cal, cal.reference)

    a, b, c = drawn(7), drawn(7), drawn(8)
    assert all(torch.equal(a[n], b[n]) for n in a)
    assert not all(torch.equal(a[n], c[n]) for n in a)


def test_the_run_starts_at_the_truth_or_at_the_seeds_protocol_priors(
    small_log: DriveLog, tmp_path: Path
) -> None:
    assert start_log(small_log, tmp_path, 3, from_truth=True) is small_log
    seeded = start_log(small_log, tmp_path, 3, from_truth=False)
    truth = small_log.ground_truth()
    assert truth is not None
    expected = initial_error(BENCH)
    errors = calibration_errors(seeded.priors(), truth, small_log.manifest.reference_sensor)
    assert set(errors) == set(truth) - {small_log.manifest.reference_sensor}
    for e in errors.values():
        assert abs(e.rotation_deg - expected.rotation_deg) < 1e-6
        assert abs(e.translation_cm - expected.translation_cm) < 1e-6
        assert abs(e.time_ms - expected.time_ms) < 1e-3
    # Made once: a second call reads the same copy rather than perturbing again.
    again = start_log(small_log, tmp_path, 3, from_truth=False)
    assert again.priors() == seeded.priors()
