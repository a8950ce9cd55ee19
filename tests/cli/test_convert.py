"""``soac convert``: each source from the command line, errors as one line and exit 1."""

from __future__ import annotations

from pathlib import Path

import pytest

from soac.cli.main import main
from soac.log.validate import validate_log
from tests.convert.bag_fixture import write_bag
from tests.convert.kitti360_fixture import SEQ, write_kitti360
from tests.convert.nuscenes_fixture import write_nuscenes
from tests.convert.pandaset_fixture import write_pandaset


def test_each_source(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    k = write_kitti360(tmp_path / "k")
    n = write_nuscenes(tmp_path / "n")
    p = write_pandaset(tmp_path / "p")
    b = write_bag(tmp_path / "b", "ros2")
    runs = {
        "kitti": ["convert", "kitti360", str(k.root), str(tmp_path / "o1"), "--sequence", SEQ,
                  "--frames", "7:12"],
        "nuscenes": ["convert", "nuscenes", str(n.root), str(tmp_path / "o2"),
                     "--scene", "scene-0061", "--cameras", "CAM_FRONT,CAM_FRONT_LEFT"],
        "pandaset": ["convert", "pandaset", str(p.root), str(tmp_path / "o3"),
                     "--cameras", "front_camera", "--trust-pickles"],
        "bag": ["convert", "bag", str(b.path), str(tmp_path / "o4"),
                "--reference-camera", "/cam_front/image_raw", "--lidar", "/lidar/points",
                "--odometry", "/odom"],
    }  # fmt: skip
    for i, (name, argv) in enumerate(runs.items(), 1):
        assert main(argv) == 0, name
        assert validate_log(tmp_path / f"o{i}").ok, name
    assert "dropped (no pose in cam0_to_world.txt)" in capsys.readouterr().out


def test_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = write_pandaset(tmp_path / "p")
    assert main(["convert", "pandaset", str(p.root), str(tmp_path / "o")]) == 1
    assert "--trust-pickles" in capsys.readouterr().err
    assert main(["convert", "kitti360", str(tmp_path), str(tmp_path / "o2"), "--sequence", "x",
                 "--frames", "5"]) == 1  # fmt: skip
    assert "FIRST:LAST" in capsys.readouterr().err
