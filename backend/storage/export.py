"""Dataset export of a session's per-tick log.

:func:`iter_csv` streams one CSV row per tick (ordered by tick) without loading the session
into memory: rows are fetched in chunks and vectors spread over one column per dimension,
named after the platform's spaces (``perception.<name>``, ``demonstrator_action.<name>``,
``learner_action.<name>``, ``action.<name>`` for the applied action). Missing demonstrator
actions are empty cells; ``lag`` is ``tick - frame_answered``.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterator, Sequence

from sqlalchemy import Engine, select
from sqlalchemy.orm import Session

from backend.storage.models import Episode, SampleRecord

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
CHUNK = 1000


def csv_header(perception: Sequence[str], actuation: Sequence[str]) -> list[str]:
    return [
        *SCALARS,
        *(f"perception.{n}" for n in perception),
        *(f"demonstrator_action.{n}" for n in actuation),
        *(f"learner_action.{n}" for n in actuation),
        *(f"action.{n}" for n in actuation),
    ]


def iter_csv(
    engine: Engine, session_id: int, perception: Sequence[str], actuation: Sequence[str]
) -> Iterator[str]:
    """CSV text of session ``session_id``'s samples, a chunk of rows per item."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(csv_header(perception, actuation))
    empty = [""] * len(actuation)
    with Session(engine) as db:
        numbers = {
            ep_id: n
            for ep_id, n in db.execute(
                select(Episode.id, Episode.number).where(Episode.session_id == session_id)
            )
        }
        rows = db.scalars(
            select(SampleRecord)
            .where(SampleRecord.session_id == session_id)
            .order_by(SampleRecord.tick)
            .execution_options(yield_per=CHUNK)
        )
        for i, r in enumerate(rows):
            lag = "" if r.frame_answered is None else r.tick - r.frame_answered
            demo = (
                empty
                if r.demonstrator_action is None
                else [f"{v:.7g}" for v in r.demonstrator_action]
            )
            w.writerow(
                [
                    r.tick,
                    numbers.get(r.episode_id, ""),
                    "" if r.frame_answered is None else r.frame_answered,
                    lag,
                    f"{r.nominal_time:.6f}",
                    f"{r.wall_time:.6f}",
                    r.source.value,
                    f"{r.confidence:.6g}",
                    f"{r.learner_confidence:.6g}",
                    int(r.intervention),
                    int(r.demonstration_requested),
                    int(r.learned),
                    *(f"{v:.7g}" for v in r.perception),
                    *demo,
                    *(f"{v:.7g}" for v in r.learner_action),
                    *(f"{v:.7g}" for v in r.applied_action),
                ]
            )
            if i % CHUNK == CHUNK - 1:
                yield buf.getvalue()
                buf.seek(0)
                buf.truncate()
    yield buf.getvalue()
