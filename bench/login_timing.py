"""Does a failed login's time tell whether the name exists? And what does a login cost?

Run ``python -m bench.login_timing [--rounds N] [--json]``. An app on a throw-away SQLite
database (rate limits loosened), in-process (``TestClient``); ``N`` rounds, each one failed
login of every kind in turn (interleaved, so load changes hit all kinds alike):

* ``real`` — a registered name with a wrong password (the baseline: one argon2 verify);
* ``unknown`` — a name that does not exist (verifies the dummy hash);
* ``guest`` — a guest's name (no password: verifies the dummy hash);
* ``success`` — the right password (a verify plus issuing a token).

It prints each kind's median and p90 in ms and the median's ratio to ``real`` (≈ 1.0 means
the timing does not tell the kinds apart); with ``--json`` one JSON object as the last
line: ``{"rounds", "<kind>_p50_ms", "<kind>_p90_ms", "<kind>_vs_real", ...}``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient

from backend.core.config import RateLimit, Settings
from backend.main import create_app

KINDS = ("real", "unknown", "guest", "success")
PASSWORD = "bench-password-1"


def measure(rounds: int) -> dict[str, float]:
    loose = RateLimit(burst=10**6, per_minute=10**6)
    with tempfile.TemporaryDirectory() as d:
        settings = Settings(
            database_url=f"sqlite:///{Path(d) / 'bench.db'}",
            secret_key="bench-key",
            admin_username="admin",
            admin_password="admin-password-1",
            rate_limit_login_ip=loose,
            rate_limit_login_account=loose,
        )
        with TestClient(create_app(settings)) as c:
            c.post("/api/auth/register", json={"username": "bench-user", "password": PASSWORD})
            guest = c.post("/api/auth/guest").json()["user"]["username"]
            bodies = {
                "real": {"username": "bench-user", "password": "wrong-password"},
                "unknown": {"username": "no-such-user", "password": "wrong-password"},
                "guest": {"username": guest, "password": "wrong-password"},
                "success": {"username": "bench-user", "password": PASSWORD},
            }
            for body in bodies.values():  # warm up (the dummy hash is made on first use)
                c.post("/api/auth/login", json=body)
            ms: dict[str, list[float]] = {k: [] for k in KINDS}
            for _ in range(rounds):
                for k in KINDS:
                    t0 = time.perf_counter()
                    r = c.post("/api/auth/login", json=bodies[k])
                    ms[k].append((time.perf_counter() - t0) * 1000)
                    assert r.status_code == (200 if k == "success" else 401), r.text
    out: dict[str, float] = {"rounds": rounds}
    p50_real = float(np.median(ms["real"]))
    for k in KINDS:
        out[f"{k}_p50_ms"] = round(float(np.median(ms[k])), 2)
        out[f"{k}_p90_ms"] = round(float(np.percentile(ms[k], 90)), 2)
        out[f"{k}_vs_real"] = round(float(np.median(ms[k])) / p50_real, 3)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.login_timing", description=__doc__)
    parser.add_argument("--rounds", type=int, default=30, help="logins of each kind")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    args = parser.parse_args()
    r = measure(args.rounds)
    print(f"{'login':<10} {'p50 ms':>8} {'p90 ms':>8} {'vs real':>8}")
    for k in KINDS:
        print(
            f"{k:<10} {r[k + '_p50_ms']:>8.1f} {r[k + '_p90_ms']:>8.1f} {r[k + '_vs_real']:>8.2f}"
        )
    if args.json:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
