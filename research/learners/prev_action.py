"""SOGP with the previous applied action appended to its input (issue 20's cheap temporal
baseline).

The multimap scorer's subtasks alias in the perception (§5.2: the end of the approach and
the start of the trap look alike), so a map from the perception alone averages them. The
simplest memory a reactive regressor can be given is its own last action: the robot that
was walking toward the ball keeps walking, the one that was lowering its head to trap keeps
trapping. This learner is an SOGP over ``[x, a_prev]``, where ``a_prev`` is the action
applied on the previous tick of the episode (unit-scaled), a constant at an episode's start.

* **Training** (the batch protocol, :func:`research.train_batch.train_on`): the previous
  action of each demonstrated tick is the demonstrator's action on the tick before it in
  the recorded stream (:func:`previous_actions`), so thinning the stream afterwards does
  not change what a tick is paired with. :meth:`SOGPPrevAction.update` on its own (a pair
  after a pair, as in tutelage) uses the last demonstrated action.
* **Prediction** appends the previous applied action: what :class:`PrevActionPolicy` (the
  field test's adapter) told it the robot did — the learner's output after the policy's
  clipping and kick thresholding — or, without a policy, its own last output clipped to
  [-1, 1]. :meth:`SOGPPrevAction.begin_episode` (the policy's ``reset``, at each trial's
  start, :func:`research.learners.episodes.policy_for`) sets it back to the start
  constant.

The kernel is the product of SOGP's kernel on the perception, unchanged (same ``w``), and an
RBF of width ``action_w`` on the action (each with its own ``/d``,
:mod:`backend.learners.kernels`): an ARD width vector over the ``in_dim + out_dim`` inputs.

A research learner: not in the product's registry (live sessions do not offer it), built
by :func:`research.train_batch.make_learner` from :data:`RESEARCH_KINDS`.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from backend.learners.base import Learner
from backend.learners.bounds import BoundedWidth
from backend.learners.sogp import SOGP, SOGPConfig
from research.learners.episodes import EpisodicPolicy


class PrevActionConfig(SOGPConfig):
    """SOGP's settings for the perception part, plus the action part of the kernel.

    Attributes
    ----------
    action_w : float or None
        Length scale on the appended previous action (None: the same as ``w``).
    start_action : float
        Value of every previous-action dimension on an episode's first tick (unit scale).
    """

    action_w: BoundedWidth | None = None
    start_action: float = Field(0.0, ge=-1, le=1)


def previous_actions(Y: np.ndarray, episodes: np.ndarray | None, start: float) -> np.ndarray:
    """The previous action of each row of ``Y`` in recorded order: row ``i − 1``'s action if it
    is of the same episode, else ``start`` in every dimension (an episode's first tick)."""
    Y = np.asarray(Y, dtype=float)
    P = np.full_like(Y, start)
    if len(Y) > 1:
        P[1:] = Y[:-1]
        if episodes is not None:
            ep = np.asarray(episodes)
            P[1:][ep[1:] != ep[:-1]] = start
    return P


class SOGPPrevAction(Learner):
    """An SOGP whose input is the perception and the previous applied action.

    Examples
    --------
    >>> import numpy as np
    >>> m = SOGPPrevAction(1, 1, SOGPPrevAction.Config(w=0.3, noise=0.01))
    >>> m.update([0.2], [0.5])          # the input was [0.2, start], the next prev is 0.5
    >>> m.prev_.tolist()
    [0.5]
    >>> m.begin_episode(); m.prev_.tolist()
    [0.0]
    """

    kind: ClassVar[str] = "sogp_prev_action"
    Config = PrevActionConfig
    config: PrevActionConfig
    temporal: ClassVar[bool] = True

    def inner_config(self) -> SOGPConfig:
        """The inner SOGP's settings: ARD widths keeping the perception's kernel SOGP's."""
        cfg = self.config
        d_in, d_out = self.in_dim, self.out_dim
        d = d_in + d_out
        w = cfg.w if isinstance(cfg.w, tuple) else (cfg.w,) * d_in
        if len(w) != d_in:
            raise ValueError(f"w has {len(w)} widths for {d_in} inputs")
        aw = cfg.w if cfg.action_w is None else cfg.action_w
        if isinstance(aw, tuple):
            raise ValueError("action_w must be one length scale")
        # exp(-Σ Δ²/(2 w'² d)) with w' = w √(d_part / d) is exp(-Σ_part Δ²/(2 w² d_part)).
        widths = (
            tuple(float(v) * (d_in / d) ** 0.5 for v in w)
            + (float(aw) * (d_out / d) ** 0.5,) * d_out
        )
        return SOGPConfig(w=widths, noise=cfg.noise, capacity=cfg.capacity, tolerance=cfg.tolerance)

    def reset(self) -> None:
        self.inner_ = SOGP(self.in_dim + self.out_dim, self.out_dim, self.inner_config(), self.seed)
        self.begin_episode()

    def begin_episode(self) -> None:
        """An episode starts: no action was applied before this tick."""
        self.prev_ = np.full(self.out_dim, self.config.start_action)

    def observe_applied(self, action: np.ndarray) -> None:
        """The action the robot applied this tick (unit-scaled): the next tick's input."""
        self.prev_ = self._check(action, self.out_dim, "action")

    def _input(self, x: np.ndarray) -> np.ndarray:
        return np.concatenate([x, self.prev_])

    def _update(self, x: np.ndarray, y: np.ndarray) -> None:
        self.inner_.update(self._input(x), y)
        self.prev_ = y.copy()  # a demonstrated action is the one applied

    def _predict(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        y, conf = self.inner_.predict(self._input(x))
        self.prev_ = np.clip(np.asarray(y, dtype=float), -1.0, 1.0)
        return y, conf

    def update_demonstrations(
        self, X: np.ndarray, Y: np.ndarray, episodes: np.ndarray | None, keep: np.ndarray
    ) -> None:
        """Absorb the recorded ticks ``keep`` (in order) of a demonstration stream, each with
        the action recorded on the tick before it (:func:`previous_actions`)."""
        Xa = self._check_batch(X, self.in_dim, "X")
        Ya = self._check_batch(Y, self.out_dim, "Y")
        P = previous_actions(Ya, episodes, self.config.start_action)
        self.inner_.update_many(np.hstack([Xa, P])[keep], Ya[keep])
        self.n_seen_ += len(keep)
        self.begin_episode()

    def predict_demonstrations(
        self, X: np.ndarray, Y: np.ndarray, episodes: np.ndarray | None
    ) -> np.ndarray:
        """One-step predictions along a recorded stream: each tick with the demonstrated
        previous action (what an action MSE against a demonstration measures)."""
        Xa = self._check_batch(X, self.in_dim, "X")
        P = previous_actions(
            self._check_batch(Y, self.out_dim, "Y"), episodes, self.config.start_action
        )
        return self.inner_.predict_many(np.hstack([Xa, P]))[0]

    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        meta, arrays = self.inner_._state()
        arrays = {f"inner_{k}": v for k, v in arrays.items()}
        arrays["prev"] = self.prev_.copy()
        return {"inner": meta, "inner_n_seen": self.inner_.n_seen_}, arrays

    def _set_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self.reset()
        inner = {k.removeprefix("inner_"): v for k, v in arrays.items() if k.startswith("inner_")}
        self.inner_._set_state(meta["inner"], inner)
        self.inner_.n_seen_ = int(meta["inner_n_seen"])
        self.prev_ = np.asarray(arrays["prev"], dtype=float).reshape(self.out_dim)

    def introspect(self) -> dict[str, Any]:
        info = self.inner_.introspect()
        info["points_seen"] = self.n_seen_
        info["previous_action"] = self.prev_.tolist()
        return info


class PrevActionPolicy(EpisodicPolicy):
    """:class:`~research.learners.episodes.EpisodicPolicy` that also tells an
    :class:`SOGPPrevAction` which action was applied (after clipping and thresholds)."""

    learner: SOGPPrevAction

    def act(self, perception: np.ndarray) -> np.ndarray:
        a = super().act(perception)
        self.learner.observe_applied(self.actuation.to_unit(a))
        return a


RESEARCH_KINDS: dict[str, type[Learner]] = {SOGPPrevAction.kind: SOGPPrevAction}
"""Learner kinds of the study that the product's registry does not offer."""

__all__ = [
    "RESEARCH_KINDS",
    "PrevActionConfig",
    "PrevActionPolicy",
    "SOGPPrevAction",
    "previous_actions",
]
