"""What every route needs: the service's parts, and the caller's tenant from its API key."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from redis import Redis

from service.auth import AuthError, KeyRing
from service.jobs import Jobs
from service.problems import Problem
from service.settings import ServiceSettings
from service.storage import Storage

_bearer = HTTPBearer(auto_error=False, description="an API key from `soac keys create`")


UNAUTHORIZED: dict[int | str, dict[str, Any]] = {
    401: {"model": Problem, "description": "no API key, or one the service does not know"}
}
"""Every route that needs a key answers this without one."""


@dataclass
class Parts:
    settings: ServiceSettings
    storage: Storage
    conn: Redis
    probe: Redis
    """Fails fast where ``conn`` retries: for the health checks."""
    keys: KeyRing
    jobs: Jobs


# Both are async: they never block (a stat of the key file at most), and a sync dependency
# would cost every request a hop through the thread pool each.
async def parts(request: Request) -> Parts:
    return request.app.state.parts


async def tenant(
    creds: HTTPAuthorizationCredentials | None = Depends(_bearer),
    p: Parts = Depends(parts),
) -> str:
    if creds is None or creds.scheme.lower() != "bearer":
        raise HTTPException(
            401,
            "missing API key: send Authorization: Bearer KEY",
            headers={"WWW-Authenticate": "Bearer"},
        )
    try:
        return p.keys.tenant_of(creds.credentials)
    except AuthError as exc:
        raise HTTPException(401, str(exc), headers={"WWW-Authenticate": "Bearer"}) from exc
