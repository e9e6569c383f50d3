"""Learner kinds by name, for configs, saved files and the service's learner picker."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from backend.learners.base import FORMAT_VERSION, Learner, LearnerFormatError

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
