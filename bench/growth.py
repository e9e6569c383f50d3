"""Tick cost and memory of SOGP and ROGER against the points they have seen (10³ … 10⁶): is
a long-lived learner's cost flat?

Run ``python -m bench.growth [--max-points N] [--json] [--plot PATH]``. Each learner runs in
an interpreter of its own (so its RSS is its own), on the stream of
:mod:`bench.roger_experts` (24-D → 10-D, 100 input regions, dwelling 20-80 ticks in one),
generated in chunks as the learner consumes it (the centres and maps drawn once, then each
chunk's regions and noise: a 10⁶-point stream held whole would be 270 MB of the RSS
measured): SOGP at the thesis settings (β = 300), ROGER at its defaults but ``lambda0 =
0.02`` (P = 10, β = 300, up to 100 experts: the service's worst case, as in
``bench.roger_experts``). At 10³, 3·10³, 10⁴, … points up to ``--max-points`` (default 10⁶)
the next ``--window`` ticks (default 500; predict then update, CPU time of the thread, one
BLAS thread) are timed and the memory read: the learner's own figure
(``introspect()['memory_bytes']``) and the child's current RSS (``/proc/self/statm``) beside
its RSS before the learner was built.

``flat``: from 10⁵ points to the largest size the tick p99 grows by at most 50 % and the
learner's memory by at most 10 % (both learners are bounded by construction: β basis
vectors an expert, ``max_experts`` experts a particle, so at most P · ``max_experts``
distinct experts; ROGER's best particle has its 100 experts by ≈ 3·10⁴ points, and after
that its state grows only as young experts fill up to β basis vectors).

With ``--json`` the last line is one object: ``{"max_points", "window", "learners":
{"sogp" | "roger": {"rss_baseline_mb", "steps": [{"points", "median_ms", "p99_ms",
"mem_mb", "rss_mb", "experts", "distinct_experts", "basis_vectors"}, ...], "p99_last_vs_1e5",
"mem_last_vs_1e5", "seconds"}}, "flat", "load_before", "load_after"}``.
"""

from __future__ import annotations

import os
import sys

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from backend.learners.base import Learner  # noqa: E402
from backend.learners.roger import ROGER  # noqa: E402
from backend.learners.sogp import SOGP  # noqa: E402
from bench.roger_experts import IN_DIM, OUT_DIM, rss_now_mb, time_ticks  # noqa: E402

CLUSTERS = 100
LAMBDA0 = 0.02
CHUNK = 10_000
FLAT_P99 = 0.5
FLAT_MEM = 0.1
KINDS = ("sogp", "roger")
REPO = Path(__file__).resolve().parents[1]


class ChunkedStream:
    """The region-dwelling stream of :func:`bench.roger_experts.stream` (same regions, maps,
    dwell times and noise levels), drawn ``n`` points at a time with bounded memory."""

    def __init__(self, clusters: int, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.rng = rng
        self.clusters = clusters
        self.centres = rng.uniform(-0.8, 0.8, (clusters, IN_DIM))
        self.maps = rng.normal(size=(clusters, IN_DIM, OUT_DIM)) * 0.5
        self.offsets = rng.uniform(-0.5, 0.5, (clusters, OUT_DIM))
        self.region = 0
        self.left = int(rng.integers(20, 81))  # ticks left in the current dwell

    def next(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The next ``n`` inputs and targets."""
        rng = self.rng
        labels = np.empty(n, dtype=int)
        i = 0
        while i < n:
            if self.left == 0:
                if self.clusters > 1:
                    step = rng.integers(1, self.clusters)
                    self.region = int((self.region + step) % self.clusters)
                self.left = int(rng.integers(20, 81))
            run = min(self.left, n - i)
            labels[i : i + run] = self.region
            i += run
            self.left -= run
        X = self.centres[labels] + 0.08 * rng.normal(size=(n, IN_DIM))
        Y = np.empty((n, OUT_DIM))
        for k in np.unique(labels):
            rows = labels == k
            Y[rows] = (X[rows] - self.centres[k]) @ self.maps[k]
        Y = np.tanh(Y) * 0.5 + self.offsets[labels] + 0.05 * rng.normal(size=(n, OUT_DIM))
        return X, np.clip(Y, -1.0, 1.0)


def checkpoints(max_points: int) -> list[int]:
    """1, 3 × each power of ten from 10³ up to ``max_points`` (and ``max_points`` itself)."""
    out = []
    p = 1000
    while p <= max_points:
        out += [p] + ([3 * p] if 3 * p <= max_points else [])
        p *= 10
    if not out or out[-1] != max_points:
        out.append(max_points)
    return sorted(set(out))


def make_learner(kind: str, seed: int = 0) -> Learner:
    if kind == "sogp":
        return SOGP(IN_DIM, OUT_DIM, seed=seed)
    return ROGER(IN_DIM, OUT_DIM, ROGER.Config(lambda0=LAMBDA0), seed=seed)


def feed(learner: Learner, source: ChunkedStream, n: int) -> None:
    """``n`` untimed ticks, a chunk at a time."""
    while n > 0:
        X, Y = source.next(min(CHUNK, n))
        time_ticks(learner, X, Y)
        n -= len(X)


def measure(kind: str, max_points: int, window: int, seed: int = 0) -> dict[str, Any]:
    """One learner's steps (run in this process: the caller forks)."""
    source = ChunkedStream(CLUSTERS, seed)
    baseline = rss_now_mb()
    learner = make_learner(kind, seed)
    seen = 0
    steps = []
    t0 = time.perf_counter()
    for size in checkpoints(max_points):
        feed(learner, source, size - seen)
        ms = time_ticks(learner, *source.next(window))
        seen = size + window
        info = learner.introspect()
        steps.append(
            {
                "points": size,
                "median_ms": float(np.median(ms)),
                "p99_ms": float(np.percentile(ms, 99)),
                "mem_mb": info["memory_bytes"] / 1e6,
                "rss_mb": rss_now_mb(),
                "experts": len(info.get("points_per_expert", [1])),
                # Copies the particles no longer share: the state grows with these, not with
                # the best particle's experts (at most max_experts).
                "distinct_experts": int(info.get("distinct_experts", 1)),
                "basis_vectors": int(np.max(info["basis_vectors"])),
            }
        )
        s = steps[-1]
        print(
            f"  {kind:>5} {size:>9,} points: p50 {s['median_ms']:.3f} ms, p99 {s['p99_ms']:.3f}"
            f" ms, state {s['mem_mb']:.1f} MB, RSS {s['rss_mb']:.0f} MiB "
            f"(baseline {baseline:.0f}), experts {s['experts']} ({s['distinct_experts']} "
            f"distinct), load {os.getloadavg()[0]:.1f}",
            flush=True,
        )
    ref = next((s for s in steps if s["points"] >= 100_000), steps[0])
    last = steps[-1]
    return {
        "rss_baseline_mb": baseline,
        "steps": steps,
        "p99_last_vs_1e5": last["p99_ms"] / ref["p99_ms"],
        "mem_last_vs_1e5": last["mem_mb"] / ref["mem_mb"],
        "seconds": time.perf_counter() - t0,
    }


def in_child(kind: str, max_points: int, window: int, seed: int) -> dict[str, Any]:
    """:func:`measure` in a fresh interpreter (not a fork, whose RSS would leave out the
    shared library pages it has not touched yet), its result on the last line."""
    out = subprocess.run(
        [sys.executable, "-m", "bench.growth", "--child", kind, "--max-points", str(max_points),
         "--window", str(window), "--seed", str(seed)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
        check=True,
    ).stdout  # fmt: skip
    lines = out.rstrip().splitlines()
    print("\n".join(lines[:-1]), flush=True)
    return json.loads(lines[-1])


def plot(result: dict[str, Any], path: Path) -> None:
    """Tick p99 / median and memory against points seen, both learners (log x)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
    colours = {"sogp": "#1f77b4", "roger": "#d62728"}
    names = {"sogp": "SOGP (β = 300)", "roger": "ROGER (P = 10, β = 300, ≤ 100 experts)"}
    for kind, r in result["learners"].items():
        x = [s["points"] for s in r["steps"]]
        c = colours[kind]
        ax.plot(x, [s["p99_ms"] for s in r["steps"]], "o-", color=c, label=f"{names[kind]} p99")
        ax.plot(x, [s["median_ms"] for s in r["steps"]], "o--", color=c, alpha=0.6,
                label=f"{names[kind]} median")  # fmt: skip
        bx.plot(x, [s["mem_mb"] for s in r["steps"]], "o-", color=c, label=f"{names[kind]} state")
        bx.plot(x, [s["rss_mb"] - r["rss_baseline_mb"] for s in r["steps"]], "s:", color=c,
                alpha=0.7, label=f"{names[kind]} RSS growth")  # fmt: skip
    for a, label in ((ax, "tick (predict + update), CPU ms"), (bx, "MB (RSS: MiB)")):
        a.set_xscale("log")
        a.set_xlabel("points seen")
        a.set_ylabel(label)
        a.set_ylim(bottom=0)
        a.grid(alpha=0.3)
    ax.set_title("Tick cost against points seen")
    bx.set_title("Memory against points seen")
    ax.legend(fontsize=7, loc="upper left")
    bx.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.growth", description=__doc__)
    ap.add_argument("--max-points", type=int, default=1_000_000)
    ap.add_argument("--window", type=int, default=500, help="timed ticks per size")
    ap.add_argument("--kinds", default=",".join(KINDS), help="learners, comma-separated")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plot", type=Path, help="write the plot (PNG) there")
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    ap.add_argument("--child", choices=KINDS, help=argparse.SUPPRESS)  # one learner, here
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(measure(args.child, args.max_points, args.window, args.seed)))
        return 0
    kinds = [k for k in args.kinds.split(",") if k]
    if args.max_points < 1 or args.window < 1 or not kinds or set(kinds) - set(KINDS):
        ap.error(f"--max-points and --window must be positive, --kinds among {KINDS}")
    load_before = os.getloadavg()[0]
    learners = {k: in_child(k, args.max_points, args.window, args.seed) for k in kinds}
    flat = all(
        r["p99_last_vs_1e5"] <= 1 + FLAT_P99 and r["mem_last_vs_1e5"] <= 1 + FLAT_MEM
        for r in learners.values()
    )
    result = {
        "max_points": args.max_points,
        "window": args.window,
        "learners": learners,
        "flat": flat,
        "load_before": load_before,
        "load_after": os.getloadavg()[0],
    }
    for k, r in learners.items():
        print(
            f"{k}: p99 x{r['p99_last_vs_1e5']:.2f} and state x{r['mem_last_vs_1e5']:.2f} from "
            f"10^5 to {args.max_points:,} points; {r['seconds']:.0f} s"
        )
    print(f"flat: {flat}; load {load_before:.2f} before, {result['load_after']:.2f} after")
    if args.plot:
        plot(result, args.plot)
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
