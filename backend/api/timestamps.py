"""Timestamps in API responses: always timezone-aware UTC.

The columns are ``DateTime(timezone=True)``, but SQLite hands them back naive; a naive
ISO string is no RFC 3339 ``date-time`` (what the OpenAPI declares) and a browser reads it
as local time. Naive values are UTC by construction (``backend.storage.models.utcnow``).
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

from pydantic import AfterValidator

from backend.storage.models import as_utc

UtcDateTime = Annotated[datetime, AfterValidator(as_utc)]
