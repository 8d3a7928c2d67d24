"""Schemathesis against the served OpenAPI, every check on: the contract is exact.

The CLI itself runs (a subprocess, as a user would run it), so every phase counts: the
schema's examples, the coverage phase's boundary and missing-part cases, fuzzing, and the
checks that a schema-valid request is answered, a schema-violating one refused, auth is
enforced exactly when declared, and an undeclared method gets 405 with Allow.

The service is a random-init bundle with small limits, so the boundary cases the coverage
phase builds (arrays of maxItems rows) stay cheap; the quick runs take seconds.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import pytest

from shared_schemas import Limits
from tests.service_fixtures import DIMS, TOKEN

# Small enough that a maxItems case costs milliseconds; n_points is what the warmup encodes.
FUZZ_LIMITS = Limits(
    max_samples=2,
    max_steps=8,
    max_points=DIMS.n_points,
    max_clouds=4,
    max_decode_points=32,
    max_latents=16,
    max_body_bytes=1 << 20,
)
# The random-init DiffPush trains with 250 steps, the default of a request that leaves steps
# out: a second of CPU per such request. The engine reads a bundle's default_steps first.
FUZZ_DEFAULT_STEPS = 8


def _schemathesis() -> Path:
    exe = Path(sys.executable).with_name("schemathesis")
    if not exe.exists():
        pytest.skip("schemathesis is a dev dependency (pip install -e '.[dev]')")
    return exe


def fuzz_server(server_factory: Any, token: str | None) -> Any:
    srv = server_factory(zenoh_enabled=False, limits=FUZZ_LIMITS, api_token=token)
    for bundle in srv.service.engine.bundles.values():
        bundle.default_steps = FUZZ_DEFAULT_STEPS
    return srv


def run_schemathesis(
    url: str, examples: int, token: str | None, cwd: Path
) -> subprocess.CompletedProcess[str]:
    cmd = [
        str(_schemathesis()),
        "run",
        f"{url}/openapi.json",
        "--checks",
        "all",
        "--max-examples",
        str(examples),
        "--seed",
        "0",  # the same cases on every CI run; the large run in the report varies it
        "--no-color",
    ]
    if token is not None:
        cmd += ["--header", f"Authorization: Bearer {token}"]
    # its own folder: no schemathesis.toml of the checkout applies, nothing is left behind
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize(
    ("token", "examples"),
    [
        pytest.param(None, 5, id="open"),
        pytest.param(TOKEN, 3, id="token"),
        pytest.param(None, 100, id="open-100", marks=[pytest.mark.slow, pytest.mark.timeout(900)]),
        pytest.param(
            TOKEN, 100, id="token-100", marks=[pytest.mark.slow, pytest.mark.timeout(900)]
        ),
    ],
)
def test_schemathesis_all_checks_find_nothing(
    server_factory: Any, tmp_path: Path, token: str | None, examples: int
) -> None:
    srv = fuzz_server(server_factory, token)
    result = run_schemathesis(srv.http_url, examples, token, tmp_path)
    summary = [line for line in result.stdout.splitlines() if "generated" in line]
    print(f"schemathesis ({examples} examples, token={token is not None}): {summary}")
    assert result.returncode == 0, result.stdout[-6000:] + result.stderr[-2000:]
    assert "No issues found" in result.stdout, result.stdout[-3000:]
    assert "13 selected / 13 total" in result.stdout  # every operation and probe was tested
    # and the service still answers normally afterwards
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    assert httpx.get(srv.http_url + "/readyz").status_code == 200
    r = httpx.post(
        srv.http_url + "/v1/classify", json={"latents": [[0.0] * DIMS.d_z]}, headers=headers
    )
    assert r.status_code == 200, r.text
