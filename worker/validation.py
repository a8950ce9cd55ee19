"""The validation task: a stored upload unpacked and validated on the CPU queue.

Uploads answer as soon as their bytes are stored; the unpacking and the decoding of every
image, minutes for a large log, happen here, off the API. The log's record is the truth: it
ends ``ready`` or ``invalid``, and a failure of the validator itself ends it ``invalid``
with a problem saying so, never ``validating`` for ever.
"""

from __future__ import annotations

import logging
from typing import Any

from redis import Redis

from service import queue as jobqueue
from service.metrics import count_upload
from service.records import DriveLogRecord, DriveLogState, LogProblem, utcnow
from service.settings import ServiceSettings
from service.storage import NotFound, Storage
from service.uploads import BagOptions, validate_stored
from soac.log import ArchiveLimits
from soac.log.validate import DEFAULT_TIME_BOUND_S

log = logging.getLogger("soac.validation")


def limits_of(settings: ServiceSettings) -> ArchiveLimits:
    """The archive caps of the service's settings."""
    return ArchiveLimits(
        max_total_bytes=settings.max_unpacked_bytes,
        max_members=settings.max_archive_members,
        max_file_bytes=min(settings.max_unpacked_bytes, 4 << 30),
    )


def _bag_options(bag: dict[str, Any] | None) -> BagOptions | None:
    if bag is None:
        return None
    return BagOptions(**{**bag, "cameras": tuple(bag["cameras"]), "lidars": tuple(bag["lidars"])})


def validate_drive_log(log_id: str, bag: dict[str, Any] | None = None) -> str:
    """Validate stored upload ``log_id``; the state it ended in (``gone`` if it was deleted)."""
    settings = ServiceSettings()
    conn = jobqueue.connect(settings.redis_url_or_fail())
    try:
        return _validate(settings, conn, log_id, bag)
    finally:
        conn.close()


def _validate(
    settings: ServiceSettings, conn: Redis, log_id: str, bag: dict[str, Any] | None
) -> str:
    storage = Storage(settings.data_dir, conn)
    try:
        before = storage.drive_log(log_id).state
        if before is not DriveLogState.validating:
            return before.value  # a task run twice: counted and stored the first time
        rec = validate_stored(
            storage,
            log_id,
            limits_of(settings),
            DEFAULT_TIME_BOUND_S,
            _bag_options(bag),
            settings.max_stored_bytes_per_tenant,
        )
    except NotFound:
        return "gone"
    except Exception as exc:
        log.exception("drive log %s: validation failed", log_id)
        why = f"the service failed to validate it ({type(exc).__name__}); it is logged"

        def broken(r: DriveLogRecord) -> None:
            r.state, r.validated_at = DriveLogState.invalid, utcnow()
            r.problems = [LogProblem(where="upload", message=why)]

        try:
            storage.finish_drive_log(log_id, broken, None)
        except NotFound:
            return "gone"
        return DriveLogState.invalid.value
    if rec.state is DriveLogState.ready:
        count_upload(conn, rec.size_bytes)
    return rec.state.value
