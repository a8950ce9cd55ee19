"""schemathesis against the live OpenAPI schema: no 5xx, every response as documented.

Run operation by operation from one test (schemathesis' own lazy pytest integration does
not run under this pytest), with a bounded number of generated examples each.
"""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance

from tests.service.conftest import Service

pytestmark = pytest.mark.slow

EXAMPLES = 15


def test_api_conforms_to_its_schema(service: Service) -> None:
    schema = schemathesis.openapi.from_url(f"{service.url}/openapi.json")
    headers = {"Authorization": f"Bearer {service.keys['acme']}"}
    tried = []
    for result in schema.get_all_operations():
        op = result.ok()
        # The event stream blocks until its job ends; test_events covers it.
        if op.path.endswith("/events"):
            continue

        @given(case=op.as_strategy())
        @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck),
                  database=None)  # fmt: skip
        def check(case: schemathesis.Case) -> None:
            # Schema-valid is not valid: random bytes are a schema-valid upload and a
            # random id a schema-valid job id, and both are rightly refused.
            case.call_and_validate(
                base_url=service.url, headers=headers, excluded_checks=[positive_data_acceptance]
            )

        check()
        tried.append(f"{op.method.upper()} {op.path}")
    assert len(tried) >= 13, tried
