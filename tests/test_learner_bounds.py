"""Every learner's hyper-parameters are bounded: values outside a field's range, NaN,
±Infinity, 1e308, strings and wrong types are refused naming the field (in the Config, and
as a 422 from ``POST /api/sessions`` naming the field and its bound), and every value at a
bound runs — a learner built there learns and predicts finite numbers in the service's
dimensions (24 → 10), so no accepted value fails a session later. LWPR's receptive fields
stop at ``max_rfs`` whatever the other settings."""

from __future__ import annotations

import math
import re
from typing import Any

import annotated_types as at
import numpy as np
import pytest
from pydantic import ValidationError
from service_client import guest, open_client, sqlite_url

from backend.learners.bounds import WIDTH_RANGE
from backend.learners.lwpr import LWPR
from backend.learners.registry import LIVE_LIMITS, kinds, learner_class

__all__ = ["sqlite_url"]  # fixture

IN, OUT = 24, 10  # the AIBO platform's perception and actuation


def _range(kind: str, name: str) -> tuple[float | None, bool, float | None, bool]:
    """(low, low exclusive, high, high exclusive) of a Config field; the live limit caps
    the high end of size settings."""
    field = learner_class(kind).Config.model_fields[name]
    if name == "w":
        return WIDTH_RANGE[0], False, WIDTH_RANGE[1], False
    lo = hi = None
    lo_x = hi_x = False
    for m in field.metadata:
        if isinstance(m, at.Ge):
            lo = m.ge
        elif isinstance(m, at.Gt):
            lo, lo_x = m.gt, True
        elif isinstance(m, at.Le):
            hi = m.le
        elif isinstance(m, at.Lt):
            hi, hi_x = m.lt, True
    if name in LIVE_LIMITS.get(kind, {}):
        hi, hi_x = LIVE_LIMITS[kind][name], False
    return lo, lo_x, hi, hi_x  # type: ignore[return-value]


def _numeric_fields(kind: str) -> list[str]:
    out = []
    for name, f in learner_class(kind).Config.model_fields.items():
        if name == "w" or any(t in str(f.annotation) for t in ("float", "int")):
            out.append(name)
    return out


CASES = [(k, n) for k in kinds() for n in _numeric_fields(k)]


def _is_int(kind: str, name: str) -> bool:
    return "int" in str(learner_class(kind).Config.model_fields[name].annotation)


def _extremes(kind: str, name: str) -> list[Any]:
    """The most extreme accepted values of a field."""
    lo, lo_x, hi, hi_x = _range(kind, name)
    if name == "nu0":  # must exceed in_dim - 1; checked when the model is built
        return [IN - 1 + 1e-6, hi]
    if name == "var_floor":  # below var_prior, whose top is 1e6
        return [lo, hi / 2]
    if name == "var_prior":  # above var_floor, whose bottom is 1e-6
        return [2 * lo, hi]
    vals: list[Any] = []
    if lo is not None:
        vals.append(
            (lo + 1 if _is_int(kind, name) else (1e-300 if lo == 0 else lo * (1 + 1e-9)))
            if lo_x
            else lo
        )
    if hi is not None:
        vals.append((hi - 1 if _is_int(kind, name) else hi * (1 - 1e-9)) if hi_x else hi)
    return vals


def _refused(kind: str, name: str) -> list[Any]:
    lo, lo_x, hi, hi_x = _range(kind, name)
    bad: list[Any] = [math.nan, math.inf, -math.inf, "abc", "0.5", [1, "x"], {"a": 1}]
    if _is_int(kind, name):
        bad += [True, 2.5]
    if lo is not None:
        bad.append(lo if lo_x else lo - (1 if _is_int(kind, name) else max(abs(lo), 1) * 1e-3))
        bad.append(-1e308)
    if hi is not None:
        bad.append(hi if hi_x else hi + (1 if _is_int(kind, name) else max(abs(hi), 1) * 1e-3))
        bad.append(1e308)
    return bad


def _live_check(kind: str, params: dict[str, Any]) -> None:
    from backend.learners.registry import live_config

    live_config(kind, params)


@pytest.mark.parametrize(("kind", "name"), CASES)
def test_out_of_range_and_non_numbers_are_refused_naming_the_field(kind: str, name: str):
    for value in _refused(kind, name):
        with pytest.raises((ValidationError, ValueError)) as err:
            _live_check(kind, {name: value})
        assert name in str(err.value), (name, value, str(err.value))


# Fields bounded by another (LWPR's var_floor < var_prior), or that need another on: the
# other at its own extreme, or on.
PAIRED = {
    ("lwpr", "var_floor"): lambda v: {"var_prior": 1e6 if v > 1 else 1.0},
    ("lwpr", "var_prior"): lambda v: {"var_floor": min(0.01, v / 2)},
    # ROGER's pooled GP compares with the mode blend and the experts' noise records
    ("roger", "pooled"): lambda v: {"expert_noise": 2.0, "blend": 2.0} if v > 0 else {},
    ("roger_temporal", "pooled"): lambda v: {"expert_noise": 2.0, "blend": 2.0} if v > 0 else {},
}


@pytest.mark.parametrize(("kind", "name"), CASES)
def test_every_accepted_extreme_learns_and_predicts_finite_numbers(kind: str, name: str):
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (40, IN))
    Y = np.tanh(X[:, :OUT] * 2)
    klass = learner_class(kind)
    for value in _extremes(kind, name):
        if name in ("particles",) and value > 10:
            X, Y = X[:12], Y[:12]  # 50 particles: a few updates show it runs
        params = {name: value, **PAIRED.get((kind, name), lambda v: {})(value)}
        cfg = klass.Config(**params)
        _live_check(kind, params)
        m = klass(IN, OUT, cfg, seed=0)
        for x, y in zip(X, Y, strict=True):
            m.update(x, y)
            out, conf = m.predict(x)
            assert np.all(np.isfinite(out)) and 0.0 <= conf <= 1.0, (name, value, out, conf)
        out, conf = m.predict(rng.uniform(-1, 1, IN))
        assert np.all(np.isfinite(out)) and 0.0 <= conf <= 1.0, (name, value)


def test_lwpr_stops_creating_receptive_fields_at_max_rfs():
    # Every point in a new place with pin-prick RFs: without the cap one RF per point and
    # output (the 10 440 RFs, 436 MB in 93 s of w_gen 0.999, init_D 1e9).
    m = LWPR(IN, OUT, LWPR.Config(w_gen=0.999, init_D=1e6, max_rfs=60))
    X = np.random.default_rng(1).uniform(-1, 1, (200, IN))
    for x in X:
        m.update(x, np.zeros(OUT))
    assert sum(m.num_rfs()) == 60
    assert len(m._buf) <= 60  # the buffers do not grow past the cap either
    assert np.all(np.isfinite(m.predict(X[0])[0]))


def test_lwpr_var_floor_must_be_below_var_prior():
    with pytest.raises(ValidationError, match="var_floor"):
        LWPR.Config(var_floor=1.0, var_prior=1.0)


def test_infinite_width_is_refused_not_stored_as_null():
    with pytest.raises(ValidationError, match="finite"):
        learner_class("sogp").Config(w=math.inf)
    with pytest.raises(ValidationError):
        learner_class("sogp").Config(w=[0.1] * 23 + [math.inf])


def _http_refused(kind: str, name: str) -> list[Any]:
    """Too large, negative (or below the bound), 1e308 both ways and a string."""
    lo, _, hi, hi_x = _range(kind, name)
    bad: list[Any] = [1e308, -1e308, "0.5"]
    if hi is not None:
        bad.append(hi if hi_x else hi * 10 if hi > 0 else hi + 1)
    if lo is not None:
        bad.append(-1 if lo >= 0 else lo * 10)
    return bad


def _names_its_bound(err: dict[str, Any], value: Any) -> bool:
    """The entry says which bound was broken: pydantic's ctx (and the number in msg), the
    live limit, or that a number was expected."""
    msg = err["msg"]
    if isinstance(value, str):
        return "valid number" in msg or "valid integer" in msg
    if isinstance(value, float) and err["type"] == "int_type":  # 1e308 for a count
        return "valid integer" in msg
    if "ctx" in err:
        said = [float(x) for x in re.findall(r"-?[0-9][0-9.e+-]*", msg)]
        return any(float(v) in said for v in err["ctx"].values())
    return "finite" in msg or "at most" in msg or "width" in msg


def test_bad_learner_params_are_422_naming_the_field_and_bound(sqlite_url: str):
    c = open_client(sqlite_url)
    try:
        _, h = guest(c)
        for kind, name in CASES:
            for value in _http_refused(kind, name):
                body = {
                    "platform": "virtual",
                    "learner_kind": kind,
                    "learner_params": {name: value},
                }
                r = c.post("/api/sessions", json=body, headers=h)
                assert r.status_code == 422, (kind, name, value, r.text)
                errs = r.json()["detail"]
                assert [e["loc"] for e in errs] == [["body", "learner_params", name]], errs
                assert _names_its_bound(errs[0], value), (kind, name, value, errs)
            # NaN and Infinity are not JSON: sent anyway, they are refused at the field too
            for const in ("NaN", "Infinity", "-Infinity", "1e999"):
                raw = f'{{"learner_kind": "{kind}", "learner_params": {{"{name}": {const}}}}}'
                r = c.post(
                    "/api/sessions", content=raw, headers={**h, "content-type": "application/json"}
                )
                assert r.status_code == 422, (kind, name, const, r.text)
                [err] = r.json()["detail"]
                assert err["loc"] == ["body", "learner_params", name], err
                assert "finite" in err["msg"], err
        # the cases, by their words
        for kind, params, words in (
            ("sogp", {"w": 1e308}, "kernel width must be in [0.001, 1000]"),
            ("sogp", {"noise": 1e-300}, "greater than or equal to 0.000001"),
            ("roger", {"particles": 10**6}, "particles must be at most 50 in a live session"),
            ("lwpr", {"init_D": 1e9}, "less than or equal to 1000000"),
            ("lwpr", {"max_rfs": 10**6}, "max_rfs must be at most 1000 in a live session"),
        ):
            body = {"platform": "virtual", "learner_kind": kind, "learner_params": params}
            r = c.post("/api/sessions", json=body, headers=h)
            assert r.status_code == 422 and words in r.json()["detail"][0]["msg"], r.text
        # a bound that depends on the platform (ROGER's nu0 > in_dim - 1) is refused when
        # the learner is built, still before anything of the session is made
        body = {"platform": "aibo", "task": "ugs", "learner_kind": "roger"}
        body["learner_params"] = {"nu0": 5}  # the AIBO's perception has 24 dimensions
        r = c.post("/api/sessions", json=body, headers=h)
        assert r.status_code == 422 and "nu0 must exceed in_dim - 1 = 23" in r.text, r.text
        assert c.get("/api/sessions", headers=h).json() == []  # no row
        assert c.app.state.registry.live() == []  # type: ignore[attr-defined]
    finally:
        c.__exit__(None, None, None)
