"""JSON-safe snapshots of a ``numpy.random.Generator`` (platform snapshots carry their RNG).

The bit generator's big integers are written as decimal strings so the state survives any
JSON parser (JavaScript numbers would round them).
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _encode(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _encode(x) for k, x in v.items()}
    if isinstance(v, bool):
        return v
    if isinstance(v, int | np.integer):
        return {"int": str(int(v))}
    return v


def _decode(v: Any) -> Any:
    if isinstance(v, dict):
        if set(v) == {"int"}:
            return int(v["int"])
        return {k: _decode(x) for k, x in v.items()}
    return v


def dump_rng(rng: np.random.Generator) -> dict[str, Any]:
    """The generator's state as JSON-able data."""
    return _encode(rng.bit_generator.state)


def load_rng(state: dict[str, Any]) -> np.random.Generator:
    """A new generator in the state produced by :func:`dump_rng`."""
    d = _decode(state)
    name = d.get("bit_generator")
    if name != "PCG64":
        raise ValueError(f"unsupported bit generator {name!r}")
    rng = np.random.default_rng()
    rng.bit_generator.state = d
    return rng
