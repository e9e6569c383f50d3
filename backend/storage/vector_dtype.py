"""How the per-tick log stores a vector: little-endian float32 bytes (``samples``' BLOB /
BYTEA columns). A module of its own so the SQLite writer process
(:mod:`backend.storage.sqlite_process`) encodes blocks without importing the schema (and
SQLAlchemy, half a second of its start-up); :mod:`backend.storage.models` re-exports it."""

from __future__ import annotations

import numpy as np

VECTOR_DTYPE = np.dtype("<f4")
