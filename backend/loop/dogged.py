"""One Dogged Learning step, thesis Algorithm 3.1, as a plain object.

Per tick t (frame id t): the platform's perception ŝ_t, scaled to [-1, 1], goes to the
learner, which predicts (a_L, ς_L); the demonstrator gives a_D or nothing; arbitration picks
the action a (Table 3.1, :mod:`backend.loop.arbitration`); the learner is updated with
(ŝ_t, a), both scaled, unless a came from the learner itself (never learn from itself, so
its confidence cannot feed on its own output) or from the default controller while
``learn_from_default`` is off (§3.3.2); a goes to the platform. Every tick yields a
:class:`Tick`: what SPEC §7 logs and what the session publishes.

One call does the whole tick::

    t = loop.tick(TickInput(action_seqs=(7, 8), demonstrator_seq=8))  # -> Tick

perceive → predict → arbitrate → step → learn → record, synchronous and pure (no asyncio,
web or database; the only clock read is the tick's ``wall_time``). The :class:`Tick` it
returns is frozen: it is the row the log stores (a :class:`Sample`, SPEC §7) plus what the
session needs to publish the next frame (the next perception, the reaction lag).

Human input does not travel in the call: a person's (or bot's) action reaches the loop
through its :class:`~backend.loop.HumanDemonstrator` when it arrives (``submit``, where it
is validated and acknowledged), and arbitration reads the latest one. :class:`TickInput`
carries the ids of what was taken in since the previous tick, so the tick's row says which
actions it saw (``info["action_seqs"]``, arrival order) and which one the demonstrator gave
(``info["demonstrator_seq"]``).

The same tick also comes in phases, for a service that moves the learner off its event
loop::

    p = loop.predict()          # learner half 1 (thread pool)
    d = loop.decide(p, inp)     # demonstrator + arbitration (cheap; where input arrives)
    loop.learn(d)               # learner half 2 (thread pool); may run alongside apply()
    t = loop.apply(d)           # platform step -> Tick

:meth:`DoggedLoop.tick` is exactly these four in order, and :meth:`DoggedLoop.run` ticks
headless as fast as the machine allows.

Frame ids count ticks of the whole session and keep counting across episodes (platform
resets), so ``tick`` is unique per session and can key the log.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.learners.base import LearnerHandle
from backend.loop.arbitration import DEFAULT_TAU, Arbitration, arbitrate
from backend.loop.default import DefaultController, platform_default
from backend.loop.demonstrator import Demonstration, Demonstrator, NullDemonstrator
from backend.protocol import Source
from backend.sim.platform import Platform


@dataclass(frozen=True, slots=True)
class TickInput:
    """What the session took in since the previous tick's arbitration (ids only; the
    actions themselves went to the demonstrator as they arrived, see module docstring).

    Attributes
    ----------
    action_seqs
        Client ``seq`` of every action message taken in (acknowledged), arrival order.
    demonstrator_seq
        ``seq`` of the human's latest accepted action: logged when this tick's
        demonstration is the human's.
    """

    action_seqs: tuple[int, ...] = ()
    demonstrator_seq: int | None = None


NO_INPUT = TickInput()


@dataclass(frozen=True, slots=True)
class Prediction:
    """The learner's half of a tick: its proposal for the perception of ``frame``.

    ``x`` is the perception scaled to [-1, 1]; ``y`` the learner's raw output in that scale;
    ``action`` the same in physical units, clipped to the actuation space.
    """

    frame: int
    perception: np.ndarray
    x: np.ndarray
    y: np.ndarray
    action: np.ndarray
    confidence: float


@dataclass(frozen=True, slots=True)
class Decision:
    """Arbitrated outcome of a tick, before the platform steps.

    ``reaction_lag`` is ``frame - demonstration.frame`` when this tick is the first to apply
    that demonstration (a newly received answer), else None; ``action_ids`` what goes into
    the row's ``info`` (``action_seqs``, ``demonstrator_seq``; None when there are none).
    """

    prediction: Prediction
    demonstration: Demonstration | None
    arbitration: Arbitration
    action: np.ndarray
    learn: bool
    reaction_lag: int | None = None
    action_ids: dict[str, Any] | None = None

    @property
    def frame(self) -> int:
        return self.prediction.frame


@dataclass(frozen=True, slots=True)
class Sample:
    """Everything logged about one tick (SPEC §7). Vectors are in physical units and, in
    the :class:`Tick` the loop returns, read-only.

    Attributes
    ----------
    tick
        Frame id of the perception acted on (session-wide tick counter).
    episode
        Episode index within the loop (0 after the first :meth:`DoggedLoop.reset`).
    nominal_time, wall_time
        ``tick * dt`` seconds, and the Unix time when the tick was applied.
    perception
        ŝ_t.
    demonstrator_action, demonstrator_frame
        a_D and the frame id it answered (None when the demonstrator gave nothing);
        ``tick - demonstrator_frame`` is the reaction lag in ticks.
    learner_action, learner_confidence
        a_L (clipped to the space) and ς_L.
    source, confidence
        Arbitration winner and its confidence (τ for the default controller).
    intervention, demonstration_requested
        See :class:`backend.loop.arbitration.Arbitration`.
    applied_action
        a, as sent to the platform (clipped to the space).
    learned
        Whether the learner was (or is being) updated with this tick's pair.
    sim_version, sim_state
        Platform version, and its snapshot taken before the step (every
        ``snapshot_every`` ticks, else None): restoring it reproduces ŝ_t, and stepping
        with ``applied_action`` reproduces the tick.
    info
        ``platform.info()`` after the step (events, score).
    """

    tick: int
    episode: int
    nominal_time: float
    wall_time: float
    perception: np.ndarray
    demonstrator_action: np.ndarray | None
    demonstrator_frame: int | None
    learner_action: np.ndarray
    learner_confidence: float
    source: Source
    confidence: float
    intervention: bool
    demonstration_requested: bool
    applied_action: np.ndarray
    learned: bool
    sim_version: str
    sim_state: dict[str, Any] | None = None
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def lag(self) -> int | None:
        """Ticks between the frame the demonstrator answered and the tick it was applied."""
        return None if self.demonstrator_frame is None else self.tick - self.demonstrator_frame


@dataclass(frozen=True, slots=True, kw_only=True)
class Tick(Sample):
    """Everything that happened in one tick: the logged row (every :class:`Sample` field,
    ``info`` holding the platform's events and score and the tick's action ids) plus what
    the session publishes and measures. Frozen; nobody mutates it after the loop made it
    (``info`` included: the session adds its own events to the frame, not to the row).

    Attributes
    ----------
    next_perception
        ŝ_{t+1}, the perception of frame ``tick + 1`` that the platform step produced.
    reaction_lag
        Set on the first tick that applies a newly received demonstration: ``tick`` minus
        the frame it answered (0: in time; more: that many frames late). None otherwise.
    """

    next_perception: np.ndarray
    reaction_lag: int | None = None

    @property
    def next_frame(self) -> int:
        """Frame id of :attr:`next_perception`."""
        return self.tick + 1

    @property
    def events(self) -> list[str]:
        """Platform events of the step (``info["events"]``)."""
        return self.info.get("events") or []

    @property
    def score(self) -> int:
        """Goals in this episode after the step (``info["score"]``, never negative)."""
        return max(int(self.info.get("score", 0) or 0), 0)


class DoggedLoop:
    """The Dogged Learning procedure over one platform, learner and demonstrator.

    Parameters
    ----------
    platform
        The robot; only its spaces' dimensions and bounds are used by the loop.
    learner
        Online learner with ``in_dim`` = perception dims and ``out_dim`` = actuation dims
        (in this process, or a :class:`~backend.sessions.learner_process.ProcessLearner`).
    demonstrator
        Source of demonstrations (default: :class:`NullDemonstrator`). May be swapped
        between ticks by assigning :attr:`demonstrator`.
    default
        Default controller (default: the platform's declared
        :meth:`~backend.sim.platform.Platform.default_action`, all-zero actuation unless
        the platform overrides it).
    tau
        Confidence limit below which the default controller acts (thesis: 0.1).
    learn_from_default
        Also learn from default-controller ticks (§3.3.2; off by default).
    snapshot_every
        Put a platform snapshot in every n-th sample (0: never).
    learning
        Update the learner (default). Off, the learner only predicts (a saved policy
        played as it is, or a session that only records demonstrations); arbitration and
        the log are unchanged, every sample has ``learned`` False.

    Examples
    --------
    >>> loop = DoggedLoop(platform, learner, HumanDemonstrator(platform.actuation_space))
    ... # doctest: +SKIP
    >>> loop.reset(seed=0); samples = loop.run(300)  # doctest: +SKIP
    """

    def __init__(
        self,
        platform: Platform,
        learner: LearnerHandle,
        demonstrator: Demonstrator | None = None,
        default: DefaultController | None = None,
        *,
        tau: float = DEFAULT_TAU,
        learn_from_default: bool = False,
        snapshot_every: int = 0,
        learning: bool = True,
    ) -> None:
        n_in, n_out = len(platform.perception_space), len(platform.actuation_space)
        if (learner.in_dim, learner.out_dim) != (n_in, n_out):
            raise ValueError(
                f"learner is {learner.in_dim}->{learner.out_dim} but the platform's spaces are "
                f"{n_in}->{n_out}"
            )
        if not (0.0 <= tau <= 1.0):
            raise ValueError(f"tau must be in [0, 1], got {tau}")
        if snapshot_every < 0:
            raise ValueError("snapshot_every must be >= 0")
        self.platform = platform
        self.learner = learner
        self.demonstrator: Demonstrator = demonstrator or NullDemonstrator()
        self.default: DefaultController = default or platform_default(platform)
        self.tau = float(tau)
        self.learn_from_default = bool(learn_from_default)
        self.snapshot_every = int(snapshot_every)
        self.learning = bool(learning)
        self.frame = 0
        self.episode = -1
        self.updates = 0
        self.perception: np.ndarray | None = None
        self._pending: Decision | None = None
        self._to_learn: Decision | None = None
        self._lag_frame = -1  # frame answered by the last demonstration given a lag

    # -- episodes ------------------------------------------------------------------------
    def reset(self, seed: int | None = None, start: Any = None) -> np.ndarray:
        """Start a new episode: reset the platform and the demonstrator (not the learner,
        whose learning is lifelong). Returns the first perception, frame :attr:`frame`."""
        if self._pending is not None:
            raise RuntimeError("a decided tick has not been applied yet")
        # Copies: a platform or controller may reuse its output buffer, a Sample must not.
        p = self.platform.perception_space.check(self.platform.reset(seed=seed, start=start)).copy()
        self.demonstrator.reset()
        self.perception = p
        self.episode += 1
        return p.copy()

    # -- the four phases -----------------------------------------------------------------
    def predict(self) -> Prediction:
        """Learner half 1: (a_L, ς_L) for the current perception."""
        if self.perception is None:
            raise RuntimeError("call reset() before ticking")
        if self._pending is not None:
            raise RuntimeError(f"frame {self.frame} is decided but not applied")
        if self._to_learn is not None:
            raise RuntimeError(f"frame {self._to_learn.frame} must be learned first")
        space_a = self.platform.actuation_space
        x = self.platform.perception_space.to_unit(self.perception)
        y, conf = self.learner.predict(x)
        y = np.asarray(y, dtype=float)
        if not (np.all(np.isfinite(y)) and np.isfinite(conf)):
            conf = 0.0  # a broken prediction must never take control
        return Prediction(
            frame=self.frame,
            perception=self.perception,
            x=x,
            y=y,
            action=space_a.clip(space_a.from_unit(y)),
            confidence=float(conf),
        )

    def decide(self, prediction: Prediction, action_in: TickInput = NO_INPUT) -> Decision:
        """Ask the demonstrator, arbitrate, and pick the action to apply; ``action_in``
        names what was taken in since the previous tick (see :class:`TickInput`)."""
        if prediction.frame != self.frame or self._pending is not None:
            raise RuntimeError(f"prediction for frame {prediction.frame}, loop at {self.frame}")
        space_a = self.platform.actuation_space
        demo = self.demonstrator.action(prediction.perception, self.frame)
        if demo is not None:
            demo = Demonstration(space_a.check(demo.action).copy(), demo.frame)
        arb = arbitrate(demo is not None, prediction.confidence, self.tau)
        if arb.source is Source.DEMONSTRATOR:
            assert demo is not None
            action = space_a.clip(demo.action)
        elif arb.source is Source.LEARNER:
            action = prediction.action
        else:
            action = space_a.clip(space_a.check(self.default.action(prediction.perception)))
        learn = self.learning and (
            arb.source is Source.DEMONSTRATOR
            or (arb.source is Source.DEFAULT and self.learn_from_default)
        )
        lag, ids = None, None
        if action_in.action_seqs:
            ids = {"action_seqs": list(action_in.action_seqs)}
        if demo is not None:
            if demo.frame != self._lag_frame:  # first application of this answer
                self._lag_frame = demo.frame
                lag = self.frame - demo.frame
            if action_in.demonstrator_seq is not None:
                ids = ids or {}
                ids["demonstrator_seq"] = action_in.demonstrator_seq
        decision = Decision(prediction, demo, arb, action, learn, lag, ids)
        self._pending = decision
        self._to_learn = decision if learn else None
        return decision

    def learn(self, decision: Decision) -> bool:
        """Learner half 2: update with (ŝ_t, a) if the decision calls for it.

        Returns whether an update took place. Safe to run concurrently with :meth:`apply`
        (they touch the learner and the platform respectively).
        """
        if not decision.learn:
            return False
        if decision is not self._to_learn:
            raise RuntimeError(f"frame {decision.frame} is not waiting to be learned")
        y = self.platform.actuation_space.to_unit(decision.action)
        try:
            self.learner.update(decision.prediction.x, y)
        finally:
            # A failed update is dropped, not retried: the loop must keep ticking.
            self._to_learn = None
        self.updates += 1
        return True

    def apply(self, decision: Decision) -> Tick:
        """Send the action to the platform, advance the frame, and return the tick."""
        if decision is not self._pending:
            raise RuntimeError(f"frame {decision.frame} is not the pending decision")
        snap = None
        if self.snapshot_every and decision.frame % self.snapshot_every == 0:
            snap = self.platform.snapshot()
        nxt = self.platform.perception_space.check(self.platform.step(decision.action)).copy()
        demo, arb, pred = decision.demonstration, decision.arbitration, decision.prediction
        # The Tick's vectors are read-only (its own copies, or arrays nobody else holds):
        # a frozen record whose arrays could be written in place would not be one.
        for v in (pred.perception, nxt, pred.action, decision.action):
            v.setflags(write=False)
        if demo is not None:
            demo.action.setflags(write=False)
        info = dict(self.platform.info())
        if decision.action_ids:
            info.update(decision.action_ids)
        out = Tick(
            tick=decision.frame,
            episode=self.episode,
            nominal_time=decision.frame * self.platform.dt,
            wall_time=time.time(),
            perception=pred.perception,
            demonstrator_action=None if demo is None else demo.action,
            demonstrator_frame=None if demo is None else demo.frame,
            learner_action=pred.action,
            learner_confidence=arb.learner_confidence,
            source=arb.source,
            confidence=arb.confidence,
            intervention=arb.intervention,
            demonstration_requested=arb.demonstration_requested,
            applied_action=decision.action,
            learned=decision.learn,
            sim_version=str(self.platform.version),
            sim_state=snap,
            info=info,
            next_perception=nxt,
            reaction_lag=decision.reaction_lag,
        )
        self.perception = nxt
        self.frame += 1
        self._pending = None
        return out

    # -- conveniences --------------------------------------------------------------------
    # -- the tick as one call ------------------------------------------------------------
    def tick(self, action_in: TickInput = NO_INPUT) -> Tick:
        """One full step of Algorithm 3.1: perceive, predict, arbitrate, learn, step,
        record. Raises whatever the learner, demonstrator or platform raised."""
        decision = self.decide(self.predict(), action_in)
        self.learn(decision)
        return self.apply(decision)

    def run(self, n_ticks: int, on_sample: Callable[[Tick], None] | None = None) -> list[Tick]:
        """Tick ``n_ticks`` times headless (no clock: as fast as possible).

        Parameters
        ----------
        n_ticks
            Number of ticks.
        on_sample
            Called with each tick as it is produced (e.g. a writer's ``add``).
        """
        if n_ticks < 0:
            raise ValueError("n_ticks must be >= 0")
        out = []
        for _ in range(n_ticks):
            s = self.tick()
            if on_sample is not None:
                on_sample(s)
            out.append(s)
        return out
