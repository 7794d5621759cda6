"""Every error the API answers has the one shape ``{"error": {"code", "message", "hint"}}``."""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException

from api_schemas.errors import DoppelError, ErrorCode, ErrorInfo, ErrorResponse

log = logging.getLogger("doppel.api")

_HTTP_CODES = {
    400: ErrorCode.invalid_request, 401: ErrorCode.unauthorized, 404: ErrorCode.not_found,
    405: ErrorCode.invalid_request, 409: ErrorCode.conflict, 413: ErrorCode.payload_too_large,
    415: ErrorCode.unsupported_media, 422: ErrorCode.invalid_request,
    503: ErrorCode.unavailable,
}


def error_response(info: ErrorInfo, status: int, headers: dict | None = None) -> JSONResponse:
    body = ErrorResponse(error=info).model_dump(mode="json", exclude_none=True)
    return JSONResponse(body, status_code=status, headers=headers)


def install(app: FastAPI) -> None:
    @app.exception_handler(DoppelError)
    async def _doppel(request: Request, exc: DoppelError) -> JSONResponse:
        headers = {"WWW-Authenticate": "Bearer"} if exc.status == 401 else None
        return error_response(exc.info, exc.status, headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        err = exc.errors()[0] if exc.errors() else {}
        loc = ".".join(str(p) for p in err.get("loc", ()) if p not in ("body", "query"))
        return error_response(ErrorInfo(code=ErrorCode.invalid_request,
                                        message=f"{loc}: {err.get('msg', 'invalid')}",
                                        field=loc or None), 422)

    @app.exception_handler(HTTPException)
    async def _http(request: Request, exc: HTTPException) -> JSONResponse:
        code = _HTTP_CODES.get(exc.status_code, ErrorCode.internal)
        msg = exc.detail if isinstance(exc.detail, str) else "request failed"
        if exc.status_code == 404:
            msg = f"no such resource: {request.url.path}"
        return error_response(ErrorInfo(code=code, message=msg), exc.status_code)

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s", request.url.path)
        return error_response(ErrorInfo(code=ErrorCode.internal,
                                        message=f"internal error: {type(exc).__name__}",
                                        hint="this is a bug in Doppel; please report it"), 500)
