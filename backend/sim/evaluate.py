"""Field-test a hand-coded controller from the command line (thesis Table 5.1).

``python -m backend.sim.evaluate --controller ugs|mgs|goalie --trials 3 [--seed S]
[--locations 1,2,..] [--json]`` runs the 13-location field test (:mod:`backend.sim.
field_test`) faster than real time, shows a progress bar on stderr and prints the result as
a Table 5.1 row: successes over trials per location and the total %. With ``--json`` the
last line printed is one JSON object ``{"controller", "task", "success_rate",
"per_location", ...}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from typing import TextIO

from backend.sim.controllers import make_controller
from backend.sim.field_test import run_field_test

TASK_OF = {"ugs": "score", "mgs": "score", "goalie": "goalie"}
THESIS_HCC = {"ugs": 46, "mgs": 69, "goalie": 69}  # Table 5.1, % success of the HCCs


def parse_locations(text: str | None) -> list[int] | None:
    """``--locations`` of the field-test commands: ``"1,2,5"`` → ``[1, 2, 5]``; None = all."""
    if text is None:
        return None
    try:
        return [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--locations takes e.g. 1,2,5; got {text!r}") from None


class ProgressBar:
    """A one-line text progress bar with elapsed time, redrawn in place on a stream."""

    def __init__(self, stream: TextIO | None = None, width: int = 30) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.width, self.t0 = width, time.monotonic()

    def __call__(self, done: int, total: int) -> None:
        filled = round(self.width * done / total)
        bar = "#" * filled + "-" * (self.width - filled)
        self.stream.write(f"\r[{bar}] {done}/{total} trials  {time.monotonic() - self.t0:5.1f}s")
        if done == total:
            self.stream.write("\n")
        self.stream.flush()


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m backend.sim.evaluate", description=__doc__)
    ap.add_argument("--controller", required=True, choices=sorted(TASK_OF))
    ap.add_argument(
        "--trials", type=int, default=3, help="trials per location (thesis: 3; 5 goalie)"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--locations", type=parse_locations, default=None, help="e.g. 1,2,5 (default all)"
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    if args.trials < 1:
        ap.error("--trials must be >= 1")
    task = TASK_OF[args.controller]
    t0 = time.monotonic()
    try:
        result = run_field_test(
            lambda: make_controller(args.controller),
            task,
            args.trials,
            args.seed,
            locations=args.locations,
            progress=None if args.no_progress else ProgressBar(),
        )
    except ValueError as exc:
        ap.error(str(exc))
    wall = time.monotonic() - t0
    ticks = sum(t.ticks for t in result.trials)
    print(result.table())
    print(
        f"{result.successes}/{result.attempts} successes = {100 * result.success_rate:.0f}% "
        f"(thesis HCC: {THESIS_HCC[args.controller]}%); {ticks} ticks = {ticks / 30:.0f} s "
        f"simulated in {wall:.1f} s wall ({ticks / 30 / max(wall, 1e-9):.0f}x real time)"
    )
    if args.json:
        d = result.to_dict()
        d["controller"] = args.controller
        d["thesis_hcc_percent"] = THESIS_HCC[args.controller]
        d["wall_seconds"] = round(wall, 3)
        d["simulated_seconds"] = round(ticks / 30, 3)
        print(json.dumps(d))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
