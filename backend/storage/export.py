"""Dataset export of a session's per-tick log.

:func:`iter_csv` streams one CSV row per tick (ordered by tick) without loading the session
into memory: rows are read in batches (:func:`backend.storage.dataset.iter_log_batches`)
and vectors spread over one column per dimension, named after the platform's spaces
(``perception.<name>``, ``demonstrator_action.<name>``, ``learner_action.<name>``,
``action.<name>`` for the applied action). Missing demonstrator actions and a missing
``frame_answered`` or ``lag`` are empty cells; ``lag`` is ``tick - frame_answered``; the
flags (``intervention``, ``demonstration_requested``, ``learned``) are 0 or 1. Numbers are
written in their shortest form that reads back exactly (float32 for vectors and
confidences, float64 for the times).

Each batch is formatted by Arrow's CSV writer, which runs without the GIL: the server's
event loop, where every live session ticks, keeps running while a long log is written.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterator, Sequence

import pyarrow as pa
import pyarrow.csv as pa_csv
from sqlalchemy import Engine

from backend.storage.dataset import LogBatch, iter_log_batches

SCALARS = (
    "tick",
    "episode",
    "frame_answered",
    "lag",
    "nominal_time",
    "wall_time",
    "source",
    "confidence",
    "learner_confidence",
    "intervention",
    "demonstration_requested",
    "learned",
)
FLAGS = ("intervention", "demonstration_requested", "learned")
CHUNK = 2000
"""Ticks per batch read and per piece of text sent (≈ 1.5 MB of CSV for the AIBO)."""

# The only text column, ``source``, holds the values of backend.protocol.Source (no comma,
# quote or newline), so the body needs no quoting; the header is written by csv (names of
# the platform's dimensions are free text).
_BODY = pa_csv.WriteOptions(include_header=False, quoting_style="none")


def csv_header(perception: Sequence[str], actuation: Sequence[str]) -> list[str]:
    return [
        *SCALARS,
        *(f"perception.{n}" for n in perception),
        *(f"demonstrator_action.{n}" for n in actuation),
        *(f"learner_action.{n}" for n in actuation),
        *(f"action.{n}" for n in actuation),
    ]


def _columns(b: LogBatch) -> list[pa.Array]:
    cols = [b.scalars[n].cast(pa.int8()) if n in FLAGS else b.scalars[n] for n in SCALARS]
    for m, mask in (
        (b.perception, None),
        (b.demonstrator_action, b.demonstrator_missing),
        (b.learner_action, None),
        (b.applied_action, None),
    ):
        cols += [pa.array(m[:, j], mask=mask) for j in range(m.shape[1])]
    return cols


def iter_csv(
    engine: Engine, session_id: int, perception: Sequence[str], actuation: Sequence[str]
) -> Iterator[bytes]:
    """CSV (UTF-8) of session ``session_id``'s samples: the header, then a batch of rows
    per item."""
    names = csv_header(perception, actuation)
    head = io.StringIO()
    csv.writer(head, lineterminator="\n").writerow(names)
    yield head.getvalue().encode()
    for b in iter_log_batches(engine, session_id, len(perception), len(actuation), CHUNK):
        out = io.BytesIO()
        # positional names: the CSV's own may repeat or be empty; they are not written
        table = pa.Table.from_arrays(_columns(b), names=[str(i) for i in range(len(names))])
        pa_csv.write_csv(table, out, _BODY)
        yield out.getvalue()
