"""Split refinement of a trained ROGER (backend/learners/split_refinement.py)."""

from __future__ import annotations

import copy
import itertools
import math

import numpy as np
import pytest

from backend.learners import split_refinement as sr
from backend.learners.niw import NIWGate, NIWPrior
from backend.learners.registry import load_learner
from backend.learners.roger import ROGER
from backend.learners.split_refinement import (
    _viterbi,
    assignment_score,
    context_halves,
    niw_log_marginal,
    refine_splits,
    refine_splits_choosing_stay,
    sticky_hmm_log_prior,
)
from bench import functions as fb
from bench import multimaps as mm
from research.hyperparams import training_settings
from research.train_batch import (
    make_learner,
    record_demonstrations,
    thin_per_state,
    train_on,
)


def _aliased_stream(seed: int, D: int = 8, runs: int = 12, run_len: int = 20):
    """Two maps over the same inputs (y = sin(3 x0) ± 0.6), demonstrated in alternating runs
    after two runs of the first: the stream a state machine produces at an aliased state."""
    rng = np.random.default_rng(seed)
    X, Y, B = [], [], []
    for r in range(runs):
        b = 0 if r < 2 else r % 2
        x = 0.1 * rng.normal(size=(run_len, D))
        y = np.sin(3 * x[:, :1]) + (0.6 if b == 0 else -0.6) + 0.02 * rng.normal(size=(run_len, 1))
        X.append(x)
        Y.append(y)
        B += [b] * run_len
    return np.vstack(X), np.vstack(Y), np.array(B)


def _labels(model: ROGER) -> np.ndarray:
    order = np.argsort(model.win_t_)
    return model.particles_[model.best_particle()].z[order]


def _trained(seed: int = 0) -> tuple[ROGER, np.ndarray, np.ndarray, np.ndarray]:
    X, Y, B = _aliased_stream(seed)
    cfg = ROGER.Config(w=0.5, noise=0.3, sticky=5.0, window=len(X))
    model = ROGER(X.shape[1], 1, cfg, seed=0)
    model.update_many(X, Y)
    return model, X, Y, B


def test_niw_marginal_is_the_product_of_sequential_predictives() -> None:
    rng = np.random.default_rng(1)
    prior = NIWPrior(3, kappa0=0.1, nu0=4.0, lambda0=0.5, mu0=np.array([0.1, 0.0, -0.2]))
    X = rng.normal(size=(9, 3))
    gate = NIWGate(prior)
    chain = 0.0
    for x in X:
        chain += float(gate.logpdf(x))
        gate.add(x)
    assert niw_log_marginal(X, prior) == pytest.approx(chain, rel=1e-9, abs=1e-9)
    assert niw_log_marginal(X[:0], prior) == 0.0


def _restricted_growth(T: int):
    """Every label sequence of length T up to renaming (labels in order of first use)."""
    for seq in itertools.product(range(T), repeat=T):
        if all(seq[i] <= max(seq[:i], default=-1) + 1 for i in range(T)):
            yield np.array(seq)


@pytest.mark.parametrize(("stay", "alpha"), [(0.9, 0.5), (0.3, 2.0)])
def test_sticky_prior_is_a_distribution_over_sequences(stay: float, alpha: float) -> None:
    total = sum(math.exp(sticky_hmm_log_prior(z, stay, alpha)) for z in _restricted_growth(5))
    assert total == pytest.approx(1.0, abs=1e-12)
    # Labels are names only; fewer runs are more probable.
    z = np.array([0, 0, 1, 1, 0])
    assert sticky_hmm_log_prior(z, stay, alpha) == sticky_hmm_log_prior(7 - z, stay, alpha)
    if stay > 0.5:
        assert sticky_hmm_log_prior(np.array([0, 0, 0, 1, 1]), stay, alpha) > (
            sticky_hmm_log_prior(np.array([0, 1, 0, 1, 0]), stay, alpha)
        )
    with pytest.raises(ValueError, match="stay"):
        sticky_hmm_log_prior(z, 1.0, alpha)


@pytest.mark.parametrize("beta", [0.5, 3.0])
def test_transition_prior_is_a_distribution_that_rewards_repeated_transitions(beta: float) -> None:
    stay, alpha = 0.6, 1.0
    total = sum(math.exp(sticky_hmm_log_prior(z, stay, alpha, beta)) for z in _restricted_growth(6))
    assert total == pytest.approx(1.0, abs=1e-12)
    # The same runs and label counts: 2 always follows 1 in the first, not in the second.
    steady = np.array([0, 1, 2, 0, 1, 2, 0, 1, 2])
    mixed = np.array([0, 1, 2, 0, 2, 1, 0, 1, 2])
    gain = sticky_hmm_log_prior(steady, stay, alpha, beta) - sticky_hmm_log_prior(
        mixed, stay, alpha, beta
    )
    assert gain > 0
    # A huge beta is the CRP over runs alone.
    for z in (steady, mixed):
        assert sticky_hmm_log_prior(z, stay, alpha, 1e12) == pytest.approx(
            sticky_hmm_log_prior(z, stay, alpha), abs=1e-6
        )
    with pytest.raises(ValueError, match="transition_beta"):
        sticky_hmm_log_prior(steady, stay, alpha, 0.0)


def test_context_halves_group_an_experts_runs_by_their_neighbours() -> None:
    # Expert 0's runs: three between 1 and 2 (a recurring middle phase), two between 3 and 1.
    z = np.array([3, 0, 0, 1, 0, 2, 1, 0, 0, 2, 3, 0, 1, 1, 0, 0, 0, 2])
    rows = np.flatnonzero(z == 0)
    halves = context_halves(z, rows)
    middle = np.isin(rows, [4, 7, 8, 14, 15, 16]).astype(np.int64)
    assert any(np.array_equal(h, middle) for h in halves)
    for h in halves:
        assert h.shape == rows.shape and 0 < h.sum() < len(rows)
    # Fewer than min_runs runs in every group: nothing to propose.
    assert context_halves(z, rows, min_runs=4) == []
    assert context_halves(z, rows[:0]) == []


def test_split_separates_what_the_particle_filter_merged() -> None:
    model, X, Y, B = _trained()
    before = _labels(model)
    # Online, the one expert opened first takes both maps (an empty 8-D gate never wins).
    assert len(np.unique(before)) == 1
    report = refine_splits(model, gate_power=0.3, stay=0.9)
    assert report.splits >= 1 and report.gain > 0
    labels = _labels(model)
    experts = model.particles_[model.best_particle()].experts
    assert report.experts_after == len(experts) == len(np.unique(labels))
    for e in experts:
        members = labels == e.uid
        assert e.n == int(members.sum())  # gates rebuilt from exactly their points
        purity = np.bincount(B[members], minlength=2).max() / members.sum()
        assert purity >= 0.95
        # Each SOGP now fits one map: its mean at its own inputs is near that map.
        mean = np.array([e.gp.predict_mean_var(x)[0][0] for x in X[members]])
        assert np.mean(np.abs(mean - Y[members, 0])) < 0.15


def test_refinement_saves_and_loads(tmp_path) -> None:
    model, X, _, _ = _trained()
    refine_splits(model)
    path = tmp_path / "refined.npz"
    model.save(path)
    loaded = load_learner(path)
    assert np.array_equal(_labels(loaded), _labels(model))
    for x in X[:20]:
        assert np.allclose(loaded.expert_probabilities(x), model.expert_probabilities(x))
    experts = loaded.particles_[loaded.best_particle()].experts
    assert [e.n for e in experts] == [e.n for e in model.particles_[model.best_particle()].experts]


@pytest.mark.parametrize(("order", "expected"), [("shuffled", 0.3), ("coherent", 0.95)])
def test_the_refinement_picks_the_stay_the_order_of_the_points_calls_for(
    order: str, expected: float
) -> None:
    """Empirical Bayes over the sticky prior: a multimap's points in runs of one branch make
    the sticky prior win, points whose branch is drawn afresh the loose one; the learner
    handed in is left as it was, and the one returned scores best under its own prior."""
    (split,) = mm.GENERATED[f"mm3b1d_{order}"]()
    X, Y = fb.UnitScaler(split.X).to_unit(split.X), fb.UnitScaler(split.Y).to_unit(split.Y)
    model = ROGER(1, 1, ROGER.Config(w=0.3, noise=0.01, **fb.SEPARATING), seed=0)
    model.update_many(X, Y)
    before = _labels(model).copy()
    stays = (0.3, 0.95)
    best, stay, report = refine_splits_choosing_stay(model, stays, gate_power=1.0)
    assert report.experts_after == len(best.particles_[best.best_particle()].experts)
    assert stay == expected and best is not model
    np.testing.assert_array_equal(_labels(model), before)
    scores = {}
    for s in stays:
        c = refine_splits_choosing_stay(model, (s,), gate_power=1.0)[0]
        scores[s] = assignment_score(c, stay=s, gate_power=1.0)
    assert assignment_score(best, stay=stay, gate_power=1.0) == max(scores.values())
    assert report.score == pytest.approx(assignment_score(best, stay=stay, gate_power=1.0))
    with pytest.raises(ValueError):
        refine_splits_choosing_stay(model, ())


def _map_shares(model: ROGER, b: np.ndarray) -> list[float]:
    """Per map, the share of its points held by the expert holding most of them."""
    labels = _labels(model)
    return [np.unique(labels[b == m], return_counts=True)[1].max() / np.sum(b == m) for m in (0, 1)]


def test_merges_rejoin_the_halves_of_spliced_experts() -> None:
    """Two experts that each hold half of one map and half of the other (swapped at x = 0,
    put into the particle by hand): splits alone leave a map cut in two, splits and merges
    give each map one expert."""
    rng = np.random.default_rng(5)
    n = 240
    x = rng.uniform(-1, 1, (n, 1))
    b = rng.integers(0, 2, n)
    y = np.where(b == 0, 0.5, -0.5)[:, None] + 0.2 * x + 0.02 * rng.normal(size=(n, 1))
    model = ROGER(1, 1, ROGER.Config(w=0.5, noise=0.01, window=n), seed=0)
    model.update_many(x, y)
    p = model.particles_[model.best_particle()]
    slots = sr._ordered_window(model)
    u = p.experts[0].uid
    z = np.where((b == 0) == (x[:, 0] < 0), u, u + 1000)
    scorer = sr._Scorer(model, model.win_X_[slots], model.win_Y_[slots], 1.0)
    sr._rebuild(model, p, slots, z, set(np.unique(z).tolist()), scorer)
    assert len(model.particles_[model.best_particle()].experts) == 2
    assert max(_map_shares(model, b)) < 0.6
    splits_only = copy.deepcopy(model)
    refine_splits(splits_only, stay=0.5, gate_power=1.0, rounds=2)
    assert min(_map_shares(splits_only, b)) < 0.95
    report = refine_splits(model, stay=0.5, gate_power=1.0, rounds=2, merges=True)
    assert report.merges >= 1
    assert min(_map_shares(model, b)) >= 0.95


def test_no_split_where_one_map_explains_the_data() -> None:
    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, (300, 2))
    Y = np.sin(2 * X[:, :1]) + 0.02 * rng.normal(size=(300, 1))
    model = ROGER(2, 1, ROGER.Config(w=0.5, window=300), seed=0)
    model.update_many(X, Y)
    experts = list(model.particles_[model.best_particle()].experts)
    report = refine_splits(model)
    assert report.splits == 0 and report.gain == 0.0
    assert model.particles_[model.best_particle()].experts == experts


def test_refinement_rejects_bad_settings_and_short_windows() -> None:
    model, _, _, _ = _trained()
    with pytest.raises(ValueError, match="gate_power"):
        refine_splits(model, gate_power=0.0)
    with pytest.raises(ValueError, match="min_part"):
        refine_splits(model, min_points=4, min_part=3)
    with pytest.raises(ValueError, match="transition_beta"):
        refine_splits(model, transition_beta=-1.0)
    X, Y, _ = _aliased_stream(0)
    short = ROGER(X.shape[1], 1, ROGER.Config(window=50), seed=0)
    short.update_many(X, Y)
    with pytest.raises(ValueError, match="window"):
        refine_splits(short)


def test_the_study_refines_the_multimap_scorers_roger() -> None:
    """``train_on`` runs the task's refinement after the online pass (MGS settings), and the
    refined particle differs from the particle filter's own partition."""
    assert training_settings("mgs", "roger").refine is not None
    demos = record_demonstrations("mgs", 1005, locations=[5], max_ticks=500)
    refined, n, _ = train_on(demos, "roger", 0, max_points_per_state=200)
    X, Y = demos.unit()
    idx = thin_per_state(demos.states, 200)
    plain = make_learner("mgs", "roger", 0)
    plain.update_many(X[idx], Y[idx])
    assert n == len(idx)
    sizes = sorted(e.n for e in refined.particles_[refined.best_particle()].experts)
    plain_sizes = sorted(e.n for e in plain.particles_[plain.best_particle()].experts)
    assert sum(sizes) == sum(plain_sizes) == n
    assert sizes != plain_sizes
    # SOGP trains as before: only ROGER has a refinement.
    assert training_settings("mgs", "sogp").refine is None


def test_realignment_finds_the_most_probable_path() -> None:
    """The re-alignment's Viterbi pass is exact: it matches brute force on a small HMM."""
    rng = np.random.default_rng(4)
    T, K = 6, 3
    E = rng.normal(scale=2.0, size=(T, K))
    log_stay = math.log(0.7)
    log_switch = np.log(np.array([0.05, 0.15, 0.1]))

    def path_score(path: tuple[int, ...]) -> float:
        total = sum(E[t, path[t]] for t in range(T))
        for a, b in itertools.pairwise(path):
            total += log_stay if a == b else log_switch[b]
        return float(total)

    best = max(itertools.product(range(K), repeat=T), key=path_score)
    assert tuple(_viterbi(E, log_stay, log_switch)) == best
