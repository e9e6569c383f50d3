"""Headless demonstrator bots: ``python -m backend.bots --url http://127.0.0.1:8000
--sessions N --controller ugs --seconds S [--noise σ] [--lag-ms L] [--dropout p]
[--unreliable p] [--json]``.

Each bot logs in as a guest, creates a session and joins it over the public protocol only
(REST with the standard library, the websocket with ``websockets``; nothing of the server is
imported). It demonstrates with a hand-coded controller (HCC) computed from the perception
it receives, like a crowd of demonstrators of varied skill (§3.5.1): Gaussian ``noise``
(σ in units of each dimension's half-range, continuous dimensions only), a reaction ``lag``
before each action is sent, ``dropout`` (probability of not answering a frame) and
``unreliable``: the probability that a *segment* of ``segment_frames`` frames (3 s by default)
is demonstrated wrongly — one action drawn uniformly from the actuation space (discrete
dimensions rounded) and held for the whole segment, as a person pressing the wrong keys, or
playing another game, would; noise makes a demonstrator imprecise, this makes them wrong.
A bot given ``starts`` (1-based start locations, 1..13; None: the session's default, for
the goalie the task's next shot) plays trials: it asks for the next start in the cycle
(``episode_start``) after each goal or after ``episode_frames`` frames.

Controllers: the AIBO tasks (:data:`backend.sim.task.TASKS`: ``ugs``, ``mgs``, ``goalie``)
play their task with the task's hand-coded controller; ``identity`` and ``sine`` answer the
virtual 1-D platform (y = x, y = sin πx).

Progress goes to stderr; the summary gives frames received (ticks), actions sent and
acknowledged, the round trip from a frame's arrival to the ack of the action answering it
(p50/p99; acks are paired with frames by ``Ack.frame``, or by ``seq`` with a server that does
not send it, which then times from the action's send), the p99 of ``ack.tick - ack.frame``
(frames the answer took to reach the server) and errors; with ``--json`` the last line is
``{"sessions", "ticks", "actions_sent", "actions_acked", "lag_p50_ms", "lag_p99_ms",
"ack_lag_frames_p99", "errors"}``.

Crowd studies: ``python -m backend.bots --study <slug> --participants N [--profile
diligent,noisy,idle,decliner,quitter] [--entry prolific|mturk|direct] [--waves W
--wave-gap S]`` runs headless participants through the study's whole journey instead
(:mod:`backend.study_bots`).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import sys
import time
import urllib.error
import urllib.request
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import websockets

from backend.protocol import (
    PROTOCOL_VERSION,
    Ack,
    ErrorMessage,
    Frame,
    Welcome,
    parse_server_message,
)
from backend.sim.task import TASKS, get_task
from backend.study_bots import ENTRIES, PROFILES, main_study, profiles_arg

AIBO_CONTROLLERS = tuple(TASKS)  # a bot on the AIBO plays the task of that name
VIRTUAL_TARGETS: dict[str, Callable[[float], float]] = {
    "identity": lambda x: x,
    "sine": lambda x: math.sin(math.pi * x),
}
CONTROLLERS = (*AIBO_CONTROLLERS, *VIRTUAL_TARGETS)


@dataclass(frozen=True)
class BotConfig:
    """What every bot of a run does."""

    url: str = "http://127.0.0.1:8000"
    controller: str = "ugs"
    seconds: float = 10.0
    noise: float = 0.0
    lag_ms: float = 0.0
    dropout: float = 0.0
    learner: str | None = None
    learner_params: dict[str, Any] | None = None
    learning: bool = True  # False: the sessions' learners never update (HCC-only load)
    seed: int = 0
    end_sessions: bool = True
    record: bool = False
    record_acks: bool = False  # keep (seq, tick, frame) of every ack in BotResult.acks
    unreliable: float = 0.0
    segment_frames: int = 90
    starts: tuple[int | None, ...] = ()  # 1-based start locations to cycle through
    episode_frames: int = 900

    @property
    def platform(self) -> str:
        return "virtual" if self.controller in VIRTUAL_TARGETS else "aibo"


@dataclass
class BotResult:
    """One bot's run; ``perceptions`` / ``actions`` by frame id when recording, and
    ``clean_actions``: what the noise-free, reliable demonstrator would have sent;
    ``last_frame`` is the newest frame id received (the server logged ticks 0 ..
    last_frame - 1 before sending it); ``acks`` holds (seq, tick, frame) with
    ``record_acks``."""

    session_id: str | None = None
    token: str | None = None
    ticks: int = 0
    actions_sent: int = 0
    actions_acked: int = 0
    lags_ms: list[float] = field(default_factory=list)
    ack_lag_frames: list[int] = field(default_factory=list)
    errors: Counter[str] = field(default_factory=Counter)
    perceptions: dict[int, list[float]] = field(default_factory=dict)
    actions: dict[int, list[float]] = field(default_factory=dict)
    last_frame: int = -1
    acks: list[tuple[int, int, int | None]] = field(default_factory=list)
    clean_actions: dict[int, list[float]] = field(default_factory=dict)


# -- REST (standard library, run in a thread) -----------------------------------------------
def _request(url: str, method: str = "GET", body: Any = None, token: str | None = None) -> Any:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method)
    req.add_header("Content-Type", "application/json")
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    with urllib.request.urlopen(req, timeout=30) as resp:
        text = resp.read().decode()
    return json.loads(text) if text else None


async def rest(url: str, method: str = "GET", body: Any = None, token: str | None = None) -> Any:
    """One JSON request off the event loop."""
    return await asyncio.to_thread(_request, url, method, body, token)


def ws_url(http_url: str, path: str) -> str:
    base = http_url.rstrip("/")
    if base.startswith("https://"):
        return "wss://" + base[len("https://") :] + path
    return "ws://" + base.removeprefix("http://") + path


# -- the demonstrator -----------------------------------------------------------------------
class Teacher:
    """HCC answer to a perception, plus the configured noise (within the space)."""

    def __init__(self, cfg: BotConfig, welcome: Welcome, rng: np.random.Generator) -> None:
        act = welcome.spaces.actuation
        self.low = np.array([d.low for d in act])
        self.high = np.array([d.high for d in act])
        self.continuous = np.array([d.kind == "continuous" for d in act])
        self.noise = cfg.noise
        self.unreliable = cfg.unreliable
        self.segment_frames = max(1, cfg.segment_frames)
        self.segment: int | None = None
        self.wrong: np.ndarray | None = None  # this segment's wrong action, if any
        self.last_clean: list[float] = []
        self.rng = rng
        self.target = VIRTUAL_TARGETS.get(cfg.controller)
        self.hcc = None if self.target else get_task(cfg.controller).make_controller()
        self.episode: int | None = None

    def act(self, frame: Frame) -> list[float]:
        if frame.episode != self.episode:
            self.episode = frame.episode
            if self.hcc is not None:
                self.hcc.reset()
        p = np.asarray(frame.perception, dtype=float)
        if self.target is not None:
            a = np.array([self.target(float(p[0]))])
        else:
            assert self.hcc is not None
            a = np.asarray(self.hcc.act(p), dtype=float)
        self.last_clean = [float(v) for v in np.clip(a, self.low, self.high)]
        segment = frame.frame // self.segment_frames
        if segment != self.segment:
            self.segment = segment
            self.wrong = None
            if self.unreliable > 0 and self.rng.random() < self.unreliable:
                w = self.rng.uniform(self.low, self.high)
                self.wrong = np.where(self.continuous, w, np.round(w))
        if self.wrong is not None:
            return [float(v) for v in self.wrong]
        if self.noise > 0:
            half = 0.5 * (self.high - self.low)
            a = a + self.continuous * self.noise * half * self.rng.standard_normal(a.shape)
        return [float(v) for v in np.clip(a, self.low, self.high)]


async def run_bot(index: int, cfg: BotConfig, stop_at: float, result: BotResult) -> BotResult:
    """Log in, create a session, demonstrate until ``stop_at`` (monotonic), end it.

    The time spent logging in, creating the session and joining it (seconds for a ROGER
    session on a loaded machine: its worker process starts then) moves ``stop_at`` on, so
    every bot demonstrates for as long as it was asked to, however slow its set-up was.
    """
    began = time.monotonic()
    rng = np.random.default_rng([cfg.seed, index])
    api = cfg.url.rstrip("/")
    login = await rest(f"{api}/api/auth/guest", "POST", {})
    result.token = token = login["access_token"]
    body: dict[str, Any] = {"platform": cfg.platform, "seed": cfg.seed * 1000 + index}
    if cfg.platform == "aibo":
        body["task"] = cfg.controller
    if cfg.learner:
        body["learner_kind"] = cfg.learner
    if cfg.learner_params is not None:
        body["learner_params"] = cfg.learner_params
    if not cfg.learning:
        body["learning"] = False
    if cfg.starts:
        if cfg.starts[0] is not None:
            body["start"] = cfg.starts[0]
        # the bot ends its trials itself; the server's trial clock must not cut one short
        body["trial_seconds"] = min(3600.0, max(150.0, 2 * cfg.episode_frames / 30))
    sess = await rest(f"{api}/api/sessions", "POST", body, token)
    result.session_id = sid = sess["id"]
    sent_at: dict[int, float] = {}  # by seq: acks from servers without Ack.frame
    frame_at: dict[int, float] = {}  # by frame id: when that frame arrived
    seq = 0
    pending: set[asyncio.Task[None]] = set()
    trial = 0  # index into cfg.starts
    episode: tuple[int, int] | None = None  # (episode number, its first frame seen)
    asked = False  # the next trial was requested and has not begun yet

    async with websockets.connect(ws_url(api, f"/ws/sessions/{sid}")) as ws:
        await ws.send(
            json.dumps(
                {
                    "type": "hello",
                    "version": PROTOCOL_VERSION,
                    "token": token,
                    "client": "rgame-bot",
                }
            )
        )
        welcome = parse_server_message(await ws.recv())
        if not isinstance(welcome, Welcome):
            raise RuntimeError(f"expected welcome, got {welcome!r}")
        teacher = Teacher(cfg, welcome, rng)
        stop_at += time.monotonic() - began

        async def send_later(text: str, delay: float) -> None:
            await asyncio.sleep(delay)
            await ws.send(text)

        async def demonstrate() -> None:
            nonlocal seq, trial, episode, asked
            while True:
                raw = await ws.recv()
                msg = parse_server_message(raw)
                now = time.monotonic()
                if isinstance(msg, Frame):
                    result.ticks += 1
                    result.last_frame = max(result.last_frame, msg.frame)
                    if episode is None or msg.episode != episode[0]:
                        episode, asked = (msg.episode, msg.frame), False
                    if (
                        cfg.starts
                        and not asked
                        and ("goal" in msg.events or msg.frame - episode[1] >= cfg.episode_frames)
                    ):
                        trial += 1
                        seq += 1
                        asked = True
                        start = cfg.starts[trial % len(cfg.starts)]
                        await ws.send(
                            json.dumps({"type": "episode_start", "start": start, "seq": seq})
                        )
                    if cfg.record:
                        result.perceptions[msg.frame] = list(msg.perception)
                    if cfg.dropout > 0 and rng.random() < cfg.dropout:
                        continue
                    action = teacher.act(msg)
                    seq += 1
                    sent_at[seq] = frame_at[msg.frame] = now
                    for pending_at in (frame_at, sent_at):  # unacked (refused): drop the oldest
                        if len(pending_at) > 256:
                            pending_at.pop(next(iter(pending_at)))
                    if cfg.record:
                        result.actions[msg.frame] = action
                        result.clean_actions[msg.frame] = teacher.last_clean
                    text = json.dumps(
                        {
                            "type": "action",
                            "frame": msg.frame,
                            "action": action,
                            "mode": "hold",
                            "seq": seq,
                        }
                    )
                    result.actions_sent += 1
                    if cfg.lag_ms > 0:
                        task = asyncio.create_task(send_later(text, cfg.lag_ms / 1000))
                        pending.add(task)
                        task.add_done_callback(pending.discard)
                    else:
                        await ws.send(text)
                elif isinstance(msg, Ack):
                    if cfg.record_acks:
                        result.acks.append((msg.seq, msg.tick, msg.frame))
                    t = sent_at.pop(msg.seq, None)
                    if msg.frame is not None:  # the server names the frame the action answered
                        t = frame_at.pop(msg.frame, t)
                        result.ack_lag_frames.append(msg.tick - msg.frame)
                    if t is not None:
                        result.actions_acked += 1
                        result.lags_ms.append((now - t) * 1000)
                elif isinstance(msg, ErrorMessage):
                    result.errors[msg.code.value] += 1
                    if msg.fatal:
                        return

        # One deadline for the whole loop: asyncio.wait_for around each recv would cost a
        # task and a timer per message (18 µs here), a tenth of a bot's CPU per frame.
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(max(0.0, stop_at - time.monotonic())):
                await demonstrate()
        for task in pending:
            task.cancel()
    if cfg.end_sessions:
        await rest(f"{api}/api/sessions/{sid}/end", "POST", {}, token)
    return result


@dataclass
class Summary:
    sessions: int
    ticks: int
    actions_sent: int
    actions_acked: int
    lag_p50_ms: float | None
    lag_p99_ms: float | None
    ack_lag_frames_p99: float | None
    errors: int
    error_codes: dict[str, int]
    results: list[BotResult]

    def to_json(self) -> dict[str, Any]:
        return {
            "sessions": self.sessions,
            "ticks": self.ticks,
            "actions_sent": self.actions_sent,
            "actions_acked": self.actions_acked,
            "lag_p50_ms": self.lag_p50_ms,
            "lag_p99_ms": self.lag_p99_ms,
            "ack_lag_frames_p99": self.ack_lag_frames_p99,
            "errors": self.errors,
        }


async def run_bots(
    cfg: BotConfig,
    n_sessions: int,
    progress: Callable[[str], None] | None = None,
    results: list[BotResult] | None = None,
    first_index: int = 0,
) -> Summary:
    """Run ``n_sessions`` bots concurrently for ``cfg.seconds``; errors are counted, not
    raised (a bot that fails to connect counts one ``connect`` error). ``results``, when
    given (empty), receives the bots' live :class:`BotResult` objects at once, so a caller
    can watch the sessions (``session_id``, ``token``) while they run. ``first_index``
    numbers the bots (their seeds) from there: several runs make one crowd."""
    if n_sessions < 1:
        raise ValueError("need at least one session")
    if results is None:
        results = []
    results[:] = [BotResult() for _ in range(n_sessions)]
    stop_at = time.monotonic() + cfg.seconds
    tasks = [
        asyncio.create_task(run_bot(first_index + i, cfg, stop_at, r))
        for i, r in enumerate(results)
    ]

    async def report() -> None:
        t0 = time.monotonic()
        while True:
            await asyncio.sleep(1.0)
            if progress is not None:
                progress(
                    f"[{time.monotonic() - t0:5.1f}s] ticks={sum(r.ticks for r in results)} "
                    f"sent={sum(r.actions_sent for r in results)} "
                    f"acked={sum(r.actions_acked for r in results)} "
                    f"errors={sum(sum(r.errors.values()) for r in results)}"
                )

    reporter = asyncio.create_task(report())
    outcomes = await asyncio.gather(*tasks, return_exceptions=True)
    reporter.cancel()
    for r, out in zip(results, outcomes, strict=True):
        if isinstance(out, BaseException):
            kind = "http" if isinstance(out, urllib.error.URLError) else "connect"
            r.errors[kind] += 1
            if progress is not None:
                progress(f"bot error: {type(out).__name__}: {out}")
    return summarize(results)


def summarize(results: list[BotResult]) -> Summary:
    """The :class:`Summary` of finished bots' results."""
    lags = np.array([x for r in results for x in r.lags_ms])
    frames = np.array([x for r in results for x in r.ack_lag_frames])
    codes: Counter[str] = Counter()
    for r in results:
        codes.update(r.errors)
    return Summary(
        sessions=sum(r.session_id is not None for r in results),
        ticks=sum(r.ticks for r in results),
        actions_sent=sum(r.actions_sent for r in results),
        actions_acked=sum(r.actions_acked for r in results),
        lag_p50_ms=round(float(np.percentile(lags, 50)), 3) if lags.size else None,
        lag_p99_ms=round(float(np.percentile(lags, 99)), 3) if lags.size else None,
        ack_lag_frames_p99=float(np.percentile(frames, 99)) if frames.size else None,
        errors=sum(codes.values()),
        error_codes=dict(codes),
        results=results,
    )


def _positive(text: str) -> float:
    v = float(text)
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError("must be a positive number")
    return v


def _non_negative(text: str) -> float:
    v = float(text)
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError("must be a non-negative number")
    return v


def _probability(text: str) -> float:
    v = float(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError("must be in [0, 1]")
    return v


def _profiles(text: str) -> tuple[str, ...]:
    try:
        return profiles_arg(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m backend.bots",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--url", default="http://127.0.0.1:8000", help="server base URL")
    ap.add_argument("--sessions", type=int, default=1, help="number of bots / sessions")
    ap.add_argument("--controller", choices=CONTROLLERS, default="ugs")
    ap.add_argument("--seconds", type=_positive, default=10.0)
    ap.add_argument("--noise", type=_non_negative, default=0.0, help="σ, in half-ranges")
    ap.add_argument("--lag-ms", type=_non_negative, default=0.0, help="reaction delay")
    ap.add_argument("--dropout", type=_probability, default=0.0, help="P(no answer)")
    ap.add_argument(
        "--unreliable", type=_probability, default=0.0, help="P(a segment is demonstrated wrongly)"
    )
    ap.add_argument("--segment-frames", type=int, default=90, help="frames per segment")
    ap.add_argument("--learner", default=None, help="learner kind (default: server's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep-sessions", action="store_true", help="do not end the sessions")
    ap.add_argument("--json", action="store_true", help="last line: one JSON summary")
    study = ap.add_argument_group("crowd study participants (backend/study_bots.py)")
    study.add_argument("--study", metavar="SLUG", help="take part in the study /s/SLUG")
    study.add_argument("--participants", type=int, default=1, help="number of participants")
    study.add_argument(
        "--profile",
        type=_profiles,
        default=("diligent",),
        help="comma-separated profiles, given round-robin: " + ", ".join(PROFILES),
    )
    study.add_argument("--entry", choices=ENTRIES, default="prolific", help="link parameters")
    study.add_argument("--waves", type=int, default=1, help="arrive in this many waves")
    study.add_argument("--wave-gap", type=_non_negative, default=0.0, help="seconds between")
    args = ap.parse_args(argv)

    def progress(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    if args.study is not None:
        if args.participants < 1 or args.waves < 1:
            ap.error("--participants and --waves must be >= 1")
        return main_study(args, progress)
    if args.sessions < 1:
        ap.error("--sessions must be >= 1")
    if args.segment_frames < 1:
        ap.error("--segment-frames must be >= 1")
    cfg = BotConfig(
        url=args.url,
        controller=args.controller,
        seconds=args.seconds,
        noise=args.noise,
        lag_ms=args.lag_ms,
        dropout=args.dropout,
        unreliable=args.unreliable,
        segment_frames=args.segment_frames,
        learner=args.learner,
        seed=args.seed,
        end_sessions=not args.keep_sessions,
    )
    summary = asyncio.run(run_bots(cfg, args.sessions, progress))
    s = summary.to_json()
    print(
        f"sessions {s['sessions']}  ticks {s['ticks']}  actions sent {s['actions_sent']}  "
        f"acked {s['actions_acked']}  frame->ack p50 {s['lag_p50_ms']} ms  "
        f"p99 {s['lag_p99_ms']} ms  errors {s['errors']} {summary.error_codes or ''}"
    )
    if args.json:
        print(json.dumps(s))
    return 0 if summary.sessions == args.sessions else 1


if __name__ == "__main__":
    raise SystemExit(main())
