"""Every rule of the spec, each broken by one log, must be reported at the right place."""

from __future__ import annotations

import io
import math
import pickle
import shutil
import struct
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from soac.log import DriveLogError, read_log, validate_log
from tests.helpers import edit_manifest, write_tiny_log


def _where(root: Path) -> list[str]:
    return [p.where for p in validate_log(root).errors]


def _assert_error(root: Path, where: str, text: str = "") -> None:
    report = validate_log(root)
    assert not report.ok
    hits = [p for p in report.errors if p.where.startswith(where)]
    assert hits, f"no error at {where!r}; got {[str(p) for p in report.errors]}"
    if text:
        assert any(text in p.message for p in hits), [str(p) for p in hits]


def test_tiny_log_is_valid(tiny_log: Path) -> None:
    report = validate_log(tiny_log)
    assert report.ok, [str(p) for p in report.problems]
    log = report.log
    assert log is not None
    assert [s.id for s in log.manifest.sensors] == ["cam_front", "cam_left", "lidar_top"]
    assert all(len(v) == 3 for v in log.frames.values())


def _set(path: tuple[Any, ...], value: Any):
    def change(d: dict[str, Any]) -> None:
        for key in path[:-1]:
            d = d[key]
        d[path[-1]] = value

    return change


MANIFEST_RULES = [
    (("format",), "soac.drivelog", "format"),
    (("version",), 2, "version"),
    (("version",), True, "version"),
    (("name",), "", "name"),
    (("name",), "x" * 129, "name"),
    (("name",), "bad\nname", "name"),
    (("vehicle_id",), "veh 42", "vehicle_id"),
    (("vehicle_id",), "v" * 65, "vehicle_id"),
    (("reference_sensor",), "cam_back", "reference_sensor"),
    (("reference_sensor",), "lidar_top", "reference_sensor"),
    (("sensors", 0, "prior", "translation"), [0.1, 0, 0], "sensors[0].prior"),
    (("sensors", 0, "prior", "time_offset_s"), 0.01, "sensors[0].prior"),
    (("sensors", 1, "id"), "cam_front", "sensors[1].id"),
    (("sensors", 1, "id"), "Cam-Left", "sensors[1].id"),
    (("sensors", 1, "id"), "c" * 65, "sensors[1].id"),
    (("sensors", 1, "type"), "radar", "sensors[1]"),
    (("sensors", 0, "width"), 15, "sensors[0].width"),
    (("sensors", 0, "width"), 8193, "sensors[0].width"),
    (("sensors", 0, "width"), 32.0, "sensors[0].width"),
    (("sensors", 0, "height"), "24", "sensors[0].height"),
    (("sensors", 0, "intrinsics", "fx"), 0.0, "sensors[0].intrinsics.fx"),
    (("sensors", 0, "intrinsics", "fy"), -3.0, "sensors[0].intrinsics.fy"),
    (("sensors", 0, "intrinsics", "cx"), 40.0, "sensors[0].intrinsics.cx"),
    (("sensors", 0, "intrinsics", "cy"), -1.0, "sensors[0].intrinsics.cy"),
    (
        ("sensors", 1, "distortion"),
        {"model": "fisheye", "coeffs": [0, 0, 0, 0, 0]},
        "sensors[1].distortion.model",
    ),
    (
        ("sensors", 1, "distortion"),
        {"model": "opencv", "coeffs": [0, 0, 0, 0]},
        "sensors[1].distortion.coeffs",
    ),
    (("sensors", 1, "prior", "rotation"), [1.1, 0, 0, 0], "sensors[1].prior.rotation"),
    (("sensors", 1, "prior", "rotation"), [1, 0, 0], "sensors[1].prior.rotation"),
    (("sensors", 1, "prior", "translation"), [0, math.nan, 0], "sensors[1].prior.translation[1]"),
    (("sensors", 2, "prior", "time_offset_s"), math.inf, "sensors[2].prior.time_offset_s"),
    (("sensors", 2, "prior", "time_offset_s"), "0.1s", "sensors[2].prior.time_offset_s"),
    (
        ("ground_truth", "radar_1"),
        {"translation": [0, 0, 0], "rotation": [1, 0, 0, 0], "time_offset_s": 0},
        "ground_truth.radar_1",
    ),
    (("ground_truth", "cam_left", "rotation"), [0, 0, 0, 0], "ground_truth.cam_left.rotation"),
    (("sensors", 2, "prior"), None, "sensors[2].prior"),
]


@pytest.mark.parametrize(
    ("path", "value", "where"),
    MANIFEST_RULES,
    ids=[f"{'.'.join(map(str, r[0]))}={r[1]!r}"[:60] for r in MANIFEST_RULES],
)
def test_manifest_rule(tiny_log: Path, path: tuple[Any, ...], value: Any, where: str) -> None:
    edit_manifest(tiny_log, _set(path, value))
    _assert_error(tiny_log, where)


def test_missing_required_field_is_named(tiny_log: Path) -> None:
    edit_manifest(tiny_log, lambda d: d["sensors"][0].pop("intrinsics"))
    _assert_error(tiny_log, "sensors[0].intrinsics", "required")


def test_at_least_one_camera(tiny_log: Path) -> None:
    def change(d: dict[str, Any]) -> None:
        d["sensors"] = [d["sensors"][2]]
        d["reference_sensor"] = "lidar_top"
        d.pop("ground_truth")

    edit_manifest(tiny_log, change)
    _assert_error(tiny_log, "sensors", "at least one camera")


def _add_lidars(root: Path, n: int) -> None:
    """``n`` more LiDARs, each a full copy of ``lidar_top``'s folder, so that nothing but
    their number can be wrong."""

    def change(d: dict[str, Any]) -> None:
        lidar = next(s for s in d["sensors"] if s["id"] == "lidar_top")
        d["sensors"].extend({**lidar, "id": f"lidar_{i}"} for i in range(n))

    for i in range(n):
        shutil.copytree(root / "sensors" / "lidar_top", root / "sensors" / f"lidar_{i}")
    edit_manifest(root, change)


def test_sixteen_sensors_are_valid(tiny_log: Path) -> None:
    _add_lidars(tiny_log, 13)
    report = validate_log(tiny_log)
    assert report.ok, [str(p) for p in report.problems]
    assert report.log is not None and len(report.log.manifest.sensors) == 16


def test_at_most_16_sensors(tiny_log: Path) -> None:
    _add_lidars(tiny_log, 14)
    report = validate_log(tiny_log)
    assert [p.where for p in report.errors] == ["sensors"], [str(p) for p in report.errors]
    assert "16" in report.errors[0].message


def test_near_unit_quaternion_is_normalised(tiny_log: Path) -> None:
    edit_manifest(tiny_log, _set(("sensors", 1, "prior", "rotation"), [0.9243, 0.0, -0.3827, 0.0]))
    log = read_log(tiny_log)
    q = log.manifest.sensors[1].prior.rotation
    assert abs(sum(v * v for v in q) - 1.0) < 1e-12


def test_unknown_manifest_fields_are_ignored(tiny_log: Path) -> None:
    edit_manifest(tiny_log, _set(("producer",), "fleet-uploader 3.2"))
    assert validate_log(tiny_log).ok


def test_manifest_missing_or_not_json(tiny_log: Path) -> None:
    (tiny_log / "manifest.json").write_text("{not json")
    _assert_error(tiny_log, "manifest.json:1", "not valid JSON")
    (tiny_log / "manifest.json").unlink()
    _assert_error(tiny_log, "manifest.json", "missing")


def test_every_problem_is_reported_not_just_the_first(tiny_log: Path) -> None:
    def change(d: dict[str, Any]) -> None:
        d["sensors"][0]["intrinsics"]["fx"] = -1
        d["sensors"][1]["width"] = 4
        d["vehicle_id"] = "no spaces allowed"

    edit_manifest(tiny_log, change)
    lines = (tiny_log / "trajectory.csv").read_text().splitlines()
    lines[5] = lines[5].replace(",1.0,", ",1.5,", 1)
    (tiny_log / "trajectory.csv").write_text("\n".join(lines) + "\n")
    (tiny_log / "sensors/lidar_top/points").joinpath(
        sorted((tiny_log / "sensors/lidar_top/points").iterdir())[0].name
    ).write_bytes(b"junk")
    where = _where(tiny_log)
    assert "sensors[0].intrinsics.fx" in where
    assert "sensors[1].width" in where
    assert "vehicle_id" in where
    assert "trajectory.csv:6" in where
    assert any(w.startswith("sensors/lidar_top/frames.csv:2") for w in where)
    with pytest.raises(DriveLogError) as exc:
        read_log(tiny_log)
    assert len(exc.value.problems) >= 5


# --- trajectory.csv -----------------------------------------------------------------------


def _edit_lines(path: Path, fn: Any) -> None:
    lines = path.read_text().splitlines()
    fn(lines)
    path.write_text("\n".join(lines) + "\n")


def test_trajectory_header(tiny_log: Path) -> None:
    _edit_lines(tiny_log / "trajectory.csv", lambda ls: ls.__setitem__(0, "t,x,y,z,qw,qx,qy,qz"))
    _assert_error(tiny_log, "trajectory.csv:1", "header")


def test_trajectory_semicolons(tiny_log: Path) -> None:
    p = tiny_log / "trajectory.csv"
    p.write_text(p.read_text().replace(",", ";"))
    _assert_error(tiny_log, "trajectory.csv:1", "header")


@pytest.mark.parametrize(
    ("row", "text"),
    [
        (lambda r: r.split(",")[0] + ",0,0,0,1,0,0", "columns"),
        (lambda r: "abc," + ",".join(r.split(",")[1:]), "not an integer"),
        (lambda r: ",".join([*r.split(",")[:1], "nan", *r.split(",")[2:]]), "finite"),
        (lambda r: ",".join([*r.split(",")[:4], "2", "0", "0", "0"]), "quaternion norm"),
    ],
)
def test_trajectory_row_rules(tiny_log: Path, row: Any, text: str) -> None:
    _edit_lines(tiny_log / "trajectory.csv", lambda ls: ls.__setitem__(3, row(ls[3])))
    _assert_error(tiny_log, "trajectory.csv:4", text)


def test_trajectory_non_monotonic_and_duplicate(tiny_log: Path) -> None:
    def swap(ls: list[str]) -> None:
        ls[3], ls[4] = ls[4], ls[3]

    _edit_lines(tiny_log / "trajectory.csv", swap)
    _assert_error(tiny_log, "trajectory.csv:5", "decreasing")


def test_trajectory_duplicate_time(tiny_log: Path) -> None:
    _edit_lines(tiny_log / "trajectory.csv", lambda ls: ls.__setitem__(5, ls[4]))
    _assert_error(tiny_log, "trajectory.csv:6", "duplicate")


def test_trajectory_too_short(tiny_log: Path) -> None:
    _edit_lines(tiny_log / "trajectory.csv", lambda ls: ls.__delitem__(slice(2, None)))
    _assert_error(tiny_log, "trajectory.csv", "at least 2")


# --- frames.csv and the files it names ----------------------------------------------------

FRAMES = "sensors/cam_left/frames.csv"


def test_frames_header_and_missing_csv(tiny_log: Path) -> None:
    _edit_lines(tiny_log / FRAMES, lambda ls: ls.__setitem__(0, "t_us,img"))
    _assert_error(tiny_log, f"{FRAMES}:1", "header")
    (tiny_log / FRAMES).unlink()
    _assert_error(tiny_log, FRAMES, "missing")


def test_frames_must_increase(tiny_log: Path) -> None:
    def swap(ls: list[str]) -> None:
        ls[1], ls[2] = ls[2], ls[1]

    _edit_lines(tiny_log / FRAMES, swap)
    _assert_error(tiny_log, f"{FRAMES}:3", "strictly increasing")


@pytest.mark.parametrize(
    ("cell", "text"),
    [
        ("images/nope.png", "missing"),
        ("../cam_front/images/x.png", "leaves the sensor folder"),
        ("/etc/passwd", "absolute"),
        ("", "empty path"),
    ],
)
def test_frame_paths(tiny_log: Path, cell: str, text: str) -> None:
    _edit_lines(tiny_log / FRAMES, lambda ls: ls.__setitem__(2, ls[2].split(",")[0] + "," + cell))
    _assert_error(tiny_log, f"{FRAMES}:3", text)


def test_frame_symlink_is_refused(tiny_log: Path) -> None:
    img = sorted((tiny_log / "sensors/cam_left/images").iterdir())[0]
    img.unlink()
    img.symlink_to(sorted((tiny_log / "sensors/cam_front/images").iterdir())[0])
    _assert_error(tiny_log, f"{FRAMES}:2", "symbolic link")


def _first_image(root: Path) -> Path:
    return sorted((root / "sensors/cam_left/images").iterdir())[0]


@pytest.mark.parametrize(
    ("make", "text"),
    [
        (lambda p: Image.new("RGB", (31, 24)).save(p, format="PNG"), "the manifest says 32x24"),
        (lambda p: Image.new("RGBA", (32, 24)).save(p, format="PNG"), "mode is RGBA"),
        (lambda p: Image.new("I;16", (32, 24)).save(p, format="PNG"), "mode is I;16"),
        (lambda p: Image.new("RGB", (32, 24)).save(p, format="BMP"), "format is BMP"),
        (lambda p: p.write_bytes(b"not an image"), "not a readable image"),
    ],
)
def test_image_rules(tiny_log: Path, make: Any, text: str) -> None:
    make(_first_image(tiny_log))
    _assert_error(tiny_log, f"{FRAMES}:2", text)


def test_jpeg_and_grayscale_are_accepted(tiny_log: Path) -> None:
    p = _first_image(tiny_log)
    Image.new("L", (32, 24), 128).save(p, format="JPEG")
    assert validate_log(tiny_log).ok


def test_truncated_image(tiny_log: Path) -> None:
    p = _first_image(tiny_log)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    _assert_error(tiny_log, f"{FRAMES}:2", "truncated")


def _png_header_only(width: int, height: int) -> bytes:
    """A PNG whose header claims ``width`` x ``height`` with a tiny, bomb-like IDAT."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data))
            + kind
            + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\x00" * 1000))
        + chunk(b"IEND", b"")
    )


def test_decompression_bomb_image_is_refused_before_decoding(tiny_log: Path) -> None:
    _first_image(tiny_log).write_bytes(_png_header_only(100_000, 100_000))
    _assert_error(tiny_log, f"{FRAMES}:2", "too many pixels")


def test_masks(tmp_path: Path) -> None:
    root = write_tiny_log(tmp_path / "log", masks=True)
    log = read_log(root)
    assert log.load_mask("cam_left", 0) is not None
    mask = sorted((root / "sensors/cam_left/masks").iterdir())[0]
    Image.new("L", (10, 10)).save(mask)
    _assert_error(root, f"{FRAMES}:2", "mask is 10x10")
    Image.new("RGB", (32, 24)).save(mask)
    _assert_error(root, f"{FRAMES}:2", "mask mode")


def test_empty_mask_cell_means_no_mask(tmp_path: Path) -> None:
    root = write_tiny_log(tmp_path / "log", masks=True)
    _edit_lines(root / FRAMES, lambda ls: ls.__setitem__(1, ",".join(ls[1].split(",")[:2]) + ","))
    log = read_log(root)
    assert log.load_mask("cam_left", 0) is None
    assert log.load_mask("cam_left", 1) is not None


LIDAR = "sensors/lidar_top/frames.csv"


def _first_points(root: Path) -> Path:
    return sorted((root / "sensors/lidar_top/points").iterdir())[0]


@pytest.mark.parametrize(
    ("make", "text"),
    [
        (lambda p: np.save(p, np.zeros((10, 4), np.float64)), "dtype is float64"),
        (lambda p: np.save(p, np.ones((10, 5), np.float32)), "shape is (10, 5)"),
        (lambda p: np.save(p, np.ones(10, np.float32)), "shape is (10,)"),
        (lambda p: np.save(p, np.full((10, 3), np.nan, np.float32)), "no valid point"),
        (lambda p: np.save(p, np.zeros((10, 3), np.float32)), "no valid point"),
        (lambda p: np.save(p, np.zeros((0, 4), np.float32)), "no valid point"),
        (lambda p: np.save(p, np.array([{"a": 1}], dtype=object), allow_pickle=True), "pickled"),
        (lambda p: p.write_bytes(pickle.dumps([1, 2, 3])), "pickled"),
    ],
)
def test_point_rules(tiny_log: Path, make: Any, text: str) -> None:
    make(_first_points(tiny_log))
    _assert_error(tiny_log, f"{LIDAR}:2", text)


def test_bin_points_and_bad_suffix(tiny_log: Path) -> None:
    pts = np.ones((20, 4), np.float32)
    pts[3] = np.nan
    pts[4, :3] = 0
    (tiny_log / "sensors/lidar_top/points/x.bin").write_bytes(pts.tobytes())
    (tiny_log / "sensors/lidar_top/points/y.bin").write_bytes(b"\0" * 18)
    (tiny_log / "sensors/lidar_top/points/z.ply").write_bytes(b"ply")

    def point(ls: list[str]) -> None:
        ls[1] = ls[1].split(",")[0] + ",points/x.bin"
        ls[2] = ls[2].split(",")[0] + ",points/y.bin"
        ls[3] = ls[3].split(",")[0] + ",points/z.ply"

    _edit_lines(tiny_log / LIDAR, point)
    report = validate_log(tiny_log)
    where = {p.where.split(" ")[0]: p.message for p in report.errors}
    assert f"{LIDAR}:2" not in where
    assert "whole number" in where[f"{LIDAR}:3"]
    assert "suffix" in where[f"{LIDAR}:4"]


def test_points_drop_nan_and_origin(tiny_log: Path) -> None:
    pts = np.ones((10, 3), np.float32)
    pts[0] = np.nan
    pts[1] = np.inf
    pts[2] = 0.0
    np.save(_first_points(tiny_log), pts)
    log = read_log(tiny_log)
    loaded = log.load_points("lidar_top", 0)
    assert loaded.shape == (7, 4)
    assert np.all(loaded[:, 3] == 0)


# --- coverage -----------------------------------------------------------------------------


def test_frames_outside_trajectory_are_dropped_and_counted(tiny_log: Path) -> None:
    # Keep only trajectory rows up to about 1.55 s after the first frame: with the ±500 ms
    # bound, cam_left's later frames (offset 10 ms) remain; cut tighter to drop one.
    def cut(ls: list[str]) -> None:
        t_first_frame = int((tiny_log / FRAMES).read_text().splitlines()[1].split(",")[0])
        keep = [ls[0]] + [r for r in ls[1:] if int(r.split(",")[0]) <= t_first_frame + 620_000]
        ls[:] = keep

    _edit_lines(tiny_log / "trajectory.csv", cut)
    report = validate_log(tiny_log)
    assert report.ok, [str(p) for p in report.errors]
    assert report.log is not None
    assert report.log.dropped["cam_left"] >= 1
    assert len(report.log.frames["cam_left"]) < 3
    assert any("dropped" in p.message for p in report.warnings)
    # A dropped frame's image is still named by its frames.csv: no "not named" warning.
    assert not any("not named" in p.message for p in report.warnings)


def test_trajectory_that_misses_every_frame(tiny_log: Path) -> None:
    def shift(ls: list[str]) -> None:
        rows = []
        for r in ls[1:]:
            cells = r.split(",")
            cells[0] = str(int(cells[0]) + 100_000_000)
            rows.append(",".join(cells))
        ls[1:] = rows

    _edit_lines(tiny_log / "trajectory.csv", shift)
    _assert_error(tiny_log, "sensors/cam_front/frames.csv", "outside the trajectory")


def test_extra_sensor_folder_is_a_warning(tiny_log: Path) -> None:
    (tiny_log / "sensors/radar_9").mkdir()
    report = validate_log(tiny_log)
    assert report.ok
    assert any(p.where == "sensors/radar_9" for p in report.warnings)


def test_in_memory_png_roundtrip_helper() -> None:
    buf = io.BytesIO(_png_header_only(4, 4))
    assert Image.open(buf).size == (4, 4)
