"""The temporal ROGER (backend/learners/roger_temporal.py, issue 20 item 1): it is given no
labels, learns persistent experts and the transitions between them from the order of the
pairs alone, predicts along a coherent expert sequence, follows the teacher's subtask, keeps
its tick within bound, and saves and loads like every learner."""

from __future__ import annotations

import inspect
import time
from pathlib import Path

import numpy as np

from backend.learners.base import Learner, LearnerHandle
from backend.learners.registry import kinds, learner_class, load_learner
from backend.learners.roger import ROGER
from backend.learners.roger_temporal import ROGERTemporal, ROGERTemporalConfig
from bench import roger_experts

LIVE_TICK_MS = 1000.0 / 30.0


def _runs(n: int = 600, run: int = 40, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two behaviours over the same inputs, taken in runs (a demonstrator repeating a
    subtask, then switching): y = ±0.6 + 0.3 x. The run index is for the test only."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (n, 1))
    which = (np.arange(n) // run) % 2
    y = np.where(which[:, None] == 0, 0.6, -0.6) + 0.3 * x + 0.03 * rng.normal(size=(n, 1))
    return x, y, which


def _trained(**cfg: float) -> ROGERTemporal:
    x, y, _ = _runs()
    m = ROGERTemporal(1, 1, ROGERTemporalConfig(w=0.5, noise=0.01, **cfg), seed=0)
    m.update_many(x, y)
    return m


def test_registered_with_its_declared_abilities() -> None:
    assert "roger_temporal" in kinds() and learner_class("roger_temporal") is ROGERTemporal
    assert issubclass(ROGERTemporal, ROGER) and ROGERTemporal.temporal
    assert not ROGER.temporal and not LearnerHandle.temporal  # the default: order-free


def test_it_is_never_given_a_label() -> None:
    """The interface has no place for a subtask: pairs in, predictions out."""
    for name in ("update", "predict", "update_many", "predict_many"):
        params = list(inspect.signature(getattr(ROGERTemporal, name)).parameters)
        assert params in (["self", "x", "y"], ["self", "x"], ["self", "X", "Y"], ["self", "X"])
    assert ROGERTemporal.update is Learner.update  # the one learner interface
    fields = set(ROGERTemporalConfig.model_fields)
    assert not {f for f in fields if any(w in f for w in ("label", "subtask", "state"))}


def test_learns_two_persistent_experts_and_the_switches_between_them() -> None:
    m = _trained()
    lineages, T = m.transition_matrix()
    assert len(lineages) == 2
    assert np.all(np.diag(T) > 0.9)  # an expert persists for a run ...
    assert np.all(T[~np.eye(2, dtype=bool)] > 0.005)  # ... and hands over to the other
    assert m.introspect()["transitions"] >= 10  # 15 switches in the stream (some absorbed)


def _overlapping(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Two behaviours in runs, on input ranges that overlap in the middle (an aliased
    zone): A (y = 0.6 + 0.3x) on [-1, 0.4], B (y = -0.6 + 0.3x) on [-0.4, 1]."""
    rng = np.random.default_rng(seed)
    which = (np.arange(800) // 40) % 2
    x = np.where(which == 0, rng.uniform(-1, 0.4, 800), rng.uniform(-0.4, 1, 800))[:, None]
    y = np.where(which[:, None] == 0, 0.6, -0.6) + 0.3 * x + 0.03 * rng.normal(size=(800, 1))
    return x, y


def test_switch_confidence_adds_what_each_expert_knows_at_the_input() -> None:
    """``switch_confidence`` c adds ``c · D/2 · log(σ²_prior / σ²_k(x))`` to each expert's
    score in the Viterbi step, nothing else: the same training (it is a prediction
    setting), the step's log-odds moved by exactly c times the experts' difference in
    knowledge, towards the expert whose SOGP has seen inputs like ``x``."""
    x, y = _overlapping()
    plain = ROGERTemporal(
        1, 1, ROGERTemporalConfig(w=0.5, noise=0.01, switch_confidence=0.0), seed=0
    )
    sure = ROGERTemporal(
        1, 1, ROGERTemporalConfig(w=0.5, noise=0.01, switch_confidence=2.0), seed=0
    )
    plain.update_many(x, y)
    sure.update_many(x, y)
    p, q = (m.particles_[m.best_particle()] for m in (plain, sure))
    assert [e.n for e in p.experts] == [e.n for e in q.experts] and len(p.experts) == 2
    for at in (-0.9, 0.9):  # only one behaviour was shown there
        xv = np.array([at])
        for m in (plain, sure):
            m.begin_episode()
        base, _ = plain._viterbi_step(xv, p)
        moved, _ = sure._viterbi_step(xv, q)
        know = sure._knowledge(xv, q, np.zeros(2))
        shown = 0.3 * at + (0.6 if at < 0 else -0.6)  # A left, B right
        holder = int(
            np.argmin([abs(float(e.gp.predict_mean_var(xv)[0][0]) - shown) for e in q.experts])
        )
        assert np.all(know >= 0) and know[holder] > know[1 - holder] + 1.0, know
        shift = np.log(moved[0] / moved[1]) - np.log(base[0] / base[1])
        assert abs(shift - 2.0 * (know[0] - know[1])) < 1e-6
        assert moved[holder] > base[holder]
    assert plain.predict([0.0])[0].shape == (1,)  # off at 0: the plain step


def test_prediction_follows_a_coherent_expert_sequence() -> None:
    """A sweep across the aliased zone: the temporal learner switches once, where the input
    leaves the first behaviour's range, and the way back switches once too; ROGER samples
    an expert every tick and jumps between them in the overlap."""
    x, y = _overlapping()
    # No run-length limit here: the sweep stays on A for longer than A's runs of 40 (with
    # the default limit it would leave A after 40 ticks, the next test).
    cfg = ROGERTemporalConfig(w=0.5, noise=0.01, max_run=0.0)
    temporal = ROGERTemporal(1, 1, cfg, seed=0)
    temporal.update_many(x, y)
    plain = ROGER(1, 1, ROGER.Config(w=0.5, noise=0.01), seed=0)
    plain.update_many(x, y)
    temporal.update([-0.9], [0.6 - 0.27])  # start on A, at its end of the range
    for sweep in (np.linspace(-1, 1, 80), np.linspace(1, -1, 80)):
        out = np.sign([temporal.predict([v])[0][0] for v in sweep])
        assert np.count_nonzero(np.diff(out)) == 1 and out[0] != out[-1]
    sweep = np.linspace(-0.4, 0.4, 80)
    jumps = np.diff(np.sign([plain.predict([v])[0][0] for v in sweep]))
    assert np.count_nonzero(jumps) > 5


def test_an_expert_runs_no_longer_than_its_longest_demonstrated_run() -> None:
    """The truncated duration (``max_run``): in the aliased zone, where only the memory
    says which behaviour runs, the learner leaves an expert once it has run as long as its
    longest run in the stream (40 ticks), and without the limit it stays."""
    x, y = _overlapping()
    m = ROGERTemporal(1, 1, ROGERTemporalConfig(w=0.5, noise=0.01), seed=0)
    m.update_many(x, y)
    runs = m.longest_runs()
    assert len(runs) == 2 and all(35 <= r <= 40 for r in runs.values())
    for cap, switches in ((1.0, (3, 7)), (0.0, (0, 0))):
        m.config = m.config.model_copy(update={"max_run": cap})
        m.update([-0.9], [0.6 - 0.27])  # start on A
        out = np.sign([m.predict([0.0])[0][0] for _ in range(200)])
        first = int(np.argmax(out != out[0])) if np.any(out != out[0]) else 200
        n = np.count_nonzero(np.diff(out))
        assert switches[0] <= n <= switches[1], (cap, n)
        if cap:
            assert 30 <= first <= 41  # A's run ends at its longest, not before


def test_begin_episode_forgets_the_active_expert() -> None:
    m = _trained()
    m.predict([0.2])
    assert m.belief_
    m.begin_episode()
    assert m.belief_ == {} and m.run_ == {} and m.active_expert() == -1


def test_a_demonstrated_pair_sets_the_active_expert() -> None:
    m = _trained()
    for target in (0.6, -0.6, 0.6):
        m.update([0.1], [target + 0.03])  # the teacher shows one behaviour once ...
        out = [m.predict([v])[0][0] for v in np.linspace(-0.5, 0.5, 20)]
        assert np.all(np.sign(out) == np.sign(target))  # ... and the learner carries it on


def test_save_load_keeps_transitions_and_the_active_expert(tmp_path: Path) -> None:
    m = _trained()
    m.predict([0.2])
    m.save(tmp_path / "t.npz")
    back = load_learner(tmp_path / "t.npz")
    assert isinstance(back, ROGERTemporal)
    np.testing.assert_array_equal(m.transition_matrix()[1], back.transition_matrix()[1])
    assert back.belief_ == m.belief_
    assert back.longest_runs() == m.longest_runs() and back.longest_runs()
    probe = np.linspace(-1, 1, 15)
    np.testing.assert_array_equal(
        [m.predict([v])[0] for v in probe], [back.predict([v])[0] for v in probe]
    )


def test_recount_after_gibbs_matches_the_window_sequence() -> None:
    m = _trained()
    before = m.transition_matrix()[1]
    m.recount_transitions()  # nothing moved: the same counts
    np.testing.assert_allclose(m.transition_matrix()[1], before)


TIMED = {
    "roger": ("roger", {}),
    "temporal": ("roger_temporal", {}),
    "temporal_softmax": ("roger_temporal", {"switch_gate": "softmax"}),
}
BLOCK = 20  # ticks timed per learner in turn


def test_tick_stays_within_bound() -> None:
    """Predict + update on the service's worst-case shape (24 -> 10, P = 10, β = 300), CPU
    time of this thread: p99 within the live loop's tick, and the temporal learner's
    median tick (with either switch gate) within 1.5 ms or 1.5x of ROGER's (its transition
    prior, Viterbi step and softmax step on top; the p99 of 400 ticks is the fourth
    slowest, which a busy host moves by milliseconds: bench.roger_experts measures it).
    The three are timed in alternating blocks of :data:`BLOCK` ticks, so that a busy or
    slowed host weighs on each alike."""
    X, Y = roger_experts.stream(1400, clusters=12, seed=1)
    models = {}
    for name, (kind, params) in TIMED.items():
        klass = learner_class(kind)
        models[name] = klass(24, 10, klass.Config(lambda0=0.02, **params), seed=0)
        models[name].update_many(X[:1000], Y[:1000])
    ms: dict[str, list[np.ndarray]] = {name: [] for name in TIMED}
    for lo in range(1000, len(X), BLOCK):
        for name, m in models.items():
            ms[name].append(roger_experts.time_ticks(m, X[lo : lo + BLOCK], Y[lo : lo + BLOCK]))
    p99 = {name: float(np.percentile(np.concatenate(t), 99)) for name, t in ms.items()}
    median = {name: float(np.median(np.concatenate(t))) for name, t in ms.items()}
    for name, v in p99.items():
        assert v < LIVE_TICK_MS, (name, p99)
    for name in ("temporal", "temporal_softmax"):
        assert median[name] <= max(1.5 * median["roger"], median["roger"] + 1.5), (median, p99)


def test_update_is_not_slowed_by_a_long_history() -> None:
    """The transition counts are per expert pair, not per point: a long stream does not
    make a tick slower (checked as CPU time of the last ticks against the first)."""
    x, y, _ = _runs(n=3000)
    m = ROGERTemporal(1, 1, ROGERTemporalConfig(w=0.5, noise=0.01), seed=0)
    early = []
    for i in range(3000):
        t0 = time.thread_time_ns()
        m.update(x[i], y[i])
        if i < 300 or i >= 2700:
            early.append(time.thread_time_ns() - t0)
    first, last = np.median(early[:300]), np.median(early[300:])
    assert last < 3 * first + 200_000
