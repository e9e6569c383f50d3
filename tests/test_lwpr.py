"""LWPR (thesis Algorithm 4.3; Vijayakumar, D'Souza & Schaal 2005) behaviour tests."""

from __future__ import annotations

import numpy as np
import pytest

from backend.learners import LearnerInputError, learner_class, load_learner
from backend.learners.lwpr import LWPR, LWPRConfig


def cross(X: np.ndarray) -> np.ndarray:
    return np.max(
        np.stack(
            [
                np.exp(-10 * X[:, 0] ** 2),
                np.exp(-50 * X[:, 1] ** 2),
                1.25 * np.exp(-5 * (X[:, 0] ** 2 + X[:, 1] ** 2)),
            ]
        ),
        axis=0,
    )


def grid41() -> np.ndarray:
    g = np.linspace(-1, 1, 41)
    a, b = np.meshgrid(g, g, indexing="ij")
    return np.column_stack([a.ravel(), b.ravel()])


def train_epochs(m: LWPR, X: np.ndarray, Y: np.ndarray, epochs: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(epochs):
        p = rng.permutation(len(X))
        m.update_many(X[p], Y[p])


def test_registered_under_lwpr():
    assert learner_class("lwpr") is LWPR


def test_defaults_are_thesis_settings():
    cfg = LWPRConfig()
    assert cfg.w_gen == 0.2 and cfg.init_D == 100.0


@pytest.mark.slow
def test_fits_cross_like_the_authors_example():
    # test_lwpr_2D.m: 500 noisy points, 20 epochs, init_D = 25 I, init_alpha = 250, meta 250.
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (500, 2))
    Y = (cross(X) + rng.normal(0, 0.1, 500))[:, None]
    cfg = LWPRConfig(init_D=25.0, init_alpha=250.0, meta=True, meta_rate=250.0, diag_only=False)
    m = LWPR(2, 1, cfg)
    train_epochs(m, X, Y, 20, seed=1)
    Xt = grid41()
    yp, conf = m.predict_many(Xt)
    mse = float(np.mean((yp[:, 0] - cross(Xt)) ** 2))
    assert mse < 0.02
    assert 10 <= m.num_rfs()[0] <= 200
    assert np.all((conf >= 0) & (conf <= 1))


def test_new_rf_only_where_every_activation_is_below_w_gen():
    cfg = LWPRConfig(init_D=100.0, w_gen=0.2, update_D=False)
    m = LWPR(1, 1, cfg)
    m.update(np.array([0.0]), np.array([1.0]))
    assert m.num_rfs() == [1]
    # exp(-0.5 * 100 * 0.15²) = 0.32 > w_gen: absorbed by the existing RF.
    m.update(np.array([0.15]), np.array([1.0]))
    assert m.num_rfs() == [1]
    # exp(-0.5 * 100 * 0.25²) = 0.044 < w_gen: a new RF centred on the point.
    m.update(np.array([0.25]), np.array([1.0]))
    assert m.num_rfs() == [2]
    np.testing.assert_allclose(m.rf_.c[:, 0], [0.0, 0.25])
    np.testing.assert_allclose(m.rf_.D[1], [[100.0]])
    w = m.activations(np.array([0.25]))
    np.testing.assert_allclose(w, [np.exp(-0.5 * 100 * 0.25**2), 1.0])


def test_rf_count_grows_as_w_gen_rises():
    X = np.linspace(-1, 1, 200)[:, None]
    counts = []
    for w_gen in (0.1, 0.4, 0.8):
        m = LWPR(1, 1, LWPRConfig(w_gen=w_gen, update_D=False))
        m.update_many(X, np.sin(3 * X))
        counts.append(m.num_rfs()[0])
    assert counts[0] < counts[1] < counts[2]


def test_projections_grow_when_the_data_need_them():
    # Batch PLS on these data leaves MSE 0.47, 0.15, 0 after 1, 2, 3 projections: the third
    # still halves the error, so LWPR must add it.
    rng = np.random.default_rng(0)
    scale = np.array([1.0, 0.5, 0.25])
    a = np.array([1.0, -2.0, 4.0])
    X = rng.uniform(-1, 1, (1500, 3)) * scale
    Y = (X @ a + rng.normal(0, 0.01, len(X)))[:, None]
    Xt = rng.uniform(-1, 1, (300, 3)) * scale
    errs = {}
    for th in (0.5, 1e-9):
        m = LWPR(3, 1, LWPRConfig(init_D=0.01, update_D=False, add_threshold=th))
        train_epochs(m, X, Y, 2, seed=1)
        errs[th] = float(np.mean((m.predict_many(Xt)[0][:, 0] - Xt @ a) ** 2))
        assert m.num_rfs() == [1]
        assert m.num_projections()[0].tolist() == ([3] if th == 0.5 else [2])
    assert errs[0.5] < 0.005 < 0.05 < errs[1e-9]


def test_one_dimensional_input_uses_one_projection():
    m = LWPR(1, 1, LWPRConfig(init_D=1.0))
    X = np.linspace(-1, 1, 300)[:, None]
    m.update_many(X, X**2)
    assert set(m.num_projections()[0].tolist()) == {1}


@pytest.mark.parametrize(
    ("target", "init_D", "grows"),
    [(lambda x: np.sin(12 * x), 1.0, True), (lambda x: 0.5 * x, 100.0, False)],
    ids=["narrow-feature", "wide-feature"],
)
def test_metric_adapts_to_feature_width(target, init_D, grows):
    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, (400, 1))
    Y = target(X) + rng.normal(0, 0.05, X.shape)
    m = LWPR(1, 1, LWPRConfig(init_D=init_D, meta=True, init_alpha=250.0))
    train_epochs(m, X, Y, 8, seed=4)
    d_median = np.median(m.rf_.D[:, 0, 0])
    if grows:
        assert d_median > 20 * init_D
    else:
        assert d_median < 0.6 * init_D
    fixed = LWPR(1, 1, LWPRConfig(init_D=init_D, update_D=False))
    train_epochs(fixed, X, Y, 1, seed=4)
    np.testing.assert_allclose(fixed.rf_.D[:, 0, 0], init_D)


def test_winner_and_blend_differ_sensibly():
    rng = np.random.default_rng(5)
    X = rng.uniform(-1, 1, (400, 1))
    Y = np.sin(3 * X) + rng.normal(0, 0.02, X.shape)
    m = LWPR(1, 1, LWPRConfig(init_D=50.0, update_D=False))
    train_epochs(m, X, Y, 3, seed=6)
    Xt = np.linspace(-0.9, 0.9, 181)[:, None]
    yb, yw = np.empty(len(Xt)), np.empty(len(Xt))
    for i, x in enumerate(Xt):
        yb[i] = m.predict_with(x, "blend")[0][0]
        yw[i] = m.predict_with(x, "winner")[0][0]
        w, yk, _ = m.local(x)
        assert yw[i] == pytest.approx(yk[np.argmax(w)])
        assert yk.min() - 1e-12 <= yb[i] <= yk.max() + 1e-12
    truth = np.sin(3 * Xt[:, 0])
    rms_b = np.sqrt(np.mean((yb - truth) ** 2))
    rms_w = np.sqrt(np.mean((yw - truth) ** 2))
    # Both predict the same function; blending local lines is smoother and closer to it,
    # the winner jumps where the most active RF changes.
    assert rms_b < rms_w < 0.06
    assert np.max(np.abs(np.diff(yw))) > 2 * np.max(np.abs(np.diff(yb)))
    assert 1e-3 < np.mean(np.abs(yb - yw)) < 0.05
    winner = LWPR(1, 1, m.config.model_copy(update={"prediction": "winner"}))
    winner.rf_ = m.rf_
    assert winner.predict(Xt[7])[0][0] == pytest.approx(m.predict_with(Xt[7], "winner")[0][0])
    with pytest.raises(ValueError):
        m.predict_with(Xt[0], "average")


def test_confidence_high_near_data_and_zero_far_away():
    rng = np.random.default_rng(7)
    X = rng.uniform(-1, 0, (300, 1))
    Y = 0.5 * X + rng.normal(0, 0.02, X.shape)
    m = LWPR(1, 1, LWPRConfig(init_D=25.0))
    train_epochs(m, X, Y, 2, seed=8)
    _, near = m.predict(np.array([-0.5]))
    _, far = m.predict(np.array([3.0]))
    assert near > 0.8
    assert far == 0.0
    _, _, var = m.predict_with(np.array([-0.5]), "blend")
    assert 0 < var[0] < 0.01


def test_untrained_model_predicts_zero_with_no_confidence():
    m = LWPR(2, 3)
    y, c = m.predict(np.zeros(2))
    np.testing.assert_array_equal(y, np.zeros(3))
    assert c == 0.0


def test_pruning_removes_the_narrower_of_two_overlapping_rfs():
    m = LWPR(1, 1, LWPRConfig(init_D=100.0, w_gen=0.2, w_prune=0.5, update_D=False))
    m.update(np.array([0.0]), np.array([0.0]))
    m.update(np.array([0.2]), np.array([0.0]))  # w = 0.135 < w_gen: second RF
    assert m.num_rfs() == [2]
    # Widen both (as metric adaptation would) so that they overlap: at 0.1 they activate
    # 0.96 (D = 9) and 0.98 (D = 4), both above w_prune.
    m.rf_.M[:] = [[[3.0]], [[2.0]]]
    m.rf_.D[:] = [[[9.0]], [[4.0]]]
    m.update(np.array([0.1]), np.array([0.0]))
    assert m.num_rfs() == [1]
    assert m.rf_.D[0, 0, 0] == 4.0  # the wider one survives
    assert m.introspect()["pruned"] == 1


def test_outputs_are_independent_models():
    rng = np.random.default_rng(9)
    X = rng.uniform(-1, 1, (200, 2))
    Y = np.column_stack([np.sin(2 * X[:, 0]), X[:, 1] ** 2])
    both = LWPR(2, 2, LWPRConfig(init_D=10.0))
    both.update_many(X, Y)
    for j in range(2):
        one = LWPR(2, 1, LWPRConfig(init_D=10.0))
        one.update_many(X, Y[:, [j]])
        assert one.num_rfs()[0] == both.num_rfs()[j]
        np.testing.assert_allclose(
            one.predict_many(X[:20])[0][:, 0], both.predict_many(X[:20])[0][:, j]
        )


def test_save_load_predicts_identically_and_keeps_learning(tmp_path):
    rng = np.random.default_rng(10)
    X = rng.uniform(-1, 1, (300, 3))
    Y = np.column_stack([np.sin(X.sum(1)), X[:, 0] * X[:, 1]])
    m = LWPR(3, 2, LWPRConfig(init_D=5.0, meta=True, diag_only=False))
    train_epochs(m, X, Y, 2, seed=11)
    path = tmp_path / "lwpr.npz"
    m.save(path)
    r = load_learner(path)
    assert isinstance(r, LWPR) and r.config == m.config and r.n_seen_ == m.n_seen_
    Xt = rng.uniform(-1, 1, (50, 3))
    for a, b in zip(m.predict_many(Xt), r.predict_many(Xt), strict=True):
        np.testing.assert_array_equal(a, b)
    m.update_many(Xt, Xt[:, :2])
    r.update_many(Xt, Xt[:, :2])
    np.testing.assert_array_equal(m.predict_many(X[:30])[0], r.predict_many(X[:30])[0])
    assert m.introspect() == r.introspect()
    with np.load(path, allow_pickle=False) as npz:
        assert all(npz[k].dtype != object for k in npz.files)


def test_bad_input_raises_and_changes_nothing(tmp_path):
    m = LWPR(2, 1)
    m.update_many(np.array([[0.0, 0.0], [0.5, 0.5]]), np.array([[1.0], [2.0]]))
    before = m.predict_many(np.array([[0.1, 0.1]]))
    n, rfs = m.n_seen_, m.num_rfs()
    for x, y in (([0.0], [1.0]), ([0.0, np.nan], [1.0]), ([0.0, 0.0], [np.inf])):
        with pytest.raises(LearnerInputError):
            m.update(np.array(x), np.array(y))
    assert m.n_seen_ == n and m.num_rfs() == rfs
    np.testing.assert_array_equal(before[0], m.predict_many(np.array([[0.1, 0.1]]))[0])


def test_update_does_not_mutate_inputs():
    m = LWPR(2, 1)
    x, y = np.array([0.3, -0.2]), np.array([0.7])
    xc, yc = x.copy(), y.copy()
    for _ in range(5):
        m.update(x, y)
    np.testing.assert_array_equal(x, xc)
    np.testing.assert_array_equal(y, yc)


def test_introspect_reports_structure():
    m = LWPR(2, 2)
    m.update_many(np.random.default_rng(0).uniform(-1, 1, (50, 2)), np.zeros((50, 2)))
    info = m.introspect()
    assert info["points_seen"] == 50
    assert info["receptive_fields"] == sum(m.num_rfs()) > 2
    assert info["memory_bytes"] > 0
    assert info["mean_projections"] == 2.0


def test_young_rfs_predict_their_mean_target_with_low_confidence():
    m = LWPR(3, 1)  # init_D = 100: in 3-D every point below starts its own RF
    pts = np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 0.5]])
    m.update_many(pts, np.array([[0.8], [-0.4]]))
    assert m.num_rfs() == [2] and not m.rf_.trustworthy.any()
    y, conf = m.predict(pts[1])
    assert y[0] == pytest.approx(-0.4) and conf == pytest.approx(0.5)
    x = np.array([0.05, 0.0, 0.0])
    y, conf = m.predict(x)
    w = np.exp(-0.5 * 100 * 0.05**2)
    assert y[0] == pytest.approx(0.8) and conf == pytest.approx(0.5 * w)
    library = LWPR(3, 1, LWPRConfig(untrusted_fallback=False))
    library.update_many(pts, np.array([[0.8], [-0.4]]))
    y, conf = library.predict(pts[1])
    assert y[0] == 0.0 and conf == 0.0


def test_pruning_and_growth_stay_within_one_output():
    m = LWPR(1, 2, LWPRConfig(init_D=100.0, w_gen=0.2, w_prune=0.7, update_D=False))
    m.update(np.array([0.0]), np.array([0.0, 1.0]))
    m.update(np.array([0.2]), np.array([0.0, 1.0]))
    assert m.num_rfs() == [2, 2]
    # Widen output 0's two RFs so that they overlap; output 1's stay narrow.
    rows = np.flatnonzero(m.rf_.out == 0)
    m.rf_.M[rows] = [[[3.0]], [[2.0]]]
    m.rf_.D[rows] = [[[9.0]], [[4.0]]]
    m.update(np.array([0.1]), np.array([0.0, 1.0]))
    assert m.num_rfs()[0] == 1 and m.n_pruned_ == [1, 0]
    assert m.rfs(0).D[0, 0, 0] == 4.0
    # Output 1: activations at 0.1 are 0.61 for both RFs (> w_gen, < w_prune): no change.
    assert m.num_rfs()[1] == 2
    np.testing.assert_allclose(m.rfs(1).c[:, 0], [0.0, 0.2])
