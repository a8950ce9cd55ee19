"""Liveness, readiness and Prometheus metrics (no API key: for orchestrators and scrapers)."""

from __future__ import annotations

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
def healthz() -> Health:
    return Health(status="ok")


@router.get(
    "/readyz",
    response_model=Health,
    responses={503: {"model": Health}},
    summary="Redis reachable and at least one worker alive",
)
def readyz(p: Parts = Depends(parts)) -> JSONResponse:
    checks: dict[str, str] = {}
    ok = True
    try:
        p.conn.ping()
        checks["redis"] = "ok"
        n = len(
            jobqueue.live_workers(
                p.conn, p.settings.queue_name, p.settings.worker_heartbeat_s * 3 + 30
            )
        )
        checks["workers"] = f"{n} alive"
        ok = n > 0
    except Exception as exc:  # any Redis failure means not ready
        checks["redis"] = f"unreachable: {exc}"
        ok = False
    checks["storage"] = "ok" if p.storage.root.is_dir() else "missing"
    ok = ok and checks["storage"] == "ok"
    body = Health(status="ok" if ok else "unavailable", checks=checks)
    return JSONResponse(body.model_dump(), status_code=200 if ok else 503)


@router.get("/metrics", response_class=Response, summary="Prometheus metrics")
def metrics(p: Parts = Depends(parts)) -> Response:
    registry = CollectorRegistry()
    registry.register(ServiceCollector(p.storage, p.conn, p.settings.queue_name))
    return Response(generate_latest(registry), media_type=CONTENT_TYPE_LATEST)
