"""bench.functions: scoring pieces and a reduced run of the square-root multimap pattern."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench import functions as fb
from bench import multimaps as mm


def test_multimap_error_is_distance_to_nearest_existing_branch():
    branches = np.array([[1.0, -1.0], [2.0, np.nan], [0.5, 0.4]])
    pred = np.array([-0.8, 1.0, 0.0])
    np.testing.assert_allclose(fb.multimap_se(pred, branches), [0.04, 1.0, 0.16])


def test_unit_scaler_maps_training_range_onto_unit_interval():
    A = np.array([[0.0, 5.0], [10.0, 5.0], [5.0, 5.0]])
    s = fb.UnitScaler(A)
    np.testing.assert_allclose(s.to_unit(A), [[-1, 0], [1, 0], [0, 0]])
    np.testing.assert_allclose(s.from_unit(s.to_unit(A)), A)


def test_generators_match_their_documented_shapes():
    (syn,) = fb.synthetic_splits(n=400)
    x = syn.X[:, 0]
    assert not np.any((x > fb.SYN_GAP[0]) & (x < fb.SYN_GAP[1]))
    lo, hi = fb.SYN_OVERLAP
    inside = (x >= lo) & (x <= hi)
    below = syn.Y[:, 0] < fb.synthetic_f0(x) - fb.SYN_OFFSET / 2
    assert 0.3 < below[inside].mean() < 0.7  # two branches, about half the points each
    assert not below[~inside].any()
    (sq,) = fb.sqrt_splits(n=300)
    assert sq.X.min() >= 0 and sq.X.max() <= 1
    assert 0.3 < np.mean(sq.Y[:, 0] > 0) < 0.7
    (cr,) = fb.cross_splits()
    assert cr.X.shape == (500, 2) and cr.Xt.shape == (41 * 41, 2)


def test_boston_folds_cover_every_row_once():
    splits = list(fb.boston_splits())
    assert len(splits) == 10
    assert sum(len(s.Xt) for s in splits) == 506
    assert all(s.X.shape[1] == 13 and len(s.X) + len(s.Xt) == 506 for s in splits)


def test_roger_beats_unimap_learners_on_the_square_root():
    results = fb.run(only=["sqrt"], quick=True, roger_seeds=2)
    mse = results["sqrt"].mse
    assert mse["roger"] * 4 <= mse["sogp"]
    assert mse["roger"] * 4 <= mse["lwpr"]
    # A unimap learner averages the branches: it predicts about 0, i.e. error ≈ E[x] = 0.5.
    assert 0.2 < mse["gp"] < 0.6
    assert results["sqrt"].roger_experts == 2


def test_cli_prints_one_json_object_last(capsys, monkeypatch):
    monkeypatch.setattr(fb, "LEARNERS", ("lwpr", "gp"))
    fb.main(["--json", "--quick", "--only", "sqrt"])
    last = capsys.readouterr().out.strip().splitlines()[-1]
    summary = json.loads(last)
    assert set(summary["sqrt"]) == {"lwpr", "sogp", "roger", "gp"}
    assert summary["sqrt"]["roger"] is None and summary["sqrt_roger_experts"] is None
    assert summary["sqrt"]["lwpr"] > 0.1  # LWPR averages the two branches


def test_generated_only_runs_every_generated_set_and_nothing_else(monkeypatch):
    ran: list[str] = []
    monkeypatch.setattr(fb, "run", lambda quick, only, *a: ran.extend(only) or {})
    monkeypatch.setattr(fb, "report", lambda results, hand: {})
    fb.main(["--generated-only"])
    assert ran == list(mm.GENERATED)
    with pytest.raises(SystemExit):
        fb.main(["--generated-only", "--only", "sqrt"])


def test_ml2_kernel_is_fitted_on_training_data_only(monkeypatch):
    monkeypatch.setattr(fb, "LEARNERS", ("sogp", "gp"))
    (split,) = fb.cross_splits(n=120)
    other = fb.Split(split.X, split.Y, split.Xt[::7], split.branches[::7])
    a = fb.run_dataset("cross", [split], fb.SETTINGS["cross"])
    b = fb.run_dataset("cross", [other], fb.SETTINGS["cross"])
    assert a.kernels == b.kernels  # the test inputs do not enter the fit
    (k,) = a.kernels["gp"]
    assert isinstance(k["w"], tuple) and len(k["w"]) == 2  # ARD on the 2-D input
    assert a.kernels["sogp"] == a.kernels["gp"]
    hand = fb.run_dataset("cross", [split], fb.SETTINGS["cross"], hand_tuned=True)
    assert hand.kernels["gp"] == [{"w": 0.14, "noise": 0.05}]
    # ROGER keeps the hand-set kernel on the 1-D multimaps.
    s = fb.SETTINGS["sqrt"]
    fitted = fb.replace(s, w=0.01, noise=5.0)
    assert fb.learner_settings("roger", s, fitted) is s
    assert fb.learner_settings("sogp", s, fitted) is fitted
    assert fb.learner_settings("lwpr", s, fitted) is s


def test_generated_sets_have_the_documented_shape():
    from bench import multimaps as mm

    assert len(mm.MULTIMAPS) == 3 * 3 * 2 + 4 and set(mm.UNIMAPS) == {
        f"hetero{d}d" for d in (1, 2, 3)
    }
    (co,) = mm.GENERATED["mm4b3d_coherent"]()
    (sh,) = mm.GENERATED["mm4b3d_shuffled"]()
    assert co.X.shape == (4 * 200, 3) and co.branches.shape == (mm.N_TEST, 4)
    runs = np.diff(np.flatnonzero(np.diff(co.labels) != 0))
    assert runs.min() >= mm.RUNS[0] and runs.max() <= mm.RUNS[1]  # branch-coherent runs
    assert np.mean(sh.labels[1:] != sh.labels[:-1]) > 0.6  # shuffled: a new draw each point
    # The branches' mean is 0 everywhere: a unimap that averages them is off every branch.
    np.testing.assert_allclose(co.branches.mean(axis=1), 0.0, atol=1e-12)
    (he,) = mm.GENERATED["hetero2d"]()
    sigma = mm.hetero_sigma(he.X)
    assert sigma.min() < 0.03 and sigma.max() > 0.25
    assert set(fb.TABLE_4_2) == {"boston", "cross", "synthetic", "sqrt"}
    assert all(n in fb.DATASETS for n in mm.GENERATED)
