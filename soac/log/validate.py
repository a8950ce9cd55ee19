"""Checking a drive-log folder against every rule of the spec, reporting all problems found.

The manifest is checked first; even when it is broken, the files are still checked for the
sensors that can be made out of it, so one run of ``soac validate`` lists everything a
producer has to fix.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from soac.log import media
from soac.log.csvfile import (
    CAMERA_HEADERS,
    LIDAR_HEADER,
    TRAJECTORY_HEADER,
    parse_floats,
    read_csv,
)
from soac.log.drivelog import DriveLog, Frame, TrajectorySamples, covered_frames
from soac.log.problems import Problem, problems_from_validation_error
from soac.log.schema import QUAT_NORM_TOLERANCE, Manifest

DEFAULT_TIME_BOUND_S = 0.5
MAX_MANIFEST_BYTES = 4 << 20
_SENSOR_ID = re.compile(r"^[a-z0-9_-]{1,64}$")


@dataclass
class _SensorShape:
    """What the file checks need of a sensor, made out of a manifest that may be invalid."""

    id: str
    type: str
    width: int | None = None
    height: int | None = None
    time_offset_s: float | None = None


@dataclass
class ValidationReport:
    problems: list[Problem] = field(default_factory=list)
    log: DriveLog | None = None

    @property
    def errors(self) -> list[Problem]:
        return [p for p in self.problems if p.severity == "error"]

    @property
    def warnings(self) -> list[Problem]:
        return [p for p in self.problems if p.severity == "warning"]

    @property
    def ok(self) -> bool:
        return not self.errors and self.log is not None


def _load_manifest(root: Path, problems: list[Problem]) -> tuple[Manifest | None, Any]:
    path = root / "manifest.json"
    if not path.is_file():
        problems.append(Problem("manifest.json", "file is missing"))
        return None, None
    if path.stat().st_size > MAX_MANIFEST_BYTES:
        problems.append(Problem("manifest.json", f"larger than {MAX_MANIFEST_BYTES} bytes"))
        return None, None
    try:
        raw = json.loads(path.read_bytes())
    except UnicodeDecodeError as exc:
        problems.append(Problem("manifest.json", f"not UTF-8 ({exc.reason})"))
        return None, None
    except json.JSONDecodeError as exc:
        problems.append(Problem(f"manifest.json:{exc.lineno}", f"not valid JSON ({exc.msg})"))
        return None, None
    if not isinstance(raw, dict):
        problems.append(Problem("manifest.json", "must hold a JSON object"))
        return None, None
    try:
        return Manifest.model_validate(raw), raw
    except ValidationError as exc:
        problems.extend(problems_from_validation_error(exc))
        return None, raw


def _raw_sensors(raw: Any) -> list[_SensorShape]:
    """Best-effort sensor list from a manifest that failed validation."""
    out: list[_SensorShape] = []
    if not isinstance(raw, dict) or not isinstance(raw.get("sensors"), list):
        return out
    seen: set[str] = set()
    for s in raw["sensors"]:
        if not isinstance(s, dict):
            continue
        sid, kind = s.get("id"), s.get("type")
        if not isinstance(sid, str) or not _SENSOR_ID.match(sid) or sid in seen:
            continue
        if kind not in ("camera", "lidar"):
            continue
        seen.add(sid)
        w, h = s.get("width"), s.get("height")
        out.append(
            _SensorShape(
                sid,
                kind,
                w if type(w) is int and 16 <= w <= 8192 else None,
                h if type(h) is int and 16 <= h <= 8192 else None,
            )
        )
    return out


def _read_trajectory(root: Path, problems: list[Problem]) -> TrajectorySamples | None:
    table = read_csv(root / "trajectory.csv", "trajectory.csv", (TRAJECTORY_HEADER,), problems)
    if table is None:
        return None
    t_us, xyz, quats = [], [], []
    for row, line, t in zip(table.rows, table.lines, table.t_us, strict=True):
        where = f"trajectory.csv:{line}"
        vals = parse_floats(row[1:], TRAJECTORY_HEADER[1:], where, problems)
        if vals is None:
            continue
        q = np.asarray(vals[3:], dtype=np.float64)
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
            problems.append(
                Problem(where, f"quaternion norm is {norm:.6g}, must be within 1e-3 of 1")
            )
            continue
        t_us.append(t)
        xyz.append(vals[:3])
        quats.append(q / norm)
    if len(t_us) < 2:
        problems.append(Problem("trajectory.csv", f"needs at least 2 valid poses, has {len(t_us)}"))
        return None
    return TrajectorySamples(
        np.asarray(t_us, dtype=np.int64), np.asarray(xyz, dtype=np.float64), np.asarray(quats)
    )


def _read_frames(
    root: Path, sensor: _SensorShape, decode: bool, problems: list[Problem]
) -> list[Frame]:
    sensor_dir = root / "sensors" / sensor.id
    label = f"sensors/{sensor.id}/frames.csv"
    headers = CAMERA_HEADERS if sensor.type == "camera" else (LIDAR_HEADER,)
    table = read_csv(sensor_dir / "frames.csv", label, headers, problems)
    if table is None:
        return []
    frames: list[Frame] = []
    for row, line, t in zip(table.rows, table.lines, table.t_us, strict=True):
        where = f"{label}:{line}"
        try:
            path = media.safe_member_path(sensor_dir, row[1])
            if sensor.type == "camera":
                mask_cell = row[2] if len(row) > 2 and row[2] else None
                if sensor.width is not None and sensor.height is not None:
                    media.check_image(path, sensor.width, sensor.height, decode)
                    if mask_cell is not None:
                        mpath = media.safe_member_path(sensor_dir, mask_cell)
                        media.check_mask(mpath, sensor.width, sensor.height, decode)
                elif mask_cell is not None:
                    media.safe_member_path(sensor_dir, mask_cell)
                frames.append(Frame(t, row[1], mask_cell))
            else:
                pts = media.load_points(path)
                if pts.shape[0] == 0:
                    raise media.MediaError(f"point cloud {row[1]!r} has no valid point")
                frames.append(Frame(t, row[1]))
        except media.MediaError as exc:
            problems.append(Problem(f"{where} ({row[1] if len(row) > 1 else ''})", str(exc)))
    if not frames and not any(p.where.startswith(label) for p in problems):
        problems.append(Problem(label, "has no frames"))
    return frames


def _drop_uncovered(
    frames: list[Frame],
    sensor: _SensorShape,
    is_reference: bool,
    traj: TrajectorySamples,
    bound_s: float,
) -> tuple[list[Frame], int]:
    if not frames or sensor.time_offset_s is None:
        return frames, 0
    # The reference's offset is fixed at 0; every other offset may move by the job's bound.
    reach = 0.0 if is_reference else bound_s
    lo, hi = int(traj.t_us[0]), int(traj.t_us[-1])
    kept = covered_frames(frames, sensor.time_offset_s, reach, lo, hi)
    return kept, len(frames) - len(kept)


MAX_LISTED_EXTRAS = 20


def _extra_entries(
    root: Path, known: set[str], frames: dict[str, list[Frame]], problems: list[Problem]
) -> None:
    """Warn about what the log holds but no part of the spec names (the spec allows it, so
    it is no error; it is never read)."""
    extras: list[str] = [
        p.name
        for p in sorted(root.iterdir())
        if p.name not in ("manifest.json", "trajectory.csv", "sensors")
    ]
    sensors_dir = root / "sensors"
    if sensors_dir.is_dir():
        for child in sorted(sensors_dir.iterdir()):
            if child.name not in known:
                problems.append(
                    Problem(
                        f"sensors/{child.name}",
                        "folder of no sensor in the manifest; ignored",
                        "warning",
                    )
                )
                continue
            if not child.is_dir():
                continue
            named = {"frames.csv"}
            for f in frames.get(child.name, []):
                named.add(str(Path(f.path)))
                if f.mask:
                    named.add(str(Path(f.mask)))
            for path in sorted(child.rglob("*")):
                rel = str(path.relative_to(child))
                if path.is_file() and rel not in named:
                    extras.append(f"sensors/{child.name}/{rel}")
    unnamed = "not named by the manifest or any frames.csv; ignored"
    for name in extras[:MAX_LISTED_EXTRAS]:
        problems.append(Problem(name, unnamed, "warning"))
    if len(extras) > MAX_LISTED_EXTRAS:
        more = f"{len(extras) - MAX_LISTED_EXTRAS} more files {unnamed}"
        problems.append(Problem("(log)", more, "warning"))


def validate_log(
    root: Path, time_bound_s: float = DEFAULT_TIME_BOUND_S, decode: bool = True
) -> ValidationReport:
    """Check the log folder ``root``; ``report.log`` is set when no error was found.

    ``time_bound_s`` is the job's bound on time-offset corrections: frames whose
    ``t + δ_prior ± bound`` leaves the trajectory are dropped and counted (a warning), and a
    sensor left with no frame is an error. ``decode=False`` checks image headers only.
    """
    root = Path(root)
    report = ValidationReport()
    problems = report.problems
    if not root.is_dir():
        problems.append(Problem(str(root), "not a folder"))
        return report
    manifest, raw = _load_manifest(root, problems)
    if manifest is not None:
        shapes = [
            _SensorShape(
                s.id,
                s.type,
                getattr(s, "width", None),
                getattr(s, "height", None),
                s.prior.time_offset_s,
            )
            for s in manifest.sensors
        ]
    else:
        shapes = _raw_sensors(raw)
    traj = _read_trajectory(root, problems)
    frames: dict[str, list[Frame]] = {}
    dropped: dict[str, int] = {}
    reference = manifest.reference_sensor if manifest is not None else None
    named: dict[str, list[Frame]] = {}
    for shape in shapes:
        got = named[shape.id] = _read_frames(root, shape, decode, problems)
        if traj is not None:
            got, n_drop = _drop_uncovered(got, shape, shape.id == reference, traj, time_bound_s)
            if n_drop:
                dropped[shape.id] = n_drop
                label = f"sensors/{shape.id}/frames.csv"
                if got:
                    problems.append(
                        Problem(
                            label,
                            f"{n_drop} frames lie outside the trajectory (with the "
                            f"±{time_bound_s * 1e3:.0f} ms offset bound) and are dropped",
                            "warning",
                        )
                    )
                else:
                    problems.append(
                        Problem(
                            label,
                            f"all {n_drop} frames lie outside the trajectory's coverage "
                            f"[{int(traj.t_us[0])}, {int(traj.t_us[-1])}] us (with the "
                            f"±{time_bound_s * 1e3:.0f} ms offset bound)",
                        )
                    )
        frames[shape.id] = got
    # A dropped frame's files are still named by its frames.csv: not extras.
    _extra_entries(root, {s.id for s in shapes}, named, problems)
    if manifest is not None and traj is not None and not report.errors:
        report.log = DriveLog(
            root=root, manifest=manifest, trajectory_samples=traj, frames=frames, dropped=dropped
        )
    return report
