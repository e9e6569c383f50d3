"""Learner kinds by name, for configs, saved files and the service's learner picker."""

from __future__ import annotations

import json
import math
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from backend.learners.base import FORMAT_VERSION, Learner, LearnerConfig, LearnerFormatError

_KINDS: dict[str, type[Learner]] = {}


def register(klass: type[Learner]) -> type[Learner]:
    """Class decorator adding a learner kind to the registry."""
    _KINDS[klass.kind] = klass
    return klass


def learner_class(kind: str) -> type[Learner]:
    _load_builtin()
    try:
        return _KINDS[kind]
    except KeyError:
        raise ValueError(f"unknown learner kind {kind!r}; known: {sorted(_KINDS)}") from None


def kinds() -> list[str]:
    _load_builtin()
    return sorted(_KINDS)


def _load_builtin() -> None:
    # Imported lazily so that base.py and registry.py stay free of import cycles.
    import importlib

    for mod in ("sogp", "roger", "roger_temporal", "lwpr"):
        try:
            importlib.import_module(f"backend.learners.{mod}")
        except ModuleNotFoundError as exc:
            if exc.name != f"backend.learners.{mod}":
                raise


def load_learner(path: str | Path, kind: type[Learner] | None = None) -> Learner:
    """Read a file written by :meth:`Learner.save`, as the kind it saved; with ``kind`` it
    insists on that class. :class:`~backend.learners.base.LearnerFormatError` for anything
    that is not an intact learner file (never another exception for a tampered file)."""
    try:
        with np.load(Path(path), allow_pickle=False) as npz:
            header = json.loads(bytes(npz["__header__"]).decode())
            arrays = {k: npz[k] for k in npz.files if k != "__header__"}
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise LearnerFormatError(f"not a learner file: {exc}") from exc
    if not isinstance(header, dict) or header.get("format") != "rgame-learner":
        raise LearnerFormatError("not a learner file")
    if header.get("version") != FORMAT_VERSION:
        raise LearnerFormatError(f"unsupported learner format version {header.get('version')}")
    # A tampered header or state (unknown kind, bad config, missing or misshapen arrays)
    # surfaces as one error type, whatever part of the reconstruction trips on it.
    try:
        klass = learner_class(header["kind"])
        if kind is not None and kind is not Learner and klass is not kind:
            raise LearnerFormatError(f"file holds a {header['kind']} learner, not {kind.kind}")
        p = header["params"]
        learner = klass(p["in_dim"], p["out_dim"], klass.Config(**p["config"]), p["seed"])
        learner._set_state(header["state"], arrays)
        learner.n_seen_ = int(header["n_seen"])
    except LearnerFormatError:
        raise
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise LearnerFormatError(f"bad learner file: {exc}") from exc
    return learner


# A live session's learner runs at 30 Hz for anyone who may create a session (guests too):
# its size settings are held below the Config's own bounds (backend/learners/bounds.py) so
# that one request cannot claim gigabytes or seconds per tick (a ROGER with 10^4 particles,
# an SOGP with β = 10^5). The limits sit well above every setting the thesis and the study
# use; offline training (research) is held only to the Config's bounds.
_ROGER_LIMITS = {
    "capacity": 1000,
    "particles": 50,
    "max_experts": 200,
    "window": 20_000,
    "noise_anchors": 256,
}
LIVE_LIMITS: dict[str, dict[str, int]] = {
    "sogp": {"capacity": 1000},
    "roger": _ROGER_LIMITS,
    # The temporal ROGER holds ROGER's state, plus counts; its consolidation may split up
    # to as many experts as the particle filter may open (a dotted name: a nested field,
    # bounded when it is set).
    "roger_temporal": {**_ROGER_LIMITS, "consolidation.max_experts": 200},
    "lwpr": {"max_rfs": 1000},
}


class LiveLimitError(ValueError):
    """A size setting above its :data:`LIVE_LIMITS` bound (or None: unbounded).

    Attributes
    ----------
    field
        The ``learner_params`` field.
    most
        Its live bound.
    """

    def __init__(self, field: str, most: int, value: Any) -> None:
        super().__init__(
            f"learner_params.{field} must be at most {most} in a live session, got {value}"
        )
        self.field = field
        self.most = most


def live_config(kind: str, params: Mapping[str, Any]) -> LearnerConfig:
    """The learner ``Config`` of ``params`` if a live session may run it.

    Raises
    ------
    LiveLimitError
        A size setting above :data:`LIVE_LIMITS` (or None, i.e. unbounded). Checked on the
        given number first, so that a value beyond both bounds is told the live one, the
        one that matters to the asker.
    ValueError
        An unknown kind; a field the Config refuses (pydantic's ``ValidationError``, which
        names the field and its bound).
    """
    klass = learner_class(kind)
    limits = LIVE_LIMITS.get(kind, {})
    for name, most in limits.items():
        value = _param(params, name)
        if _is_number(value) and value > most:
            raise LiveLimitError(name, most, value)
    cfg = klass.Config(**params)
    for name, most in limits.items():
        parent, _, leaf = name.rpartition(".")
        holder = _param(cfg.model_dump(), parent) if parent else cfg.model_dump()
        if holder is None:
            continue  # the nested setting is off
        value = holder[leaf]
        if value is None or value > most:
            raise LiveLimitError(name, most, value)
    return cfg


def _param(params: Any, dotted: str) -> Any:
    # ``a.b`` of nested mappings; None where a level is missing or not a mapping
    for part in dotted.split("."):
        if not isinstance(params, Mapping):
            return None
        params = params.get(part)
    return params


def _is_number(v: Any) -> bool:
    # a finite int or float (not a bool): anything else is the Config's to refuse
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
