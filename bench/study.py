"""A crowd study end to end on this machine: ``python -m bench.study [--participants 20]
[--waves 4] [--wave-gap 3] [--trial-seconds 8] [--platform aibo] [--json]``.

A real ``uvicorn backend.main:app`` (SQLite in a temp directory, :func:`bench.session_ramp.
serve`) gets one two-condition study from the admin over REST (practice trial, two trials,
a questionnaire, a Prolific redirect), opened; then ``--participants`` headless
participants (:mod:`backend.study_bots`, public API only, ``diligent`` profile) arrive
concurrently in ``--waves`` waves ``--wave-gap`` seconds apart and go through the whole
journey: consent, practice, trials over the websocket, questionnaire, completion code.

The server runs with the product's session capacity (``RGAME_SESSION_CAPACITY``'s
default); a participant refused a trial by a full server waits and tries again.
Meanwhile, once a second, the admin reads the participant table and every live trial's
status (``GET /api/sessions/{id}``): its tick lateness over the last 90 ticks
(``LiveSession.lateness_ms``). ``lateness_p99_ms`` is the worst such p99 of any live trial
seen during the run (``lateness_p99_ms_median``: their median).

Checks: every participant completed and got the study's code, the conditions' counts are
within 1 of each other (``condition_imbalance``: most minus fewest participants), no
errors. With ``--json`` the last line is ``{"participants", "completed", "codes_issued",
"condition_imbalance", "errors", "lateness_p99_ms"}``; the exit status is 1 when a check
fails.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from backend.core.config import Settings
from backend.study_bots import HttpError, StudyBotConfig, rest_json, run_participants
from bench.session_ramp import SERVER_ENV, serve

CODE = "BENCH2027"


def study_body(platform: str, trial_seconds: float) -> dict[str, Any]:
    return {
        "slug": "bench-study",
        "title": "Teach the robot dog",
        "description": "A short game: show the robot how to score.",
        "expected_minutes": 3,
        "platform": platform,
        "task": "ugs" if platform == "aibo" else None,
        "trials_per_participant": 2,
        "trial_seconds": trial_seconds,
        "extra_trials": 0,
        "practice": True,
        "practice_seconds": max(1.0, trial_seconds / 2),
        "locations": {"scheme": "random", "seed": 7},
        "consent_md": "I agree to take part.",
        "instructions_md": "Walk to the ball and kick it into the goal.",
        "questionnaire": {"likert": [{"prompt": "The robot learned"}], "free_text": "Comments"},
        "completion_codes": {"completed": CODE},
        "completion_redirect": "https://app.prolific.com/submissions/complete?cc={code}",
        "conditions": [{"name": "low-tau", "tau": 0.1}, {"name": "high-tau", "tau": 0.4}],
        "target_per_condition": 100,
        "min_active_share": 0.5,
    }


async def _monitor(base: str, token: str, study_id: int, stop: asyncio.Event) -> list[float]:
    """Per-session lateness p99s of the live trials, polled once a second."""
    p99s: list[float] = []
    while not stop.is_set():
        try:
            page = await rest_json(
                f"{base}/api/studies/{study_id}/participants?limit=200", token=token
            )
            sids = [r["session_id"] for r in page["items"] if r["session_id"]]
            for sid in sids:
                try:
                    s = await rest_json(f"{base}/api/sessions/{sid}", token=token)
                except HttpError:
                    continue  # ended between the two reads
                live = s.get("live") or {}
                late = live.get("tick_lateness_ms") or {}
                if late.get("n", 0) >= 30:  # a second of ticks at least
                    p99s.append(float(late["p99"]))
        except (HttpError, OSError):
            pass
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), timeout=1.0)
    return p99s


async def run(args: argparse.Namespace, base: str) -> dict[str, Any]:
    admin = {
        "username": SERVER_ENV["RGAME_ADMIN_USERNAME"],
        "password": SERVER_ENV["RGAME_ADMIN_PASSWORD"],
    }
    login = await rest_json(f"{base}/api/auth/login", "POST", admin)
    token = login["access_token"]
    study = await rest_json(
        f"{base}/api/studies", "POST", study_body(args.platform, args.trial_seconds), token
    )
    await rest_json(f"{base}/api/studies/{study['id']}/state", "POST", {"state": "open"}, token)
    stop = asyncio.Event()
    monitor = asyncio.create_task(_monitor(base, token, study["id"], stop))
    cfg = StudyBotConfig(url=base, slug=study["slug"], profiles=("diligent",), seed=args.seed)
    t0 = time.monotonic()
    summary = await run_participants(
        cfg,
        args.participants,
        waves=args.waves,
        wave_gap_s=args.wave_gap,
        progress=None if args.quiet else lambda line: print(line, flush=True),
    )
    seconds = time.monotonic() - t0
    stop.set()
    p99s = await monitor
    counts = await rest_json(f"{base}/api/studies/{study['id']}/counts", token=token)
    per_condition = {c["name"]: sum(c["by_status"].values()) for c in counts["conditions"]}
    codes = sum(r.code == CODE for r in summary.results)
    return {
        "participants": summary.participants,
        "completed": summary.completed,
        "codes_issued": codes,
        "condition_imbalance": max(per_condition.values()) - min(per_condition.values()),
        "errors": summary.errors,
        "lateness_p99_ms": round(max(p99s), 3) if p99s else None,
        "lateness_p99_ms_median": round(float(np.median(p99s)), 3) if p99s else None,
        "lateness_samples": len(p99s),
        "per_condition": per_condition,
        "error_codes": summary.error_codes,
        "seconds": round(seconds, 1),
        "journey_seconds_p50": round(float(np.median([r.seconds for r in summary.results])), 1),
    }


def main() -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.study", description=__doc__)
    ap.add_argument("--participants", type=int, default=20)
    ap.add_argument("--waves", type=int, default=4)
    ap.add_argument("--wave-gap", type=float, default=3.0, help="seconds between waves")
    ap.add_argument("--trial-seconds", type=float, default=8.0)
    ap.add_argument("--platform", choices=("aibo", "virtual"), default="aibo")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quiet", action="store_true", help="no line per participant")
    ap.add_argument("--json", action="store_true", help="last line: one JSON summary")
    args = ap.parse_args()
    # The product's admission limits (SERVER_ENV lifts them for the ramps): the sessions
    # per guest do not apply to study trials; the capacity does.
    capacity = Settings.model_fields["session_capacity"].get_default(call_default_factory=True)
    env = {"RGAME_SESSION_CAPACITY": json.dumps(capacity)}
    with (
        tempfile.TemporaryDirectory(prefix="rgame-bench-study-") as tmp,
        serve(Path(tmp), env=env) as srv,
    ):
        out = asyncio.run(run(args, srv.base))
    ok = (
        out["completed"] == out["codes_issued"] == out["participants"]
        and out["condition_imbalance"] <= 1
        and out["errors"] == 0
    )
    print(
        f"{out['participants']} participants in {out['seconds']} s (journey p50 "
        f"{out['journey_seconds_p50']} s): completed {out['completed']}, codes "
        f"{out['codes_issued']}, per condition {out['per_condition']} (imbalance "
        f"{out['condition_imbalance']}), errors {out['errors']} {out['error_codes'] or ''}; "
        f"live trials' tick lateness p99 worst {out['lateness_p99_ms']} ms, median "
        f"{out['lateness_p99_ms_median']} ms over {out['lateness_samples']} reads  "
        f"{'ok' if ok else 'FAIL'}",
        flush=True,
    )
    if args.json:
        keys = ("participants", "completed", "codes_issued", "condition_imbalance", "errors",
                "lateness_p99_ms")  # fmt: skip
        print(json.dumps({k: out[k] for k in keys}))
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
