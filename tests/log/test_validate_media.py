"""How deep validation reads a log's files, and where the trajectory's coverage starts."""

from __future__ import annotations

from pathlib import Path

from soac.log import validate_log
from tests.helpers import T0, write_tiny_log

FRAMES = "sensors/cam_left/frames.csv"


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def test_decode_false_reads_image_and_mask_headers_only(tmp_path: Path) -> None:
    root = write_tiny_log(tmp_path / "log", masks=True)
    _truncate(sorted((root / "sensors/cam_left/images").iterdir())[0])
    _truncate(sorted((root / "sensors/cam_left/masks").iterdir())[1])
    full = [p.message for p in validate_log(root).errors if p.where.startswith(FRAMES)]
    assert len(full) == 2 and all("truncated" in m for m in full), full
    assert validate_log(root, decode=False).ok


def test_a_reference_frame_on_the_first_trajectory_sample_is_inside(tiny_log: Path) -> None:
    lines = (tiny_log / "trajectory.csv").read_text().splitlines()
    kept = [lines[0]] + [r for r in lines[1:] if int(r.split(",")[0]) >= T0]
    (tiny_log / "trajectory.csv").write_text("\n".join(kept) + "\n")
    report = validate_log(tiny_log, time_bound_s=0.0)
    assert report.ok, [str(p) for p in report.errors]
    assert report.log is not None and len(report.log.frames["cam_front"]) == 3
    # lidar_top's frames are stamped 5 ms after the cameras', with a -20 ms offset: its
    # first lies 15 ms before the trajectory starts.
    assert report.log.dropped == {"lidar_top": 1}
