"""One conformance check run over every platform (in the spirit of Gymnasium's check_env)."""

import copy
import json
import math
from collections.abc import Callable

import numpy as np
import pytest

from backend.sim.aibo import AiboConfig, AiboSoccer
from backend.sim.field import Start
from backend.sim.platform import Platform
from backend.sim.smurv import SmurvConfig, SmurvSoccer
from backend.sim.spaces import SpaceError
from backend.sim.virtual import VirtualPlatform

NOISY = AiboConfig(
    perception_noise=0.03,
    miss_rate=0.05,
    motor_noise=0.01,
    placement_noise=0.1,
    heading_noise=0.1,
    walk_noise=0.1,
    kick_noise=0.05,
)
DUEL = Start(
    robot_x=-0.6,
    ball_x=0.0,
    ball_y=0.1,
    other_x=0.6,
    other_y=0.0,
    other_heading=math.pi,
    other_role="shooter",
)

PLATFORMS: dict[str, tuple[Callable[[], Platform], object]] = {
    "aibo": (AiboSoccer, None),
    "aibo_noisy": (lambda: AiboSoccer(NOISY), Start(robot_x=-0.4, ball_x=0.0)),
    "aibo_two_robots": (lambda: AiboSoccer(NOISY), DUEL),
    "aibo_corner": (
        lambda: AiboSoccer(NOISY),
        Start(robot_x=2.6, robot_y=1.6, robot_heading=0.6, ball_x=2.85, ball_y=1.8),
    ),
    "smurv": (SmurvSoccer, Start(robot_x=-0.6, ball_x=0.0)),
    "smurv_noisy": (
        lambda: SmurvSoccer(SmurvConfig(perception_noise=0.02, placement_noise=0.1)),
        Start(robot_x=2.5, robot_y=1.5, ball_x=2.8, ball_y=1.7),
    ),
    "virtual": (VirtualPlatform, None),
    "virtual_sweep": (lambda: VirtualPlatform(mode="sweep", low=0.0, period_ticks=40), None),
}


def _policy(p: Platform, rng: np.random.Generator, t: int) -> np.ndarray:
    """Random actions held for a few ticks, biased forward so bodies touch each other."""
    space = p.actuation_space
    a = space.sample(rng)
    if t % 40 < 25:
        a[0] = space.high[0]  # walk into whatever is ahead: contacts, pushes, kicks
    return a


def _drive(p: Platform, seed: int, n: int, t0: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = []
    for t in range(t0, t0 + n):
        a = _policy(p, rng, t)
        if isinstance(p, AiboSoccer) and p.other is not None:
            p.set_other_action(_policy(p, rng, t + 7))
        out.append(p.step(a))
    return np.array(out)


@pytest.fixture(params=sorted(PLATFORMS))
def make(request):
    factory, start = PLATFORMS[request.param]
    return lambda: factory(), start


def test_perceptions_inside_their_space(make):
    factory, start = make
    p = factory()
    s = p.reset(seed=1, start=start)
    assert p.perception_space.contains(s)
    traj = _drive(p, 1, 300)
    assert all(p.perception_space.contains(s) for s in traj)
    assert p.info()["tick"] == 300
    unit = p.perception_space.to_unit(traj)
    assert np.all(unit >= -1 - 1e-9) and np.all(unit <= 1 + 1e-9)


def test_seed_determinism(make):
    factory, start = make
    a, b = factory(), factory()
    np.testing.assert_array_equal(a.reset(seed=5, start=start), b.reset(seed=5, start=start))
    np.testing.assert_array_equal(_drive(a, 2, 300), _drive(b, 2, 300))
    c = factory()
    c.reset(seed=6, start=start)
    # A different seed gives a different run on noisy platforms; equal runs are allowed on
    # noise-free ones only.
    if getattr(c.config, "placement_noise", 0) > 0 or getattr(c.config, "mode", "") == "uniform":
        assert not np.array_equal(_drive(c, 2, 50), _drive(a, 2, 50))


def test_snapshot_restore_round_trip(make):
    factory, start = make
    p = factory()
    p.reset(seed=3, start=start)
    _drive(p, 3, 200)
    snap = json.loads(json.dumps(p.snapshot()))  # must survive JSON
    later = _drive(p, 4, 300, t0=200)
    q = factory()
    q.reset(seed=99)
    q.restore(snap)
    assert q.snapshot() == snap
    np.testing.assert_array_equal(_drive(q, 4, 300, t0=200), later)


def test_copy_is_independent(make):
    factory, start = make
    p = factory()
    p.reset(seed=4, start=start)
    _drive(p, 5, 100)
    c = p.copy()
    d = copy.deepcopy(p)
    ref = _drive(p, 6, 150)
    np.testing.assert_array_equal(_drive(c, 6, 150), ref)
    np.testing.assert_array_equal(_drive(d, 6, 150), ref)
    # Stepping the copy further leaves the original where it was.
    before = p.snapshot()
    _drive(c, 7, 30)
    assert p.snapshot() == before


def test_bad_actions_rejected_and_out_of_range_clipped(make):
    factory, start = make
    p = factory()
    p.reset(seed=0, start=start)
    before = p.snapshot()
    n = len(p.actuation_space)
    for bad in (np.zeros(n + 1), np.full(n, np.nan), np.full(n, np.inf), np.zeros((1, n))):
        with pytest.raises(SpaceError):
            p.step(bad)
    assert p.snapshot() == before
    q = factory()
    q.reset(seed=0, start=start)
    big = p.actuation_space.high * 10
    np.testing.assert_array_equal(p.step(big), q.step(p.actuation_space.high))


def test_malformed_snapshot_rejected_without_change(make):
    factory, start = make
    p = factory()
    p.reset(seed=0, start=start)
    _drive(p, 8, 20)
    before = p.snapshot()
    good = json.loads(json.dumps(before))
    for bad in (
        {**good, "platform": "elsewhere"},
        {k: v for k, v in good.items() if k != "rng"},
        {**good, "rng": {"bit_generator": "MT19937", "state": {}}},
        {**good, "tick": "soon"},
    ):
        with pytest.raises((ValueError, KeyError, TypeError)):
            p.restore(bad)
        assert p.snapshot() == before
