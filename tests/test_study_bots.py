"""Headless study participants against a real server (uvicorn on 127.0.0.1): the five
profiles end as they should — diligent and noisy with the code, idle without one, the
decliner declined, the quitter left mid-way — over the public API only; the CLI's
``--json`` line; and ``bench.study``'s checks on a small run."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import urllib.request
from pathlib import Path

from service_client import TEST_SECRET, migrate

from backend.local_server import local_server
from backend.study_bots import StudyBotConfig, expected_outcomes, run_participants

REPO = Path(__file__).resolve().parents[1]
ADMIN = ("admin", "admin-password-1")


def _call(base: str, path: str, body: object = None, token: str | None = None) -> object:
    req = urllib.request.Request(
        base + path, data=None if body is None else json.dumps(body).encode()
    )
    req.add_header("Content-Type", "application/json")
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read().decode())


def test_profiles_end_as_they_should_and_the_cli(tmp_path: Path):
    url = migrate(f"sqlite:///{tmp_path / 'bots.db'}")
    env = {
        "SECRET_KEY": TEST_SECRET,
        "RGAME_ADMIN_USERNAME": ADMIN[0],
        "RGAME_ADMIN_PASSWORD": ADMIN[1],
        "RGAME_RATE_LIMIT_GUEST_IP": '{"burst": 1000, "per_minute": 1000}',  # one address
    }
    with local_server(url, tmp_path / "server.log", env=env, lifetime_s=180) as srv:
        tok = _call(srv.base, "/api/auth/login", {"username": ADMIN[0], "password": ADMIN[1]})[
            "access_token"
        ]  # type: ignore[index]
        body = {
            "slug": "bots",
            "title": "Bots",
            "platform": "aibo",
            "task": "ugs",
            "trials_per_participant": 1,
            "trial_seconds": 2,
            "practice_seconds": 1,
            "extra_trials": 0,
            "questionnaire": {"likert": [{"prompt": "ok", "points": 3}], "free_text": "more"},
            "completion_codes": {"completed": "BOTS1", "declined": "BYE1"},
            "completion_redirect": "https://app.prolific.com/submissions/complete?cc={code}",
            "conditions": [{"name": "a"}, {"name": "b", "tau": 0.3}],
            "min_active_share": 0.5,
        }
        study = _call(srv.base, "/api/studies", body, tok)
        _call(srv.base, f"/api/studies/{study['id']}/state", {"state": "open"}, tok)  # type: ignore[index]
        profiles = ("diligent", "noisy", "idle", "decliner", "quitter")
        cfg = StudyBotConfig(url=srv.base, slug="bots", profiles=profiles, entry="mturk")
        summary = asyncio.run(run_participants(cfg, 5, waves=2, wave_gap_s=0.5))
        assert summary.errors == 0, summary.error_codes
        by = {r.profile: r for r in summary.results}
        for p in ("diligent", "noisy"):
            assert by[p].status == "completed" and by[p].code == "BOTS1"
            assert by[p].redirect_url == "https://app.prolific.com/submissions/complete?cc=BOTS1"
            assert [t["counted"] for t in by[p].trials] == [False, True]  # practice, trial
        assert by["idle"].status == "trial" and by["idle"].code is None
        assert by["idle"].refusals["no_code"] == 1 and by["idle"].trials[-1]["active_share"] == 0
        assert by["decliner"].status == "declined" and by["decliner"].code == "BYE1"
        assert by["quitter"].status == "practising" and len(by["quitter"].trials) == 1
        assert summary.completed == expected_outcomes(profiles, 5)["completed"] == 2
        rows = _call(srv.base, f"/api/studies/{study['id']}/participants", token=tok)
        items = rows["items"]  # type: ignore[index]
        assert sorted(r["platform_pid"] for r in items) == [f"bot0x{i:04d}" for i in range(5)]
        assert {r["platform"] for r in items} == {"mturk"}
        # the CLI, the same journey for one more participant
        out = subprocess.run(
            [sys.executable, "-m", "backend.bots", "--url", srv.base, "--study", "bots",
             "--participants", "1", "--seed", "3", "--json"],
            cwd=REPO, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert out.returncode == 0, out.stderr
        last = json.loads(out.stdout.strip().splitlines()[-1])
        assert last["participants"] == last["completed"] == last["codes_issued"] == 1
        assert last["errors"] == 0


def test_bench_study_small_run():
    out = subprocess.run(
        [sys.executable, "-m", "bench.study", "--participants", "4", "--waves", "2",
         "--wave-gap", "0.5", "--trial-seconds", "2", "--platform", "virtual", "--quiet",
         "--json"],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    last = json.loads(out.stdout.strip().splitlines()[-1])
    assert set(last) == {"participants", "completed", "codes_issued", "condition_imbalance",
                         "errors", "lateness_p99_ms"}  # fmt: skip
    assert last["participants"] == last["completed"] == last["codes_issued"] == 4
    assert last["condition_imbalance"] == 0 and last["errors"] == 0
    assert last["lateness_p99_ms"] is None or last["lateness_p99_ms"] > 0
