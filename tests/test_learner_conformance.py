"""One conformance suite for every registered learner kind (after river's ``checks`` and
scikit-learn's ``parametrize_with_checks``): a learner that registers joins automatically."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from backend.learners.base import Learner, LearnerFormatError, LearnerInputError
from backend.learners.registry import kinds, learner_class, load_learner

IN_DIM, OUT_DIM, N_TRAIN = 3, 2, 40
KINDS = kinds()


def _data(seed: int = 0, n: int = N_TRAIN) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, IN_DIM))
    Y = np.c_[np.sin(2 * X[:, 0]) * X[:, 1], 0.5 * X[:, 2] - X[:, 0] ** 2]
    return X, Y + 0.05 * rng.standard_normal(Y.shape)


def _probes(seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.uniform(-1, 1, (15, IN_DIM)), np.full((1, IN_DIM), 5.0)])


def _make(kind: str, seed: int | None = 0) -> Learner:
    return learner_class(kind)(IN_DIM, OUT_DIM, seed=seed)


def _trained(kind: str, seed: int | None = 0) -> Learner:
    learner = _make(kind, seed)
    X, Y = _data()
    learner.update_many(X, Y)
    return learner


def _snapshot(learner: Learner, path: Path) -> dict[str, object]:
    """Everything a saved file holds, for comparing learner state before and after."""
    learner.save(path)
    with np.load(path, allow_pickle=False) as npz:
        snap: dict[str, object] = {k: npz[k].copy() for k in npz.files if k != "__header__"}
        snap["__header__"] = json.loads(bytes(npz["__header__"]).decode())
    return snap


def _assert_same_snapshot(a: dict[str, object], b: dict[str, object]) -> None:
    assert a.keys() == b.keys()
    assert a["__header__"] == b["__header__"]
    for key in a:
        if key != "__header__":
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def _rewrite(src: Path, dst: Path, header=None, arrays=None) -> None:
    """Write ``src`` back to ``dst`` with the header and/or arrays replaced."""
    with np.load(src, allow_pickle=False) as npz:
        old_header = json.loads(bytes(npz["__header__"]).decode())
        old_arrays = {k: npz[k] for k in npz.files if k != "__header__"}
    h = header(old_header) if header else old_header
    a = arrays(old_arrays) if arrays else old_arrays
    buf = io.BytesIO()
    np.savez(buf, __header__=np.frombuffer(json.dumps(h).encode(), dtype=np.uint8), **a)
    dst.write_bytes(buf.getvalue())


def test_the_builtin_learners_are_registered() -> None:
    assert "sogp" in KINDS
    for kind in KINDS:
        assert learner_class(kind).kind == kind


@pytest.mark.parametrize("kind", KINDS)
def test_update_does_not_mutate_its_input(kind: str) -> None:
    learner = _make(kind)
    X, Y = _data()
    X0, Y0 = X.copy(), Y.copy()
    learner.update_many(X[:20], Y[:20])
    for x, y in zip(X[20:], Y[20:], strict=True):
        learner.update(x, y)
        learner.predict(x)
    learner.predict_many(X)
    np.testing.assert_array_equal(X, X0)
    np.testing.assert_array_equal(Y, Y0)


@pytest.mark.parametrize("kind", KINDS)
def test_update_returns_none_and_counts_points(kind: str) -> None:
    learner = _make(kind)
    X, Y = _data()
    assert learner.introspect()["points_seen"] == 0
    assert learner.update(X[0], Y[0]) is None
    assert learner.update_many(X[1:], Y[1:]) is None
    info = learner.introspect()
    assert info["points_seen"] == N_TRAIN
    assert isinstance(info["memory_bytes"], int) and info["memory_bytes"] > 0


@pytest.mark.parametrize("kind", KINDS)
def test_predictions_have_the_output_shape_and_confidence_in_unit_interval(kind: str) -> None:
    fresh = _make(kind)
    learner = _trained(kind)
    X, _ = _data()
    for model in (fresh, learner):
        y, conf = model.predict(X[0])
        assert y.shape == (OUT_DIM,) and np.all(np.isfinite(y))
        assert isinstance(conf, float) and 0.0 <= conf <= 1.0
        Yp, C = model.predict_many(np.concatenate([X, _probes()]))
        assert Yp.shape == (N_TRAIN + 16, OUT_DIM) and np.all(np.isfinite(Yp))
        assert np.all((C >= 0.0) & (C <= 1.0))
    # Training has taught it something: more confident on the data than the fresh learner.
    assert learner.predict_many(X)[1].mean() > fresh.predict_many(X)[1].mean()


@pytest.mark.parametrize("kind", KINDS)
def test_save_load_predict_is_identical(kind: str, tmp_path: Path) -> None:
    # Predictions may draw from the learner's generator (ROGER samples an expert), so each
    # copy is compared on its first predictions after the state that was saved.
    for learner in (_make(kind), _trained(kind)):
        path = tmp_path / "l.npz"
        learner.save(path)
        expected = learner.predict_many(_probes())
        for loader in (load_learner, lambda p: load_learner(p, learner_class(kind))):
            loaded = loader(path)
            assert type(loaded) is type(learner)
            assert loaded.get_params() == learner.get_params()
            assert loaded.introspect()["points_seen"] == learner.introspect()["points_seen"]
            got = loaded.predict_many(_probes())
            for a, b in zip(expected, got, strict=True):
                np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("kind", KINDS)
def test_clone_is_fresh_with_the_same_params(kind: str, tmp_path: Path) -> None:
    learner = _trained(kind)
    before = _snapshot(learner, tmp_path / "before.npz")
    twin = learner.clone()
    assert type(twin) is type(learner)
    assert twin.get_params() == learner.get_params()
    assert twin.introspect()["points_seen"] == 0
    fresh = _make(kind)
    _assert_same_snapshot(_snapshot(twin, tmp_path / "t.npz"), _snapshot(fresh, tmp_path / "f.npz"))
    for a, b in zip(twin.predict_many(_probes()), fresh.predict_many(_probes()), strict=True):
        np.testing.assert_array_equal(a, b)
    # The clone shares no state: training it leaves the original alone.
    X, Y = _data(seed=5)
    twin.update_many(X, Y)
    _assert_same_snapshot(before, _snapshot(learner, tmp_path / "after.npz"))


@pytest.mark.parametrize("kind", KINDS)
def test_same_seed_same_data_same_learner(kind: str, tmp_path: Path) -> None:
    a, b = _trained(kind, seed=3), _trained(kind, seed=3)
    _assert_same_snapshot(_snapshot(a, tmp_path / "a.npz"), _snapshot(b, tmp_path / "b.npz"))
    for pa, pb in zip(a.predict_many(_probes()), b.predict_many(_probes()), strict=True):
        np.testing.assert_array_equal(pa, pb)


BAD_X = {
    "short": np.zeros(IN_DIM - 1),
    "long": np.zeros(IN_DIM + 1),
    "matrix": np.zeros((IN_DIM, 1)),
    "nan": np.array([0.0, np.nan, 0.0]),
    "inf": np.array([np.inf, 0.0, 0.0]),
    "text": np.array(["a", "b", "c"]),
}
BAD_Y = {
    "short": np.zeros(OUT_DIM - 1),
    "long": np.zeros(OUT_DIM + 1),
    "nan": np.array([np.nan, 0.0]),
    "inf": np.array([0.0, -np.inf]),
}


@pytest.mark.parametrize("kind", KINDS)
def test_bad_input_raises_and_changes_nothing(kind: str, tmp_path: Path) -> None:
    learner = _trained(kind)
    before = _snapshot(learner, tmp_path / "before.npz")
    reference = load_learner(tmp_path / "before.npz")
    X, Y = _data(seed=7, n=5)
    attempts = [lambda x=x: learner.update(x, Y[0]) for x in BAD_X.values()]
    attempts += [lambda y=y: learner.update(X[0], y) for y in BAD_Y.values()]
    attempts += [lambda x=x: learner.predict(x) for x in BAD_X.values()]
    bad_rows = X.copy()
    bad_rows[3, 1] = np.nan
    attempts += [
        lambda: learner.update_many(bad_rows, Y),  # a bad row after good ones
        lambda: learner.update_many(X, Y[:4]),  # row counts differ
        lambda: learner.update_many(X[:, :2], Y),
        lambda: learner.predict_many(bad_rows),
    ]
    for attempt in attempts:
        with pytest.raises(LearnerInputError):
            attempt()
    _assert_same_snapshot(before, _snapshot(learner, tmp_path / "after.npz"))
    got, expected = learner.predict_many(_probes()), reference.predict_many(_probes())
    for a, b in zip(got, expected, strict=True):
        np.testing.assert_array_equal(a, b)


def _flip_bytes(path: Path, dst: Path) -> None:
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    for i in range(mid, min(mid + 16, len(data))):
        data[i] ^= 0xFF
    dst.write_bytes(bytes(data))


def _first_array(arrays: dict[str, np.ndarray]) -> str:
    return sorted(k for k, v in arrays.items() if v.size > 0)[0]


TAMPERINGS = {
    "wrong version": lambda src, dst: _rewrite(src, dst, header=lambda h: {**h, "version": 99}),
    "not a learner file": lambda src, dst: _rewrite(
        src, dst, header=lambda h: {**h, "format": "x"}
    ),
    "unknown kind": lambda src, dst: _rewrite(src, dst, header=lambda h: {**h, "kind": "nope"}),
    "bad config": lambda src, dst: _rewrite(
        src,
        dst,
        header=lambda h: {**h, "params": {**h["params"], "config": {"no_such_setting": 1}}},
    ),
    "missing array": lambda src, dst: _rewrite(
        src, dst, arrays=lambda a: {k: v for k, v in a.items() if k != _first_array(a)}
    ),
    "array of the wrong shape": lambda src, dst: _rewrite(
        src,
        dst,
        arrays=lambda a: {
            k: (np.zeros(v.size + 3) if k == _first_array(a) else v) for k, v in a.items()
        },
    ),
    "flipped bytes": _flip_bytes,
    "truncated": lambda src, dst: dst.write_bytes(src.read_bytes()[: len(src.read_bytes()) // 2]),
    "empty": lambda src, dst: dst.write_bytes(b""),
    "not a zip": lambda src, dst: dst.write_bytes(b"hello, I am not a learner"),
}


@pytest.mark.parametrize("tampering", TAMPERINGS)
@pytest.mark.parametrize("kind", KINDS)
def test_tampered_or_foreign_files_raise_format_error(
    kind: str, tampering: str, tmp_path: Path
) -> None:
    src, dst = tmp_path / "good.npz", tmp_path / "bad.npz"
    _trained(kind).save(src)
    TAMPERINGS[tampering](src, dst)
    with pytest.raises(LearnerFormatError):
        load_learner(dst)


@pytest.mark.parametrize("kind", KINDS)
def test_loading_a_file_of_another_kind_raises(kind: str, tmp_path: Path) -> None:
    path = tmp_path / "l.npz"
    _make(kind).save(path)
    # A class other than the file's own kind refuses it: another registered kind, and an
    # unregistered subclass of this one (so the check runs however many kinds exist).
    Sub = type("Sub", (learner_class(kind),), {})
    for other in [learner_class(k) for k in KINDS if k != kind] + [Sub]:
        with pytest.raises(LearnerFormatError):
            load_learner(path, other)


def test_saved_files_hold_no_pickles(tmp_path: Path) -> None:
    for kind in KINDS:
        path = tmp_path / f"{kind}.npz"
        _trained(kind).save(path)
        with zipfile.ZipFile(path) as zf:
            for name in zf.namelist():
                with zf.open(name) as f:
                    magic = f.read(6)
                assert magic == b"\x93NUMPY", name
        with np.load(path, allow_pickle=False) as npz:
            for key in npz.files:
                assert npz[key].dtype != object
