"""Headless crowd-study participants: ``python -m backend.bots --study <slug>
--participants N [--profile diligent,noisy,...] [--entry prolific|mturk|direct]
[--url …] [--json]``.

Each bot takes part the way a person would, through the public API only (REST with the
standard library, the websocket with ``websockets``; nothing of the server is imported):
it opens the study link with the platform's parameters (``PROLIFIC_PID``/``STUDY_ID``/
``SESSION_ID``, or MTurk's ``workerId``/``assignmentId``/``hitId``/``turkSubmitTo``, or
none), consents, plays the practice trial and the trials over the websocket (each to its
time up, then ends it), answers the questionnaire, and asks for the completion code. It
follows the server's ``next_step``, so it also makes up for a trial that did not count;
it waits out a full study at entry and a full server at a trial's start (``retry_after``,
at most ``max_wait_s``), as a person pressing "Try again" would.

Profiles (given round-robin to the bots): ``diligent`` demonstrates every frame with the
task's hand-coded controller (the identity on the virtual platform); ``noisy`` adds
σ = 0.3 half-ranges of noise and skips a fifth of the frames; ``unreliable`` plays like
``diligent`` but demonstrates 40 % of its 3-s segments (90 frames) wrongly, one random
action held for the segment (``backend/bots.py``'s unreliability: a person pressing the
wrong keys, or playing another game); ``idle`` never gives input
(its trials do not count: it ends with no code); ``decliner`` declines the consent;
``quitter`` leaves after the practice (its slot frees after the study's timeout).

The summary counts participants, who completed, the codes received and errors (HTTP
statuses other than the expected refusals, websocket errors, exceptions); with ``--json``
the last line is ``{"participants", "completed", "codes_issued", "declined", "no_code",
"errors", "seconds"}``.
"""

from __future__ import annotations

import asyncio
import json
import random
import time
import urllib.error
import urllib.request
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import websockets

from backend.protocol import PROTOCOL_VERSION, ErrorMessage, Frame, Welcome, parse_server_message
from backend.sim.controllers import make_controller

PROFILES = ("diligent", "noisy", "unreliable", "idle", "decliner", "quitter")
UNRELIABLE_SHARE = 0.4  # of the ``unreliable`` profile's segments demonstrated wrongly
SEGMENT_FRAMES = 90
ENTRIES = ("prolific", "mturk", "direct")


@dataclass(frozen=True)
class StudyBotConfig:
    url: str = "http://127.0.0.1:8000"
    slug: str = ""
    profiles: tuple[str, ...] = ("diligent",)
    entry: str = "prolific"
    seed: int = 0
    max_wait_s: float = 120.0  # longest a bot waits for a full study to free a place
    trial_timeout_s: float = 600.0  # a trial that never says time up is a failure


@dataclass
class ParticipantResult:
    index: int
    profile: str
    platform_id: str | None = None
    status: str | None = None
    code: str | None = None
    redirect_url: str | None = None
    trials: list[dict[str, Any]] = field(default_factory=list)
    frames: int = 0
    actions: int = 0
    refusals: Counter[str] = field(default_factory=Counter)  # reasons of expected refusals
    errors: Counter[str] = field(default_factory=Counter)
    session_ids: list[str] = field(default_factory=list)
    seconds: float = 0.0


class HttpError(Exception):
    def __init__(self, status: int, body: Any) -> None:
        super().__init__(f"HTTP {status}: {body}")
        self.status, self.body = status, body


def _request(url: str, method: str, body: Any, token: str | None) -> Any:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method)
    req.add_header("Content-Type", "application/json")
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=60) as resp:
            text = resp.read().decode()
    except urllib.error.HTTPError as exc:
        raw = exc.read().decode(errors="replace")
        try:
            parsed: Any = json.loads(raw)
        except ValueError:
            parsed = raw
        raise HttpError(exc.code, parsed) from None
    return json.loads(text) if text else None


async def rest_json(
    url: str, method: str = "GET", body: Any = None, token: str | None = None
) -> Any:
    """One JSON request off the event loop; :class:`HttpError` for a 4xx/5xx answer."""
    return await asyncio.to_thread(_request, url, method, body, token)


def _ws_url(http_url: str, path: str) -> str:
    base = http_url.rstrip("/")
    if base.startswith("https://"):
        return "wss://" + base[len("https://") :] + path
    return "ws://" + base.removeprefix("http://") + path


def entry_params(cfg: StudyBotConfig, index: int) -> dict[str, str]:
    """The link's query parameters a crowd platform would add for bot ``index``."""
    who = f"bot{cfg.seed}x{index:04d}"
    if cfg.entry == "prolific":
        return {"PROLIFIC_PID": who, "STUDY_ID": "bench-study", "SESSION_ID": f"s-{who}"}
    if cfg.entry == "mturk":
        return {
            "workerId": who,
            "assignmentId": f"a-{who}",
            "hitId": "bench-hit",
            "turkSubmitTo": "https://workersandbox.mturk.com",
        }
    return {}


class _Hands:
    """What a profile sends for a frame: the task's controller, maybe noisy, or nothing."""

    def __init__(
        self, profile: str, welcome: Welcome, task: str | None, rng: np.random.Generator
    ) -> None:
        act = welcome.spaces.actuation
        self.low = np.array([d.low for d in act])
        self.high = np.array([d.high for d in act])
        self.continuous = np.array([d.kind == "continuous" for d in act])
        self.profile, self.rng = profile, rng
        self.hcc = make_controller(task) if welcome.session.platform == "aibo" and task else None
        self.episode: int | None = None
        self.segment: int | None = None
        self.wrong: np.ndarray | None = None  # this segment's wrong action, if any

    def act(self, frame: Frame) -> list[float] | None:
        if self.profile == "idle":
            return None
        if self.profile == "noisy" and self.rng.random() < 0.2:
            return None
        if frame.episode != self.episode:
            self.episode = frame.episode
            if self.hcc is not None:
                self.hcc.reset()
        p = np.asarray(frame.perception, dtype=float)
        a = np.asarray(self.hcc.act(p), dtype=float) if self.hcc is not None else p[:1].copy()
        if self.profile == "noisy":
            half = 0.5 * (self.high - self.low)
            a = a + self.continuous * 0.3 * half * self.rng.standard_normal(a.shape)
        if self.profile == "unreliable":
            segment = frame.frame // SEGMENT_FRAMES
            if segment != self.segment:
                self.segment, self.wrong = segment, None
                if self.rng.random() < UNRELIABLE_SHARE:
                    w = self.rng.uniform(self.low, self.high)
                    self.wrong = np.where(self.continuous, w, np.round(w))
            if self.wrong is not None:
                a = self.wrong
        return [float(v) for v in np.clip(a, self.low, self.high)]


async def _play(
    cfg: StudyBotConfig,
    r: ParticipantResult,
    token: str,
    view: dict[str, Any],
    task: str | None,
    rng: Any,
) -> None:
    """Play one trial to its time up over the websocket (``task``: the name whose
    hand-coded controller the bot plays like)."""
    r.session_ids.append(view["session_id"])
    async with websockets.connect(_ws_url(cfg.url, view["websocket"])) as ws:
        hello = {"type": "hello", "version": PROTOCOL_VERSION, "token": token}
        await ws.send(json.dumps({**hello, "client": "study-bot"}))
        welcome = parse_server_message(await ws.recv())
        if not isinstance(welcome, Welcome):
            raise RuntimeError(f"expected welcome, got {welcome!r}")
        hands = _Hands(r.profile, welcome, task, rng)
        deadline = time.monotonic() + cfg.trial_timeout_s
        seq = 0
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                r.errors["trial_timeout"] += 1
                return
            msg = parse_server_message(await asyncio.wait_for(ws.recv(), timeout=left))
            if isinstance(msg, ErrorMessage):
                if msg.fatal:
                    return  # ended (by the researcher, or as inactive)
                r.errors[f"ws_{msg.code.value}"] += 1
                continue
            if not isinstance(msg, Frame):
                continue
            r.frames += 1
            if "time_up" in msg.events:
                return
            action = hands.act(msg)
            if action is not None:
                seq += 1
                r.actions += 1
                await ws.send(
                    json.dumps({"type": "action", "frame": msg.frame, "action": action, "seq": seq})
                )


def _likert(study: dict[str, Any], rng: random.Random) -> dict[str, Any]:
    q = study.get("questionnaire") or {}
    return {
        "likert": [rng.randint(1, int(it.get("points", 5))) for it in q.get("likert", [])],
        "free_text": "A bot was here." if q.get("free_text") else None,
    }


async def _start_trial(
    cfg: StudyBotConfig, r: ParticipantResult, url: str, token: str
) -> dict[str, Any]:
    """Start the next trial; a full server (503 ``capacity``) is waited out as a person
    pressing "Try again" would, for at most ``cfg.max_wait_s``."""
    waited = 0.0
    while True:
        try:
            return await rest_json(url, "POST", None, token)
        except HttpError as exc:
            body = exc.body if isinstance(exc.body, dict) else {}
            wait = float(body.get("retry_after") or 0)
            if exc.status != 503 or body.get("reason") != "capacity" or waited >= cfg.max_wait_s:
                raise
            r.refusals["capacity"] += 1
            await asyncio.sleep(max(1.0, min(wait, cfg.max_wait_s - waited)))
            waited += max(1.0, wait)


async def _task_name(cfg: StudyBotConfig, title: str | None) -> str | None:
    """The task a participant is shown by its title only, by name (``GET /api/tasks``,
    public), so the bot can play like the task's hand-coded controller."""
    if title is None:
        return None
    tasks = await rest_json(f"{cfg.url.rstrip('/')}/api/tasks")
    return next((t["name"] for t in tasks if t["title"] == title), None)


async def run_participant(cfg: StudyBotConfig, index: int) -> ParticipantResult:
    """One participant's whole journey; errors are counted in the result, not raised."""
    profile = cfg.profiles[index % len(cfg.profiles)]
    r = ParticipantResult(index, profile)
    t0 = time.monotonic()
    try:
        await _journey(cfg, r)
    except HttpError as exc:
        r.errors[f"http_{exc.status}"] += 1
    except (OSError, RuntimeError, TimeoutError, websockets.WebSocketException) as exc:
        r.errors[type(exc).__name__] += 1
    r.seconds = time.monotonic() - t0
    return r


async def _journey(cfg: StudyBotConfig, r: ParticipantResult) -> None:
    api = f"{cfg.url.rstrip('/')}/api/participate/{cfg.slug}"
    rng = np.random.default_rng([cfg.seed, r.index])
    prng = random.Random(cfg.seed * 100_003 + r.index)
    params = entry_params(cfg, r.index)
    r.platform_id = params.get("PROLIFIC_PID") or params.get("workerId")
    study = await rest_json(api)  # the landing page
    task = await _task_name(cfg, study.get("task_title"))
    waited = 0.0
    while True:
        try:
            entered = await rest_json(api, "POST", {"params": params, "device": "keyboard"})
            break
        except HttpError as exc:
            body = exc.body if isinstance(exc.body, dict) else {}
            wait = body.get("retry_after")
            if exc.status == 503 and wait is not None and waited + wait <= cfg.max_wait_s:
                r.refusals[str(body.get("reason"))] += 1
                await asyncio.sleep(wait)
                waited += wait
                continue
            raise
    token = entered["token"]
    a = entered["assignment"]
    while True:
        step = a["next_step"]
        r.status = a["status"]
        if step == "consent":
            accept = {"accept": r.profile != "decliner"}
            out = await rest_json(f"{api}/consent", "POST", accept, token)
            a = out["assignment"]
            if out.get("completion"):
                r.code = out["completion"]["code"]
                r.redirect_url = out["completion"]["redirect_url"]
        elif step in ("practice", "trial"):
            if r.profile == "quitter" and step == "trial":
                return  # closes the tab
            path = "/practice" if step == "practice" else "/trials"
            view = await _start_trial(cfg, r, f"{api}{path}", token)
            await _play(cfg, r, token, view, task, rng)
            done = await rest_json(f"{api}/trials/{view['index']}/end", "POST", None, token)
            r.trials.append(done)
            a = await rest_json(f"{api}/me", token=token)
        elif step == "questionnaire":
            a = await rest_json(f"{api}/questionnaire", "POST", _likert(a["study"], prng), token)
        elif step == "complete":
            try:
                got = await rest_json(f"{api}/complete", "POST", None, token)
            except HttpError as exc:
                if exc.status != 409:
                    raise
                r.refusals["no_code"] += 1  # the rules do not hold and no trials are left
                r.status = (await rest_json(f"{api}/me", token=token))["status"]
                return
            r.code, r.redirect_url = got["code"], got["redirect_url"]
            a = await rest_json(f"{api}/me", token=token)
        elif step == "done":
            if a.get("completion"):
                r.code = a["completion"]["code"]
                r.redirect_url = a["completion"]["redirect_url"]
            return
        elif step == "ended" and r.status not in ("excluded", "abandoned"):
            r.refusals["no_code"] += 1  # the rules do not hold and no trials are left
            return
        else:  # declined, excluded, abandoned
            return


@dataclass
class StudySummary:
    participants: int
    completed: int
    codes_issued: int
    declined: int
    no_code: int
    errors: int
    error_codes: dict[str, int]
    seconds: float
    results: list[ParticipantResult]

    def to_json(self) -> dict[str, Any]:
        return {
            "participants": self.participants,
            "completed": self.completed,
            "codes_issued": self.codes_issued,
            "declined": self.declined,
            "no_code": self.no_code,
            "errors": self.errors,
            "seconds": round(self.seconds, 2),
        }


async def run_participants(
    cfg: StudyBotConfig,
    n: int,
    *,
    waves: int = 1,
    wave_gap_s: float = 0.0,
    progress: Callable[[str], None] | None = None,
) -> StudySummary:
    """``n`` participants, concurrently, arriving in ``waves`` ``wave_gap_s`` apart."""
    if n < 1 or waves < 1:
        raise ValueError("need at least one participant and one wave")
    t0 = time.monotonic()
    per_wave = -(-n // waves)

    async def arrive(i: int) -> ParticipantResult:
        await asyncio.sleep((i // per_wave) * wave_gap_s)
        r = await run_participant(cfg, i)
        if progress is not None:
            progress(
                f"[{time.monotonic() - t0:6.1f}s] participant {i} ({r.profile}): {r.status}"
                f"{' code ' + r.code if r.code else ''}"
                f"{' errors ' + str(dict(r.errors)) if r.errors else ''}"
            )
        return r

    results = await asyncio.gather(*(arrive(i) for i in range(n)))
    codes: Counter[str] = Counter()
    for r in results:
        codes.update(r.errors)
    return StudySummary(
        participants=n,
        completed=sum(r.status == "completed" for r in results),
        codes_issued=sum(r.code is not None and r.status == "completed" for r in results),
        declined=sum(r.status == "declined" for r in results),
        no_code=sum(r.refusals["no_code"] > 0 for r in results),
        errors=sum(codes.values()),
        error_codes=dict(codes),
        seconds=time.monotonic() - t0,
        results=list(results),
    )


def profiles_arg(text: str) -> tuple[str, ...]:
    names = tuple(p.strip() for p in text.split(",") if p.strip())
    bad = [p for p in names if p not in PROFILES]
    if not names or bad:
        raise ValueError(f"profiles are {', '.join(PROFILES)}; got {text!r}")
    return names


def main_study(args: Any, progress: Callable[[str], None]) -> int:
    """The ``--study`` mode of ``python -m backend.bots`` (argparse namespace in)."""
    cfg = StudyBotConfig(
        url=args.url,
        slug=args.study,
        profiles=args.profile,
        entry=args.entry,
        seed=args.seed,
    )
    summary = asyncio.run(
        run_participants(
            cfg, args.participants, waves=args.waves, wave_gap_s=args.wave_gap, progress=progress
        )
    )
    s = summary.to_json()
    print(
        f"participants {s['participants']}  completed {s['completed']}  codes "
        f"{s['codes_issued']}  declined {s['declined']}  no code {s['no_code']}  errors "
        f"{s['errors']} {summary.error_codes or ''}  {s['seconds']} s"
    )
    if args.json:
        print(json.dumps(s))
    return 0 if summary.errors == 0 else 1


def expected_outcomes(profiles: Sequence[str], n: int) -> Counter[str]:
    """How many of ``n`` bots should end completed / declined / without a code /
    abandoned, by their profiles (for checks)."""
    out: Counter[str] = Counter()
    for i in range(n):
        p = profiles[i % len(profiles)]
        out[{"decliner": "declined", "idle": "no_code", "quitter": "left"}.get(p, "completed")] += 1
    return out
