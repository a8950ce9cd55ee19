"""``/v1/drive-logs``: upload, read, list and delete drive logs."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import time
from typing import Literal

from fastapi import APIRouter, Depends, Header, HTTPException, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from service import queue as jobqueue
from service import upload_idempotency as idem
from service.deps import UNAUTHORIZED, Parts, parts, tenant
from service.multipart import MultipartError, file_part, is_multipart
from service.paging import index_page
from service.problems import Problem, invalid_request, problem
from service.records import DriveLogRecord, DriveLogState, JobState, utcnow
from service.schemas import DriveLogOut, DriveLogPage
from service.storage import NotFound
from service.tenant_limits import TooMany, check_stored, give_upload_slot, take_upload_slot
from service.uploads import BagOptions, Staged, UploadTooLarge, new_log_id, stage_upload

router = APIRouter(prefix="/v1/drive-logs", tags=["drive logs"], responses=UNAUTHORIZED)

_ARCHIVE_BODY = {
    "requestBody": {
        "required": True,
        "description": "a drive log of the spec's format as .tar, .tar.gz or .zip, sent as the "
        "raw body (curl --data-binary @log.tar.gz -H 'Content-Type: application/gzip') or as "
        "the part named file of a multipart form (curl -F file=@log.tar.gz)",
        "content": {
            **{
                media: {"schema": {"type": "string", "format": "binary"}}
                for media in (
                    "application/gzip",
                    "application/x-tar",
                    "application/zip",
                    "application/octet-stream",
                )
            },
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "properties": {"file": {"type": "string", "format": "binary"}},
                    "required": ["file"],
                }
            },
        },
    }
}


@router.post(
    "",
    status_code=202,
    response_model=DriveLogOut,
    responses={
        200: {"model": DriveLogOut, "description": "a replay of an upload validated since"},
        413: {"model": Problem, "description": "archive larger than the upload limit"},
        409: {
            "model": Problem,
            "description": "the Idempotency-Key's first upload is still being received",
        },
        429: {
            "model": Problem,
            "description": "the tenant's concurrent-upload or stored-bytes limit",
        },
        422: {"model": Problem, "description": "nothing sent, or a bad parameter"},
    },
    openapi_extra=_ARCHIVE_BODY,
    summary="Upload a drive log: stored at once, then validated on the validation queue",
    description="Answers 202 with the log `validating` as soon as its bytes are stored; "
    "poll `GET /v1/drive-logs/{id}` until it is `ready` (jobs may use it) or `invalid` "
    "(`problems` lists every problem found).",
)
async def upload(
    request: Request,
    response: Response,
    source: Literal["log", "bag"] = Query(
        "log",
        description="log: a drive-log archive; bag: a ROS 1 / ROS 2 bag or MCAP file "
        "(a ROS 2 bag folder as .tar/.zip), converted like `soac convert bag` first",
    ),
    reference_camera: str | None = Query(None, description="bag: image topic of the reference"),
    camera: list[str] = Query([], description="bag: further image topics"),
    lidar: list[str] = Query([], description="bag: PointCloud2 topics"),
    odometry: str | None = Query(None, description="bag: nav_msgs/Odometry topic"),
    world_frame: str | None = Query(None, description="bag, with /tf: the fixed frame"),
    base_frame: str | None = Query(None, description="bag, with /tf: the moving frame"),
    deskew: bool = Query(True, description="bag: deskew clouds that carry per-point times"),
    idempotency_key: str | None = Header(
        None, max_length=255, description="same key and upload: the log the first one stored"
    ),
    who: str = Depends(tenant),
    p: Parts = Depends(parts),
) -> DriveLogOut | JSONResponse:
    bag = None
    if source == "bag":
        if not reference_camera:
            return problem(
                422,
                "source=bag needs reference_camera",
                kind="invalid-request",
                problems=[{"where": "query.reference_camera", "message": "missing"}],
                instance=request.url.path,
            )
        bag = BagOptions(reference_camera, tuple(camera), tuple(lidar), odometry, world_frame,
                         base_frame, deskew)  # fmt: skip
    limit = p.settings.max_upload_bytes
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        return problem(
            413,
            f"Content-Length {declared} exceeds the upload limit of {limit} bytes",
            instance=request.url.path,
        )
    cap = p.settings.max_concurrent_uploads_per_tenant
    try:
        await run_in_threadpool(take_upload_slot, p.conn, who, cap)
    except TooMany as exc:
        return problem(
            429,
            str(exc),
            instance=request.url.path,
            headers={"Retry-After": str(exc.retry_after_s), "Connection": "close"},
        )
    try:
        return await _upload(request, response, bag, idempotency_key, who, p)
    finally:
        await run_in_threadpool(give_upload_slot, p.conn, who)


async def _upload(
    request: Request,
    response: Response,
    bag: BagOptions | None,
    key: str | None,
    who: str,
    p: Parts,
) -> DriveLogOut | JSONResponse:
    limit = p.settings.max_upload_bytes
    path = request.url.path
    content_type = request.headers.get("content-type")
    body = request.stream()
    if is_multipart(content_type):
        # The file part's type is sniffed from its bytes, as a raw body's is.
        body, content_type = file_part(body, content_type or ""), None
    try:
        staged = await stage_upload(p.storage, body, content_type, limit)
    except UploadTooLarge as exc:
        return problem(413, str(exc), instance=path, headers={"Connection": "close"})
    except MultipartError as exc:
        return invalid_request(str(exc), "body", path)
    log_id = new_log_id()
    if key is not None:
        options = dataclasses.asdict(bag) if bag is not None else None
        digest = idem.request_digest(staged.sha256, options)
        try:
            earlier = await run_in_threadpool(
                idem.claim, p.conn, who, key, digest, log_id, p.settings.idempotency_ttl_s
            )
        except idem.KeyReused as exc:
            staged.discard()
            return invalid_request(str(exc), "header.Idempotency-Key", path)
        if earlier is not None:
            staged.discard()
            return await _replay(p, who, earlier, response)
    try:
        refusal = await run_in_threadpool(_refusal_before_storing, p, who, staged, path)
        if refusal is not None:
            staged.discard()
            if key is not None:
                await run_in_threadpool(idem.give_up, p.conn, who, key, log_id)
            return refusal
        record = DriveLogRecord(
            id=log_id,
            tenant=who,
            state=DriveLogState.validating,
            size_bytes=staged.size,
            created_at=utcnow(),
        )
        await run_in_threadpool(p.storage.create_drive_log, record, staged.folder)
        try:
            await run_in_threadpool(
                jobqueue.enqueue_validation,
                p.conn,
                p.settings.validation_queue_name,
                log_id,
                dataclasses.asdict(bag) if bag is not None else None,
                p.settings.job_retries,
            )
        except BaseException:
            await run_in_threadpool(p.storage.delete_drive_log, log_id)
            raise
    except BaseException:
        staged.discard()
        if key is not None:
            await run_in_threadpool(idem.give_up, p.conn, who, key, log_id)
        raise
    response.headers["Location"] = f"/v1/drive-logs/{record.id}"
    return DriveLogOut.model_validate(record.model_dump())


def _refusal_before_storing(p: Parts, who: str, staged: Staged, path: str) -> JSONResponse | None:
    """What is refused before a log is stored: nothing sent, or a tenant at its cap."""
    if staged.size == 0:
        return problem(
            422,
            "empty upload",
            kind="invalid-drive-log",
            problems=[{"where": "body", "message": "no archive was sent"}],
            instance=path,
        )
    try:
        # At its cap already: one byte more would pass it, so nothing is stored.
        check_stored(who, p.storage.stored_bytes(who), 1, p.settings.max_stored_bytes_per_tenant)
    except TooMany as exc:
        return problem(
            429, str(exc), instance=path, headers={"Retry-After": str(exc.retry_after_s)}
        )
    return None


REPLAY_WAIT_S = 30.0
"""How long a retry waits for its first attempt, still receiving, to store the log."""


async def _replay(
    p: Parts, who: str, log_id: str, response: Response
) -> DriveLogOut | JSONResponse:
    """The answer of the first upload with this key: its stored log, once it is there."""
    deadline = time.monotonic() + REPLAY_WAIT_S
    while True:
        try:
            record = await run_in_threadpool(p.storage.drive_log, log_id, who)
            break
        except NotFound:
            if time.monotonic() > deadline:
                return problem(
                    409,
                    "an upload with this Idempotency-Key is still being stored; retry later",
                    instance="/v1/drive-logs",
                    headers={"Retry-After": "10"},
                )
            await asyncio.sleep(0.25)
    response.headers["Location"] = f"/v1/drive-logs/{record.id}"
    response.headers["Idempotent-Replayed"] = "true"
    if record.state is not DriveLogState.validating:
        response.status_code = 200
    return DriveLogOut.model_validate(record.model_dump())


@router.get(
    "",
    response_model=DriveLogPage,
    responses={422: {"model": Problem, "description": "a page_token this service did not write"}},
    summary="List drive logs, newest first",
)
def list_logs(
    page_token: str | None = Query(None, description="a page's next_page_token"),
    limit: int = Query(50, ge=1, le=500),
    vehicle_id: str | None = None,
    who: str = Depends(tenant),
    p: Parts = Depends(parts),
) -> DriveLogPage:
    index = p.storage.index
    keys = index.logs_key(who, vehicle_id)

    def load(log_id: str) -> DriveLogRecord | None:
        try:
            return p.storage.drive_log(log_id, who)
        except NotFound:
            p.storage.repair_log_index(log_id, keys)
            return None

    found = index_page(index, keys, page_token, limit, load)
    return DriveLogPage(
        items=[DriveLogOut.model_validate(r.model_dump()) for r in found.items],
        total=found.total,
        next_page_token=found.next_token,
    )


@router.get(
    "/{log_id}",
    response_model=DriveLogOut,
    responses={404: {"model": Problem}},
    summary="One drive log",
)
def get_log(log_id: str, who: str = Depends(tenant), p: Parts = Depends(parts)) -> DriveLogOut:
    try:
        return DriveLogOut.model_validate(p.storage.drive_log(log_id, who).model_dump())
    except NotFound as exc:
        raise HTTPException(404, str(exc)) from exc


@router.delete(
    "/{log_id}",
    status_code=204,
    responses={404: {"model": Problem}, 409: {"model": Problem}},
    summary="Delete a drive log that no queued or running job uses",
)
def delete_log(log_id: str, who: str = Depends(tenant), p: Parts = Depends(parts)) -> Response:
    try:
        p.storage.drive_log(log_id, who)
    except NotFound as exc:
        raise HTTPException(404, str(exc)) from exc
    busy = []
    index = p.storage.index
    for job_id in index.ids(index.jobs_key(who, drive_log_id=log_id)):
        with contextlib.suppress(NotFound):
            if p.storage.job(job_id, who).state in (JobState.queued, JobState.running):
                busy.append(job_id)
    if busy:
        raise HTTPException(409, f"drive log {log_id} is in use by job(s) {', '.join(busy)}")
    p.storage.delete_drive_log(log_id)
    return Response(status_code=204)
