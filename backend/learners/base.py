"""The one learner interface: ``update(x, y)``, ``predict(x) -> (y, confidence)``, save/load.

Conventions (after scikit-learn and river):

* ``__init__`` stores the dimensions, a typed config and a seed only; learned state lives in
  attributes ending in ``_`` and is created by :meth:`Learner.reset`.
* ``update`` returns ``None`` and never mutates its inputs.
* Inputs are validated *before* any state changes: a wrong shape or NaN/inf raises
  :class:`LearnerInputError` and leaves the learner exactly as it was.
* Confidence is in [0, 1], mapped from the predictive variance to the human scale by
  :func:`confidence_from_variance`: 1 at the noise floor (the learner is as sure as the data
  allow), 0 at the prior variance (it knows nothing about this input).
* ``save`` writes one ``.npz`` file holding only numeric arrays plus a JSON header (kind,
  format version, config, dimensions, scalar state); ``load`` reads it with
  ``allow_pickle=False``, so loading an untrusted file can never execute code.

What the loop and the service hold is a :class:`LearnerHandle`: a :class:`Learner` in this
process, or a proxy for one in a worker process
(:class:`~backend.sessions.learner_process.ProcessLearner`). Its abilities are declared
there, with defaults for a learner in this process, so nobody probes with ``hasattr``:
``snapshot()`` (the ``save`` bytes), ``introspect()``, ``temporal`` (its predictions depend
on the order of the calls), ``in_own_process`` (its calls cross a
pipe: never run them on an event loop), ``pid`` / ``alive`` / ``exitcode`` of its process,
and ``close()`` / ``kill()`` to stop it.
"""

from __future__ import annotations

import io
import json
import math
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np
from pydantic import BaseModel, ConfigDict

FORMAT_VERSION = 1


class LearnerInputError(ValueError):
    """An input or target vector has the wrong dimension or is not finite."""


class LearnerFormatError(ValueError):
    """A saved learner file is not one this code can read."""


class LearnerConfig(BaseModel):
    """Base of every learner's typed hyper-parameters (frozen, JSON round-trippable)."""

    model_config = ConfigDict(frozen=True, extra="forbid")


class LearnerHandle(ABC):
    """The learner as the loop and the service use it (see module docstring).

    Attributes every handle has: ``kind``, ``config``, ``in_dim``, ``out_dim`` and
    ``n_seen_`` (pairs absorbed so far).
    """

    kind: ClassVar[str]
    in_own_process: ClassVar[bool] = False
    """True when the learner runs in a worker process: each call is a pipe round trip."""
    temporal: ClassVar[bool] = False
    """True when a prediction depends on the calls before it (the learner tracks which of
    its experts is active, :mod:`~backend.learners.roger_temporal`): predict the ticks of
    an episode in their order, never shuffled."""
    consolidates: bool = False
    """True when the learner has a consolidation step, :meth:`Learner.consolidate`: a batch
    reorganisation of what it learned (seconds of CPU, never on a tick), which the crowd
    trainer runs after training and a live session's worker process runs in the background
    (:mod:`~backend.sessions.consolidation`)."""

    config: LearnerConfig
    in_dim: int
    out_dim: int
    n_seen_: int

    @abstractmethod
    def predict(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        """Predicted output and confidence in [0, 1] for one input."""

    @abstractmethod
    def update(self, x: np.ndarray, y: np.ndarray) -> None:
        """Absorb one demonstrated pair."""

    @abstractmethod
    def introspect(self) -> dict[str, Any]:
        """Dashboard figures; at least ``points_seen`` and ``memory_bytes``."""

    @abstractmethod
    def snapshot(self) -> bytes:
        """The learner's state as :meth:`Learner.save` bytes (a policy, or a process move)."""

    @property
    def pid(self) -> int | None:
        """The worker process's id; None for a learner in this process."""
        return None

    @property
    def alive(self) -> bool:
        """Whether the learner can still answer (a worker process that died cannot)."""
        return True

    @property
    def exitcode(self) -> int | None:
        """The worker's exit code once it has ended; None while it runs or in-process."""
        return None

    def close(self) -> None:  # noqa: B027 - nothing to release in this process
        """Release what the learner holds (stop its worker process); idempotent."""

    def kill(self) -> None:  # noqa: B027 - nothing to kill in this process
        """Stop a worker at once (a call blocked on it then fails); ``close`` after."""


def confidence_from_variance(var: np.ndarray | float, floor: float, prior: float) -> np.ndarray:
    """Map predictive variance to confidence: 1 at ``floor``, 0 at ``prior``, linear between,
    clipped to [0, 1]."""
    c = (prior - np.asarray(var, dtype=float)) / (prior - floor)
    return np.clip(c, 0.0, 1.0)


class Learner(LearnerHandle):
    """Online regressor from an ``in_dim`` input to an ``out_dim`` output.

    Subclasses define ``kind`` (registry name), ``Config`` (a :class:`LearnerConfig`),
    ``reset``, ``_update``, ``_predict``, ``_state`` / ``_set_state`` and ``introspect``.
    Inputs and outputs are expected already scaled to roughly [-1, 1] (platform spaces'
    ``to_unit``); learners do not rescale.
    """

    kind: ClassVar[str]
    Config: ClassVar[type[LearnerConfig]]

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        config: LearnerConfig | None = None,
        seed: int | None = 0,
    ) -> None:
        if in_dim < 1 or out_dim < 1:
            raise ValueError("in_dim and out_dim must be positive")
        self.in_dim = int(in_dim)
        self.out_dim = int(out_dim)
        self.config = config if config is not None else self.Config()
        if not isinstance(self.config, self.Config):
            raise TypeError(f"{type(self).__name__} needs a {self.Config.__name__}")
        self.seed = seed
        self.n_seen_ = 0
        self.reset()

    # -- the interface -------------------------------------------------------------------
    def update(self, x: np.ndarray, y: np.ndarray) -> None:
        """Absorb one demonstrated pair (inference)."""
        xv = self._check(x, self.in_dim, "x")
        yv = self._check(y, self.out_dim, "y")
        self._update(xv, yv)
        self.n_seen_ += 1

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        """Predicted output and confidence in [0, 1] for one input."""
        xv = self._check(x, self.in_dim, "x")
        y, conf = self._predict(xv)
        return y, float(conf)

    def update_many(self, X: np.ndarray, Y: np.ndarray) -> None:
        """Absorb rows of ``X`` and ``Y`` in order; all rows are validated first."""
        Xa = self._check_batch(X, self.in_dim, "X")
        Ya = self._check_batch(Y, self.out_dim, "Y")
        if len(Xa) != len(Ya):
            raise LearnerInputError(f"X has {len(Xa)} rows but Y has {len(Ya)}")
        for xv, yv in zip(Xa, Ya, strict=True):
            self._update(xv, yv)
            self.n_seen_ += 1

    def predict_many(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predictions (rows) and confidences for each row of ``X``."""
        Xa = self._check_batch(X, self.in_dim, "X")
        out = np.empty((len(Xa), self.out_dim))
        conf = np.empty(len(Xa))
        for i, xv in enumerate(Xa):
            out[i], conf[i] = self._predict(xv)
        return out, conf

    def get_params(self) -> dict[str, Any]:
        return {
            "in_dim": self.in_dim,
            "out_dim": self.out_dim,
            "seed": self.seed,
            "config": self.config.model_dump(),
        }

    def clone(self) -> Self:
        """A fresh, unfitted learner with the same settings."""
        return type(self)(self.in_dim, self.out_dim, self.config, self.seed)

    # -- persistence ---------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write the learner to ``path`` (an ``.npz`` file; no pickle inside)."""
        Path(path).write_bytes(self.snapshot())

    def snapshot(self) -> bytes:
        """The bytes :meth:`save` writes."""
        meta, arrays = self._state()
        header = {
            "format": "rgame-learner",
            "version": FORMAT_VERSION,
            "kind": self.kind,
            "params": self.get_params(),
            "n_seen": self.n_seen_,
            "state": meta,
        }
        for name, arr in arrays.items():
            if np.asarray(arr).dtype == object:
                raise TypeError(f"state array {name!r} is not numeric")
        buf = io.BytesIO()
        np.savez(
            buf, __header__=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8), **arrays
        )
        return buf.getvalue()

    def consolidate(self) -> dict[str, Any] | None:
        """Run the consolidation step (see ``consolidates``) now; a summary of what it did,
        or None when there was nothing to do. The default has none."""
        return None

    def consolidation_ready(self) -> bool:
        """Whether :meth:`consolidate` would do anything now: the learner has the step
        and its state allows it (cheap: a live session asks before it copies the learner
        into a job). The default: whenever it has the step."""
        return self.consolidates

    # -- for subclasses ------------------------------------------------------------------
    @abstractmethod
    def reset(self) -> None:
        """Forget everything learned (create the ``*_`` state)."""

    @abstractmethod
    def _update(self, x: np.ndarray, y: np.ndarray) -> None: ...

    @abstractmethod
    def _predict(self, x: np.ndarray) -> tuple[np.ndarray, float]: ...

    @abstractmethod
    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """JSON-able scalars and named numeric arrays that fully describe the learned state."""

    @abstractmethod
    def _set_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None: ...

    @abstractmethod
    def introspect(self) -> dict[str, Any]:
        """Dashboard figures; at least ``points_seen`` and ``memory_bytes``, plus what the
        learner has (``basis_vectors``, ``experts_per_particle``, ``particle_weights``, ...)."""

    # -- validation ----------------------------------------------------------------------
    @staticmethod
    def _check(v: np.ndarray, dim: int, what: str) -> np.ndarray:
        try:
            a = np.array(v, dtype=float, copy=True).reshape(-1) if np.ndim(v) <= 1 else None
        except (TypeError, ValueError) as exc:
            raise LearnerInputError(f"{what} is not numeric: {exc}") from exc
        if a is None or a.shape != (dim,):
            raise LearnerInputError(f"{what} must have {dim} values, got shape {np.shape(v)}")
        # A finite sum means every entry is finite (NaN and ±inf propagate); only a sum that
        # overflows (entries near 1e308) needs the elementwise test. One reduction per call.
        if not math.isfinite(np.add.reduce(a)) and not np.all(np.isfinite(a)):
            raise LearnerInputError(f"{what} contains NaN or inf")
        return a

    @staticmethod
    def _check_batch(M: np.ndarray, dim: int, what: str) -> np.ndarray:
        try:
            a = np.array(M, dtype=float, copy=True)
        except (TypeError, ValueError) as exc:
            raise LearnerInputError(f"{what} is not numeric: {exc}") from exc
        if a.ndim == 1 and dim == 1:
            a = a.reshape(-1, 1)
        if a.ndim != 2 or a.shape[1] != dim:
            raise LearnerInputError(f"{what} must be (n, {dim}), got shape {np.shape(M)}")
        if not np.all(np.isfinite(a)):
            raise LearnerInputError(f"{what} contains NaN or inf")
        return a
