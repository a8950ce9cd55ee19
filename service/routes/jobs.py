"""``/v1/jobs``: start, watch, cancel and accept calibration jobs; results and previews."""

from __future__ import annotations

import json
from collections.abc import AsyncIterator
from typing import Literal

from fastapi import APIRouter, Depends, Header, HTTPException, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, JSONResponse, StreamingResponse

from service import queue as jobqueue
from service.deps import UNAUTHORIZED, Parts, parts, tenant
from service.jobs import Conflict, JobRequestError, LogNotReady
from service.paging import index_page
from service.problems import Problem, invalid_request, problem
from service.records import DriveLogState, JobRecord, JobState
from service.schemas import (
    AcceptIn,
    JobCreate,
    JobOut,
    JobPage,
    LossHistoryOut,
    PreviewFrameOut,
    PreviewList,
    PreviewOut,
)
from service.storage import NotFound
from service.tenant_limits import TooMany
from soac.log.schema import CalibrationResult

router = APIRouter(prefix="/v1/jobs", tags=["jobs"], responses=UNAUTHORIZED)
_404 = {404: {"model": Problem}}
_BAD_TOKEN = {422: {"model": Problem, "description": "a page_token this service did not write"}}
_409 = {409: {"model": Problem, "description": "not possible in the job's state"}}
_413 = {413: {"model": Problem, "description": "a body over SOAC_MAX_JSON_BYTES"}}


def _job(p: Parts, who: str, job_id: str):  # noqa: ANN202 - JobRecord
    try:
        return p.storage.job(job_id, who)
    except NotFound as exc:
        raise HTTPException(404, str(exc)) from exc


@router.post(
    "",
    status_code=202,
    response_model=JobOut,
    # 422 is an invalid-request problem, for the body's own checks and for ours (unknown
    # drive log or sensor, a bad config field, a callback host not allowed).
    responses={
        **_413,
        409: {"model": Problem, "description": "the drive log is still validating, or invalid"},
        429: {"model": Problem, "description": "the tenant's active-job limit"},
    },
    summary="Start a calibration job",
)
def create_job(
    request: Request,
    body: JobCreate,
    response: Response,
    idempotency_key: str | None = Header(
        None, max_length=255, description="same key and body: the same job; other body: 422"
    ),
    who: str = Depends(tenant),
    p: Parts = Depends(parts),
) -> JobOut | JSONResponse:
    try:
        rec, _ = p.jobs.create(who, body, idempotency_key)
    except TooMany as exc:
        raise HTTPException(429, str(exc), headers={"Retry-After": str(exc.retry_after_s)}) from exc
    except LogNotReady as exc:
        invalid = exc.log.state is DriveLogState.invalid
        return problem(
            409,
            str(exc),
            kind="invalid-drive-log" if invalid else None,
            problems=[p.model_dump() for p in exc.log.problems] if invalid else (),
            instance=request.url.path,
            headers=None if invalid else {"Retry-After": "5"},
        )
    except JobRequestError as exc:
        return invalid_request(str(exc), f"body.{exc.field}", request.url.path)
    response.headers["Location"] = f"/v1/jobs/{rec.id}"
    return p.jobs.present(rec)


@router.get(
    "",
    response_model=JobPage,
    responses=_BAD_TOKEN,
    summary="List jobs, newest first",
)
def list_jobs(
    state: JobState | None = None,
    vehicle_id: str | None = None,
    drive_log_id: str | None = None,
    page_token: str | None = Query(None, description="a page's next_page_token"),
    limit: int = Query(50, ge=1, le=500),
    who: str = Depends(tenant),
    p: Parts = Depends(parts),
) -> JobPage:
    index = p.storage.index
    keys = index.jobs_key(who, state, vehicle_id, drive_log_id)

    def load(job_id: str) -> JobRecord | None:
        try:
            rec = p.jobs.reconcile(p.storage.job(job_id, who))
        except NotFound:
            rec = None
        if rec is None or (state is not None and rec.state is not state):
            p.storage.repair_job_index(job_id, keys)
            return None
        return rec

    found = index_page(index, keys, page_token, limit, load)
    return JobPage(
        items=[p.jobs.present(r) for r in found.items],
        total=found.total,
        next_page_token=found.next_token,
    )


@router.get("/{job_id}", response_model=JobOut, responses=_404, summary="A job's state")
async def get_job(
    job_id: str, request: Request, who: str = Depends(tenant), p: Parts = Depends(parts)
) -> JobOut:
    # The route clients poll: on the event loop, one record read and one Redis round trip.
    return await p.jobs.apresent(_job(p, who, job_id), request.app.state.aconn)


@router.post(
    "/{job_id}:cancel",
    response_model=JobOut,
    responses={
        **_404,
        **_409,
        **_413,
        202: {"model": JobOut, "description": "running: stop requested"},
    },
    summary="Cancel a queued or running job",
)
def cancel_job(job_id: str, who: str = Depends(tenant), p: Parts = Depends(parts)) -> JSONResponse:
    try:
        rec = p.jobs.cancel(_job(p, who, job_id))
    except Conflict as exc:
        raise HTTPException(409, str(exc)) from exc
    out = p.jobs.present(rec)
    code = 200 if rec.state is JobState.cancelled else 202
    return JSONResponse(out.model_dump(mode="json"), status_code=code)


@router.delete(
    "/{job_id}",
    status_code=204,
    responses={**_404, **_409},
    summary="Delete an ended job: its record, result, previews, losses and checkpoints",
)
def delete_job(job_id: str, who: str = Depends(tenant), p: Parts = Depends(parts)) -> Response:
    try:
        p.jobs.delete(_job(p, who, job_id))
    except Conflict as exc:
        raise HTTPException(409, str(exc)) from exc
    except NotFound as exc:  # deleted by another request meanwhile
        raise HTTPException(404, str(exc)) from exc
    return Response(status_code=204)


@router.post(
    "/{job_id}:accept",
    response_model=JobOut,
    responses={**_404, **_409, **_413},
    summary="Make a succeeded job's result its vehicle's current calibration",
)
def accept_job(
    job_id: str,
    body: AcceptIn | None = None,
    who: str = Depends(tenant),
    p: Parts = Depends(parts),
) -> JobOut:
    """A result whose verdict is ``unreliable`` is refused (409, naming the sensors and
    reasons) unless the body gives an ``override`` reason, which the vehicle's history keeps."""
    try:
        override = body.override if body is not None else None
        return p.jobs.present(p.jobs.accept(_job(p, who, job_id), override))
    except Conflict as exc:
        raise HTTPException(409, str(exc)) from exc


@router.get(
    "/{job_id}/result",
    responses={
        **_404,
        **_409,
        200: {
            "model": CalibrationResult,
            "description": "the spec's calibration result (soac.calibration-result v1), with "
            "the service's fields: job_id, prior_source, drift_from_current, ground_truth_error",
        },
    },
    summary="The calibration result",
)
def get_result(job_id: str, who: str = Depends(tenant), p: Parts = Depends(parts)) -> Response:
    rec = _job(p, who, job_id)
    if rec.state is not JobState.succeeded:
        raise HTTPException(409, f"job {job_id} is {rec.state.value}; no result")
    return FileResponse(p.storage.result_path(job_id), media_type="application/json")


@router.get(
    "/{job_id}/previews",
    response_model=PreviewList,
    responses={**_404, **_409},
    summary="LiDAR reprojection previews (prior vs calibrated), one per camera",
)
def list_previews(
    job_id: str, who: str = Depends(tenant), p: Parts = Depends(parts)
) -> PreviewList:
    rec = _job(p, who, job_id)
    if rec.state is not JobState.succeeded:
        raise HTTPException(409, f"job {job_id} is {rec.state.value}; no previews")
    base = f"/v1/jobs/{job_id}/previews"
    return PreviewList(
        job_id=job_id,
        previews=[
            PreviewOut(
                sensor=s,
                url=f"{base}/{s}.png",
                frames=[
                    PreviewFrameOut(
                        frame=k,
                        prior_url=f"{base}/{s}/{k}/prior.png",
                        calibrated_url=f"{base}/{s}/{k}/calibrated.png",
                    )
                    for k in rec.preview_frames.get(s, [])
                ],
            )
            for s in rec.previews
        ],
    )


@router.get(
    "/{job_id}/previews/{sensor}.png",
    response_class=FileResponse,
    responses={**_404, 200: {"content": {"image/png": {}}}},
    summary="One camera's preview as PNG",
)
def get_preview(
    job_id: str, sensor: str, who: str = Depends(tenant), p: Parts = Depends(parts)
) -> FileResponse:
    rec = _job(p, who, job_id)
    if sensor not in rec.previews:
        raise HTTPException(404, f"job {job_id} has no preview of sensor {sensor!r}")
    return FileResponse(p.storage.previews_dir(job_id) / f"{sensor}.png", media_type="image/png")


@router.get(
    "/{job_id}/previews/{sensor}/{frame}/{panel}.png",
    response_class=FileResponse,
    responses={**_404, 200: {"content": {"image/png": {}}}},
    summary="One frame's preview of one calibration: the prior or the result",
)
def get_preview_panel(
    job_id: str,
    sensor: str,
    frame: int,
    panel: Literal["prior", "calibrated"],
    who: str = Depends(tenant),
    p: Parts = Depends(parts),
) -> FileResponse:
    rec = _job(p, who, job_id)
    if frame not in rec.preview_frames.get(sensor, []):
        raise HTTPException(404, f"job {job_id} has no preview of sensor {sensor!r} frame {frame}")
    path = p.storage.previews_dir(job_id) / sensor / f"{frame}-{panel}.png"
    return FileResponse(path, media_type="image/png")


@router.get(
    "/{job_id}/losses",
    response_model=LossHistoryOut,
    responses=_404,
    summary="The optimizer's losses over the run (thinned), while it runs and after",
)
def get_losses(
    job_id: str, who: str = Depends(tenant), p: Parts = Depends(parts)
) -> LossHistoryOut:
    _job(p, who, job_id)
    try:
        data = json.loads(p.storage.losses_path(job_id).read_text())
    except FileNotFoundError:
        data = {"stride": 1, "points": []}
    return LossHistoryOut(job_id=job_id, **data)


@router.get(
    "/{job_id}/events",
    responses={**_404, 200: {"content": {"text/event-stream": {}}}},
    summary="Server-sent events: progress and state changes, in order, until the job ends",
)
async def job_events(
    job_id: str,
    request: Request,
    last_event_id: str | None = Header(None),
    who: str = Depends(tenant),
    p: Parts = Depends(parts),
) -> StreamingResponse:
    await run_in_threadpool(_job, p, who, job_id)
    aconn = request.app.state.aconn
    heartbeat_ms = int(p.settings.sse_heartbeat_s * 1000)

    async def stream() -> AsyncIterator[bytes]:
        last = last_event_id or "0-0"
        yield b"retry: 2000\n\n"
        while True:
            if await request.is_disconnected():
                return
            got = await aconn.xread(
                {jobqueue.events_key(job_id): last}, count=200, block=heartbeat_ms
            )
            if not got:
                rec = await run_in_threadpool(p.storage.job, job_id)
                rec = await run_in_threadpool(p.jobs.reconcile, rec)
                if rec.state.terminal:
                    data = json.dumps({"state": rec.state.value, "error": rec.error})
                    yield f"event: state\ndata: {data}\n\n".encode()
                    return
                yield b": keep-alive\n\n"
                continue
            for entry_id, fields in got[0][1]:
                last = entry_id.decode()
                event = fields[b"event"].decode()
                data = fields[b"data"].decode()
                yield f"id: {last}\nevent: {event}\ndata: {data}\n\n".encode()
                if event == "state" and json.loads(data).get("state") in (
                    "succeeded",
                    "failed",
                    "cancelled",
                ):
                    return

    return StreamingResponse(
        stream(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )
