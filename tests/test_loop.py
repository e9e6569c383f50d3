"""The Dogged Learning loop: Table 3.1, never learning from itself, the default controller
option, HGC, mixed initiative, synchrony fields and headless running."""

from __future__ import annotations

import asyncio
import itertools
import math
import time
from typing import Any

import numpy as np
import pytest

from backend.learners.base import Learner, LearnerConfig
from backend.loop import (
    ControllerDemonstrator,
    ControlMode,
    Demonstration,
    Demonstrator,
    DoggedLoop,
    HumanDemonstrator,
    HumanGatedController,
    NullDemonstrator,
    Source,
    ZeroController,
    arbitrate,
)
from backend.sim.platform import Platform
from backend.sim.spaces import Dim, Space, SpaceError

TAU = 0.1


# -- a tiny platform and two tiny learners -------------------------------------------------
class LinePlatform(Platform):
    """A point on a line: perception = position in [-2, 2] (noisy), action = velocity and a
    second dimension whose range [1, 3] excludes 0 (to see the default's clipping)."""

    name = "line"
    version = "test-1"
    perception_space = Space([Dim("x", -2.0, 2.0)])
    actuation_space = Space([Dim("v", -1.0, 1.0), Dim("gain", 1.0, 3.0)])

    def reset(self, seed: int | None = None, start: Any = None) -> np.ndarray:
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        self.tick = 0
        self.x = float(start) if start is not None else float(self.np_random.uniform(-1, 1))
        return self._perceive()

    def _perceive(self) -> np.ndarray:
        return np.array([np.clip(self.x + 0.01 * self.np_random.standard_normal(), -2, 2)])

    def step(self, action: np.ndarray) -> np.ndarray:
        a = self.actuation_space.clip(action)
        self.x = float(np.clip(self.x + a[0] * self.dt * (a[1] - 1.0), -2.0, 2.0))
        self.tick += 1
        return self._perceive()

    def snapshot(self) -> dict[str, Any]:
        return {"x": self.x, "tick": self.tick, "rng": self.np_random.bit_generator.state}

    def restore(self, state: dict[str, Any]) -> None:
        self.x, self.tick = state["x"], state["tick"]
        self.np_random = np.random.default_rng()
        self.np_random.bit_generator.state = state["rng"]

    def info(self) -> dict[str, Any]:
        return {"tick": self.tick, "events": ["wall"] if abs(self.x) >= 2.0 else []}


class FixedConfig(LearnerConfig):
    confidence: float = 0.5


class FixedLearner(Learner):
    """Always predicts +0.5 (unit scale) with a fixed confidence; counts updates."""

    kind = "test-fixed"
    Config = FixedConfig

    def reset(self) -> None:
        self.seen_: list[tuple[np.ndarray, np.ndarray]] = []

    def _update(self, x: np.ndarray, y: np.ndarray) -> None:
        self.seen_.append((x, y))

    def _predict(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        return np.full(self.out_dim, 0.5), self.config.confidence

    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return {}, {}

    def _set_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        pass

    def introspect(self) -> dict[str, Any]:
        return {"points_seen": self.n_seen_, "memory_bytes": 0}


class NNConfig(LearnerConfig):
    width: float = 0.05


class NearestLearner(Learner):
    """Nearest neighbour memory: confidence exp(-d/width) to the closest stored input."""

    kind = "test-nn"
    Config = NNConfig

    def reset(self) -> None:
        self.X_: list[np.ndarray] = []
        self.Y_: list[np.ndarray] = []

    def _update(self, x: np.ndarray, y: np.ndarray) -> None:
        self.X_.append(x)
        self.Y_.append(y)

    def _predict(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        if not self.X_:
            return np.zeros(self.out_dim), 0.0
        d = np.linalg.norm(np.asarray(self.X_) - x, axis=1)
        i = int(np.argmin(d))
        return self.Y_[i], math.exp(-d[i] / self.config.width)

    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return {}, {"X": np.asarray(self.X_), "Y": np.asarray(self.Y_)}

    def _set_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self.X_, self.Y_ = list(arrays["X"]), list(arrays["Y"])

    def introspect(self) -> dict[str, Any]:
        return {"points_seen": self.n_seen_, "memory_bytes": 0}


class Chaser:
    """Hand-coded controller: drive towards x = 0.5; counts resets and calls."""

    def __init__(self) -> None:
        self.resets = 0
        self.calls = 0

    def reset(self) -> None:
        self.resets += 1

    def act(self, perception: np.ndarray) -> np.ndarray:
        self.calls += 1
        return np.array([float(np.clip(0.5 - perception[0], -1, 1)), 3.0])


def make_loop(
    learner: Learner | None = None,
    demonstrator: Demonstrator | None = None,
    *,
    start: float = 0.0,
    **kw: Any,
) -> DoggedLoop:
    platform = LinePlatform()
    learner = learner if learner is not None else FixedLearner(1, 2)
    loop = DoggedLoop(platform, learner, demonstrator, tau=TAU, **kw)
    loop.reset(seed=1, start=start)
    return loop


# -- arbitration (pure) -------------------------------------------------------------------
@pytest.mark.parametrize(
    ("present", "conf", "source", "requested", "intervention"),
    [
        (True, 0.9, Source.DEMONSTRATOR, False, True),  # confident learner, user commands
        (True, 0.05, Source.DEMONSTRATOR, False, False),  # unsure learner, user teaches
        (False, 0.9, Source.LEARNER, False, False),  # autonomy
        (False, 0.05, Source.DEFAULT, True, False),  # nobody: demonstration requested
    ],
)
def test_arbitrate_table_3_1(present, conf, source, requested, intervention):
    a = arbitrate(present, conf, TAU)
    assert a.source is source
    assert a.demonstration_requested is requested
    assert a.intervention is intervention
    expected_conf = {Source.DEMONSTRATOR: 1.0, Source.LEARNER: conf, Source.DEFAULT: TAU}
    assert a.confidence == pytest.approx(expected_conf[source])
    assert a.learner_confidence == pytest.approx(conf)


def test_arbitrate_edges():
    assert arbitrate(False, TAU, TAU).source is Source.LEARNER  # "ς < τ" -> default only below
    assert arbitrate(False, math.nextafter(TAU, 0), TAU).source is Source.DEFAULT
    assert arbitrate(True, 1.0, TAU).source is Source.DEMONSTRATOR  # the user wins ties
    assert arbitrate(False, float("nan"), TAU).source is Source.DEFAULT
    assert arbitrate(False, float("inf"), TAU).learner_confidence == 0.0
    assert arbitrate(False, 7.0, TAU).learner_confidence == 1.0
    assert arbitrate(False, 0.0, 0.0).source is Source.LEARNER  # absent user cannot win at τ=0
    with pytest.raises(ValueError):
        arbitrate(True, 0.5, 1.5)


# -- the loop: the four cells of Table 3.1 ------------------------------------------------
@pytest.mark.parametrize("present", [True, False])
@pytest.mark.parametrize("conf", [0.9, 0.05])
def test_loop_table_3_1_cells(present, conf):
    chaser = Chaser()
    demo = ControllerDemonstrator(chaser) if present else NullDemonstrator()
    learner = FixedLearner(1, 2, FixedConfig(confidence=conf))
    loop = make_loop(learner, demo, start=-1.0)
    s = loop.tick()
    space = loop.platform.actuation_space
    if present:
        assert s.source is Source.DEMONSTRATOR
        np.testing.assert_allclose(s.applied_action, [1.0, 3.0])  # chaser at x≈-1
        np.testing.assert_allclose(s.demonstrator_action, s.applied_action)
        assert s.demonstrator_frame == s.tick == 0 and s.lag == 0
        assert s.learned and learner.n_seen_ == 1
        # the learner is taught in the [-1, 1] scale, perception and action alike
        x, y = learner.seen_[0]
        np.testing.assert_allclose(x, loop.platform.perception_space.to_unit(s.perception))
        np.testing.assert_allclose(y, space.to_unit(s.applied_action))
        assert s.intervention is (conf >= TAU)
        assert not s.demonstration_requested
    elif conf >= TAU:
        assert s.source is Source.LEARNER
        np.testing.assert_allclose(s.applied_action, space.from_unit(np.full(2, 0.5)))
        np.testing.assert_allclose(s.learner_action, s.applied_action)
        assert not s.learned and learner.n_seen_ == 0
        assert s.demonstrator_action is None and s.demonstrator_frame is None
    else:
        assert s.source is Source.DEFAULT and s.demonstration_requested
        # zeros in physical units, clipped into the space: gain's range is [1, 3]
        np.testing.assert_allclose(s.applied_action, [0.0, 1.0])
        assert s.confidence == TAU
        assert not s.learned and learner.n_seen_ == 0
    assert s.learner_confidence == pytest.approx(conf)


def test_never_learns_from_itself():
    """Taught by an HCC, the learner takes over; its update count then stays put."""
    learner = NearestLearner(1, 2)
    chaser = Chaser()
    loop = make_loop(learner, HumanGatedController(chaser, enabled=True), start=-1.0)
    taught = loop.run(90)
    assert all(s.source is Source.DEMONSTRATOR for s in taught)
    assert learner.n_seen_ == 90 == loop.updates
    loop.demonstrator.set_enabled(False)
    loop.reset(seed=2, start=-1.0)  # replay the same start: the learner has seen it
    autonomous = loop.run(60)
    own = [s for s in autonomous if s.source is Source.LEARNER]
    assert len(own) >= 30  # the test is not vacuous: the learner did take control
    assert all(not s.learned for s in own)
    assert learner.n_seen_ == 90 == loop.updates
    # ... and what it does is what it was shown: it drives towards 0.5 like the chaser did
    assert own[0].applied_action[0] > 0.5


def test_default_controller_learning_off_by_default_and_on_when_enabled():
    learner = NearestLearner(1, 2)
    loop = make_loop(learner, NullDemonstrator())
    samples = loop.run(20)
    assert all(s.source is Source.DEFAULT and not s.learned for s in samples)
    assert learner.n_seen_ == 0

    learner = NearestLearner(1, 2)
    loop = make_loop(learner, NullDemonstrator(), learn_from_default=True)
    first = loop.tick()
    assert first.source is Source.DEFAULT and first.learned and learner.n_seen_ == 1
    rest = loop.run(10)
    # the bias of §3.3.2: having mimicked the default, the learner now acts like it
    assert any(s.source is Source.LEARNER for s in rest)
    for s in rest:
        np.testing.assert_allclose(s.applied_action, [0.0, 1.0])
        assert s.learned is (s.source is Source.DEFAULT)
    assert learner.n_seen_ == 1 + sum(s.source is Source.DEFAULT for s in rest)


def test_custom_default_controller_and_platform_default():
    unsure = FixedLearner(1, 2, FixedConfig(confidence=0.0))
    custom = ZeroController(Space([Dim("a", -1, 1), Dim("b", 2, 4)]))
    np.testing.assert_allclose(make_loop(unsure, default=custom).tick().applied_action, [0, 2])

    class OwnDefault(LinePlatform):
        def default_action(self, perception: np.ndarray) -> np.ndarray:
            return np.array([-perception[0], 2.0])

    p = OwnDefault()
    loop = DoggedLoop(p, FixedLearner(1, 2, FixedConfig(confidence=0.0)))
    loop.reset(seed=0, start=0.5)
    s = loop.tick()
    assert s.source is Source.DEFAULT
    np.testing.assert_allclose(s.applied_action, [-s.perception[0], 2.0])


# -- HGC and mixed initiative -------------------------------------------------------------
def test_human_gated_controller_on_off():
    chaser = Chaser()
    hgc = HumanGatedController(chaser)
    learner = FixedLearner(1, 2, FixedConfig(confidence=0.0))
    loop = make_loop(learner, hgc)
    resets_after_loop_reset = chaser.resets
    off = loop.run(5)
    assert [s.source for s in off] == [Source.DEFAULT] * 5 and chaser.calls == 0
    assert hgc.toggle() is True
    assert chaser.resets == resets_after_loop_reset + 1  # switched on: starts afresh
    on = loop.run(5)
    assert all(s.source is Source.DEMONSTRATOR and s.learned for s in on)
    assert chaser.calls == 5 and learner.n_seen_ == 5
    hgc.set_enabled(True)  # already on: no second reset
    assert chaser.resets == resets_after_loop_reset + 1
    hgc.set_enabled(False)
    assert loop.tick().source is Source.DEFAULT and learner.n_seen_ == 5


def test_mixed_initiative_hold_release_and_lag():
    space = LinePlatform.actuation_space
    human = HumanDemonstrator(space)
    learner = FixedLearner(1, 2, FixedConfig(confidence=0.8))
    loop = make_loop(learner, human)
    assert loop.tick().source is Source.LEARNER  # nothing received yet
    assert human.submit(np.array([-0.4, 2.0]), frame=1, mode=ControlMode.HOLD)
    s1 = loop.tick()  # applied at tick 1, answers frame 1
    s2 = loop.tick()  # still held at tick 2: same action, same answered frame
    for s in (s1, s2):
        assert s.source is Source.DEMONSTRATOR and s.intervention and s.learned
        np.testing.assert_allclose(s.applied_action, [-0.4, 2.0])
        assert s.demonstrator_frame == 1
    assert (s1.lag, s2.lag) == (0, 1)
    # out-of-order arrival of an older frame is ignored
    assert human.submit(np.array([0.9, 2.0]), frame=3)
    assert not human.submit(np.array([0.1, 2.0]), frame=2)
    assert loop.tick().demonstrator_frame == 3
    # release: the user watches, the confident learner drives and is not taught
    n = learner.n_seen_
    assert human.submit(np.array([0.9, 2.0]), frame=4, mode=ControlMode.RELEASE)
    watched = loop.run(3)
    assert all(s.source is Source.LEARNER and not s.learned for s in watched)
    assert learner.n_seen_ == n
    # hold with a null action = no input this tick
    human.submit(None, frame=7, mode=ControlMode.HOLD)
    assert loop.tick().source is Source.LEARNER
    # connection lost
    human.submit(np.array([0.2, 2.0]), frame=8)
    human.release()
    assert loop.tick().source is Source.LEARNER


def test_human_bad_input_changes_nothing_and_stale_input_expires():
    human = HumanDemonstrator(LinePlatform.actuation_space, max_age=2)
    assert human.submit(np.array([0.3, 2.0]), frame=5)
    for bad in ([0.3], [float("nan"), 2.0], [0.3, 9.0]):
        with pytest.raises(SpaceError):
            human.submit(np.array(bad), frame=6)
    with pytest.raises(ValueError):
        human.submit(np.array([0.3, 2.0]), frame=-1)
    d = human.action(np.zeros(1), frame=7)
    assert d is not None and d.frame == 5 and human.mode is ControlMode.HOLD
    np.testing.assert_allclose(d.action, [0.3, 2.0])
    assert human.action(np.zeros(1), frame=8) is None  # older than max_age frames


# -- sample contents, snapshots, episodes, phases ------------------------------------------
def test_sample_fields_snapshot_replay_and_episodes():
    loop = make_loop(None, ControllerDemonstrator(Chaser()), start=-1.5, snapshot_every=4)
    samples = loop.run(12)
    assert [s.tick for s in samples] == list(range(12))
    assert all(s.nominal_time == pytest.approx(s.tick / 30) for s in samples)
    assert all(s.sim_version == "test-1" and s.episode == 0 for s in samples)
    assert [s.sim_state is not None for s in samples] == [t % 4 == 0 for t in range(12)]
    assert samples[-1].wall_time >= samples[0].wall_time
    # restoring tick 4's snapshot and applying its action reproduces ticks 4..7 exactly
    p = LinePlatform()
    p.restore(samples[4].sim_state)
    for s, nxt in itertools.pairwise(samples[4:9]):
        np.testing.assert_array_equal(p.step(s.applied_action), nxt.perception)
    # a new episode keeps the session-wide tick counter
    loop.reset(seed=3)
    s = loop.tick()
    assert (s.tick, s.episode) == (12, 1)


def test_split_phases_and_their_order():
    loop = DoggedLoop(LinePlatform(), FixedLearner(1, 2))
    with pytest.raises(RuntimeError):
        loop.predict()  # no reset yet
    loop.reset(seed=0, start=0.0)
    loop.demonstrator = ControllerDemonstrator(Chaser())
    pred = loop.predict()
    decision = loop.decide(pred)
    with pytest.raises(RuntimeError):
        loop.decide(pred)  # already decided
    sample = loop.apply(decision)  # the service may step before the update lands ...
    with pytest.raises(RuntimeError):
        loop.predict()  # ... but the next prediction waits for it
    assert loop.learn(decision) and loop.learner.n_seen_ == 1
    with pytest.raises(RuntimeError):
        loop.learn(decision)  # exactly once
    with pytest.raises(RuntimeError):
        loop.apply(decision)
    assert sample.learned and loop.frame == 1
    assert loop.tick().tick == 1


def test_bad_demonstrator_action_raises_and_leaves_the_loop_usable():
    class Broken(Demonstrator):
        kind = "broken"

        def action(self, perception: np.ndarray, frame: int) -> Demonstration | None:
            return Demonstration(np.array([1.0]), frame)

    loop = make_loop(None, Broken())
    with pytest.raises(SpaceError):
        loop.tick()
    loop.demonstrator = NullDemonstrator()
    assert loop.tick().tick == 0


def test_learner_with_wrong_dimensions_is_refused():
    with pytest.raises(ValueError, match="learner is 2->2"):
        DoggedLoop(LinePlatform(), FixedLearner(2, 2))


def test_headless_run_never_waits_on_a_clock(monkeypatch):
    """run() ticks back to back: no sleep, no event loop; nominal time is tick / 30."""

    def forbidden(*_a: Any, **_k: Any) -> None:
        raise AssertionError("the headless loop must not wait")

    monkeypatch.setattr(time, "sleep", forbidden)
    monkeypatch.setattr(asyncio, "sleep", forbidden)
    learner = NearestLearner(1, 2)
    loop = make_loop(learner, HumanGatedController(Chaser(), enabled=True), start=-1.0)
    seen = []
    samples = loop.run(900, on_sample=seen.append)  # 30 s of simulated time
    assert len(samples) == 900 and seen == samples
    assert samples[-1].nominal_time == pytest.approx(899 / 30)
    # the chaser drove the point to its goal
    assert abs(samples[-1].perception[0] - 0.5) < 0.1


def test_sogp_taught_in_the_loop_takes_over_and_does_what_it_was_shown():
    """Integration with a real learner: SOGP (thesis settings) learns the chaser's policy
    through the loop, then drives alone, with confidence, to the same place."""
    # AIBO-free on purpose: LinePlatform keeps this about the loop, not the simulator.
    from backend.learners.sogp import SOGP

    learner = SOGP(1, 2)
    hgc = HumanGatedController(Chaser(), enabled=True)
    loop = make_loop(learner, hgc, start=-1.5)
    for start in (-1.5, 1.5, -0.5):
        loop.reset(seed=4, start=start)
        loop.run(120)
    taught = learner.n_seen_
    assert taught == 360
    hgc.set_enabled(False)
    loop.reset(seed=5, start=-1.2)
    alone = loop.run(150)
    share = np.mean([s.source is Source.LEARNER for s in alone])
    assert share > 0.9 and learner.n_seen_ == taught
    assert abs(alone[-1].perception[0] - 0.5) < 0.15
    # far from anything it was shown it is unsure, and asks for a demonstration
    loop.reset(seed=6, start=-1.95)
    s = loop.tick()
    assert s.source is Source.DEFAULT and s.demonstration_requested


def test_virtual_platform_function_taught_through_the_loop():
    """The thesis' virtual 1-D platform (§3.4.1): a scripted teacher answers sin(πx) for
    300 ticks, then SOGP answers alone, close to the function it was taught."""
    from backend.learners.sogp import SOGP
    from backend.sim.virtual import VirtualPlatform

    class Sine:
        def reset(self) -> None:
            pass

        def act(self, perception: np.ndarray) -> np.ndarray:
            return np.array([math.sin(math.pi * perception[0])])

    loop = DoggedLoop(VirtualPlatform(), SOGP(1, 1), ControllerDemonstrator(Sine()), tau=TAU)
    loop.reset(seed=0)
    loop.run(300)
    loop.demonstrator = NullDemonstrator()
    alone = loop.run(200)
    assert np.mean([s.source is Source.LEARNER for s in alone]) > 0.95
    err = [abs(s.applied_action[0] - math.sin(math.pi * s.perception[0])) for s in alone]
    assert float(np.mean(err)) < 0.05
    assert loop.learner.n_seen_ == 300


def test_samples_own_their_vectors_even_if_the_platform_reuses_a_buffer():
    class Reusing(LinePlatform):
        buf = np.zeros(1)

        def _perceive(self) -> np.ndarray:
            self.buf[0] = self.x  # the same array object every tick
            return self.buf

    loop = DoggedLoop(Reusing(), FixedLearner(1, 2), ControllerDemonstrator(Chaser()))
    loop.reset(seed=0, start=-1.0)
    samples = loop.run(5)
    xs = [s.perception[0] for s in samples]
    assert len(set(xs)) == 5 and xs == sorted(xs)  # distinct, increasing towards 0.5
