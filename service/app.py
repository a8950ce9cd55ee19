"""The FastAPI application: ``create_app()`` wires storage, Redis, keys and routers."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator

from fastapi import FastAPI

from service import problems
from service import queue as jobqueue
from service.auth import KeyRing
from service.deps import Parts
from service.jobs import Jobs
from service.limits import BodyLimit
from service.reaper import Reaper
from service.routes import console, drive_logs, health, jobs, vehicles
from service.settings import ServiceSettings
from service.storage import Storage
from service.webhooks import Deliverer
from soac import __version__

DESCRIPTION = """
Spatio-temporal calibration of camera and LiDAR rigs with SOAC.

Upload a drive log (`POST /v1/drive-logs`), start a job (`POST /v1/jobs`), follow it
(`GET /v1/jobs/{id}` or the server-sent events of `/events`), then fetch the result in the
drive-log spec's result format and the LiDAR reprojection previews. Every call but the
health checks needs `Authorization: Bearer KEY` (keys come from `soac keys create`).
"""


def create_app(settings: ServiceSettings | None = None) -> FastAPI:
    settings = settings or ServiceSettings()
    url = settings.redis_url_or_fail()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        conn = jobqueue.connect(url)
        storage = Storage(settings.data_dir, conn)
        # Reading the index rebuilds it where Redis lost it: once here, not in a first request.
        await asyncio.to_thread(lambda: storage.index)
        app.state.parts = Parts(
            settings=settings,
            storage=storage,
            conn=conn,
            probe=jobqueue.probe(url),
            keys=KeyRing(storage.keys_file),
            jobs=Jobs(settings, storage, conn),
        )
        app.state.aconn = jobqueue.aconnect(url, settings.sse_heartbeat_s)
        stop = asyncio.Event()
        delivery = asyncio.create_task(Deliverer(settings, conn, storage).run(stop))
        reaper = asyncio.create_task(Reaper(settings, conn, storage).run(stop))
        try:
            yield
        finally:
            stop.set()
            await delivery
            await reaper
            await app.state.aconn.aclose()
            app.state.parts.probe.close()
            conn.close()

    app = FastAPI(
        title="SOAC calibration service",
        version=__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
    )
    for r in (drive_logs.router, jobs.router, vehicles.router, health.router):
        app.include_router(r)
    console.mount(app)
    problems.install(app)
    app.add_middleware(BodyLimit, max_bytes=settings.max_json_bytes)
    return app
