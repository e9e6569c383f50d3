"""Integer ids and offsets in requests, bounded to what the database columns hold.

Row ids are 64-bit (``BigInteger``); an id past that range raised ``OverflowError`` in the
SQLite driver (and a ``DataError`` in PostgreSQL), a 500. Bounded here, it is a 422 like
any other out-of-range field; a negative offset, which PostgreSQL refuses, too.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Path, Query
from pydantic import Field

INT64_MAX = 2**63 - 1

RowId = Annotated[int, Field(ge=-INT64_MAX, le=INT64_MAX, description="row id")]
PathRowId = Annotated[int, Path(ge=-INT64_MAX, le=INT64_MAX, description="row id")]
Offset = Annotated[int, Query(ge=0, le=INT64_MAX, description="rows to skip")]
