"""Every error the API answers is an RFC 9457 problem, through the running server."""

from __future__ import annotations

import asyncio
import json
from typing import Any

import httpx
import pytest
from fastapi import FastAPI

from service.openapi import document
from service.problems import MAX_DETAIL_CHARS, MAX_PROBLEMS, TYPES, install, problem, where_of
from tests.service.conftest import Service

MEMBERS = {"type", "title", "status", "detail", "instance", "problems"}


def _is_problem(resp: Any, status: int, kind: str | None) -> dict[str, Any]:
    assert resp.status_code == status, resp.text
    assert resp.headers["content-type"] == "application/problem+json"
    body = resp.json()
    assert set(body) == MEMBERS
    assert body["status"] == status
    assert body["type"] == (f"/problems/{kind}" if kind else "about:blank")
    assert isinstance(body["detail"], str) and body["detail"]
    return body


def test_a_missing_job_is_a_plain_problem_naming_the_request(service: Service) -> None:
    with service.client() as c:
        resp = c.get("/v1/jobs/job_0000000000000000")
    body = _is_problem(resp, 404, None)
    assert body["title"] == "Not Found"
    assert body["instance"] == "/v1/jobs/job_0000000000000000"
    assert "job_0000000000000000" in body["detail"] and body["problems"] == []


def test_no_key_is_the_unauthorized_type_with_its_challenge(service: Service) -> None:
    with service.client(tenant=None) as c:
        resp = c.get("/v1/jobs")
    body = _is_problem(resp, 401, "unauthorized")
    assert body["title"] == TYPES["unauthorized"][0]
    assert resp.headers["www-authenticate"] == "Bearer"


def test_a_bad_job_body_names_each_field(service: Service, drive_log: dict[str, Any]) -> None:
    with service.client() as c:
        schema = c.post("/v1/jobs", json={"drive_log_id": 7, "preset": "nope"})
        pose = {"translation": [0, 0, 0], "rotation": [1, 0, 0, 0], "time_offset_s": 0}
        ours = c.post(
            "/v1/jobs", json={"drive_log_id": drive_log["id"], "priors": {"nowhere": pose}}
        )
    body = _is_problem(schema, 422, "invalid-request")
    where = {p["where"] for p in body["problems"]}
    assert {"body.drive_log_id", "body.preset"} <= where, where
    assert "2 problem(s)" in body["detail"]
    body = _is_problem(ours, 422, "invalid-request")
    assert [p["where"] for p in body["problems"]] == ["body.priors.nowhere"]
    assert "no such sensor" in body["problems"][0]["message"]


def test_a_body_over_the_cap_is_too_large(service: Service) -> None:
    with service.client() as c:
        resp = c.post("/v1/jobs", content=b"{" + b" " * (2 << 20) + b"}")
    body = _is_problem(resp, 413, "too-large")
    assert "limit" in body["detail"]


@pytest.mark.parametrize("slug", sorted(TYPES))
def test_every_type_is_a_page_that_says_what_it_means(service: Service, slug: str) -> None:
    with service.client(tenant=None) as c:
        page = c.get(f"/problems/{slug}")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert TYPES[slug][0] in page.text and "<code>" in page.text
    with service.client(tenant=None) as c:
        assert c.get("/problems/no-such-type").status_code == 404


def test_details_and_lists_are_bounded() -> None:
    resp = problem(
        422,
        "x" * 100_000,
        kind="invalid-drive-log",
        problems=[{"where": "w" * 50_000, "message": "m"}] * (MAX_PROBLEMS + 5),
    )
    body = bytes(resp.body)
    assert len(body) < (MAX_PROBLEMS + 2) * (2 * MAX_DETAIL_CHARS + 200)
    data = json.loads(body)
    assert len(data["detail"]) <= MAX_DETAIL_CHARS and "100000 characters" in data["detail"]
    assert len(data["problems"]) == MAX_PROBLEMS + 1
    assert data["problems"][-1]["message"] == "5 more not listed"
    with pytest.raises(ValueError, match="unknown problem type"):
        problem(400, "x", kind="made-up")


def test_locations_read_as_paths() -> None:
    assert where_of(("body", "config", "epochs")) == "body.config.epochs"
    assert where_of(("body", "sensors", 2)) == "body.sensors[2]"
    assert where_of(("query", "limit")) == "query.limit"
    assert where_of(()) == ""


def test_the_document_gives_every_error_the_problem_schema() -> None:
    doc = document()
    seen = 0
    for path, ops in doc["paths"].items():
        for op in ops.values():
            for code, resp in op["responses"].items():
                if (path, code) == ("/readyz", "503"):
                    # Not an error body: the readiness report a load balancer reads.
                    assert "Health" in resp["content"]["application/json"]["schema"]["$ref"]
                elif code.startswith(("4", "5")):
                    assert set(resp["content"]) == {"application/problem+json"}, (code, op)
                    schema = resp["content"]["application/problem+json"]["schema"]
                    assert schema == {"$ref": "#/components/schemas/Problem"}
                    seen += 1
    assert seen > 20
    schemas = doc["components"]["schemas"]
    assert "HTTPValidationError" not in schemas
    assert set(schemas["Problem"]["properties"]) == MEMBERS


def test_an_unexpected_failure_is_a_500_problem_without_its_traceback(
    caplog: pytest.LogCaptureFixture,
) -> None:
    app = FastAPI()

    @app.get("/boom")
    def boom() -> None:
        raise RuntimeError("secret internals /srv/data/tenant-a")

    install(app)

    async def call() -> httpx.Response:
        transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as c:
            return await c.get("/boom")

    with caplog.at_level("ERROR", logger="service"):
        resp = asyncio.run(call())
    body = _is_problem(resp, 500, None)
    assert body["title"] == "Internal Server Error" and body["instance"] == "/boom"
    assert "secret internals" not in resp.text
    assert "secret internals" in caplog.text
