"""The HTTP app over a real uvicorn on an ephemeral loopback port."""

from __future__ import annotations

import gc
import json
import socket
import threading
import time
import tracemalloc
from typing import Any

import httpx
import numpy as np
import pytest

from services.server import SamplerServer
from shared_schemas import (
    BINARY_CONTENT_TYPE,
    OPERATIONS,
    EncodeRequest,
    EncodeResponse,
    Operation,
    TrajectorySamples,
    from_wire,
    pack_message,
    to_wire,
)
from shared_schemas.contract import MAX_TIMEOUT_MS, MIN_TIMEOUT_MS
from tests.service_fixtures import DIMS, TOKEN, HeldOperation

Z = [0.1] * DIMS.d_z
BODIES: dict[Operation, dict[str, Any]] = {
    Operation.ENCODE: {"points": [[0.1 * i, 0.2, 0.3] for i in range(16)]},
    Operation.DECODE: {"latents": [Z], "num_points": 32, "seed": 1},
    Operation.DIFFPUSH_FORWARD: {"z1": Z, "num_samples": 2, "seed": 0, "steps": 3},
    Operation.DIFFPUSH_BACKWARD: {"zT": Z, "num_samples": 2, "seed": 0, "steps": 3},
    Operation.DIFFPUSH_BIDIRECTIONAL: {
        "z1": Z,
        "zT": Z,
        "num_samples": 2,
        "seed": 0,
        "steps": 3,
        "sampler": "ddim",
    },
    Operation.DIFFPUSH_GUIDED: {
        "z1": Z,
        "num_samples": 2,
        "seed": 0,
        "steps": 3,
        "guidance": [{"classifier": "fully_open", "scale": 1.0}],
    },
    Operation.CLASSIFY: {"latents": [Z, Z]},
    Operation.COLLISION: {
        "latents": [Z],
        "obstacle_pose": [[0.5, 0, 0.3, 0]],
        "obstacle_size": [[0.1, 0.1, 0.1]],
    },
}


@pytest.fixture(scope="module")
def http(server: SamplerServer) -> httpx.Client:
    with httpx.Client(base_url=server.http_url, timeout=30) as c:
        yield c


def assert_envelope(r: httpx.Response, status: int, code: str, field: str | None = "?") -> dict:
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) == {"error"} and set(body["error"]) == {"code", "message", "field"}
    assert body["error"]["code"] == code, body
    if field != "?":
        assert body["error"]["field"] == field, body
    return body["error"]


@pytest.mark.parametrize("op", list(BODIES))
def test_every_operation_json_and_binary(http: httpx.Client, op: Operation) -> None:
    spec = OPERATIONS[op]
    r = http.post(spec.http_path, json=BODIES[op])
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("application/json")
    as_json = spec.response.model_validate_json(r.content)
    assert "model;dur=" in r.headers["server-timing"]
    req = spec.request.model_validate(BODIES[op])  # type: ignore[union-attr]
    r = http.post(
        spec.http_path, content=to_wire(req), headers={"Content-Type": BINARY_CONTENT_TYPE}
    )
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == BINARY_CONTENT_TYPE  # same form as the request
    as_bin = from_wire(spec.response, r.content)
    if isinstance(as_bin, TrajectorySamples):  # seeded: same samples either way
        np.testing.assert_allclose(as_bin.z, as_json.z, atol=1e-5)  # type: ignore[attr-defined]


def test_accept_header_picks_the_reply_form(http: httpx.Client) -> None:
    r = http.post(
        "/v1/encode", json=BODIES[Operation.ENCODE], headers={"Accept": BINARY_CONTENT_TYPE}
    )
    assert r.headers["content-type"] == BINARY_CONTENT_TYPE
    enc = from_wire(EncodeResponse, r.content)
    assert enc.latents.shape == (1, DIMS.d_z)
    assert enc.door_angles is not None and len(enc.door_angles) == 1  # through the binary form
    req = EncodeRequest.model_validate(BODIES[Operation.ENCODE])
    r = http.post(
        "/v1/encode",
        content=to_wire(req),
        headers={"Content-Type": BINARY_CONTENT_TYPE, "Accept": "application/json"},
    )
    assert r.headers["content-type"].startswith("application/json")
    assert len(r.json()["latents"][0]) == DIMS.d_z


def test_probes_models_and_metrics(http: httpx.Client) -> None:
    assert http.get("/healthz").json()["status"] == "ok"
    ready = http.get("/readyz")
    assert ready.status_code == 200 and ready.json()["ready"] is True
    models = http.get("/v1/models").json()
    assert models["dims"]["d_z"] == DIMS.d_z and "fully_open" in models["classifiers"]
    assert http.get("/v1/health").json()["ready"] is True
    http.post("/v1/classify", json={"latents": [Z]})
    http.post("/v1/classify", json={"latents": [1.0]})
    text = http.get("/metrics").text
    for name in (
        "dimsam_requests_total",
        "dimsam_request_duration_seconds_bucket",
        "dimsam_batch_rows_bucket",
        "dimsam_queue_depth",
        "dimsam_errors_total",
        "dimsam_model_duration_seconds_bucket",
    ):
        assert name in text, name
    assert 'operation="classify",transport="http"' in text
    assert 'code="invalid_argument"' in text


def test_not_ready_until_warm(server_factory: Any) -> None:
    from services.config import ServiceSettings  # noqa: F401 - settings come from the factory
    from services.server import SamplerServer as S
    from tests.service_fixtures import make_settings

    srv = S(make_settings(zenoh_enabled=False))
    gate = threading.Event()
    original = srv.service.load

    def slow_load() -> None:
        gate.wait(10)
        original()

    srv.service.load = slow_load  # type: ignore[method-assign]
    srv.start(wait_ready=False)
    try:
        deadline = time.monotonic() + 5
        while True:
            try:
                r = httpx.get(srv.http_url + "/healthz", timeout=2)
                break
            except httpx.HTTPError:
                assert time.monotonic() < deadline
                time.sleep(0.02)
        assert r.status_code == 200 and r.json()["status"] == "starting"
        assert_envelope(httpx.get(srv.http_url + "/readyz"), 503, "not_ready")
        assert_envelope(
            httpx.post(srv.http_url + "/v1/classify", json={"latents": [Z]}), 503, "not_ready"
        )
        gate.set()
        assert srv.service.wait_ready(30)
        assert httpx.get(srv.http_url + "/readyz").status_code == 200
    finally:
        gate.set()
        srv.stop()


NAN = float("nan")
BAD_JSON: list[tuple[str, Any, int, str, str | None]] = [
    ("/v1/encode", {"points": [[0.0, 0.0]]}, 422, "invalid_argument", "points"),
    ("/v1/encode", {"points": []}, 422, "invalid_argument", "points"),
    ("/v1/encode", {"points": [[0.0, 0.0, 0.0]] * 3000}, 422, "invalid_argument", "points"),
    ("/v1/encode", {"points": [[1.0, "x", 0.0]]}, 422, "invalid_argument", "points"),
    ("/v1/encode", {"points": [[1.0, 2.0], [3.0]]}, 422, "invalid_argument", "points"),
    (
        "/v1/encode",
        {"points": [[0, 0, 0]], "object_type": "fridge"},
        404,
        "not_found",
        "object_type",
    ),
    ("/v1/encode", {"points": [[0, 0, 0]], "extra": 1}, 422, "invalid_argument", "extra"),
    ("/v1/encode", {}, 422, "invalid_argument", "points"),
    ("/v1/decode", {"latents": [Z], "num_points": 100000}, 422, "invalid_argument", "num_points"),
    ("/v1/diffpush/forward", {"z1": [1.0] * 5}, 422, "invalid_argument", "z1"),
    (
        "/v1/diffpush/forward",
        {"z1": Z, "num_samples": 1000},
        422,
        "invalid_argument",
        "num_samples",
    ),
    ("/v1/diffpush/forward", {"z1": Z, "num_samples": 0}, 422, "invalid_argument", "num_samples"),
    ("/v1/diffpush/forward", {"z1": Z, "steps": 10_000}, 422, "invalid_argument", "steps"),
    ("/v1/diffpush/forward", {"z1": Z, "sampler": "euler"}, 422, "invalid_argument", "sampler"),
    ("/v1/diffpush/forward", {"z1": Z, "seed": -1}, 422, "invalid_argument", "seed"),
    ("/v1/diffpush/bidirectional", {"z1": Z}, 422, "invalid_argument", "zT"),
    (
        "/v1/diffpush/guided",
        {"z1": Z, "guidance": [{"classifier": "ajar"}]},
        422,
        "invalid_argument",
        "guidance.0.classifier",
    ),
    ("/v1/diffpush/guided", {"z1": Z, "guidance": []}, 422, "invalid_argument", "guidance"),
    (
        "/v1/classify",
        {"latents": [Z], "classifiers": ["ajar"]},
        422,
        "invalid_argument",
        "classifiers.0",
    ),
    (
        "/v1/collision",
        {"latents": [Z], "obstacle_pose": [[0, 0, 0, 0]], "obstacle_size": [[0.1, -1, 0.1]]},
        422,
        "invalid_argument",
        "obstacle_size",
    ),
    (
        "/v1/collision",
        # one obstacle row stands for every latent, two rows for three latents do not
        {"latents": [Z] * 3, "obstacle_pose": [[0, 0, 0, 0]] * 2, "obstacle_size": [[0.1] * 3] * 2},
        422,
        "invalid_argument",
        None,
    ),
    ("/v1/classify", [1, 2], 400, "malformed_payload", "body"),
]


@pytest.mark.parametrize(("path", "body", "status", "code", "field"), BAD_JSON)
def test_bad_json_input_gets_the_envelope(
    http: httpx.Client, path: str, body: Any, status: int, code: str, field: str | None
) -> None:
    assert_envelope(http.post(path, json=body), status, code, field)


def test_nan_inf_and_broken_json(http: httpx.Client) -> None:
    for value, says in (
        ("NaN", "NaN or Inf"),
        ("Infinity", "NaN or Inf"),
        ("-Infinity", "NaN or Inf"),
        ("1e39", "must lie within"),  # finite, but past the schema's bound (and float32's)
    ):
        raw = '{"latents": [[' + ", ".join([value] + ["0.0"] * (DIMS.d_z - 1)) + "]]}"
        r = http.post("/v1/classify", content=raw, headers={"Content-Type": "application/json"})
        assert says in assert_envelope(r, 422, "invalid_argument", "latents")["message"]
    for raw in (b'{"latents": [', b"\xff\xfe", b"", b"[" * 100_000):
        r = http.post("/v1/classify", content=raw, headers={"Content-Type": "application/json"})
        assert r.status_code in (400, 422), (raw[:10], r.text)
        assert_envelope(r, r.status_code, r.json()["error"]["code"])


def test_bad_binary_payloads(http: httpx.Client) -> None:
    good = to_wire(EncodeRequest.model_validate(BODIES[Operation.ENCODE]))
    h = {"Content-Type": BINARY_CONTENT_TYPE}
    cases = [
        (b"", "malformed_payload"),
        (b"garbage!" * 4, "malformed_payload"),
        (good[:20], "malformed_payload"),
        (good[:-8], "malformed_payload"),
        (
            pack_message({"points": 1}, {"points": np.zeros((4, 3), np.float32)}),
            "malformed_payload",
        ),
        (pack_message({}, {"points": np.zeros((4, 2), np.float32)}), "invalid_argument"),
        (pack_message({}, {"points": np.full((4, 3), np.inf, np.float32)}), "invalid_argument"),
        (pack_message({}, {"points": np.zeros((0, 3), np.float32)}), "invalid_argument"),
        (pack_message({}, {"points": np.zeros((4, 3), bool)}), "invalid_argument"),
    ]
    for payload, code in cases:
        r = http.post("/v1/encode", content=payload, headers=h)
        assert r.status_code in (400, 422), r.text
        assert_envelope(r, r.status_code, code)
    # a header that lies about the buffer size
    head = json.dumps(
        {
            "meta": {},
            "tensors": [{"name": "points", "dtype": "float32", "shape": [10**9, 3], "offset": 0}],
        }
    ).encode()
    lie = b"DSM1" + len(head).to_bytes(4, "little") + head
    assert_envelope(
        http.post("/v1/encode", content=lie, headers=h), 400, "malformed_payload", "points"
    )
    assert http.post("/v1/encode", content=good, headers=h).status_code == 200  # still serving


def test_oversized_bodies_are_refused_before_reading(server: SamplerServer) -> None:
    limit = server.settings.limits.max_body_bytes
    with httpx.Client(base_url=server.http_url) as c:
        r = c.post(
            "/v1/encode", content=b"x" * (limit + 10), headers={"Content-Type": "application/json"}
        )
        assert_envelope(r, 413, "payload_too_large", "body")

        def chunks():  # no Content-Length: counted while streaming
            for _ in range(limit // 65536 + 2):
                yield b"y" * 65536

        r = c.post("/v1/encode", content=chunks(), headers={"Content-Type": BINARY_CONTENT_TYPE})
        assert_envelope(r, 413, "payload_too_large", "body")
    # Content-Length announcing a huge body: answered without waiting for the bytes
    with socket.create_connection(("127.0.0.1", server.http_port), timeout=5) as s:
        s.sendall(
            b"POST /v1/encode HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            b"Content-Length: 999999999999\r\n\r\n{"
        )
        head = s.recv(4096)
        assert b" 413 " in head.split(b"\r\n")[0]


def test_framework_errors_use_the_envelope(http: httpx.Client) -> None:
    assert_envelope(http.get("/v1/nope"), 404, "not_found")
    r = http.get("/v1/encode")
    assert r.status_code == 405 and set(r.json()["error"]) == {"code", "message", "field"}
    r = http.post(
        "/v1/diffpush/forward", json={"z1": Z, "steps": 3}, headers={"X-Dimsam-Timeout-Ms": "soon"}
    )
    assert_envelope(r, 422, "invalid_argument", "x-dimsam-timeout-ms")


def test_openapi_is_complete_with_examples(http: httpx.Client) -> None:
    spec = http.get("/openapi.json").json()
    for s in OPERATIONS.values():
        assert s.http_path in spec["paths"], s.http_path
        if s.request is not None:
            post = spec["paths"][s.http_path]["post"]
            # the binary codec is named in the description: no JSON Schema describes its bytes
            assert set(post["requestBody"]["content"]) == {"application/json"}
            assert "example" in post["requestBody"]["content"]["application/json"]
            assert BINARY_CONTENT_TYPE in post["description"]
            assert s.request.__name__ in spec["components"]["schemas"]
    for p in ("/healthz", "/readyz", "/metrics"):
        assert p in spec["paths"]
    assert http.get("/docs").status_code == 200


def test_examples_in_the_spec_are_valid_requests(server: SamplerServer, http: httpx.Client) -> None:
    spec = http.get("/openapi.json").json()
    for s in OPERATIONS.values():
        if s.request is None:
            continue
        example = spec["paths"][s.http_path]["post"]["requestBody"]["content"]["application/json"][
            "example"
        ]
        example = {**example, "steps": 2} if "steps" in example else example
        r = http.post(s.http_path, json=example)
        assert r.status_code == 200, (s.http_path, r.text)


def test_bearer_token(server_factory: Any) -> None:
    srv = server_factory(api_token=TOKEN)
    with httpx.Client(base_url=srv.http_url) as c:
        assert_envelope(c.post("/v1/classify", json={"latents": [Z]}), 401, "unauthenticated")
        assert_envelope(
            c.post(
                "/v1/classify", json={"latents": [Z]}, headers={"Authorization": "Bearer wrong"}
            ),
            401,
            "unauthenticated",
        )
        assert_envelope(c.get("/v1/models"), 401, "unauthenticated")
        ok = c.post(
            "/v1/classify", json={"latents": [Z]}, headers={"Authorization": f"Bearer {TOKEN}"}
        )
        assert ok.status_code == 200
        assert c.get("/healthz").status_code == 200  # probes stay open
        assert c.get("/readyz").status_code == 200


def _queue_depth(c: httpx.Client) -> float:
    line = next(
        x for x in c.get("/metrics").text.splitlines() if x.startswith("dimsam_queue_depth")
    )
    return float(line.split()[-1])


def test_overload_gives_503_with_retry_after_then_recovers(server_factory: Any) -> None:
    srv = server_factory(max_queue=1, batching=False, zenoh_enabled=False)
    # the model is held inside the first request, so the burst meets a full queue for certain
    held = HeldOperation(srv, Operation.DIFFPUSH_BIDIRECTIONAL)
    body = {"z1": Z, "zT": Z, "num_samples": 2, "steps": 3, "seed": 0}
    results: list[httpx.Response] = []

    def fire() -> None:
        with httpx.Client(base_url=srv.http_url, timeout=60) as c:
            results.append(c.post("/v1/diffpush/bidirectional", json=body))

    first = threading.Thread(target=fire)
    first.start()
    assert held.entered.wait(30)
    burst = [threading.Thread(target=fire) for _ in range(6)]
    for t in burst:
        t.start()
    with httpx.Client(base_url=srv.http_url, timeout=60) as c:
        deadline = time.monotonic() + 30
        while sum(r.status_code == 503 for r in results) < 5:  # one queued, five refused
            assert time.monotonic() < deadline, [r.status_code for r in results]
            time.sleep(0.01)
        assert _queue_depth(c) == 1
        held.release.set()
        for t in [first, *burst]:
            t.join(60)
        codes = sorted(r.status_code for r in results)
        assert codes == [200, 200, 503, 503, 503, 503, 503], codes
        for busy in (r for r in results if r.status_code == 503):
            assert_envelope(busy, 503, "overloaded")
            assert int(busy.headers["retry-after"]) >= 1
        # fully recovered: the queue is empty and every operation answers again
        assert _queue_depth(c) == 0
        for _ in range(3):
            assert c.post("/v1/diffpush/bidirectional", json=body).status_code == 200
            assert c.post("/v1/classify", json={"latents": [Z]}).status_code == 200
        assert _queue_depth(c) == 0
        assert 'code="overloaded"' in c.get("/metrics").text


def test_memory_returns_to_its_idle_level_after_overload_bursts(server_factory: Any) -> None:
    """Refused requests leave nothing behind: Python's traced memory after three bursts of
    120 refused requests is within 80 KB of its level after the first (each request's body
    is ~1.3 KB of JSON; keeping the refused requests would add at least 240 KB)."""
    srv = server_factory(max_queue=1, batching=False, zenoh_enabled=False)
    held = HeldOperation(srv, Operation.DIFFPUSH_BIDIRECTIONAL)
    body = {"z1": Z, "zT": Z, "num_samples": 2, "steps": 3, "seed": 0}
    with httpx.Client(base_url=srv.http_url, timeout=60) as c:
        first = threading.Thread(target=lambda: c.post("/v1/diffpush/bidirectional", json=body))
        first.start()
        assert held.entered.wait(30)
        # the queue holds one request behind the held one; every burst request is refused
        queued = threading.Thread(target=lambda: c.post("/v1/diffpush/bidirectional", json=body))
        queued.start()
        deadline = time.monotonic() + 30
        while _queue_depth(c) < 1:
            assert time.monotonic() < deadline
            time.sleep(0.01)

        def burst() -> None:
            for _ in range(120):
                r = c.post("/v1/diffpush/bidirectional", json=body)
                assert r.status_code == 503, r.status_code
            gc.collect()

        tracemalloc.start()
        try:
            burst()
            after_one = tracemalloc.get_traced_memory()[0]
            burst()
            burst()
            after_three = tracemalloc.get_traced_memory()[0]
        finally:
            tracemalloc.stop()
        held.release.set()
        first.join(60)
        queued.join(60)
        assert _queue_depth(c) == 0
    assert after_three - after_one < 80_000, (after_one, after_three)


def test_timeouts_and_gone_clients_drop_work(server_factory: Any) -> None:
    srv = server_factory(batching=False, zenoh_enabled=False)
    held = HeldOperation(srv, Operation.DIFFPUSH_BIDIRECTIONAL)
    blocker = threading.Thread(
        target=lambda: httpx.post(
            srv.http_url + "/v1/diffpush/bidirectional",
            json={"z1": Z, "zT": Z, "num_samples": 2, "steps": 3, "seed": 0},
            timeout=60,
        )
    )
    blocker.start()
    assert held.entered.wait(30)
    # the model runs on a worker thread: the event loop answers while the model is busy
    assert httpx.get(srv.http_url + "/healthz", timeout=5).status_code == 200
    # queued behind the blocker; the client gives up, the server must drop the work
    with pytest.raises(httpx.TimeoutException):
        httpx.post(srv.http_url + "/v1/diffpush/forward", json={"z1": Z, "steps": 3}, timeout=0.05)
    # a server-side deadline shorter than the wait
    r = httpx.post(
        srv.http_url + "/v1/diffpush/backward",
        json={"zT": Z, "steps": 3},
        headers={"X-Dimsam-Timeout-Ms": str(MIN_TIMEOUT_MS)},
        timeout=60,
    )
    assert_envelope(r, 504, "timeout")
    held.release.set()
    blocker.join(60)
    text = httpx.get(srv.http_url + "/metrics").text
    assert 'dimsam_batch_rows_count{operation="diffpush/forward"}' not in text
    assert 'dimsam_batch_rows_count{operation="diffpush/backward"}' not in text
    assert 'code="client_gone"' in text


def test_undeclared_methods_get_405_with_allow(http: httpx.Client) -> None:
    r = http.request("TRACE", "/v1/encode")
    assert r.status_code == 405 and r.headers["allow"] == "POST"
    assert set(r.json()["error"]) == {"code", "message", "field"}
    assert "GET" in http.delete("/healthz").headers["allow"]


@pytest.mark.parametrize(
    "value",
    ["5e-324", "0", "-1", "1.5", "soon", "+2000", str(MIN_TIMEOUT_MS - 1), str(MAX_TIMEOUT_MS + 1)],
)
def test_timeout_header_outside_its_schema_is_refused(http: httpx.Client, value: str) -> None:
    name = "x-dimsam-timeout-ms"
    params = http.get("/openapi.json").json()["paths"]["/v1/classify"]["post"]["parameters"]
    schema = next(p for p in params if p["name"] == name)["schema"]
    assert schema == {"type": "integer", "minimum": MIN_TIMEOUT_MS, "maximum": MAX_TIMEOUT_MS}
    r = http.post("/v1/classify", json={"latents": [Z]}, headers={name: value})
    assert_envelope(r, 422, "invalid_argument", name)
    for edge in (MIN_TIMEOUT_MS, MAX_TIMEOUT_MS):  # both bounds included, as in the schema
        ok = http.post("/v1/classify", json={"latents": [Z]}, headers={name: str(edge)})
        assert ok.status_code == 200, ok.text


def test_openapi_declares_security_only_with_a_token(
    server: SamplerServer, server_factory: Any
) -> None:
    open_spec = httpx.get(server.http_url + "/openapi.json").json()
    assert "securitySchemes" not in open_spec["components"]
    ops = [op for path in open_spec["paths"].values() for op in path.values()]
    assert ops and all("security" not in op and "401" not in op["responses"] for op in ops)

    srv = server_factory(api_token=TOKEN, zenoh_enabled=False)
    spec = httpx.get(srv.http_url + "/openapi.json").json()
    assert spec["components"]["securitySchemes"]["bearer"]["scheme"] == "bearer"
    for path, item in spec["paths"].items():
        for op in item.values():
            guarded = path.startswith("/v1/")
            assert ("security" in op) == guarded, path
            assert ("401" in op["responses"]) == guarded, path


def test_request_schemas_follow_the_served_model(http: httpx.Client) -> None:
    schemas = http.get("/openapi.json").json()["components"]["schemas"]
    z1 = schemas["DiffPushForwardRequest"]["properties"]["z1"]["anyOf"]
    assert z1[0]["minItems"] == z1[0]["maxItems"] == DIMS.d_z
    assert schemas["ClassifyRequest"]["properties"]["object_type"]["enum"] == ["microwave"]
    # the random-init bundle declares no mirror plane: no mirrored readings in the schema
    assert "z1_mirrored" not in schemas["DiffPushForwardRequest"]["properties"]
    assert schemas["EncodeRequest"]["properties"]["mirror"]["enum"] == [False]
    # the test limits (max_decode_points 512) are below num_points' default of 2048
    assert "num_points" in schemas["DecodeRequest"]["required"]


@pytest.mark.parametrize(
    ("body", "status", "field"),
    [
        # at the schema's bounds: accepted
        (
            {
                "latents": [10000.0] * DIMS.d_z,
                "obstacle_pose": [0, 0, 0, 0],
                "obstacle_size": [1e-6] * 3,
            },
            200,
            None,
        ),
        (
            {
                "latents": [[-10000.0] * DIMS.d_z] * 3,
                "obstacle_pose": [[0.5, 0, 0.3, 0]],
                "obstacle_size": [[0.1] * 3],
            },
            200,
            None,
        ),
        # just past them, or not numbers: refused, naming the field
        (
            {
                "latents": [10000.5] * DIMS.d_z,
                "obstacle_pose": [0, 0, 0, 0],
                "obstacle_size": [1.0] * 3,
            },
            422,
            "latents",
        ),
        (
            {"latents": Z, "obstacle_pose": [0, 0, 0, 0], "obstacle_size": [5e-324] * 3},
            422,
            "obstacle_size",
        ),
        (
            {"latents": Z, "obstacle_pose": [False, 0, 0, 0], "obstacle_size": [1.0] * 3},
            422,
            "obstacle_pose",
        ),
        (
            {"latents": Z, "obstacle_pose": ["0.5", 0, 0, 0], "obstacle_size": [1.0] * 3},
            422,
            "obstacle_pose",
        ),
        (
            {"latents": [], "obstacle_pose": [0, 0, 0, 0], "obstacle_size": [1.0] * 3},
            422,
            "latents",
        ),
    ],
)
def test_collision_values_at_and_past_the_schema(
    http: httpx.Client, body: dict[str, Any], status: int, field: str | None
) -> None:
    r = http.post("/v1/collision", json=body)
    if status == 200:
        assert r.status_code == 200, r.text
        assert (
            len(r.json()["probability"])
            == np.asarray(body["latents"]).reshape(-1, DIMS.d_z).shape[0]
        )
    else:
        assert_envelope(r, status, "invalid_argument", field)


def test_collision_reads_the_door_frame_from_frame_latents(http: httpx.Client) -> None:
    """A collision query's boxes are located in the door frame of `frame_latents` (a
    predicted state's observed state): the latents themselves give the default answer,
    another observation another one."""
    rng = np.random.default_rng(0)
    z = rng.normal(size=(3, DIMS.d_z)).tolist()
    body = {"latents": z, "obstacle_pose": [0.5, 0.0, 0.3, 0.2], "obstacle_size": [0.1] * 3}
    own = http.post("/v1/collision", json=body).json()["probability"]
    same = http.post("/v1/collision", json={**body, "frame_latents": z}).json()["probability"]
    np.testing.assert_allclose(same, own, atol=1e-6)
    other = rng.normal(size=DIMS.d_z).tolist()
    r = http.post("/v1/collision", json={**body, "frame_latents": other})
    assert r.status_code == 200, r.text
    assert np.abs(np.subtract(r.json()["probability"], own)).max() > 1e-4
    bad = http.post("/v1/collision", json={**body, "frame_latents": z[:2]})
    assert bad.status_code == 422 and "frame_latents" in bad.text


@pytest.mark.parametrize(
    ("extra", "field"),
    [({"seed": True}, "seed"), ({"num_samples": "2"}, "num_samples"), ({"steps": 2.5}, "steps")],
)
def test_json_scalars_are_taken_strictly(
    http: httpx.Client, extra: dict[str, Any], field: str
) -> None:
    r = http.post("/v1/diffpush/forward", json={"z1": Z, "steps": 2, **extra})
    assert_envelope(r, 422, "invalid_argument", field)
    whole = http.post("/v1/diffpush/forward", json={"z1": Z, "steps": 2.0, "num_samples": 2.0})
    assert whole.status_code == 200, whole.text  # 2.0 is an integer to JSON Schema
