"""ROGER tick time and memory with many experts: the service's worst case (24-D → 10-D, P = 10,
β = 300, up to 100 experts).

Run ``python -m bench.roger_experts [--clusters 100] [--points 12000] [--kind roger]
[--switch-gate density|softmax] [--json]`` (``--kind roger_temporal``: the temporal ROGER,
:mod:`backend.learners.roger_temporal`, with the same settings plus its transition prior at
its defaults, and ``--switch-gate`` its Viterbi step's gate; its reference baseline is the
pre-optimisation ROGER loaded from the same experts and particles, without the transition
counts).

Data. ``--clusters`` input regions in [-1, 1]^24 (centres uniform in [-0.8, 0.8]^24, spread
0.08 per coordinate), each with its own smooth map to [-1, 1]^10 (``tanh`` of a random linear
map plus an offset) and noise 0.05. The stream dwells in one region for 20-80 ticks (a
demonstrator repeating a subtask), then jumps to a random other one, as a robot's perception
does between subtasks.

Learner. ROGER at its defaults (α = 0.5, P = 10, κ0 = 0.1, β = 300, w = 0.1, σ0² = 0.1)
except ``lambda0`` (``--lambda0``, default 0.02): with the thesis' Λ0 = I the gates of this
stream merge regions and only a handful of experts form; a tighter prior lets each region get
its own expert, which is the load this benchmark is about.

Measurement. A tick is ``predict(x)`` then ``update(x, y)`` through the public interface. The
stream is fed to ``--points``; at each of 1k and ``--points`` the next 500 ticks are timed by
the CPU time of this thread (one BLAS thread), and memory is the learner's own figure
(``introspect()['memory_bytes']``, every shared expert counted once) and the RSS of the
process, which is all of it: ``rss_imports_mb`` the interpreter with numpy, SciPy, pydantic
and the learners imported (current RSS, ``/proc/self/statm``), ``rss_baseline_mb`` that plus
the bench's stream, read just before the learners are built, ``rss_mb`` the process peak
(``ru_maxrss``) and ``rss_growth_mb = rss_mb - rss_baseline_mb``, what the learners added
(ROGER's, bar one SOGP of < 1 MB: the pre-optimisation baseline below runs in a forked child,
whose pages do not count here). Baselines in the same run:
the pre-optimisation ROGER (``bench.roger_reference``, with the pre-optimisation SOGP
experts) loaded from the optimised learner's state at each size and timed on the same 500
ticks, with its own memory figure for that state; and one SOGP (thesis settings) on the same
stream, the cost of a single expert. The 1-minute load average is printed before and after.

Targets: ROGER p99 ≤ 2 ms and ≤ 150 MB at ~100 experts. With ``--json`` the last line is one
JSON object: ``roger_p99_ms``, ``roger_median_ms``, ``roger_mem_mb``, ``rss_mb``,
``rss_imports_mb``, ``rss_baseline_mb``, ``rss_growth_mb``, ``experts``
(best particle), ``distinct_experts``, ``max_basis_vectors``, ``sogp_p99_ms``,
``p99_over_sogp``, ``reference_p99_ms``, ``reference_median_ms``, ``reference_mem_mb``,
``reference_over_roger_p99``, ``load_before``, ``load_after``, ``points``.
"""

from __future__ import annotations

import os
import sys

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from backend.learners.base import Learner  # noqa: E402
from backend.learners.registry import learner_class  # noqa: E402
from backend.learners.roger import ROGER, ROGERConfig  # noqa: E402
from backend.learners.sogp import SOGP  # noqa: E402
from bench.roger_reference import ReferenceROGER  # noqa: E402

IN_DIM, OUT_DIM = 24, 10
WINDOW = 500


def rss_now_mb() -> float:
    """The current resident set of this process, MiB (Linux ``/proc/self/statm``)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def rss_peak_mb() -> float:
    """The peak resident set of this process so far, MiB (``ru_maxrss`` is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def stream(n: int, clusters: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Inputs and targets of the region-dwelling stream described in the module docstring."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-0.8, 0.8, (clusters, IN_DIM))
    maps = rng.normal(size=(clusters, IN_DIM, OUT_DIM)) * 0.5
    offsets = rng.uniform(-0.5, 0.5, (clusters, OUT_DIM))
    labels = np.empty(n, dtype=int)
    i, k = 0, 0
    while i < n:
        run = int(rng.integers(20, 81))
        labels[i : i + run] = k
        i += run
        k = int((k + rng.integers(1, clusters)) % clusters) if clusters > 1 else 0
    # In place, in the order of ``centres[labels] + 0.08 * noise`` (the same values): each
    # temporary of a whole-stream expression would stay in the heap and in the RSS that the
    # bench reports as its baseline.
    X = centres[labels]
    noise = rng.normal(size=(n, IN_DIM))
    noise *= 0.08
    X += noise
    del noise
    Y = np.empty((n, OUT_DIM))
    for k in np.unique(labels):  # per region: no (n, 24, 10) temporary inflating the RSS
        rows = labels == k
        Y[rows] = (X[rows] - centres[k]) @ maps[k]
    # tanh(local) * 0.5 + offsets[labels] + 0.05 * noise, clipped to [-1, 1]
    np.tanh(Y, out=Y)
    Y *= 0.5
    Y += offsets[labels]
    noise = rng.normal(size=(n, OUT_DIM))
    noise *= 0.05
    Y += noise
    return X, np.clip(Y, -1.0, 1.0, out=Y)


def time_ticks(learner: Learner, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    ms = np.empty(len(X))
    for i in range(len(X)):
        t0 = time.thread_time_ns()
        learner.predict(X[i])
        learner.update(X[i], Y[i])
        ms[i] = (time.thread_time_ns() - t0) * 1e-6
    return ms


def reference_ticks(
    roger: ROGER, X: np.ndarray, Y: np.ndarray, seed: int
) -> tuple[np.ndarray, float]:
    """Tick times of the pre-optimisation ROGER loaded from ``roger``'s state, on ``X, Y``,
    and its memory figure for that state: in a forked child, so that neither its state copy
    nor its ticks touch this process (its peak RSS stays ROGER's own, and ``roger`` goes on
    from the state the child started from)."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: measure, report through the pipe, leave without cleanup
        try:
            os.close(r)
            plain = {
                k: v for k, v in roger.config.model_dump().items() if k in ROGERConfig.model_fields
            }
            ref = ReferenceROGER(IN_DIM, OUT_DIM, ROGERConfig(**plain), seed=seed)
            ref._set_state(*roger._state())
            ref.n_seen_ = roger.n_seen_
            out = {"mem_mb": ref.memory_bytes() / 1e6, "ms": time_ticks(ref, X, Y).tolist()}
            os.write(w, json.dumps(out).encode())
        finally:
            os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        data = f.read()
    os.waitpid(pid, 0)
    out = json.loads(data)
    return np.asarray(out["ms"]), float(out["mem_mb"])


ROGER_KINDS = ("roger", "roger_temporal")


def measure(
    points: int,
    clusters: int,
    lambda0: float,
    seed: int = 0,
    kind: str = "roger",
    switch_gate: str | None = None,
) -> dict[str, Any]:
    rss_imports = rss_now_mb()
    X, Y = stream(points + WINDOW, clusters, seed)
    rss_baseline = rss_now_mb()
    sizes = sorted({min(1000, points), points})
    klass = learner_class(kind)
    extra = {} if switch_gate is None else {"switch_gate": switch_gate}
    roger = klass(IN_DIM, OUT_DIM, klass.Config(lambda0=lambda0, **extra), seed=seed)
    sogp = SOGP(IN_DIM, OUT_DIM, seed=seed)
    rows: list[dict[str, Any]] = []
    done = 0
    t_start = time.perf_counter()
    load_before = os.getloadavg()[0]
    for size in sizes:
        for learner in (roger, sogp):
            time_ticks(learner, X[done:size], Y[done:size])  # getting there: not timed
        window = X[size : size + WINDOW], Y[size : size + WINDOW]
        ref_ms, ref_mem_mb = reference_ticks(roger, *window, seed=seed)
        r_ms = time_ticks(roger, *window)
        s_ms = time_ticks(sogp, *window)
        # Both learners have now seen size + WINDOW points; the next size continues from there.
        done = size + WINDOW
        info = roger.introspect()
        rows.append(
            {
                "points": size,
                "roger_median_ms": float(np.median(r_ms)),
                "roger_p99_ms": float(np.percentile(r_ms, 99)),
                "roger_max_ms": float(r_ms.max()),
                "sogp_median_ms": float(np.median(s_ms)),
                "sogp_p99_ms": float(np.percentile(s_ms, 99)),
                "roger_mem_mb": info["memory_bytes"] / 1e6,
                "rss_mb": rss_peak_mb(),
                "rss_growth_mb": rss_peak_mb() - rss_baseline,
                "reference_median_ms": float(np.median(ref_ms)),
                "reference_p99_ms": float(np.percentile(ref_ms, 99)),
                "reference_mem_mb": ref_mem_mb,
                "experts": len(info["points_per_expert"]),
                "experts_per_particle_max": max(info["experts_per_particle"]),
                "distinct_experts": info["distinct_experts"],
                "max_basis_vectors": max(info["basis_vectors"]),
                "mean_basis_vectors": float(np.mean(info["basis_vectors"])),
            }
        )
    return {
        "rows": rows,
        "seconds": time.perf_counter() - t_start,
        "load_before": load_before,
        "load_after": os.getloadavg()[0],
        "rss_imports_mb": rss_imports,
        "rss_baseline_mb": rss_baseline,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clusters", type=int, default=100, help="input regions in the stream")
    ap.add_argument("--points", type=int, default=12000, help="stream length before timing")
    ap.add_argument("--lambda0", type=float, default=0.02, help="ROGER NIW prior scale")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--kind", choices=ROGER_KINDS, default="roger", help="the ROGER to time")
    ap.add_argument(
        "--switch-gate", choices=("density", "softmax"), help="roger_temporal: its gate"
    )
    ap.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    args = ap.parse_args(argv)
    if args.points < 1 or args.clusters < 1 or not args.lambda0 > 0:
        ap.error("--points and --clusters must be positive, --lambda0 > 0")
    if args.switch_gate is not None and args.kind != "roger_temporal":
        ap.error("--switch-gate is a setting of --kind roger_temporal")
    result = measure(
        args.points, args.clusters, args.lambda0, args.seed, args.kind, args.switch_gate
    )
    print(f"ROGER (P = 10, β = 300, Λ0 = {args.lambda0} I) vs one SOGP, {args.clusters} regions;")
    print("tick = predict + update, CPU ms of this thread")
    head = (
        f"{'points':>7} {'median':>7} {'p99':>7} {'max':>7} {'SOGP p99':>9} {'x SOGP':>7} "
        f"{'mem MB':>7} {'RSS MB':>7} {'experts':>8} {'distinct':>9} {'BV max/mean':>12}"
    )
    print(head)
    for r in result["rows"]:
        print(
            f"{r['points']:>7} {r['roger_median_ms']:>7.2f} {r['roger_p99_ms']:>7.2f} "
            f"{r['roger_max_ms']:>7.2f} {r['sogp_p99_ms']:>9.3f} "
            f"{r['roger_p99_ms'] / r['sogp_p99_ms']:>7.1f} {r['roger_mem_mb']:>7.1f} "
            f"{r['rss_mb']:>7.0f} {r['experts']:>8} {r['distinct_experts']:>9} "
            f"{r['max_basis_vectors']:>6}/{r['mean_basis_vectors']:<5.0f}"
        )
    print()
    print("baseline: the pre-optimisation ROGER from the same state, on the same 500 ticks")
    print(
        f"{'points':>7} {'before p50':>11} {'p99':>7} {'mem MB':>7} | {'after p50':>10} {'p99':>7}"
    )
    for r in result["rows"]:
        print(
            f"{r['points']:>7} {r['reference_median_ms']:>11.2f} {r['reference_p99_ms']:>7.2f} "
            f"{r['reference_mem_mb']:>7.1f} | {r['roger_median_ms']:>10.2f} "
            f"{r['roger_p99_ms']:>7.2f}   x{r['reference_p99_ms'] / r['roger_p99_ms']:.1f} (p99)"
        )
    top = result["rows"][-1]
    print(
        f"RSS MiB: {result['rss_imports_mb']:.0f} after the imports, "
        f"{result['rss_baseline_mb']:.0f} with the stream (the baseline), peak "
        f"{top['rss_mb']:.0f}: the learners added {top['rss_growth_mb']:.0f}"
    )
    print(f"total {result['seconds']:.0f} s")
    print(
        f"load average (1 min): {result['load_before']:.2f} before, "
        f"{result['load_after']:.2f} after"
    )
    if args.json:
        summary = {
            "kind": args.kind,
            "switch_gate": args.switch_gate,
            "points": top["points"],
            "roger_p99_ms": top["roger_p99_ms"],
            "roger_median_ms": top["roger_median_ms"],
            "roger_mem_mb": top["roger_mem_mb"],
            "rss_mb": top["rss_mb"],
            "rss_imports_mb": result["rss_imports_mb"],
            "rss_baseline_mb": result["rss_baseline_mb"],
            "rss_growth_mb": top["rss_growth_mb"],
            "experts": top["experts"],
            "distinct_experts": top["distinct_experts"],
            "max_basis_vectors": top["max_basis_vectors"],
            "sogp_p99_ms": top["sogp_p99_ms"],
            "p99_over_sogp": top["roger_p99_ms"] / top["sogp_p99_ms"],
            "reference_p99_ms": top["reference_p99_ms"],
            "reference_median_ms": top["reference_median_ms"],
            "reference_mem_mb": top["reference_mem_mb"],
            "reference_over_roger_p99": top["reference_p99_ms"] / top["roger_p99_ms"],
            "load_before": result["load_before"],
            "load_after": result["load_after"],
        }
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
