"""Learner kinds by name, for configs, saved files and the service's learner picker."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from backend.learners.base import Learner, LearnerConfig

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

    for mod in ("sogp", "roger", "lwpr"):
        try:
            importlib.import_module(f"backend.learners.{mod}")
        except ModuleNotFoundError as exc:
            if exc.name != f"backend.learners.{mod}":
                raise


# A live session's learner runs at 30 Hz for anyone who may create a session (guests too):
# its size settings are held below the Config's own bounds (backend/learners/bounds.py) so
# that one request cannot claim gigabytes or seconds per tick (a ROGER with 10^4 particles,
# an SOGP with β = 10^5). The limits sit well above every setting the thesis and the study
# use; offline training (research) is held only to the Config's bounds.
LIVE_LIMITS: dict[str, dict[str, int]] = {
    "sogp": {"capacity": 1000},
    "roger": {"capacity": 1000, "particles": 50, "max_experts": 200, "window": 20_000},
    "lwpr": {"max_rfs": 1000},
}


def live_config(kind: str, params: Mapping[str, Any]) -> LearnerConfig:
    """The learner ``Config`` of ``params`` if a live session may run it.

    Raises
    ------
    ValueError
        An unknown kind; a field the Config refuses (pydantic's ``ValidationError``, which
        names the field and its bound); a size setting above :data:`LIVE_LIMITS` (or None,
        i.e. unbounded), named with its limit.
    """
    cfg = learner_class(kind).Config(**params)
    for name, most in LIVE_LIMITS.get(kind, {}).items():
        value = getattr(cfg, name)
        if value is None or value > most:
            raise ValueError(
                f"learner_params.{name} must be at most {most} in a live session, got {value}"
            )
    return cfg
