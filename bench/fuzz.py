"""Bad input at scale: the websocket and REST fuzzers run for longer than the tests do.

``python -m bench.fuzz [--json] [--examples N] [--rest-examples M] [--seed S]`` fuzzes, in
process on a fresh SQLite database:

- the session websocket (:mod:`bench.ws_fuzzer`): ``N`` hypothesis examples of 1–3 probes
  on a joined connection, each followed by a valid action that must be acked, for a
  virtual and an AIBO session; ``N/10`` examples before the hello and ``N/10`` joins with
  bad credentials each. ``crashes`` counts lost connections, ``internal`` errors and
  server errors logged; ``errors_5xx`` the ``internal`` errors and 1011 closes alone;
  ``violations`` every departure from ``docs/protocol.md`` (a wrong code, a silent drop,
  a missing ack, a fatal error, bad data in the samples log).
- the REST API (:mod:`bench.rest_fuzzer`): every operation of the OpenAPI × positive and
  negative schemathesis examples × 5 callers × ``M`` examples; ``errors_5xx`` and
  ``schema_violations`` (a declared response whose body does not match its schema).

Baselines measured in the same run: valid ``action``→``ack`` round trips per second on a
joined connection, and ``GET /api/health`` calls per second; the fuzzers' inputs per second
are printed as ratios to them. With ``--json`` the last line is one JSON object:
``{"ws": {"inputs", "crashes", "errors_5xx", "violations", ...}, "rest": {"operations",
"inputs", "errors_5xx", "schema_violations", ...}}``. Exit status 1 if anything was found.
"""

from __future__ import annotations

import argparse
import json
import secrets
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config

REPO = Path(__file__).resolve().parents[1]
ADMIN = ("admin", "fuzz-admin-password")


def _migrated(tmp: Path, name: str) -> str:
    url = f"sqlite:///{tmp / name}"
    cfg = Config(str(REPO / "alembic.ini"))
    cfg.attributes["configure_logger"] = False
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    command.upgrade(cfg, "head")
    return url


def _settings(url: str, **extra: Any) -> Any:
    from backend.core.config import Settings

    return Settings(
        database_url=url,
        secret_key=secrets.token_hex(16),
        admin_username=ADMIN[0],
        admin_password=ADMIN[1],
        learner_kind="sogp",
        **extra,
    )


def _valid_round_trips(client: Any, n: int) -> float:
    """Baseline: valid action → ack round trips per second on one joined connection."""
    from backend.protocol import parse_server_message
    from bench.ws_fuzzer import _join

    token = client.post("/api/auth/guest").json()["access_token"]
    h = {"Authorization": f"Bearer {token}"}
    sid = client.post("/api/sessions", json={"platform": "virtual", "seed": 3}, headers=h).json()
    with client.websocket_connect(f"/ws/sessions/{sid['id']}") as ws:
        _join(ws, token)
        t0 = time.perf_counter()
        for i in range(n):
            ws.send_text(json.dumps({"type": "action", "frame": 0, "action": [0.1], "seq": i}))
            while True:
                m = parse_server_message(ws.receive_text())
                if m.type == "ack" and m.seq == i:
                    break
        rate = n / (time.perf_counter() - t0)
    client.post(f"/api/sessions/{sid['id']}/end", headers=h)
    return rate


def _fuzz_both(client: Any, examples: int, seed: int | None, log: Any) -> list[dict[str, Any]]:
    from bench.ws_fuzzer import fuzz_app

    return [
        fuzz_app(
            client,
            platform=platform,
            task=task,
            examples=examples,
            before_hello_examples=max(1, examples // 10),
            join_examples=max(1, examples // 10),
            seed=seed,
            fail_fast=False,
            log=log,
        )
        for platform, task in (("virtual", None), ("aibo", "ugs"))
    ]


def run_ws(examples: int, seed: int | None, log: Any, uvicorn: bool = False) -> dict[str, Any]:
    """The websocket fuzz in process (TestClient), or with ``uvicorn`` against a real
    server on a loopback port (``backend/local_server.py``; its log is searched for
    tracebacks afterwards)."""
    from fastapi.testclient import TestClient

    from backend.main import create_app
    from bench.rest_fuzzer import FUZZ_SETTINGS

    server_errors = 0
    with tempfile.TemporaryDirectory() as d:
        url = _migrated(Path(d), "ws.db")
        if uvicorn:
            from backend.local_server import local_server
            from bench.live_client import LiveClient

            env = {
                "SECRET_KEY": secrets.token_hex(16),
                "RGAME_LEARNER_KIND": "sogp",
                "RGAME_MAX_MESSAGES_PER_SECOND": "1000000",
                **{f"RGAME_{k.upper()}": json.dumps(v) for k, v in FUZZ_SETTINGS.items()},
            }
            log_path = Path(d) / "server.log"
            with local_server(url, log_path, env=env, lifetime_s=3600) as srv:
                client = LiveClient(srv.base, url)
                try:
                    baseline = _valid_round_trips(client, 300)
                    t0 = time.perf_counter()
                    reports = _fuzz_both(client, examples, seed, log)
                    seconds = time.perf_counter() - t0
                finally:
                    client.close()
            server_errors = log_path.read_text(errors="replace").count("Traceback")
        else:
            settings = _settings(url, max_messages_per_second=1e6, **FUZZ_SETTINGS)
            with TestClient(create_app(settings)) as client:
                baseline = _valid_round_trips(client, 300)
                t0 = time.perf_counter()
                reports = _fuzz_both(client, examples, seed, log)
                seconds = time.perf_counter() - t0
    keys = ("inputs", "crashes", "errors_5xx", "violations", "accepted")
    total = {k: sum(r[k] for r in reports) for k in keys}
    total["crashes"] += server_errors
    codes: dict[str, int] = {}
    for r in reports:
        for k, v in r["codes"].items():
            codes[k] = codes.get(k, 0) + v
    rate = total["inputs"] / seconds
    return {
        **total,
        "after_checks_failed": sum(not r["after_ok"] for r in reports),
        "server": "uvicorn" if uvicorn else "in-process",
        "server_errors_logged": server_errors
        + sum(len(r["server_errors_logged"]) for r in reports),
        "codes": codes,
        "kinds": len({k for r in reports for k in r["kinds"]}),
        "seconds": round(seconds, 1),
        "inputs_per_s": round(rate, 1),
        "baseline_valid_round_trips_per_s": round(baseline, 1),
        "ratio_to_baseline": round(rate / baseline, 3),
        "first_violations": [v for r in reports for v in r["first_violations"]][:10],
    }


def run_rest(examples: int, seed: int | None, log: Any) -> dict[str, Any]:
    from schemathesis.python import asgi

    from backend.main import create_app
    from bench.rest_fuzzer import FUZZ_SETTINGS, fuzz_rest

    with tempfile.TemporaryDirectory() as d:
        app = create_app(_settings(_migrated(Path(d), "rest.db"), **FUZZ_SETTINGS))
        with asgi.get_client(app) as client:  # baseline on the same in-process transport
            t0 = time.perf_counter()
            for _ in range(200):
                client.get("/api/health")
            baseline = 200 / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        report = fuzz_rest(app, admin=ADMIN, examples=examples, seed=seed, fail_fast=False, log=log)
        seconds = time.perf_counter() - t0
    rate = report["inputs"] / seconds
    return {
        **{k: v for k, v in report.items() if k != "per_operation"},
        "min_inputs_per_operation": min(report["per_operation"].values()),
        "seconds": round(seconds, 1),
        "inputs_per_s": round(rate, 1),
        "baseline_health_calls_per_s": round(baseline, 1),
        "ratio_to_baseline": round(rate / baseline, 3),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.fuzz", description=__doc__)
    ap.add_argument("--examples", type=int, default=1000, help="ws examples per platform")
    ap.add_argument(
        "--rest-examples", type=int, default=10, help="REST examples per operation, mode, caller"
    )
    ap.add_argument("--seed", type=int, default=0, help="hypothesis seed (-1: derandomised)")
    ap.add_argument(
        "--uvicorn", action="store_true", help="websocket fuzz against a real uvicorn server"
    )
    ap.add_argument("--skip-ws", action="store_true")
    ap.add_argument("--skip-rest", action="store_true")
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    args = ap.parse_args(argv)
    seed = None if args.seed < 0 else args.seed

    def log(text: str) -> None:
        print(f"  found: {text[:400]}", file=sys.stderr)

    out: dict[str, Any] = {}
    if not args.skip_ws:
        print(f"websocket: {args.examples} examples per platform ...", file=sys.stderr)
        out["ws"] = run_ws(args.examples, seed, log, uvicorn=args.uvicorn)
        ws = out["ws"]
        print(
            f"websocket: {ws['inputs']} inputs in {ws['seconds']} s "
            f"({ws['inputs_per_s']}/s = {ws['ratio_to_baseline']}x the valid round trips), "
            f"{ws['crashes']} crashes, {ws['errors_5xx']} internal errors, "
            f"{ws['violations']} violations",
            file=sys.stderr,
        )
    if not args.skip_rest:
        print(f"REST: {args.rest_examples} examples per operation/mode/caller ...", file=sys.stderr)
        out["rest"] = run_rest(args.rest_examples, seed, log)
        rest = out["rest"]
        print(
            f"REST: {rest['operations']} operations, {rest['inputs']} inputs in "
            f"{rest['seconds']} s, {rest['errors_5xx']} 5xx, "
            f"{rest['schema_violations']} schema violations",
            file=sys.stderr,
        )
    if args.json:
        print(json.dumps(out))
    found = sum(
        out.get("ws", {}).get(k, 0) for k in ("crashes", "violations", "after_checks_failed")
    )
    found += sum(out.get("rest", {}).get(k, 0) for k in ("errors_5xx", "schema_violations"))
    return 1 if found else 0


if __name__ == "__main__":
    raise SystemExit(main())
