"""The OpenAPI schema built once per route set in the test process, not once per app.

The app builds its schema at start-up (``app.openapi()`` in the lifespan, so the first
``/openapi.json`` does not stall the sessions' ticks): 0.2-0.3 s of pydantic work, paid by
each of the hundred in-process apps the fast lane starts, for the same routes each time.
:func:`memoised` wraps :meth:`fastapi.FastAPI.openapi` so an app whose route set has been
seen before gets a deep copy of that schema, the very output FastAPI made for it; the
first app of every route set (a test that adds its own routes makes a new set) builds it
with FastAPI's own code.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Hashable, Iterator
from contextlib import contextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.routing import iter_route_contexts


def _route_set(app: FastAPI) -> Hashable:
    """What the schema is made from: the app's metadata and, per route (included routers
    flattened), its path, methods, name, endpoint code and response model. Code objects and
    models are kept in the key itself, so a freed test endpoint's id cannot be reused."""
    routes = []
    for ctx in iter_route_contexts(app.routes):
        route = ctx.original_route
        endpoint = getattr(route, "endpoint", None)
        routes.append(
            (
                type(route).__name__,
                str(ctx.path),
                frozenset(ctx.methods or ()),
                ctx.name,
                getattr(endpoint, "__code__", endpoint),
                getattr(route, "response_model", None),
                getattr(route, "include_in_schema", None),
            )
        )
    meta = (app.title, app.version, app.description, app.openapi_url, app.openapi_version)
    return meta, tuple(routes)


@contextmanager
def memoised() -> Iterator[None]:
    """While open, :meth:`FastAPI.openapi` answers a known route set from the memo."""
    real: Callable[[FastAPI], dict[str, Any]] = FastAPI.openapi
    memo: dict[Hashable, dict[str, Any]] = {}

    def openapi(self: FastAPI) -> dict[str, Any]:
        if self.openapi_schema is None:
            key = _route_set(self)
            if key not in memo:
                memo[key] = copy.deepcopy(real(self))
            self.openapi_schema = copy.deepcopy(memo[key])
        return self.openapi_schema

    FastAPI.openapi = openapi  # type: ignore[method-assign]
    try:
        yield
    finally:
        FastAPI.openapi = real  # type: ignore[method-assign]
