"""A learner as bytes: ``Learner.save`` output (an ``.npz`` with a JSON header, no pickle),
for policies in the database and for moving a learner into a worker process."""

from __future__ import annotations

import tempfile
from pathlib import Path

from backend.learners.base import Learner, LearnerHandle
from backend.learners.registry import load_learner


def learner_to_bytes(learner: LearnerHandle) -> bytes:
    """``learner.save`` output as bytes (:meth:`~backend.learners.base.LearnerHandle.snapshot`)."""
    return learner.snapshot()


def learner_from_bytes(data: bytes) -> Learner:
    """Inverse of :func:`learner_to_bytes` (``LearnerFormatError`` on anything else)."""
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "learner.npz"
        path.write_bytes(data)
        return load_learner(path)
