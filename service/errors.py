"""Every error the API answers has the one shape ``{"error": {"code", "message", "hint"}}``.

Outages are not bugs: Redis or the object store unreachable answers 503 ``unavailable``
with ``Retry-After``, whatever the route.
"""

from __future__ import annotations

import logging

import botocore.exceptions
import redis
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException
from starlette.routing import Match, Mount

from api_schemas.errors import DoppelError, ErrorCode, ErrorInfo, ErrorResponse, TransientError

log = logging.getLogger("doppel.api")

_HTTP_CODES = {
    400: ErrorCode.invalid_request, 401: ErrorCode.unauthorized, 404: ErrorCode.not_found,
    405: ErrorCode.invalid_request, 409: ErrorCode.conflict, 413: ErrorCode.payload_too_large,
    415: ErrorCode.unsupported_media, 422: ErrorCode.invalid_request,
    503: ErrorCode.unavailable,
}

# What "a backing service is not answering" raises: Redis, our stores, and boto3 below them.
OUTAGES: tuple[type[BaseException], ...] = (
    redis.ConnectionError, redis.TimeoutError, TransientError,
    botocore.exceptions.ConnectionError, botocore.exceptions.HTTPClientError,
)


def error_response(info: ErrorInfo, status: int, headers: dict | None = None) -> JSONResponse:
    body = ErrorResponse(error=info).model_dump(mode="json", exclude_none=True)
    return JSONResponse(body, status_code=status, headers=headers)


def retry_after(request: Request) -> dict[str, str]:
    st = getattr(request.app.state, "doppel", None)
    return {"Retry-After": str(st.settings.retry_after_s if st else 2)}


METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")


def allowed_methods(request: Request) -> str:
    """The methods some route takes at this path, for a 405's ``Allow``."""
    routes = [r for r in request.app.router.routes if not isinstance(r, Mount)]
    return ", ".join(m for m in METHODS if any(
        r.matches({**request.scope, "method": m})[0] == Match.FULL for r in routes))


def install(app: FastAPI) -> None:
    @app.exception_handler(DoppelError)
    async def _doppel(request: Request, exc: DoppelError) -> JSONResponse:
        headers = {"WWW-Authenticate": "Bearer"} if exc.status == 401 else None
        if exc.status == 503:
            headers = retry_after(request)
        return error_response(exc.info, exc.status, headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        err = exc.errors()[0] if exc.errors() else {}
        loc = ".".join(str(p) for p in err.get("loc", ()) if p not in ("body", "query", "path"))
        return error_response(ErrorInfo(code=ErrorCode.invalid_request,
                                        message=f"{loc}: {err.get('msg', 'invalid')}",
                                        field=loc or None), 422)

    @app.exception_handler(HTTPException)
    async def _http(request: Request, exc: HTTPException) -> JSONResponse:
        code = _HTTP_CODES.get(exc.status_code, ErrorCode.internal)
        msg = exc.detail if isinstance(exc.detail, str) else "request failed"
        headers = dict(exc.headers or {})
        if exc.status_code == 404:
            msg = f"no such resource: {request.url.path}"
        if exc.status_code == 405:
            msg = f"{request.method} is not allowed on {request.url.path}"
            headers["Allow"] = allowed_methods(request) or headers.get("Allow", "")
        return error_response(ErrorInfo(code=code, message=msg), exc.status_code,
                              headers or None)

    async def _outage(request: Request, exc: Exception) -> JSONResponse:
        log.warning("%s on %s: %s", type(exc).__name__, request.url.path, exc)
        what = "Redis" if isinstance(exc, redis.RedisError) else "the object store"
        return error_response(ErrorInfo(code=ErrorCode.unavailable,
                                        message=f"{what} is unreachable",
                                        hint="it is down or restarting; retry after "
                                             "Retry-After seconds"),
                              503, retry_after(request))

    for kind in OUTAGES:
        app.add_exception_handler(kind, _outage)

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        if isinstance(exc, OUTAGES):  # raised where the handlers above are not consulted
            return await _outage(request, exc)
        log.exception("unhandled error on %s", request.url.path)
        return error_response(ErrorInfo(code=ErrorCode.internal,
                                        message=f"internal error: {type(exc).__name__}",
                                        hint="this is a bug in Doppel; please report it"), 500)
