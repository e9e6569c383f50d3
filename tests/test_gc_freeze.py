"""The app moves its start-up objects into the collector's permanent generation.

A server holds ≈ 150 k objects after start-up (FastAPI, pydantic, SQLAlchemy, numpy) that
never become garbage; unfrozen, every full collection walks them all, a stall of every
session's tick (``python -m bench.gc_pause`` measures it). ``gc_freeze`` (on by default)
freezes them once the app has started and unfreezes them at shutdown.
"""

from __future__ import annotations

import gc

from service_client import open_client, sqlite_url  # noqa: F401


def _collectable_after_start(url: str, *, freeze: bool) -> tuple[int, int]:
    c = open_client(url, gc_freeze=freeze)
    try:
        return gc.get_freeze_count(), len(gc.get_objects())
    finally:
        c.__exit__(None, None, None)


def test_start_up_objects_are_frozen_until_shutdown(sqlite_url: str) -> None:  # noqa: F811
    frozen, walked = _collectable_after_start(sqlite_url, freeze=True)
    assert gc.get_freeze_count() == 0  # shutdown gave them back
    unfrozen, walked_unfrozen = _collectable_after_start(sqlite_url, freeze=False)
    assert unfrozen == 0
    # Frozen, a full collection walks a small part of what it walks unfrozen.
    assert frozen > 50_000
    assert walked < walked_unfrozen / 5, (walked, walked_unfrozen, frozen)
