"""Error responses of the REST API that are not raised by FastAPI itself: the 422 of a
request that parsed but makes no sense (learner parameters out of bounds among them), and
the answer to a session refused by admission control (429 / 503 with ``Retry-After``)."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import HTTPException, Request, status
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ValidationError

from backend.learners.registry import LiveLimitError
from backend.sessions.registry import AdmissionError, SessionLimitError


def unprocessable(message: str, *loc: str | int) -> HTTPException:
    """A 422 for a request that parsed but makes no sense (an impossible session spec, a
    reserved name), shaped like FastAPI's own validation errors: ``detail`` is a list of
    ``{loc, msg, type}``, so every 422 matches the one schema the OpenAPI declares.

    ``loc`` names the offending body field, if one is to blame.
    """
    detail = [{"loc": ["body", *loc], "msg": message, "type": "value_error"}]
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, detail)


def learner_params_unprocessable(exc: ValidationError | LiveLimitError) -> HTTPException:
    """422 for ``learner_params`` a live session may not run, shaped like FastAPI's own
    validation errors: one entry per refused field, ``loc`` naming it
    (``["body", "learner_params", field]``) and ``msg`` its bound (pydantic's sentence,
    e.g. "Input should be less than or equal to 10000", or the live-session limit)."""
    detail: list[dict[str, Any]]
    if isinstance(exc, LiveLimitError):
        detail = [
            {
                "loc": ["body", "learner_params", exc.field],
                "msg": str(exc),
                "type": "less_than_equal",
                "ctx": {"le": exc.most},
            }
        ]
    else:
        detail, seen = [], set[tuple[str | int, ...]]()
        for e in exc.errors(include_url=False, include_input=False):
            # the field and any list index; not pydantic's names of union branches (a
            # width is a float or a tuple), which would give one entry per branch
            loc = tuple(p for i, p in enumerate(e["loc"]) if i == 0 or isinstance(p, int))
            if loc in seen:
                continue
            seen.add(loc)
            detail.append(
                {
                    "loc": ["body", "learner_params", *loc],
                    "msg": e["msg"],
                    "type": e["type"],
                    # the bound (ge, lt, ...); a validator's own error says it in msg
                    **({"ctx": ctx} if (ctx := _bound(e)) else {}),
                }
            )
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, detail)


def _bound(error: Any) -> dict[str, Any]:
    ctx = error.get("ctx", {})
    return {k: v for k, v in ctx.items() if isinstance(v, int | float | str) and k != "error"}


class AdmissionRefusal(BaseModel):
    """Why a new session was refused: ``detail`` is a sentence for the page, ``code`` which
    limit (``session_limit``: the account's, 429; ``server_full``: the process's capacity,
    503; ``no_live_sessions``: an API-only process, 503), ``retry_after`` the seconds to
    wait (also the ``Retry-After`` header)."""

    detail: str
    code: Literal["session_limit", "server_full", "no_live_sessions"]
    retry_after: int


_RETRY_AFTER = {"Retry-After": {"schema": {"type": "integer"}, "description": "seconds"}}

ADMISSION_RESPONSES: dict[int | str, dict[str, Any]] = {
    429: {
        "model": AdmissionRefusal,
        "description": "The account holds as many live sessions as it may (`session_limit`)",
        "headers": _RETRY_AFTER,
    },
    503: {
        "model": AdmissionRefusal,
        "description": (
            "The server is full (`server_full`), shutting down, or an API-only process "
            "(`no_live_sessions`)"
        ),
        "headers": _RETRY_AFTER,
    },
}
"""``responses=`` of the routes that create sessions (OpenAPI)."""


def admission_status(exc: AdmissionError) -> int:
    """429 for the account's own limit, 503 for the server's capacity."""
    if isinstance(exc, SessionLimitError):
        return status.HTTP_429_TOO_MANY_REQUESTS
    return status.HTTP_503_SERVICE_UNAVAILABLE


async def admission_refused(request: Request, exc: Exception) -> JSONResponse:
    """Exception handler (registered by the app factory) for :class:`AdmissionError`."""
    assert isinstance(exc, AdmissionError)
    body = AdmissionRefusal(detail=exc.detail, code=exc.code, retry_after=exc.retry_after)  # type: ignore[arg-type]
    return JSONResponse(
        body.model_dump(),
        status_code=admission_status(exc),
        headers={"Retry-After": str(exc.retry_after)},
    )
