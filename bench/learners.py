"""Learner speed and memory on the AIBO's 24-D perception → 10-D actuation stream.

Run ``python -m bench.learners [--full] [--data ugs|synthetic] [--json]``.

Data. By default the stream is *recorded* from the unimap goal scorer (UGS hand-coded
controller) playing on the simulated AIBO: episodes of 30 s (900 ticks) from the 13 start
locations in turn, perception and action mapped to [-1, 1] with the platform spaces'
``to_unit``, as the Dogged Learning loop feeds them to a learner. ``--data synthetic`` (also
the fallback when the simulator is not importable) is a stand-in that resembles that stream:
a smooth random trajectory in [-1, 1]^24 (low-pass filtered noise, reflected at the walls)
whose target map switches between 4 regimes every 300-1200 ticks.

Measurement. Each learner is fed the stream one point at a time; a *tick* is what the loop
does each 30 Hz step: ``predict(x)`` then ``update(x, y)``, through the public, validating
interface. After 1k and 10k points (and 100k with ``--full``) the median and p99 of the next
500 ticks are reported, with the learner's own memory figure (``introspect()``) and the
process's peak RSS. Tick times are the CPU time of the benchmark thread (``thread_time``):
the learner's own cost on one core. Wall-clock figures are printed beside them; on a shared,
loaded machine their p99 mostly measures the other processes (preemption).

Learners: SOGP (thesis settings, β = 300) and ROGER (its defaults, P = 10, β = 300) when the
``roger`` kind is registered.

Baselines, measured in the same run:

* ``naive SOGP`` — the same SOGP state, but each update re-inverts the Gram matrix of BV
  (``np.linalg.inv``, O(β³)) instead of the rank-one update of Q, and applies the α and C
  updates with numpy outer products on slices and ``np.delete`` (allocating). Timed over 200
  ticks from the SOGP's state at each size; ``naive_over_sogp`` is its median tick over
  SOGP's at the largest size.
* ``exact GP`` — refitting :class:`research.learners.gp.ExactGP` on all points so far each
  tick (O(n³)): timed over 3 ticks at sizes up to 2k only (10k would take minutes a tick).

BLAS is limited to one thread (the targets are for one core) by setting the thread
environment variables before numpy is imported; ``OPENBLAS_CORETYPE`` is left as it is.
Targets: SOGP p99 ≤ 1 ms; ROGER p99 ≤ 10 ms with ≤ 200 MB; both flat as points grow.

With ``--json`` the last line is one JSON object: ``sogp_p99_ms``, ``roger_p99_ms``,
``roger_mem_mb``, ``roger_experts`` (at the largest size; ROGER fields ``null`` when it is not
registered), ``naive_over_sogp``, plus ``sizes``, ``data`` and a per-size ``detail``.
"""

from __future__ import annotations

import os
import sys

# One BLAS thread: set before numpy is imported anywhere in this process.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
from scipy.linalg.blas import dger, dsymv, dsyr  # noqa: E402

from backend.learners.base import Learner  # noqa: E402
from backend.learners.registry import kinds, learner_class  # noqa: E402
from backend.learners.sogp import SOGP  # noqa: E402
from bench.sogp_reference import ReferenceSOGP, from_state  # noqa: E402
from research.learners.gp import ExactGP  # noqa: E402

IN_DIM, OUT_DIM = 24, 10
WINDOW = 500  # ticks timed after each size
NAIVE_TICKS = 200
GP_TICKS = 3
GP_MAX = 2000
EPISODE = 900  # 30 s at 30 Hz


# -- data -----------------------------------------------------------------------------------
def ugs_stream(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` (perception, action) pairs in unit scaling, recorded from UGS on the AIBO."""
    from backend.sim.aibo import AiboSoccer
    from backend.sim.controllers import make_controller

    platform, hcc = AiboSoccer(), make_controller("ugs")
    ps, acts = platform.perception_space, platform.actuation_space
    X, Y = np.empty((n, IN_DIM)), np.empty((n, OUT_DIM))
    i, episode = 0, 0
    while i < n:
        s = platform.reset(seed=seed + episode, start=episode % 13)
        hcc.reset()
        for _ in range(min(EPISODE, n - i)):
            a = hcc.act(s)
            X[i], Y[i] = ps.to_unit(s), acts.to_unit(a)
            s = platform.step(a)
            i += 1
        episode += 1
    return X, Y


def synthetic_stream(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A smooth random trajectory in [-1, 1]^24 with 4 regimes of target map (see module
    docstring): a stand-in for the recorded stream."""
    rng = np.random.default_rng(seed)
    X = np.empty((n, IN_DIM))
    x, v = rng.uniform(-1, 1, IN_DIM), np.zeros(IN_DIM)
    for t in range(n):
        v = 0.95 * v + 0.01 * rng.standard_normal(IN_DIM)
        x = x + v
        over = np.abs(x) > 1  # reflect at the walls
        x[over] = np.sign(x[over]) * 2 - x[over]
        v[over] = -v[over]
        X[t] = x
    W = rng.standard_normal((4, OUT_DIM, IN_DIM)) / np.sqrt(IN_DIM)
    b = rng.uniform(-0.5, 0.5, (4, OUT_DIM))
    regime = np.empty(n, dtype=int)
    t = 0
    while t < n:
        length = int(rng.integers(300, 1200))
        regime[t : t + length] = rng.integers(4)
        t += length
    Y = np.tanh(np.einsum("noi,ni->no", W[regime], 2 * X) + b[regime])
    return X, Y


# -- the naive baseline ---------------------------------------------------------------------
class NaiveSOGP(ReferenceSOGP):
    """SOGP as one would first write it: Q re-inverted from the Gram matrix each update and
    the other updates done with allocating numpy operations on the used block. Same model;
    only the arithmetic is done the expensive way."""

    def _update(self, x: np.ndarray, y: np.ndarray) -> None:
        n = self.n_
        BV, alpha = self.BV_[:n].copy(), self.alpha_[:n].copy()
        C = self.C_[:n, :n].copy()
        Q = np.linalg.inv(self.kernel_.gram(BV)) if n else np.zeros((0, 0))
        k = self.kernel_.vector(BV, x)
        Ck, e_hat = C @ k, Q @ k
        s2 = max(1.0 + float(k @ Ck), 0.0)
        r = -1.0 / (self.noise_ + s2)
        q = -r * (y - k @ alpha)
        gamma = 1.0 - float(k @ e_hat)
        tol = self.config.tolerance
        if gamma < max(tol, self._gamma_rounding(k)):  # SOGP's decision, guards included
            s_hat = Ck + e_hat
            eta = 1.0 / (1.0 + max(gamma, 0.0) * r)
            alpha = alpha + eta * np.outer(s_hat, q)
            C = C + r * eta * np.outer(s_hat, s_hat)
        else:
            redundant = self._made_redundant(e_hat, gamma, tol)
            s = np.append(Ck, 1.0)
            alpha = np.vstack([alpha, np.zeros(self.out_dim)]) + np.outer(s, q)
            C = np.pad(C, (0, 1)) + r * np.outer(s, s)
            BV = np.vstack([BV, x])
            Q = np.linalg.inv(self.kernel_.gram(BV))
            while len(BV) > self.capacity_ or redundant >= 0:
                score = np.sum(alpha**2, axis=1) / (np.diag(Q) + np.diag(C))
                j = redundant if redundant >= 0 else int(np.argmin(score))
                redundant = -1
                a_s, c_s, q_s = alpha[j], C[j, j], Q[j, j]
                Qs, Cs = np.delete(Q[:, j], j), np.delete(C[:, j], j)
                alpha = np.delete(alpha, j, axis=0) - np.outer(Qs + Cs, a_s) / (q_s + c_s)
                C = np.delete(np.delete(C, j, axis=0), j, axis=1)
                C = C + np.outer(Qs, Qs) / q_s - np.outer(Qs + Cs, Qs + Cs) / (q_s + c_s)
                BV = np.delete(BV, j, axis=0)
                Q = np.linalg.inv(self.kernel_.gram(BV))
        m = len(BV)
        self._reserve(m)
        for buf in (self.C_, self.Q_, self.alpha_, self.BV_):
            buf[...] = 0.0
        self.C_[:m, :m], self.Q_[:m, :m] = C, Q
        self.alpha_[:m], self.BV_[:m] = alpha, BV
        self.n_ = m


# -- measurement ----------------------------------------------------------------------------
def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _tick_ms(learner: Learner, X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CPU time of this thread and wall-clock time of each tick, in ms."""
    cpu, wall = np.empty(len(X)), np.empty(len(X))
    for i in range(len(X)):
        c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
        learner.predict(X[i])
        learner.update(X[i], Y[i])
        cpu[i], wall[i] = time.thread_time_ns() - c0, time.perf_counter_ns() - w0
    return cpu * 1e-6, wall * 1e-6


def _stats(ms: tuple[np.ndarray, np.ndarray]) -> dict[str, float]:
    cpu, wall = ms
    return {
        "median_ms": float(np.median(cpu)),
        "p99_ms": float(np.percentile(cpu, 99)),
        "wall_median_ms": float(np.median(wall)),
        "wall_p99_ms": float(np.percentile(wall, 99)),
    }


def run_learner(
    learner: Learner,
    X: np.ndarray,
    Y: np.ndarray,
    sizes: list[int],
    at_size: Callable[[Learner, int], dict[str, Any]] | None = None,
) -> dict[int, dict[str, Any]]:
    """Feed the stream; at each size time the next ``WINDOW`` ticks."""
    out: dict[int, dict[str, Any]] = {}
    done = 0
    for size in sizes:
        _tick_ms(learner, X[done:size], Y[done:size])  # timing discarded: getting there
        row: dict[str, Any] = {}
        if at_size is not None:
            row.update(at_size(learner, size))
        row.update(_stats(_tick_ms(learner, X[size : size + WINDOW], Y[size : size + WINDOW])))
        info = learner.introspect()
        row["mem_mb"] = info["memory_bytes"] / 1e6
        row["rss_mb"] = _rss_mb()
        row["info"] = {
            k: info[k]
            for k in ("basis_vectors", "distinct_experts", "experts_per_particle")
            if k in info
        }
        out[size] = row
        done = size + WINDOW
    return out


def sogp_baselines(X: np.ndarray, Y: np.ndarray) -> Callable[[Learner, int], dict[str, Any]]:
    def at_size(learner: Learner, size: int) -> dict[str, Any]:
        assert isinstance(learner, SOGP)
        # The pre-optimisation tick from this very state, on the ticks SOGP is timed on next.
        ref = from_state(learner, ReferenceSOGP)
        window = X[size : size + WINDOW], Y[size : size + WINDOW]
        row = {"reference_" + k: v for k, v in _stats(_tick_ms(ref, *window)).items()}
        naive = from_state(learner, NaiveSOGP)
        row.update({"naive_" + k: v for k, v in _stats(_tick_ms(naive, *_next(size))).items()})
        if size <= GP_MAX:
            ms = []
            for i in range(GP_TICKS):
                t0 = time.perf_counter()
                gp = ExactGP(IN_DIM, w=learner.config.w, noise=learner.config.noise)
                gp.fit(X[: size + i + 1], Y[: size + i + 1]).predict(X[size + i + 1][None])
                ms.append((time.perf_counter() - t0) * 1e3)
            row["exact_gp_median_ms"] = float(np.median(ms))
        return row

    def _next(size: int) -> tuple[np.ndarray, np.ndarray]:
        # Naive ticks use points past the timed window, so they do not replay SOGP's ones.
        lo = size + WINDOW
        return X[lo : lo + NAIVE_TICKS], Y[lo : lo + NAIVE_TICKS]

    return at_size


def blas_bound(capacity: int, repeats: int = 2000) -> dict[str, float]:
    """Median CPU time (ms) of the tick's BLAS work alone on a ``(β + 1)²`` buffer: one
    in-place rank-one update (``dger``, the bound the targets are stated against), and the
    calls an append-and-delete tick makes (two ``dsymv`` reads of the shared C/Q buffer and
    five ``dsyr`` rank-one updates of one triangle each), i.e. the floor of SOGP's costliest
    tick."""
    cap = capacity + 1
    rng = np.random.default_rng(0)
    M = np.asfortranarray(rng.standard_normal((cap, cap)))
    v, w = rng.standard_normal(cap), rng.standard_normal(cap)
    tiny = 1e-300  # updates that leave M as it is, so the repeats stay finite

    def rank_one() -> None:
        dger(tiny, v, w, a=M, overwrite_a=1)

    def tick() -> None:
        dsymv(1.0, M, v, lower=1)
        dsymv(1.0, M, v, lower=0)
        for lower in (1, 1, 1, 0, 0):
            dsyr(tiny, v, lower=lower, a=M, overwrite_a=1)

    out = {}
    for name, fn in (("rank_one_ms", rank_one), ("tick_blas_ms", tick)):
        ms = np.empty(repeats)
        for i in range(repeats):
            t0 = time.thread_time_ns()
            fn()
            ms[i] = (time.thread_time_ns() - t0) * 1e-6
        out[name] = float(np.median(ms))
    return out


def measure(sizes: list[int], data: str, seed: int = 0) -> dict[str, Any]:
    n = sizes[-1] + WINDOW + NAIVE_TICKS
    t0 = time.perf_counter()
    if data == "ugs":
        try:
            X, Y = ugs_stream(n, seed)
        except ImportError as exc:
            print(f"simulator not available ({exc}); using the synthetic stream")
            data = "synthetic"
    if data == "synthetic":
        X, Y = synthetic_stream(n, seed)
    print(f"data: {data}, {n} points in {time.perf_counter() - t0:.1f} s")
    result: dict[str, Any] = {"data": data, "sizes": sizes, "detail": {}}
    result["load_before"] = os.getloadavg()[0]
    sogp = SOGP(IN_DIM, OUT_DIM, seed=seed)
    result["detail"]["sogp"] = run_learner(sogp, X, Y, sizes, sogp_baselines(X, Y))
    if "roger" in kinds():
        roger = learner_class("roger")(IN_DIM, OUT_DIM, seed=seed)
        result["detail"]["roger"] = run_learner(roger, X, Y, sizes)
    else:
        print("ROGER is not available (kind 'roger' not registered)")
    top = sizes[-1]
    s_top = result["detail"]["sogp"][top]
    r_top = result["detail"].get("roger", {}).get(top)
    result.update(
        {
            "sogp_p99_ms": s_top["p99_ms"],
            "roger_p99_ms": r_top["p99_ms"] if r_top else None,
            "roger_mem_mb": r_top["mem_mb"] if r_top else None,
            "roger_experts": (
                max(r_top["info"].get("experts_per_particle", [0])) if r_top else None
            ),
            "naive_over_sogp": s_top["naive_median_ms"] / s_top["median_ms"],
            "sogp_reference_p99_ms": s_top["reference_p99_ms"],
            "reference_over_sogp_p99": s_top["reference_p99_ms"] / s_top["p99_ms"],
            **blas_bound(sogp.capacity_),
            "load_after": os.getloadavg()[0],
        }
    )
    return result


def _print(result: dict[str, Any]) -> None:
    print("tick = predict + update; CPU time of the thread (wall clock in brackets)")
    print(
        f"{'learner':<12} {'points':>7} {'median ms':>10} {'p99 ms':>8} {'(wall p99)':>11} "
        f"{'mem MB':>8} {'RSS MB':>8}"
    )
    for name, rows in result["detail"].items():
        for size, row in rows.items():
            print(
                f"{name:<12} {size:>7} {row['median_ms']:>10.3f} {row['p99_ms']:>8.3f} "
                f"{'(' + format(row['wall_p99_ms'], '.3f') + ')':>11} "
                f"{row['mem_mb']:>8.2f} {row['rss_mb']:>8.0f}  {row['info']}"
            )
    print()
    print(f"{'baseline':<12} {'points':>7} {'median ms':>10} {'p99 ms':>8} {'x SOGP':>8}")
    for size, row in result["detail"]["sogp"].items():
        print(
            f"{'SOGP before':<12} {size:>7} {row['reference_median_ms']:>10.3f} "
            f"{row['reference_p99_ms']:>8.3f} {row['reference_p99_ms'] / row['p99_ms']:>8.1f}"
            "  (the pre-optimisation tick, same state and ticks; x SOGP of p99)"
        )
        print(
            f"{'naive SOGP':<12} {size:>7} {row['naive_median_ms']:>10.3f} "
            f"{row['naive_p99_ms']:>8.3f} {row['naive_median_ms'] / row['median_ms']:>8.1f}"
        )
        if "exact_gp_median_ms" in row:
            ratio = row["exact_gp_median_ms"] / row["median_ms"]
            print(
                f"{'exact GP':<12} {size:>7} {row['exact_gp_median_ms']:>10.3f} "
                f"{'':>8} {ratio:>8.1f}"
            )


def _print_bound(result: dict[str, Any]) -> None:
    print(
        f"BLAS bound (β = 300): one in-place rank-one update {result['rank_one_ms']:.4f} ms; "
        f"an append-and-delete tick's BLAS calls alone {result['tick_blas_ms']:.4f} ms; "
        f"SOGP p99 = {result['sogp_p99_ms'] / result['rank_one_ms']:.1f} rank-one updates"
    )
    before, after = result["load_before"], result["load_after"]
    print(f"load average (1 min): {before:.2f} before, {after:.2f} after")


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.learners", description=__doc__)
    parser.add_argument("--full", action="store_true", help="also 100k points (minutes)")
    parser.add_argument("--data", choices=["ugs", "synthetic"], default="ugs")
    parser.add_argument("--sizes", help="comma-separated sizes instead of 1000,10000[,100000]")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    args = parser.parse_args()
    if "numpy" in sys.modules and os.environ.get("OPENBLAS_NUM_THREADS") != "1":
        print("warning: numpy was imported before the BLAS thread limit was set")
    sizes = [1_000, 10_000] + ([100_000] if args.full else [])
    if args.sizes:
        sizes = sorted(int(s) for s in args.sizes.split(","))
    result = measure(sizes, args.data, args.seed)
    _print(result)
    _print_bound(result)
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
