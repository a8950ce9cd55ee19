"""Liveness, readiness and Prometheus metrics (no API key: for orchestrators and scrapers)."""

from __future__ import annotations

import tempfile

from fastapi import APIRouter, Depends
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from prometheus_client.registry import CollectorRegistry

from service import queue as jobqueue
from service.deps import Parts, parts
from service.metrics import ServiceCollector
from service.schemas import Health

router = APIRouter(tags=["operations"])


@router.get("/healthz", response_model=Health, summary="The API process is up")
def healthz(p: Parts = Depends(parts)) -> Health:
    """200 while the process serves; the live workers as a detail, when Redis tells."""
    try:
        return Health(status="ok", checks={"workers": f"{_live_workers(p)} alive"})
    except Exception:
        return Health(status="ok", checks={"workers": "unknown (Redis unreachable)"})


@router.get(
    "/readyz",
    response_model=Health,
    responses={503: {"model": Health}},
    summary="The API can serve: Redis answers and storage is writable",
)
def readyz(p: Parts = Depends(parts)) -> JSONResponse:
    """Only the API's own dependencies decide: workers restarting (a GPU machine rebooting)
    must not take every API replica out of its load balancer. The live workers are counted
    here, in ``/metrics`` and in ``/healthz`` for whoever watches them."""
    checks: dict[str, str] = {}
    redis_ok = storage_ok = False
    try:
        p.probe.ping()
        checks["redis"] = "ok"
        redis_ok = True
        checks["workers"] = f"{_live_workers(p)} alive"
    except Exception as exc:  # any Redis failure means not ready
        checks["redis"] = f"unreachable: {type(exc).__name__}"
    try:
        with tempfile.NamedTemporaryFile(dir=p.storage.uploads_dir, prefix=".ready-"):
            pass
        checks["storage"] = "ok"
        storage_ok = True
    except OSError as exc:
        checks["storage"] = f"not writable: {exc.strerror or type(exc).__name__}"
    ok = redis_ok and storage_ok
    body = Health(status="ok" if ok else "unavailable", checks=checks)
    return JSONResponse(body.model_dump(), status_code=200 if ok else 503)


def _live_workers(p: Parts) -> int:
    stale_s = p.settings.worker_heartbeat_s * 3 + 30
    return len(jobqueue.live_workers(p.probe, p.settings.queue_name, stale_s))


@router.get("/metrics", response_class=Response, summary="Prometheus metrics")
def metrics(p: Parts = Depends(parts)) -> Response:
    registry = CollectorRegistry()
    registry.register(ServiceCollector(p.conn, p.settings.queue_name))
    return Response(generate_latest(registry), media_type=CONTENT_TYPE_LATEST)
