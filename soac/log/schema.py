"""Pydantic models of the drive-log manifest and the calibration result (spec version 1).

The models hold exactly the rules of ``shared/spec/drive-log.md`` that concern one JSON
document; rules that need the files (CSV rows, images, point clouds) live in
:mod:`soac.log.validate`.
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    field_validator,
    model_validator,
)

FORMAT_LOG = "soac.drive-log"
FORMAT_RESULT = "soac.calibration-result"
SPEC_VERSION = 1
MAX_SENSORS = 16
QUAT_NORM_TOLERANCE = 1e-3
CROSS_FIELD_MARK = "[rules]\n"

SensorId = Annotated[str, StringConstraints(pattern=r"^[a-z0-9_-]{1,64}$")]
VehicleId = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9._-]{1,64}$")]
Vector3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Quaternion = Annotated[list[float], Field(min_length=4, max_length=4)]

_PRINTABLE = re.compile(r"^[^\x00-\x1f\x7f]{1,128}$")


class _Strict(BaseModel):
    # Non-finite numbers are never valid anywhere in the format.
    model_config = ConfigDict(allow_inf_nan=False, extra="ignore", frozen=False)


def normalise_quaternion(q: list[float]) -> list[float]:
    """Return ``q`` scaled to unit norm, or raise if its norm is off by more than 1e-3.

    The spec lets writers round their quaternions; anything further from unit norm is a
    corrupt rotation, not a rounding artefact.
    """
    norm = math.sqrt(sum(v * v for v in q))
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        raise ValueError(f"quaternion norm is {norm:.6g}, must be within 1e-3 of 1")
    return [v / norm for v in q]


class SensorPose(_Strict):
    """``T_ref_s`` and ``δ_s`` of one sensor: the shape of ``prior`` and ``ground_truth``."""

    translation: Vector3
    rotation: Quaternion = Field(description="unit quaternion [w, x, y, z] (Hamilton)")
    time_offset_s: float

    @field_validator("rotation")
    @classmethod
    def _unit_rotation(cls, q: list[float]) -> list[float]:
        return normalise_quaternion(q)

    @classmethod
    def identity(cls) -> SensorPose:
        return cls(translation=[0.0, 0.0, 0.0], rotation=[1.0, 0.0, 0.0, 0.0], time_offset_s=0.0)

    def is_identity(self, tol: float = 1e-9) -> bool:
        w = abs(self.rotation[0])
        return (
            all(abs(v) <= tol for v in self.translation)
            and abs(w - 1.0) <= tol
            and all(abs(v) <= tol for v in self.rotation[1:])
            and abs(self.time_offset_s) <= tol
        )


class Intrinsics(_Strict):
    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float


class Distortion(_Strict):
    model: Literal["opencv"]
    coeffs: Annotated[list[float], Field(min_length=5, max_length=5)] = Field(
        description="[k1, k2, p1, p2, k3]"
    )


class CameraSensor(_Strict):
    id: SensorId
    type: Literal["camera"]
    width: int = Field(ge=16, le=8192, strict=True)
    height: int = Field(ge=16, le=8192, strict=True)
    intrinsics: Intrinsics
    distortion: Distortion | None = None
    prior: SensorPose


class LidarSensor(_Strict):
    id: SensorId
    type: Literal["lidar"]
    prior: SensorPose


Sensor = Annotated[CameraSensor | LidarSensor, Field(discriminator="type")]


class Manifest(_Strict):
    """``manifest.json`` of a drive log."""

    format: Literal["soac.drive-log"]
    version: Literal[1]
    name: str
    vehicle_id: VehicleId | None = None
    reference_sensor: SensorId
    sensors: Annotated[list[Sensor], Field(min_length=1, max_length=MAX_SENSORS)]
    ground_truth: dict[str, SensorPose] | None = None

    @field_validator("version", mode="before")
    @classmethod
    def _version_is_int(cls, v: Any) -> Any:
        # JSON `true` or `1.0` must not pass for version 1.
        if type(v) is not int:
            raise ValueError("version must be the integer 1")
        return v

    @field_validator("name")
    @classmethod
    def _printable_name(cls, v: str) -> str:
        if not _PRINTABLE.match(v) or not v.isprintable():
            raise ValueError("name must be 1 to 128 printable characters")
        return v

    @model_validator(mode="after")
    def _cross_field_rules(self) -> Manifest:
        problems: list[str] = []
        ids = [s.id for s in self.sensors]
        seen: set[str] = set()
        for i, sid in enumerate(ids):
            if sid in seen:
                problems.append(f"sensors[{i}].id: duplicate sensor id {sid!r}")
            seen.add(sid)
        if not any(isinstance(s, CameraSensor) for s in self.sensors):
            problems.append("sensors: at least one camera is required")
        ref = self.sensor(self.reference_sensor)
        if ref is None:
            problems.append(f"reference_sensor: {self.reference_sensor!r} is not a sensor id")
        elif not isinstance(ref, CameraSensor):
            problems.append(f"reference_sensor: {self.reference_sensor!r} is not a camera")
        elif not ref.prior.is_identity():
            idx = ids.index(self.reference_sensor)
            problems.append(
                f"sensors[{idx}].prior: the reference sensor's prior must be the identity "
                "with time_offset_s 0"
            )
        for i, s in enumerate(self.sensors):
            # Pixel (0,0) is the centre of the top-left pixel, so the image spans
            # [-0.5, width - 0.5] x [-0.5, height - 0.5].
            if isinstance(s, CameraSensor):
                if not -0.5 <= s.intrinsics.cx <= s.width - 0.5:
                    problems.append(
                        f"sensors[{i}].intrinsics.cx: {s.intrinsics.cx} lies outside the image"
                        f" (width {s.width})"
                    )
                if not -0.5 <= s.intrinsics.cy <= s.height - 0.5:
                    problems.append(
                        f"sensors[{i}].intrinsics.cy: {s.intrinsics.cy} lies outside the image"
                        f" (height {s.height})"
                    )
        for sid in self.ground_truth or {}:
            if sid not in seen:
                problems.append(f"ground_truth.{sid}: not a sensor id of this log")
        if problems:
            # One line per problem, each "location: message", so that callers can report
            # every rule broken rather than the first.
            raise ValueError(CROSS_FIELD_MARK + "\n".join(problems))
        return self

    def sensor(self, sensor_id: str) -> CameraSensor | LidarSensor | None:
        return next((s for s in self.sensors if s.id == sensor_id), None)

    @property
    def cameras(self) -> list[CameraSensor]:
        return [s for s in self.sensors if isinstance(s, CameraSensor)]

    @property
    def lidars(self) -> list[LidarSensor]:
        return [s for s in self.sensors if isinstance(s, LidarSensor)]


class ChangeFromPrior(BaseModel):
    rotation_deg: float
    translation_m: float
    time_offset_ms: float


class SensorResult(BaseModel):
    """The calibrated ``T_ref_s`` and ``δ_s`` of one sensor."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=False)

    translation: Vector3
    rotation: Quaternion
    matrix: Annotated[
        list[Annotated[list[float], Field(min_length=4, max_length=4)]],
        Field(min_length=4, max_length=4),
    ]
    time_offset_s: float
    change_from_prior: ChangeFromPrior
    quality: dict[str, Any] = Field(default_factory=dict)

    @field_validator("rotation")
    @classmethod
    def _unit_rotation(cls, q: list[float]) -> list[float]:
        return normalise_quaternion(q)

    def pose(self) -> SensorPose:
        return SensorPose(
            translation=self.translation, rotation=self.rotation, time_offset_s=self.time_offset_s
        )


class CalibrationResult(BaseModel):
    """What a finished calibration returns; readers ignore fields they do not know."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=False)

    format: Literal["soac.calibration-result"] = FORMAT_RESULT
    version: Literal[1] = SPEC_VERSION
    drive_log: str
    vehicle_id: str | None = None
    method: str
    reference_sensor: str
    sensors: dict[str, SensorResult]
    runtime_s: float
    device: str
