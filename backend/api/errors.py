"""Error responses of the REST API that are not raised by FastAPI itself."""

from __future__ import annotations

from fastapi import HTTPException, status


def unprocessable(message: str, *loc: str | int) -> HTTPException:
    """A 422 for a request that parsed but makes no sense (an impossible session spec, a
    reserved name), shaped like FastAPI's own validation errors: ``detail`` is a list of
    ``{loc, msg, type}``, so every 422 matches the one schema the OpenAPI declares.

    ``loc`` names the offending body field, if one is to blame.
    """
    detail = [{"loc": ["body", *loc], "msg": message, "type": "value_error"}]
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, detail)
