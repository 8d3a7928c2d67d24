"""FastAPI app of the sampler service: ``/v1/<operation>``, ``/healthz``, ``/readyz``, ``/metrics``.

Bodies are JSON (tensors as nested lists) or the binary message codec
(``Content-Type: application/x-dimsam-message``); the reply uses the form the ``Accept``
header asks for, else the request's form. Every error, FastAPI's own included, is the
envelope ``{"error": {"code", "message", "field"}}`` with the status from
``shared_schemas.HTTP_STATUS``. Bodies are size-checked before they are read in full.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

import anyio
import numpy as np
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from services.batching.batcher import BatchStats
from services.engine.metrics import PROM_CONTENT_TYPE
from services.engine.service import SamplerService, error_envelope
from shared_schemas import (
    BINARY_CONTENT_TYPE,
    DOOR_CLASSIFIERS,
    HTTP_STATUS,
    OPERATIONS,
    ContractError,
    ErrorCode,
    ErrorDetail,
    ErrorEnvelope,
    Operation,
    to_wire,
)
from shared_schemas.contract import (
    TIMEOUT_HEADER_SCHEMA,
    ServedContract,
    parse_timeout_ms,
    request_schemas,
)
from shared_schemas.keys import API_VERSION

log = logging.getLogger("dimsam.http")

TIMEOUT_HEADER = "x-dimsam-timeout-ms"
# Bodies above this size are parsed on a worker thread so big JSON never stalls the loop.
_PARSE_OFFLOAD_BYTES = 64 * 1024
_ERROR_STATUSES = (400, 404, 413, 422, 503, 504)


def _error_response(
    env: ErrorEnvelope,
    retry_after: float | None = None,
    status: int | None = None,
    headers: dict[str, str] | None = None,
) -> JSONResponse:
    headers = dict(headers or {})
    if retry_after:
        headers["Retry-After"] = str(max(1, int(np.ceil(retry_after))))
    code = status if status is not None else HTTP_STATUS[env.error.code]
    return JSONResponse(env.model_dump(mode="json"), status_code=code, headers=headers or None)


def _bearer(request: Request) -> str | None:
    value = request.headers.get("authorization")
    if not value:
        return None
    scheme, _, token = value.partition(" ")
    return token.strip() if scheme.lower() == "bearer" else None


def _wants_binary(request: Request, sent_binary: bool) -> bool:
    accept = request.headers.get("accept", "")
    if BINARY_CONTENT_TYPE in accept:
        return True
    if "application/json" in accept:
        return False
    return sent_binary


def _timing(stats: BatchStats) -> str:
    return (
        f"model;dur={stats.model_s * 1e3:.3f}, queue;dur={stats.queue_s * 1e3:.3f}, "
        f'batch;desc="{stats.requests} requests, {stats.rows} rows"'
    )


async def read_body_limited(request: Request, limit: int) -> bytes:
    """Read the body, refusing it (413) as soon as it is known to exceed ``limit`` bytes."""
    declared = request.headers.get("content-length")
    if declared is not None:
        if not declared.strip().isdigit():
            raise ContractError("bad Content-Length", "body", ErrorCode.MALFORMED_PAYLOAD)
        if int(declared) > limit:
            raise ContractError(f"body over {limit} bytes", "body", ErrorCode.PAYLOAD_TOO_LARGE)
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:  # chunked uploads without Content-Length
            raise ContractError(f"body over {limit} bytes", "body", ErrorCode.PAYLOAD_TOO_LARGE)
        chunks.append(chunk)
    return b"".join(chunks)


async def _until_disconnect(request: Request) -> None:
    # After the body is read, the next ASGI message is http.disconnect when the client leaves.
    while True:
        message = await request.receive()
        if message["type"] == "http.disconnect":
            return


def served_contract(service: SamplerService) -> ServedContract:
    """What the loaded models serve; before they load, what the settings say they will."""
    settings = service.settings
    engine = service.engine if service.ready else None
    if engine is None:
        return ServedContract(
            dims=settings.random_dims,
            limits=settings.limits,
            object_types=(settings.object_type,),
            classifiers=DOOR_CLASSIFIERS,
            mirror=False,
            outcome=False,
        )
    bundles = list(engine.bundles.values())
    # one schema for every object type: what all of the served bundles take
    names = [
        n for n in bundles[0].classifier_names if all(n in b.classifier_names for b in bundles)
    ]
    return ServedContract(
        dims=engine.dims,
        limits=settings.limits,
        object_types=tuple(engine.object_types),
        classifiers=tuple(names),
        mirror=all(getattr(b, "mirror_plane_x", None) is not None for b in bundles),
        outcome=all(getattr(b, "outcome", None) is not None for b in bundles),
    )


def _examples(op: Operation, contract: ServedContract) -> dict[str, Any]:
    z = [0.0] * contract.dims.d_z
    lim = contract.limits
    cloud = [[0.1 * i, 0.0, 0.5] for i in range(min(8, lim.max_points))]
    guide = contract.classifiers[0] if contract.classifiers else "fully_open"
    # within the service's limits, so that every example is a request it answers
    steps, samples = min(20, lim.max_steps), min(4, lim.max_samples)
    examples: dict[Operation, dict[str, Any]] = {
        Operation.ENCODE: {"points": cloud},
        Operation.DECODE: {
            "latents": [z],
            "num_points": min(256, lim.max_decode_points),
            "seed": 0,
        },
        Operation.DIFFPUSH_FORWARD: {
            "z1": z,
            "num_samples": samples,
            "seed": 0,
            "steps": steps,
            "sampler": "ddim",
        },
        Operation.DIFFPUSH_BACKWARD: {"zT": z, "num_samples": samples, "seed": 0, "steps": steps},
        Operation.DIFFPUSH_BIDIRECTIONAL: {
            "z1": z,
            "zT": z,
            "num_samples": min(32, lim.max_samples),
            "seed": 0,
            "steps": steps,
            "sampler": "ddim",
        },
        Operation.DIFFPUSH_GUIDED: {
            "z1": z,
            "num_samples": min(8, lim.max_samples),
            "seed": 0,
            "steps": steps,
            "guidance": [{"classifier": guide, "scale": 1.0}],
        },
        Operation.CLASSIFY: {"latents": [z], "classifiers": list(contract.classifiers[:2])},
        Operation.COLLISION: {
            "latents": [z],
            "obstacle_pose": [[0.5, 0.0, 0.3, 0.0]],
            "obstacle_size": [[0.1, 0.1, 0.1]],
        },
    }
    example = examples.get(op, {})
    return {"object_type": contract.object_types[0], **example} if example else example


def create_app(service: SamplerService) -> FastAPI:
    settings = service.settings
    limit = settings.limits.max_body_bytes
    app = FastAPI(
        title="dimsam sampler service",
        version=API_VERSION,
        description=(
            "Learned samplers for task-and-motion planning (DiMSam): point-cloud encoder, "
            "DiffPush trajectory diffusion (forward, backward, bidirectional, guided), door-state "
            "classifiers and pairwise collision. Bodies are JSON or the binary message codec "
            f"(`Content-Type: {BINARY_CONTENT_TYPE}`, see shared_schemas.wire); replies follow "
            '`Accept`, else the request\'s form. Errors: `{"error": {code, message, field}}`. '
            "With DIMSAM_API_TOKEN set, /v1 takes it as a bearer token (declared below then)."
        ),
    )
    app.state.service = service
    metrics = service.metrics

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        errors = exc.errors()
        first = errors[0] if errors else {}
        field = ".".join(str(p) for p in first.get("loc", ()) if p != "body") or None
        env = ErrorEnvelope(
            error=ErrorDetail(
                code=ErrorCode.INVALID_ARGUMENT,
                message=str(first.get("msg", "invalid request")),
                field=field,
            )
        )
        return _error_response(env)

    @app.exception_handler(StarletteHTTPException)
    async def _http(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        code = {
            401: ErrorCode.UNAUTHENTICATED,
            413: ErrorCode.PAYLOAD_TOO_LARGE,
            422: ErrorCode.INVALID_ARGUMENT,
            400: ErrorCode.MALFORMED_PAYLOAD,
        }.get(exc.status_code, ErrorCode.NOT_FOUND)
        env = ErrorEnvelope(error=ErrorDetail(code=code, message=str(exc.detail)))
        # Starlette's 405 carries the path's methods in Allow (RFC 9110 requires it)
        return _error_response(env, status=exc.status_code, headers=exc.headers)

    @app.exception_handler(Exception)
    async def _internal(_: Request, exc: Exception) -> JSONResponse:
        env, retry = error_envelope(exc)
        return _error_response(env, retry)

    # --- probes and metrics ---------------------------------------------------------------

    @app.get(
        "/healthz",
        tags=["probes"],
        summary="Liveness: the process answers",
        response_model=OPERATIONS[Operation.HEALTH].response,
    )
    async def healthz() -> Response:
        return JSONResponse(service.health().model_dump(mode="json"))

    @app.get(
        "/readyz",
        tags=["probes"],
        summary="Readiness: models loaded and warm",
        response_model=OPERATIONS[Operation.HEALTH].response,
        responses={503: {"model": ErrorEnvelope}},
    )
    async def readyz() -> Response:
        if service.ready:
            return JSONResponse(service.health().model_dump(mode="json"))
        msg = service.load_error or "models are loading"
        return _error_response(
            ErrorEnvelope(error=ErrorDetail(code=ErrorCode.NOT_READY, message=msg)), retry_after=1.0
        )

    @app.get(
        "/metrics",
        tags=["probes"],
        summary="Prometheus metrics",
        responses={200: {"content": {PROM_CONTENT_TYPE: {}}}},
    )
    async def prometheus() -> Response:
        return Response(metrics.render(), media_type=PROM_CONTENT_TYPE)

    # --- operations -----------------------------------------------------------------------

    def reply(model: Any, binary: bool, stats: BatchStats | None = None) -> Response:
        headers = {"Server-Timing": _timing(stats)} if stats is not None else None
        if binary:
            return Response(to_wire(model), media_type=BINARY_CONTENT_TYPE, headers=headers)
        return Response(model.model_dump_json(), media_type="application/json", headers=headers)

    def make_get(op: Operation) -> Any:
        async def endpoint(request: Request) -> Response:
            t0 = time.perf_counter()
            code = "ok"
            try:
                service.authorize(_bearer(request))
                model = service.models() if op is Operation.MODELS else service.health()
                return reply(model, _wants_binary(request, False))
            except Exception as exc:
                env, retry = error_envelope(exc)
                code = env.error.code.value
                return _error_response(env, retry)
            finally:
                metrics.record(op.value, "http", code, time.perf_counter() - t0)

        return endpoint

    def make_post(op: Operation) -> Any:
        async def endpoint(request: Request) -> Response:
            t0 = time.perf_counter()
            code = "ok"
            fut = None
            try:
                service.authorize(_bearer(request))
                ctype = request.headers.get("content-type", "application/json")
                binary = ctype.split(";")[0].strip().lower() == BINARY_CONTENT_TYPE
                body = await read_body_limited(request, limit)
                if len(body) > _PARSE_OFFLOAD_BYTES:
                    req = await anyio.to_thread.run_sync(service.parse, op, body, binary)
                else:
                    req = service.parse(op, body, binary)
                timeout = settings.request_timeout_s
                raw_timeout = request.headers.get(TIMEOUT_HEADER)
                if raw_timeout is not None:
                    try:
                        asked = parse_timeout_ms(raw_timeout)
                    except ValueError as exc:
                        raise ContractError(
                            str(exc), TIMEOUT_HEADER, ErrorCode.INVALID_ARGUMENT
                        ) from None
                    timeout = min(timeout, asked / 1000.0)
                fut = service.submit(op, req, timeout)
                result = asyncio.wrap_future(fut)
                gone = asyncio.ensure_future(_until_disconnect(request))
                started = time.perf_counter()
                try:
                    done, _ = await asyncio.wait(
                        {result, gone}, timeout=timeout + 1.0, return_when=asyncio.FIRST_COMPLETED
                    )
                    if not done and fut.running():
                        # It reached the model before its deadline, and a forward pass cannot be
                        # stopped: the answer is on its way, so it is worth the wait (up to the
                        # service's cap). The deadline bounds the queueing, not the model.
                        rest = settings.request_timeout_s + 1.0 - (time.perf_counter() - started)
                        done, _ = await asyncio.wait(
                            {result, gone},
                            timeout=max(rest, 0.0),
                            return_when=asyncio.FIRST_COMPLETED,
                        )
                finally:
                    gone.cancel()
                if result not in done:
                    fut.cancel()  # the batcher drops it if it has not started
                    result.cancel()
                    if gone in done:
                        code = "client_gone"
                        return Response(status_code=499)
                    raise TimeoutError("request timed out")
                model, stats = result.result()
                return reply(model, _wants_binary(request, binary), stats)
            except Exception as exc:
                env, retry = error_envelope(exc)
                code = env.error.code.value
                return _error_response(env, retry)
            finally:
                metrics.record(op.value, "http", code, time.perf_counter() - t0)

        return endpoint

    err_responses: dict[int | str, dict[str, Any]] = {
        s: {"model": ErrorEnvelope, "description": "error envelope"} for s in _ERROR_STATUSES
    }
    if settings.token is not None:
        err_responses[401] = {"model": ErrorEnvelope, "description": "missing or wrong token"}
    for op, spec in OPERATIONS.items():
        path = spec.http_path
        name = op.value.replace("/", "_")
        if spec.request is None:
            app.add_api_route(
                path,
                make_get(op),
                methods=["GET"],
                summary=spec.summary,
                tags=["sampler"],
                operation_id=name,
                response_model=spec.response,
                responses={200: {"content": {BINARY_CONTENT_TYPE: {}}}, **err_responses},
            )
            continue
        app.add_api_route(
            path,
            make_post(op),
            methods=["POST"],
            summary=spec.summary,
            description=(
                f"JSON body as below, or the same message in the binary codec (`Content-Type: "
                f"{BINARY_CONTENT_TYPE}`, shared_schemas.wire), which OpenAPI cannot describe."
            ),
            tags=["sampler"],
            operation_id=name,
            response_model=spec.response,
            responses={
                200: {
                    "content": {
                        BINARY_CONTENT_TYPE: {"schema": {"type": "string", "format": "binary"}}
                    }
                },
                **err_responses,
            },
        )

    def custom_openapi() -> dict[str, Any]:
        if app.openapi_schema:
            return app.openapi_schema
        contract = served_contract(service)
        schema = get_openapi(
            title=app.title, version=app.version, description=app.description, routes=app.routes
        )
        requests = [s.request for s in OPERATIONS.values() if s.request is not None]
        defs = request_schemas(requests, contract, "#/components/schemas/{model}")
        components = schema.setdefault("components", {})
        components.setdefault("schemas", {}).update(defs)
        # Security only where the service checks it: a service without a token is open, and a
        # schema that asks for one would be wrong about every request.
        security = [{"bearer": []}] if settings.token is not None else None
        if security:
            components["securitySchemes"] = {
                "bearer": {
                    "type": "http",
                    "scheme": "bearer",
                    "description": "the service's DIMSAM_API_TOKEN",
                }
            }
        for op, spec in OPERATIONS.items():
            operation = schema["paths"][spec.http_path]["post" if spec.request else "get"]
            if security:
                operation["security"] = security
            if spec.request is None:
                continue
            ref = {"$ref": f"#/components/schemas/{spec.request.__name__}"}
            operation["requestBody"] = {
                "required": True,
                "content": {
                    "application/json": {"schema": ref, "example": _examples(op, contract)}
                },
            }
            operation["parameters"] = [
                {
                    "name": TIMEOUT_HEADER,
                    "in": "header",
                    "required": False,
                    "schema": TIMEOUT_HEADER_SCHEMA,
                    "description": "server-side deadline in whole milliseconds, capped at the "
                    "service's request_timeout_s: a request the model has not started by then "
                    "is dropped with a 504; one it has started runs to its end",
                }
            ]
        if service.ready:  # the loaded models decide d_z, object types and classifiers
            app.openapi_schema = schema
        return schema

    app.openapi = custom_openapi  # type: ignore[method-assign]
    return app
