"""Learner kinds by name, for configs, saved files and the service's learner picker."""

from __future__ import annotations

from backend.learners.base import Learner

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
