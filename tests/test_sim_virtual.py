import numpy as np
import pytest

from backend.sim.virtual import TARGETS, VirtualPlatform


def test_presents_seeded_values_in_range_and_records_answers():
    p = VirtualPlatform(low=0.0, high=1.0)
    xs = [p.reset(seed=0)[0]]
    rng = np.random.default_rng(1)
    pairs = []
    for _ in range(500):
        x = xs[-1]
        y = TARGETS["sqrt_multimap"](x, rng)
        xs.append(p.step(np.array([y]))[0])
        info = p.info()
        assert info["answered_x"] == x and info["answer"] == pytest.approx(y)
        pairs.append((x, y))
    xs = np.array(xs)
    assert xs.min() >= 0.0 and xs.max() <= 1.0 and len(np.unique(xs)) > 400
    pairs = np.array(pairs)
    # Both branches of ±√x are present and every answer lies on one of them.
    np.testing.assert_allclose(np.abs(pairs[:, 1]), np.sqrt(pairs[:, 0]))
    assert (pairs[:, 1] > 0).sum() > 150 and (pairs[:, 1] < 0).sum() > 150


def test_hold_and_sweep_modes():
    p = VirtualPlatform(hold_ticks=5)
    xs = [p.reset(seed=2)[0]] + [p.step(np.zeros(1))[0] for _ in range(14)]
    assert len(set(xs[0:5])) == 1 and len(set(xs[5:10])) == 1 and xs[4] != xs[5]
    q = VirtualPlatform(mode="sweep", low=-1.0, high=1.0, period_ticks=10)
    ys = [q.reset(seed=0)[0]] + [q.step(np.zeros(1))[0] for _ in range(10)]
    assert ys[0] == -1.0 and ys[5] == 1.0 and ys[10] == -1.0
    with pytest.raises(ValueError):
        VirtualPlatform(mode="spiral")
    with pytest.raises(ValueError):
        VirtualPlatform(low=0.5, high=0.2)


def test_answers_are_clipped_and_start_value_checked():
    p = VirtualPlatform()
    p.reset(seed=0, start=0.25)
    p.step(np.array([3.0]))
    assert p.info()["answer"] == 1.0 and p.info()["answered_x"] == 0.25
    with pytest.raises(ValueError):
        p.reset(start=2.0)
