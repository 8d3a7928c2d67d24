"""Schemathesis against the served OpenAPI spec: no generated request gets a server error.

Driven through hypothesis directly (schemathesis' lazy pytest fixture does not work with
pytest 9 here). Bounded: a few examples per operation.
"""

from __future__ import annotations

from typing import Any

import pytest

schemathesis = pytest.importorskip("schemathesis")  # dev dependency (see the report / README)

from hypothesis import HealthCheck, given, settings  # noqa: E402
from schemathesis.checks import not_a_server_error  # noqa: E402


def _asked_for_a_tiny_deadline(case: Any, response: Any) -> bool:
    raw = (case.headers or {}).get("x-dimsam-timeout-ms")
    try:
        tiny = raw is not None and float(raw) < 1000.0
    except ValueError:
        return False
    return bool(
        tiny and response.status_code == 504 and response.json()["error"]["code"] == "timeout"
    )


@pytest.mark.parametrize(
    "examples",
    [pytest.param(3, id="quick"), pytest.param(40, id="thorough", marks=pytest.mark.slow)],
)
def test_no_generated_request_gets_a_server_error(server_factory: Any, examples: int) -> None:
    srv = server_factory(zenoh_enabled=False)
    schema = schemathesis.openapi.from_url(srv.http_url + "/openapi.json")
    checked: list[str] = []
    for result in schema.get_all_operations():
        operation = result.ok()

        @given(case=operation.as_strategy())
        @settings(
            max_examples=examples,
            deadline=None,
            database=None,
            suppress_health_check=list(HealthCheck),
        )
        def run(case: Any) -> None:
            response = case.call(base_url=srv.http_url, timeout=60)
            if _asked_for_a_tiny_deadline(case, response):
                return  # 504 "timeout" is the answer to a deadline shorter than the batch wait
            assert response.status_code < 500, (
                case.path,
                response.status_code,
                response.text[:300],
            )
            case.validate_response(response, checks=[not_a_server_error])
            if response.status_code >= 400 and "json" in response.headers.get("content-type", ""):
                assert set(response.json()) == {"error"}, response.text[:300]

        run()
        checked.append(operation.label)
    assert len(checked) >= 13, checked  # every /v1 operation plus the probes
    print(f"schemathesis: {len(checked)} operations x {examples} examples: {checked}")
    # and the service still answers normally afterwards
    import httpx

    assert httpx.get(srv.http_url + "/readyz").status_code == 200
