"""Every error the API answers, as RFC 9457 problem details (``application/problem+json``).

A body has the RFC's members (``type``, ``title``, ``status``, ``detail``, ``instance``) and
one extension, ``problems``: what was wrong, each with where (a manifest field, a file of the
log, a request parameter) and a message. ``type`` is a relative reference under
``/problems/``, which the service serves as a short page, or ``about:blank`` where the status
says everything.
"""

from __future__ import annotations

import html
import logging
import re
from collections.abc import Mapping, Sequence
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from service.paging import BadPageToken

MEDIA_TYPE = "application/problem+json"
MAX_DETAIL_CHARS = 2000
"""A ``detail`` or a problem's message is cut to this: a name echoed from a hostile upload
cannot make the answer large."""
MAX_PROBLEMS = 200
"""At most this many problems are listed; the last entry says how many were left out."""

TYPES: dict[str, tuple[str, str]] = {
    "invalid-drive-log": (
        "The drive log is not valid",
        "The drive log breaks the format: `problems` lists every problem found, each naming "
        "the manifest field or the log's file. A job that names such a log is refused (409), "
        "and so is an upload with nothing in it (422).",
    ),
    "invalid-request": (
        "The request is not valid",
        "A parameter, header or the JSON body does not match the API's schema: `problems` "
        "names each, `where` as `body.field`, `query.name` or `header.name`.",
    ),
    "too-large": (
        "The request is too large",
        "The body, or the archive unpacked, is over one of the service's limits; the detail "
        "names which. Nothing was stored.",
    ),
    "limit-reached": (
        "A limit of the tenant is reached",
        "The tenant has as many active jobs or uploads in progress as the service allows; "
        "retry after the `Retry-After` header's seconds.",
    ),
    "unauthorized": (
        "No valid API key",
        "Send `Authorization: Bearer KEY` with a key from `soac keys create`; a revoked or "
        "unknown key is refused.",
    ),
}
"""The problem types: slug to title and what a client should make of it."""

_BY_STATUS = {413: "too-large", 429: "limit-reached", 401: "unauthorized"}


class ProblemItem(BaseModel):
    where: str = Field(examples=["sensors[2].intrinsics.fx"])
    message: str = Field(examples=["must be greater than 0"])
    severity: str = Field("error", examples=["error"], description="error or warning")


class Problem(BaseModel):
    """An RFC 9457 problem details object."""

    type: str = Field(
        "about:blank",
        description="a reference under /problems/ (a page says what it means) or about:blank",
        examples=["/problems/invalid-drive-log"],
    )
    title: str = Field(examples=["The drive log is not valid"])
    status: int = Field(examples=[422])
    detail: str = Field(examples=["drive log has 1 problem(s)"])
    instance: str | None = Field(None, description="the request's path", examples=["/v1/jobs"])
    problems: list[ProblemItem] = Field(default_factory=list)


def _cut(text: str) -> str:
    if len(text) <= MAX_DETAIL_CHARS:
        return text
    return text[: MAX_DETAIL_CHARS - 30] + f"... ({len(text)} characters)"


def problem(
    status: int,
    detail: str,
    *,
    kind: str | None = None,
    problems: Sequence[Mapping[str, Any]] = (),
    instance: str | None = None,
    headers: Mapping[str, str] | None = None,
) -> JSONResponse:
    """The response of one problem; ``kind`` is a slug of :data:`TYPES` (by default the one
    its status has, else ``about:blank``)."""
    kind = kind or _BY_STATUS.get(status)
    if kind is not None and kind not in TYPES:
        raise ValueError(f"unknown problem type {kind!r}")
    items = [
        {
            "where": _cut(str(p.get("where", ""))),
            "message": _cut(str(p.get("message", ""))),
            "severity": str(p.get("severity", "error")),
        }
        for p in list(problems)[:MAX_PROBLEMS]
    ]
    if len(problems) > MAX_PROBLEMS:
        items.append(
            {
                "where": "problems",
                "message": f"{len(problems) - MAX_PROBLEMS} more not listed",
                "severity": "error",
            }
        )
    body = {
        "type": f"/problems/{kind}" if kind else "about:blank",
        "title": TYPES[kind][0] if kind else HTTPStatus(status).phrase,
        "status": status,
        "detail": _cut(detail),
        "instance": instance,
        "problems": items,
    }
    return JSONResponse(
        body, status_code=status, headers=dict(headers or {}), media_type=MEDIA_TYPE
    )


def invalid_request(detail: str, where: str, instance: str) -> JSONResponse:
    """The 422 ``invalid-request`` problem of one request part ``where`` (``body``,
    ``query.name``, ``header.Name``, ``body.field``)."""
    return problem(
        422,
        detail,
        kind="invalid-request",
        problems=[{"where": where, "message": detail}],
        instance=instance,
    )


def problem_bytes(status: int, detail: str, kind: str | None = None) -> bytes:
    """The body of :func:`problem` for code that answers below the app (middleware)."""
    return bytes(problem(status, detail, kind=kind).body)


def where_of(loc: Sequence[str | int]) -> str:
    """FastAPI's error location as a path: ``("body", "config", "epochs")`` to
    ``body.config.epochs``, list indices in brackets."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def as_problem_media(doc: dict[str, Any]) -> dict[str, Any]:
    """``doc`` with every 4xx and 5xx problem under ``application/problem+json``, FastAPI's
    own 422 schema replaced by :class:`Problem`."""
    ref = {"$ref": "#/components/schemas/Problem"}
    for ops in doc.get("paths", {}).values():
        for op in ops.values():
            for code, resp in op.get("responses", {}).items():
                if not str(code).startswith(("4", "5")):
                    continue
                content = resp.setdefault("content", {})
                body = content.get("application/json") or {"schema": ref}
                named = body.get("schema", {}).get("$ref", "")
                if named.endswith("/HTTPValidationError"):
                    body = {"schema": ref}
                    resp["description"] = "the request is not valid; `problems` says where"
                elif named != ref["$ref"]:
                    continue  # a report, not an error: /readyz's 503 is its Health body
                content.pop("application/json", None)
                content[MEDIA_TYPE] = body
    schemas = doc.get("components", {}).get("schemas", {})
    for unused in ("HTTPValidationError", "ValidationError"):
        schemas.pop(unused, None)
    return doc


def _page(slug: str) -> str:
    title, text = TYPES[slug]
    body = re.sub(r"`([^`]+)`", r"<code>\1</code>", html.escape(text))
    return (
        f"<!doctype html><meta charset=utf-8><title>{html.escape(title)}</title>"
        f"<h1>{html.escape(title)}</h1><p>{body}</p><p>Problem type "
        f"<code>/problems/{slug}</code> of the SOAC calibration service (RFC 9457).</p>"
    )


def install(app: FastAPI) -> None:
    """Answers every error of ``app`` as a problem, and serves the pages of the types."""
    log = logging.getLogger("service")

    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail if isinstance(exc.detail, str) else HTTPStatus(exc.status_code).phrase
        return problem(
            exc.status_code, detail, instance=request.url.path, headers=exc.headers or None
        )

    async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = exc.errors()
        items = [{"where": where_of(e.get("loc", ())), "message": e.get("msg", "")} for e in errors]
        return problem(
            422,
            f"the request has {len(items)} problem(s)",
            kind="invalid-request",
            problems=items,
            instance=request.url.path,
        )

    async def bad_page_token(request: Request, exc: BadPageToken) -> JSONResponse:
        return invalid_request(str(exc), "query.page_token", request.url.path)

    async def unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return problem(
            500, "the service failed on this request; it is logged", instance=request.url.path
        )

    app.add_exception_handler(StarletteHTTPException, http_error)  # type: ignore[arg-type]
    app.add_exception_handler(RequestValidationError, validation_error)  # type: ignore[arg-type]
    app.add_exception_handler(BadPageToken, bad_page_token)  # type: ignore[arg-type]
    app.add_exception_handler(Exception, unexpected)

    @app.get("/problems/{slug}", include_in_schema=False, response_class=HTMLResponse)
    def problem_page(slug: str) -> HTMLResponse:
        if slug not in TYPES:
            return HTMLResponse("<p>No such problem type.</p>", status_code=404)
        return HTMLResponse(_page(slug))

    built = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = as_problem_media(built())
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
