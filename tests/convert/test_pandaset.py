from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from soac.convert.common import ConvertError
from soac.convert.pandaset import convert_pandaset
from soac.log import read_log
from soac.log.validate import validate_log
from soac.preview import project_lidar
from tests.convert.pandaset_fixture import MARKER, T0_S, write_pandaset

pytest.importorskip("pandas")


def test_pickles_need_trust(tmp_path: Path) -> None:
    fx = write_pandaset(tmp_path / "seq")
    with pytest.raises(ConvertError, match="--trust-pickles"):
        convert_pandaset(fx.root, tmp_path / "log", cameras=("front_camera",))
    out, _ = convert_pandaset(fx.root, tmp_path / "cams", cameras=("front_camera",), lidar=False)
    assert [s.id for s in read_log(out).manifest.sensors] == ["front_camera"]


def test_sequence_to_log_and_the_marker_lands_on_its_pixel(tmp_path: Path) -> None:
    fx = write_pandaset(tmp_path / "seq")
    cams = ("front_camera", "front_left_camera")
    out, _ = convert_pandaset(fx.root, tmp_path / "log", cameras=cams, trust_pickles=True)
    report = validate_log(out)
    assert report.ok, [str(p) for p in report.problems]
    log = read_log(out)
    t_marker = round((T0_S + 0.1 * fx.marker_frame) * 1e6)
    k = [f.t_us for f in log.frames["front_left_camera"]].index(t_marker)
    proj = project_lidar(log, log.ground_truth(), "front_left_camera", k)
    hit = np.isclose(proj.intensity, MARKER)
    assert hit.sum() == 1
    assert proj.uv[hit][0] == pytest.approx(fx.marker_uv, abs=1e-2)
    pts = log.load_points("lidar", 0)
    assert not np.isclose(pts[:, 3], 0.5).any()  # the PandarGT's point was left out
