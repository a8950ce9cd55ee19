"""The drive-log format of ``shared/spec/drive-log.md`` (version 1): schema, reader, writer."""

from soac.log.archive import ArchiveError, ArchiveLimits, pack_directory, unpack_archive
from soac.log.drivelog import DriveLog, Frame, TrajectorySamples
from soac.log.problems import DriveLogError, Problem
from soac.log.reader import check_log, read_log
from soac.log.schema import (
    CalibrationResult,
    CameraSensor,
    LidarSensor,
    Manifest,
    SensorPose,
    SensorResult,
)
from soac.log.validate import ValidationReport, validate_log
from soac.log.writer import LogWriter, copy_log, write_manifest

__all__ = [
    "ArchiveError",
    "ArchiveLimits",
    "CalibrationResult",
    "CameraSensor",
    "DriveLog",
    "DriveLogError",
    "Frame",
    "LidarSensor",
    "LogWriter",
    "Manifest",
    "Problem",
    "SensorPose",
    "SensorResult",
    "TrajectorySamples",
    "ValidationReport",
    "check_log",
    "copy_log",
    "pack_directory",
    "read_log",
    "unpack_archive",
    "validate_log",
    "write_manifest",
]
