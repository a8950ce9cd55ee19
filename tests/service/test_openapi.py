"""docs/openapi.json is the document the app serves: a route, body or field changed without
`python -m service.openapi` fails here."""

from __future__ import annotations

import json
from pathlib import Path

from service.openapi import DEFAULT_OUT, document, render


def test_committed_document_matches_the_app() -> None:
    committed = json.loads(DEFAULT_OUT.read_text())
    live = document()
    drift = sorted(set(committed["paths"]) ^ set(live["paths"]))
    assert not drift, f"routes differ: {drift}; run `python -m service.openapi`"
    assert committed == live, "docs/openapi.json is stale: run `python -m service.openapi`"
    assert DEFAULT_OUT.read_text() == render()


def test_export_writes_what_the_app_serves(tmp_path: Path) -> None:
    from service.openapi import main

    out = tmp_path / "openapi.json"
    assert main(["--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["info"]["title"] == "SOAC calibration service"
    assert "/v1/jobs/{job_id}/result" in doc["paths"]


def test_every_status_a_route_answers_is_documented() -> None:
    doc = document()
    public = {"/healthz", "/readyz", "/metrics"}
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            codes = set(op["responses"])
            if path not in public:
                assert "401" in codes, (method, path)
            if method == "post" and path != "/v1/drive-logs":
                assert "413" in codes, (method, path)  # the JSON body cap
    assert "429" in doc["paths"]["/v1/jobs"]["post"]["responses"]
    assert "429" in doc["paths"]["/v1/drive-logs"]["post"]["responses"]
    result = doc["paths"]["/v1/jobs/{job_id}/result"]["get"]["responses"]["200"]
    assert result["content"]["application/json"]["schema"] == {
        "$ref": "#/components/schemas/CalibrationResult"
    }
    upload = doc["paths"]["/v1/drive-logs"]["post"]["requestBody"]["content"]
    assert "multipart/form-data" in upload
