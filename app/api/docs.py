"""OpenAPI helpers: every error response documented in the one shape (``ErrorBody``)."""

from __future__ import annotations

from typing import Any

from app.schemas import ErrorBody

_ERRORS: dict[int, tuple[str, str, str]] = {
    400: ("bad request", "bad_request", "Content-Range must be 'bytes START-END/SIZE'"),
    401: ("no valid API token", "unauthorized",
          "an API token is required (Authorization: Bearer TOKEN)"),
    403: ("organisers only", "forbidden", "organisers only"),
    404: ("not found", "not_found", "no submission 12"),
    409: ("conflict with the current state", "conflict", "submission 12 is already scored"),
    413: ("too large", "too_large", "the upload exceeds 268435456 bytes"),
    422: ("malformed request or refused submission", "invalid_request",
          "the request is malformed"),
    429: ("rate limit or daily quota reached", "rate_limited",
          "too many requests; retry in 12 s"),
    500: ("internal error", "internal_error", "internal server error"),
}


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` entries for ``codes``, each with the error shape and an example."""
    out: dict[int | str, dict[str, Any]] = {}
    for c in codes:
        desc, code, message = _ERRORS[c]
        example = {"error": {"code": code, "message": message, "details": {}}}
        out[c] = {"model": ErrorBody, "description": desc,
                  "content": {"application/json": {"example": example}}}
    return out


#: On every route under /api/v1 (the rate limit and the internal-error handler).
COMMON = errors(429, 500)
