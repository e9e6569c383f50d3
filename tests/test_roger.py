"""ROGER: multimap recovery, particle bookkeeping, copy-on-write sharing, Gibbs, persistence."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from backend.learners.base import LearnerFormatError, LearnerInputError
from backend.learners.niw import NIWGate
from backend.learners.registry import learner_class, load_learner
from backend.learners.roger import ROGER, ROGERConfig, _Expert
from backend.learners.sogp import SOGP, SOGPConfig

# The thesis' w = 0.1 is ambiguous (eq. 4.11 writes a width σ_k², our kernel a length scale);
# these 1-D function tests use a longer length scale, as the function benchmark does.
SQRT_CFG = ROGERConfig(w=0.5)
LINES_CFG = ROGERConfig(w=1.0)


def sqrt_data(seed: int, n: int = 300) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(0.0, 1.0, (n, 1))
    sign = rng.choice([-1.0, 1.0], (n, 1))
    return X, sign * np.sqrt(X) + 0.05 * rng.normal(size=(n, 1))


def lines_data(seed: int, n: int = 300) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1.0, 1.0, (n, 1))
    label = rng.integers(0, 2, n)
    Y = 0.5 * X + np.where(label[:, None] == 1, 0.5, -0.5) + 0.05 * rng.normal(size=(n, 1))
    return X, Y, label


def best_assignment(model: ROGER) -> tuple[np.ndarray, np.ndarray]:
    """Arrival index and expert uid of every window point in the best particle."""
    p = model.particles_[model.best_particle()]
    valid = model.win_t_ >= 0
    order = np.argsort(model.win_t_[valid])
    return model.win_t_[valid][order], p.z[valid][order]


def check_bookkeeping(model: ROGER) -> None:
    """Invariants every particle must satisfy after any operation."""
    for p in model.particles_:
        assert sum(e.n for e in p.experts) == model.n_seen_
        uids = [e.uid for e in p.experts]
        assert len(set(uids)) == len(uids)
        assert {int(u) for u in p.z[model.win_t_ >= 0]} <= set(uids)
        for e in p.experts:
            assert e.n > 0
            held = int(np.sum(p.z[model.win_t_ >= 0] == e.uid))
            assert held <= e.n
    weights = [np.exp(p.log_w) for p in model.particles_]
    assert sum(weights) == pytest.approx(1.0)
    assert len(model.particles_) <= model.config.particles


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_square_root_two_experts_each_prediction_on_a_branch(seed: int) -> None:
    X, Y = sqrt_data(seed)
    model = ROGER(1, 1, SQRT_CFG, seed=seed)
    model.update_many(X, Y)
    best = model.particles_[model.best_particle()]
    big = [e.n for e in best.experts if e.n >= 10]
    assert len(big) == 2, model.introspect()
    Xt = np.random.default_rng(100 + seed).uniform(0.05, 1.0, (200, 1))
    P, conf = model.predict_many(Xt)
    branch = np.sqrt(Xt)
    nearest = np.minimum((P - branch) ** 2, (P + branch) ** 2)
    assert nearest.mean() < 0.01
    assert 0.3 < np.mean(P > 0) < 0.7  # both branches are used, not one
    assert np.all((conf >= 0) & (conf <= 1))
    # The unimap SOGP averages the branches (the thesis' point in Fig. 4.6).
    gp = SOGP(1, 1, SOGPConfig(w=0.5))
    gp.update_many(X, Y)
    Pg, _ = gp.predict_many(Xt)
    gp_nearest = np.minimum((Pg - branch) ** 2, (Pg + branch) ** 2)
    assert gp_nearest.mean() > 10 * nearest.mean()


def test_prediction_samples_a_branch_never_the_average() -> None:
    X, Y = sqrt_data(3)
    model = ROGER(1, 1, SQRT_CFG, seed=3)
    model.update_many(X, Y)
    probs = model.expert_probabilities([0.64])
    assert probs.sum() == pytest.approx(1.0)
    preds = np.array([model.predict([0.64])[0][0] for _ in range(60)])
    assert np.all(np.abs(np.abs(preds) - 0.8) < 0.1)
    assert np.sum(preds > 0) > 5 and np.sum(preds < 0) > 5


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_two_line_multimap_splits_into_two_experts(seed: int) -> None:
    X, Y, label = lines_data(seed)
    model = ROGER(1, 1, LINES_CFG, seed=seed)
    model.update_many(X, Y)
    t, z = best_assignment(model)
    experts = np.unique(z)
    sizes = np.array([np.sum(z == u) for u in experts])
    main = experts[sizes >= 20]
    assert len(main) == 2
    lab = label[t]
    for u in main:
        frac = lab[z == u].mean()
        assert max(frac, 1 - frac) > 0.95  # each expert holds one line
    assert lab[z == main[0]].mean().round() != lab[z == main[1]].mean().round()
    Xt = np.linspace(-0.9, 0.9, 50).reshape(-1, 1)
    P, _ = model.predict_many(Xt)
    nearest = np.minimum((P - 0.5 * Xt - 0.5) ** 2, (P - 0.5 * Xt + 0.5) ** 2)
    assert nearest.mean() < 0.01


def test_particle_bookkeeping_stays_consistent() -> None:
    X, Y, _ = lines_data(4, n=120)
    model = ROGER(1, 1, LINES_CFG, seed=4)
    for x, y in zip(X, Y, strict=True):
        model.update(x, y)
        check_bookkeeping(model)
    uids = [p.experts and tuple(e.uid for e in p.experts) for p in model.particles_]
    assert len(set(uids)) == len(uids)  # distinct experts lists


def test_candidates_cover_every_expert_plus_a_new_one() -> None:
    """Two far-apart inputs: the second is proposed both to the first expert and to a new one,
    and with 10 particles both hypotheses survive."""
    model = ROGER(1, 1, ROGERConfig(), seed=0)
    model.update([0.0], [0.0])
    model.update([0.9], [0.9])
    assert sorted(len(p.experts) for p in model.particles_) == [1, 2]
    # The one-expert particle and the two-expert particle share nothing after the update
    # (one absorbed the point), but the first expert object is shared where unchanged.
    one = next(p for p in model.particles_ if len(p.experts) == 1)
    two = next(p for p in model.particles_ if len(p.experts) == 2)
    assert one.experts[0].n == 2 and [e.n for e in two.experts] == [1, 1]
    assert one.experts[0] is not two.experts[0]
    assert one.experts[0].lineage == two.experts[0].lineage


def test_experts_are_shared_copy_on_write() -> None:
    """Twelve input clusters, each its own linear map: particles differ in a few experts and
    share the rest, so memory is far below P × one particle's."""
    rng = np.random.default_rng(0)
    centres = rng.uniform(-3.0, 3.0, (12, 2))
    slopes = rng.normal(size=(12, 2))
    offsets = rng.uniform(-1.0, 1.0, 12)
    k = rng.integers(0, 12, 600)
    X = centres[k] + 0.1 * rng.normal(size=(600, 2))
    Y = (np.sum(slopes[k] * (X - centres[k]), axis=1) + offsets[k])[:, None]
    Y += 0.05 * rng.normal(size=Y.shape)
    cfg = ROGERConfig(w=0.3, lambda0=0.1, window=0)
    single = ROGER(2, 1, cfg.model_copy(update={"particles": 1}), seed=0)
    many = ROGER(2, 1, cfg, seed=0)
    single.update_many(X, Y)
    many.update_many(X, Y)
    info = many.introspect()
    assert len(many.particles_) == 10
    assert info["distinct_experts"] < 0.5 * sum(info["experts_per_particle"])
    assert info["memory_bytes"] < 0.5 * 10 * single.introspect()["memory_bytes"]
    objects = [id(e) for p in many.particles_ for e in p.experts]
    assert len(set(objects)) == info["distinct_experts"]
    # memory counts every shared expert once
    assert info["memory_bytes"] == sum(
        e.nbytes() for e in {id(e): e for p in many.particles_ for e in p.experts}.values()
    ) + sum(p.z.nbytes for p in many.particles_)


def test_each_distinct_expert_is_evaluated_once_per_tick(monkeypatch: pytest.MonkeyPatch) -> None:
    X, Y = sqrt_data(6, n=150)
    model = ROGER(1, 1, SQRT_CFG, seed=6)
    model.update_many(X, Y)
    calls = []
    original = SOGP.predict_mean_var

    def counting(self: SOGP, x: np.ndarray) -> tuple[np.ndarray, float]:
        calls.append(id(self))
        return original(self, x)

    monkeypatch.setattr(SOGP, "predict_mean_var", counting)
    x = np.array([0.3])
    model.predict(x)
    model.update(x, np.array([0.55]))
    assert len(calls) == len(set(calls))  # predict's evaluation reused by the update
    assert len(calls) <= model.introspect()["distinct_experts"] + 1


def test_same_seed_same_learner() -> None:
    X, Y = sqrt_data(7, n=150)
    a = ROGER(1, 1, SQRT_CFG, seed=11)
    b = ROGER(1, 1, SQRT_CFG, seed=11)
    a.update_many(X, Y)
    b.update_many(X, Y)
    assert a.introspect() == b.introspect()
    Xt = np.linspace(0, 1, 30).reshape(-1, 1)
    np.testing.assert_array_equal(a.predict_many(Xt)[0], b.predict_many(Xt)[0])
    c = a.clone()
    c.update_many(X, Y)
    c.predict_many(Xt)
    assert c.introspect() == a.introspect()


def test_save_load_round_trip(tmp_path: Path) -> None:
    X, Y = sqrt_data(8, n=150)
    model = ROGER(1, 1, SQRT_CFG.model_copy(update={"window": 100}), seed=8)
    model.update_many(X, Y)
    path = tmp_path / "roger.npz"
    model.save(path)
    loaded = load_learner(path, ROGER)
    assert isinstance(loaded, ROGER)
    assert loaded.introspect() == model.introspect()
    Xt = np.linspace(0, 1, 20).reshape(-1, 1)
    np.testing.assert_array_equal(loaded.predict_many(Xt)[0], model.predict_many(Xt)[0])
    X2, Y2 = sqrt_data(9, n=40)
    loaded.update_many(X2, Y2)
    model.update_many(X2, Y2)
    assert loaded.introspect() == model.introspect()
    assert loaded.gibbs_refine(1) == model.gibbs_refine(1)
    assert loaded.introspect() == model.introspect()


def test_corrupt_file_is_rejected(tmp_path: Path) -> None:
    model = ROGER(1, 1, SQRT_CFG.model_copy(update={"window": 10}), seed=0)
    X, Y = sqrt_data(0, n=20)
    model.update_many(X, Y)
    path = tmp_path / "roger.npz"
    model.save(path)
    with np.load(path, allow_pickle=False) as npz:
        arrays = dict(npz)
    arrays["gate_chol"] = arrays["gate_chol"][:, :, :0]
    np.savez(path, **arrays)
    with pytest.raises(LearnerFormatError):
        load_learner(path, ROGER)


def test_bad_input_changes_nothing() -> None:
    X, Y = sqrt_data(10, n=50)
    model = ROGER(1, 1, SQRT_CFG, seed=10)
    model.update_many(X, Y)
    before = model.introspect()
    state = model.rng_.bit_generator.state
    for bad_x, bad_y in [([np.nan], [0.0]), ([0.1, 0.2], [0.0]), ([0.1], [np.inf])]:
        with pytest.raises(LearnerInputError):
            model.update(bad_x, bad_y)
    with pytest.raises(LearnerInputError):
        model.update_many(np.array([[0.1], [np.nan]]), np.array([[0.0], [0.0]]))
    with pytest.raises(LearnerInputError):
        model.predict([0.1, 0.2])
    assert model.introspect() == before
    assert model.rng_.bit_generator.state == state
    with pytest.raises(ValueError):
        model.gibbs_refine(-1)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="nu0"):
        ROGER(3, 1, ROGERConfig(nu0=2.0))
    with pytest.raises(ValueError):
        ROGERConfig(alpha=0.0)
    assert ROGER(3, 1, ROGERConfig(nu0=2.5)).prior_.nu0 == 2.5
    assert ROGER(3, 1).prior_.nu0 == 4.0  # default D + 1


def test_registered_and_introspectable() -> None:
    assert learner_class("roger") is ROGER
    model = ROGER(2, 3, seed=0)
    y, conf = model.predict([0.0, 0.0])
    np.testing.assert_array_equal(y, np.zeros(3))
    assert conf == 0.0
    model.update([0.1, 0.2], [0.3, 0.4, 0.5])
    info = model.introspect()
    for key in ("points_seen", "memory_bytes", "experts_per_particle", "particle_weights"):
        assert key in info
    assert info["points_seen"] == 1
    assert info["basis_vectors"] == [1]


def test_confidence_high_near_data_low_far_away() -> None:
    rng = np.random.default_rng(12)
    X = rng.uniform(-0.5, 0.5, (150, 2))
    Y = np.sin(3 * X[:, :1]) + 0.02 * rng.normal(size=(150, 1))
    model = ROGER(2, 1, ROGERConfig(w=0.3), seed=12)
    model.update_many(X, Y)
    _, near = model.predict([0.0, 0.0])
    _, far = model.predict([3.0, -3.0])
    assert near > 0.8
    assert far < 0.05


def test_sticky_crp_prior_follows_the_previous_expert() -> None:
    X, Y = sqrt_data(13, n=60)
    plain = ROGER(1, 1, SQRT_CFG, seed=13)
    sticky = ROGER(1, 1, SQRT_CFG.model_copy(update={"sticky": 5.0}), seed=13)
    plain.update_many(X, Y)
    sticky.update_many(X, Y)
    p = sticky.particles_[0]
    crp = np.exp(sticky._crp_log(p, p.last))
    counts = np.array([e.n for e in p.experts], dtype=float)
    bonus = np.array([5.0 if e.uid == p.last else 0.0 for e in p.experts])
    want = np.append(counts + bonus, 0.5) / (counts.sum() + 0.5 + 5.0)
    np.testing.assert_allclose(crp, want)
    assert crp.sum() == pytest.approx(1.0)
    q = plain.particles_[0]
    np.testing.assert_allclose(
        np.exp(plain._crp_log(q, q.last)),
        np.append([e.n for e in q.experts], 0.5) / (len(X) + 0.5),
    )


def test_sticky_crp_keeps_runs_together() -> None:
    """Demonstrations in runs of one branch: near x = 0 the branches overlap, and the sticky
    prior assigns those ambiguous points to the run's expert, so fewer label switches."""
    switches = {}
    for s in (0.0, 20.0):
        total = 0
        for seed in range(3):
            rng = np.random.default_rng(seed)
            label = np.repeat(rng.integers(0, 2, 20), 20)
            X = rng.uniform(0.0, 1.0, (400, 1))
            Y = np.sqrt(X) * np.where(label[:, None] == 1, 1.0, -1.0)
            Y += 0.05 * rng.normal(size=Y.shape)
            model = ROGER(1, 1, ROGERConfig(w=0.3, sticky=s), seed=seed)
            model.update_many(X, Y)
            _, z = best_assignment(model)
            total += int(np.sum(np.diff(z) != 0))
        switches[s] = total
    assert switches[20.0] < switches[0.0]


def test_gibbs_keeps_statistics_exact_and_rebuilds_changed_experts() -> None:
    X, Y, _ = lines_data(14, n=150)
    model = ROGER(1, 1, ROGERConfig(w=0.3), seed=14)
    model.update_many(X, Y)
    before = {e.uid for e in model.particles_[model.best_particle()].experts}
    moved = model.gibbs_refine(3, rng=np.random.default_rng(0))
    assert moved > 0
    check_bookkeeping(model)
    best = model.particles_[model.best_particle()]
    t, z = best_assignment(model)
    assert len(t) == 150  # the whole stream is inside the default window
    for e in best.experts:
        rows = t[z == e.uid]
        assert e.n == len(rows)
        ref = NIWGate(model.prior_)
        for r in rows:
            ref.add(X[r])
        np.testing.assert_allclose(e.gate.mu, ref.mu, atol=1e-10)
        np.testing.assert_allclose(e.gate.chol, ref.chol, atol=1e-8)
        if e.uid not in before:  # rebuilt: its SOGP is the replay of its points in order
            gp = SOGP(1, 1, model.gp_config_)
            for r in rows:
                gp._update(X[r], Y[r])
            np.testing.assert_allclose(
                e.gp.predict_mean_var(np.array([0.2]))[0], gp.predict_mean_var(np.array([0.2]))[0]
            )
    again = ROGER(1, 1, ROGERConfig(w=0.3), seed=14)
    again.update_many(X, Y)
    assert again.gibbs_refine(3, rng=np.random.default_rng(0)) == moved


def test_gibbs_leaves_experts_older_than_the_window_alone() -> None:
    X, Y, _ = lines_data(15, n=200)
    model = ROGER(1, 1, LINES_CFG.model_copy(update={"window": 50}), seed=15)
    model.update_many(X, Y)
    best = model.particles_[model.best_particle()]
    old = {e.lineage: e.n for e in best.experts if e.n > 50}
    assert old
    model.gibbs_refine(2, all_particles=True)
    check_bookkeeping(model)
    best = model.particles_[model.best_particle()]
    for e in best.experts:
        if e.lineage in old:
            assert e.n >= old[e.lineage]  # can gain points, never loses its history
    assert model.gibbs_refine(0) == 0
    no_window = ROGER(1, 1, LINES_CFG.model_copy(update={"window": 0}), seed=15)
    no_window.update_many(X[:20], Y[:20])
    assert no_window.gibbs_refine(5) == 0


def _pure_two_line_model(seed: int) -> tuple[ROGER, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    label = rng.integers(0, 2, 200)
    X = rng.uniform(-1.0, 1.0, (200, 1))
    Y = 0.5 * X + np.where(label[:, None] == 1, 0.25, -0.25) + 0.02 * rng.normal(size=(200, 1))
    model = ROGER(1, 1, ROGERConfig(w=1.0, noise=0.01), seed=seed)
    model.update_many(X, Y)
    return model, X, Y, label


def test_gibbs_leaves_a_correct_partition_alone() -> None:
    model, _, _, label = _pure_two_line_model(20)
    t, z = best_assignment(model)
    assert len(np.unique(z)) == 2
    for u in np.unique(z):
        assert len(np.unique(label[t[z == u]])) == 1  # precondition: pure experts
    assert model.gibbs_refine(5) <= 2
    t, z = best_assignment(model)
    assert all(label[t[z == u]].mean() in (0.0, 1.0) for u in np.unique(z) if np.sum(z == u) > 2)


def test_gibbs_returns_misassigned_points() -> None:
    """Move 6 points of one line into the other line's expert (rebuilding both experts exactly
    as if the filter had made those mistakes); Gibbs puts them back."""
    model, X, Y, label = _pure_two_line_model(21)
    p = model.particles_[model.best_particle()]
    t, z = best_assignment(model)
    a, b = p.experts[0], p.experts[1]
    rows_a, rows_b = t[z == a.uid], t[z == b.uid]
    assert len(np.unique(label[rows_a])) == 1 and len(np.unique(label[rows_b])) == 1
    moved = rows_a[:6]
    corrupted = []
    for e, rows in ((a, np.setdiff1d(rows_a, moved)), (b, np.union1d(rows_b, moved))):
        # new objects: the other particles keep sharing the true experts
        c = _Expert(
            model._new_uid(), e.lineage, NIWGate(model.prior_), SOGP(1, 1, model.gp_config_)
        )
        for r in rows:  # arrival order
            c.gate.add(X[r])
            c.gp._update(X[r], Y[r])
        p.z[np.isin(model.win_t_, rows)] = c.uid
        corrupted.append(c)
    p.experts = corrupted + p.experts[2:]
    model.version_ += 1
    check_bookkeeping(model)
    assert model.gibbs_refine(3, rng=np.random.default_rng(0)) >= 6
    check_bookkeeping(model)
    t, z = best_assignment(model)
    for u in np.unique(z):
        assert len(np.unique(label[t[z == u]])) == 1
    assert len({int(v) for v in z[np.isin(t, moved)]}) == 1
    assert label[moved[0]] == label[rows_a[-1]]


def test_max_experts_caps_every_particle() -> None:
    """Eight far-apart input clusters would each get an expert; a cap of 3 truncates the CRP."""
    rng = np.random.default_rng(30)
    centres = np.array([[i % 4 * 2.0 - 3.0, i // 4 * 4.0 - 2.0] for i in range(8)])
    k = rng.integers(0, 8, 240)
    X = centres[k] + 0.05 * rng.normal(size=(240, 2))
    Y = (k / 8.0 - 0.5)[:, None] + 0.02 * rng.normal(size=(240, 1))
    free = ROGER(2, 1, ROGERConfig(w=0.3, lambda0=0.01, max_experts=None), seed=30)
    capped = ROGER(2, 1, ROGERConfig(w=0.3, lambda0=0.01, max_experts=3), seed=30)
    free.update_many(X, Y)
    capped.update_many(X, Y)
    assert max(free.introspect()["experts_per_particle"]) >= 8
    assert max(capped.introspect()["experts_per_particle"]) == 3
    check_bookkeeping(capped)
    capped.gibbs_refine(2, all_particles=True)
    assert max(capped.introspect()["experts_per_particle"]) <= 3
    check_bookkeeping(capped)
    assert ROGERConfig().max_experts == 100


def test_gate_power_tempers_the_gate_in_prediction_and_inference() -> None:
    """``gate_power = g`` scores gates by ``g · log St``: the selection probabilities are the
    CRP weight × St^g, and with g < 1 the output likelihood can outvote the gates."""
    from backend.learners.niw import student_t_logpdf

    X, Y = sqrt_data(0, 200)
    model = ROGER(1, 1, ROGERConfig(w=0.5, gate_power=0.25), seed=0)
    model.update_many(X, Y)
    p = model.particles_[model.best_particle()]
    x = np.array([0.4])
    counts = np.array([e.n for e in p.experts], float)
    logit = np.log(counts) + 0.25 * student_t_logpdf(x, [e.gate for e in p.experts])
    expect = np.exp(logit - logit.max())
    np.testing.assert_allclose(model.expert_probabilities(x), expect / expect.sum(), rtol=1e-9)
    with pytest.raises(ValueError):
        ROGERConfig(gate_power=0.0)
    with pytest.raises(ValueError):
        ROGERConfig(gate_power=1.5)
