"""Generated multimaps and heteroscedastic unimaps for :mod:`bench.functions` (issue 20, item 4).

Not in the thesis' Table 4.2: sets of our own on which a multimap learner must give every
branch its own expert, whatever the input dimension, the number of branches and the order in
which the points arrive.

Branchy multimaps ``mm{B}b{D}d_{order}``
    ``B ∈ {2, 3, 4}`` branches over ``x`` uniform in ``[-1, 1]^D``, ``D ∈ {1, 2, 3}``:
    ``f_b(x) = c_b + A sin(ω u(x) + 2π b / B)`` with ``c_b`` evenly spaced over ``[-1, 1]``,
    ``A = 0.3``, ``ω = 2.5`` and ``u(x) = v·x`` along a fixed unit direction ``v`` (every
    input coordinate matters). The phases are evenly spaced so that the branches' mean is the
    constant 0: a unimap learner that averages them pays the distance from 0 to the nearest
    branch, which is never small (with ``B = 3`` the middle branch passes through 0 only
    where its sine does). Each point comes from a branch drawn uniformly; noise N(0, 0.05²).
    ``n = B · (100 + 50 (D − 1))`` training points; 400 test inputs drawn from the same
    distribution (another seed), scored by the distance to the nearest branch.
Crossing lines ``lines2x{D}d_{order}``
    ``y = ± 1.5 · u(x) / √D``-ish: two straight branches of opposite slope through 0 (the
    ML-II noise of the mixture explains them as one noisy line); ``n = 200 + 100 (D − 1)``.
Orders
    ``shuffled``: each point's branch is drawn independently (the thesis' square root).
    ``coherent``: the branch is kept for runs of 20–60 points, then another one is drawn (a
    demonstrator repeating a subtask); inputs are still drawn independently within a run.
Heteroscedastic unimaps ``hetero{D}d``
    ``y = sin(2 u(x)) + σ(x) ε`` with ``σ(x) = 0.02 + 0.28 · ((x_1 + 1) / 2)²``: almost
    noise-free on one side of the input space, noisy (σ ≈ 0.3) on the other;
    ``n = 300 + 150 (D − 1)``; tested against the noise-free function.

Every generated split carries ``labels`` (the branch of each training point), which only the
benchmark reads (to say whether each branch ended with an expert of its own); learners never
see them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

AMPLITUDE = 0.3
OMEGA = 2.5
NOISE = 0.05
RUNS = (20, 60)
ORDERS = ("shuffled", "coherent")
N_TEST = 400


@dataclass
class GeneratedSplit:
    """A train/test split with the branch of every training point (``labels``)."""

    X: np.ndarray
    Y: np.ndarray
    Xt: np.ndarray
    branches: np.ndarray
    labels: np.ndarray


def direction(D: int) -> np.ndarray:
    """The fixed unit direction ``v`` of ``u(x) = v·x`` (weights 1, 0.7, 0.4 normalised)."""
    v = np.array([1.0, 0.7, 0.4][:D])
    return v / np.linalg.norm(v)


def branch_labels(n: int, B: int, order: str, rng: np.random.Generator) -> np.ndarray:
    """Branch of each of ``n`` points: independent draws, or runs of ``RUNS`` length."""
    if order == "shuffled":
        return rng.integers(0, B, n)
    if order != "coherent":
        raise ValueError(f"unknown order {order!r}; known: {ORDERS}")
    out = np.empty(n, dtype=np.int64)
    i, b = 0, int(rng.integers(B))
    while i < n:
        run = int(rng.integers(RUNS[0], RUNS[1] + 1))
        out[i : i + run] = b
        i += run
        b = int((b + rng.integers(1, B)) % B) if B > 1 else 0
    return out


def branchy(B: int, D: int) -> Callable[[np.ndarray], np.ndarray]:
    """``X -> (n, B)``: the noise-free value of every branch at each row of ``X``."""
    v = direction(D)
    c = np.linspace(-1.0, 1.0, B)
    phase = 2 * math.pi * np.arange(B) / B

    def f(X: np.ndarray) -> np.ndarray:
        u = X @ v
        return c + AMPLITUDE * np.sin(OMEGA * u[:, None] + phase)

    return f


def crossing(D: int) -> Callable[[np.ndarray], np.ndarray]:
    v = direction(D)

    def f(X: np.ndarray) -> np.ndarray:
        u = X @ v
        return np.column_stack([1.5 * u, -1.5 * u]) / math.sqrt(D)

    return f


def multimap_splits(
    f: Callable[[np.ndarray], np.ndarray], B: int, D: int, n: int, order: str, seed: int
) -> Iterator[GeneratedSplit]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, D))
    labels = branch_labels(n, B, order, rng)
    y = f(X)[np.arange(n), labels] + NOISE * rng.normal(size=n)
    Xt = np.random.default_rng(seed + 10_000).uniform(-1, 1, (N_TEST, D))
    yield GeneratedSplit(X, y[:, None], Xt, f(Xt), labels)


def hetero_sigma(X: np.ndarray) -> np.ndarray:
    return 0.02 + 0.28 * ((X[:, 0] + 1) / 2) ** 2


def hetero_splits(D: int, n: int, seed: int) -> Iterator[GeneratedSplit]:
    rng = np.random.default_rng(seed)
    v = direction(D)
    X = rng.uniform(-1, 1, (n, D))
    y = np.sin(2 * X @ v) + hetero_sigma(X) * rng.normal(size=n)
    Xt = np.random.default_rng(seed + 10_000).uniform(-1, 1, (N_TEST, D))
    yield GeneratedSplit(X, y[:, None], Xt, np.sin(2 * Xt @ v)[:, None], np.zeros(n, np.int64))


def _mm(B: int, D: int, order: str) -> Callable[..., Iterator[GeneratedSplit]]:
    def gen(n: int | None = None, seed: int = 0) -> Iterator[GeneratedSplit]:
        size = B * (100 + 50 * (D - 1)) if n is None else n
        return multimap_splits(branchy(B, D), B, D, size, order, seed)

    return gen


def _lines(D: int, order: str) -> Callable[..., Iterator[GeneratedSplit]]:
    def gen(n: int | None = None, seed: int = 0) -> Iterator[GeneratedSplit]:
        size = 200 + 100 * (D - 1) if n is None else n
        return multimap_splits(crossing(D), 2, D, size, order, seed)

    return gen


def _hetero(D: int) -> Callable[..., Iterator[GeneratedSplit]]:
    def gen(n: int | None = None, seed: int = 0) -> Iterator[GeneratedSplit]:
        return hetero_splits(D, 300 + 150 * (D - 1) if n is None else n, seed)

    return gen


MULTIMAPS: dict[str, Callable[..., Iterator[GeneratedSplit]]] = {}
for _B in (2, 3, 4):
    for _D in (1, 2, 3):
        for _o in ORDERS:
            MULTIMAPS[f"mm{_B}b{_D}d_{_o}"] = _mm(_B, _D, _o)
for _D in (1, 2):
    for _o in ORDERS:
        MULTIMAPS[f"lines2x{_D}d_{_o}"] = _lines(_D, _o)
UNIMAPS: dict[str, Callable[..., Iterator[GeneratedSplit]]] = {
    f"hetero{_D}d": _hetero(_D) for _D in (1, 2, 3)
}
GENERATED = {**MULTIMAPS, **UNIMAPS}
"""Every generated data set by name (multimaps first)."""


def branches_with_own_expert(
    labels: np.ndarray, assignment: np.ndarray, purity: float = 0.8, share: float = 0.5
) -> int:
    """How many branches ended with an expert of their own.

    Branch ``b`` has one when some expert holds at least ``share`` of ``b``'s training points
    and at least ``purity`` of that expert's points are ``b``'s (``assignment``: each training
    point's expert in arrival order, as the learner holds it at the end; −1 unknown).
    """
    count = 0
    for b in np.unique(labels):
        mine = labels == b
        for e in np.unique(assignment[mine & (assignment >= 0)]):
            held = assignment == e
            if (held & mine).sum() >= share * mine.sum() and (held & mine).sum() >= purity * (
                held.sum()
            ):
                count += 1
                break
    return count


__all__ = [
    "GENERATED",
    "MULTIMAPS",
    "ORDERS",
    "UNIMAPS",
    "GeneratedSplit",
    "branches_with_own_expert",
]
