"""Run a bench or evaluation and keep its JSON result for the reports.

    python scripts/bench_record.py NAME -- python -m bench.functions --json

runs the command (its output passes through), takes the last line of its standard output as
the result (every bench and evaluation prints one JSON object last) and writes
``docs/data/NAME.json``: the command, when it started, its wall time, the load average before
and after, the machine's cores, the commit, and the result. ``make report`` renders the docs
from these files (``scripts/report.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "docs" / "data"


def _commit() -> str:
    try:
        out = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        )
        dirty = subprocess.run(
            ["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        return out.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def record(name: str, command: list[str]) -> dict:
    """Run ``command`` and return the record written to ``docs/data/<name>.json``."""
    started = datetime.now(UTC)
    load_before = [round(x, 2) for x in os.getloadavg()]
    t0 = time.monotonic()
    proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, text=True)
    last = ""
    assert proc.stdout is not None
    for line in proc.stdout:
        sys.stdout.write(line)
        if line.strip():
            last = line.strip()
    rc = proc.wait()
    if rc != 0:
        raise SystemExit(f"{' '.join(command)} exited with {rc}; nothing recorded")
    try:
        result = json.loads(last)
    except json.JSONDecodeError:
        what = " ".join(command)
        raise SystemExit(f"the last line of {what} is not JSON: {last[:200]!r}") from None
    rec = {
        "name": name,
        "command": " ".join(command).replace(sys.executable, "python"),
        "started": started.strftime("%Y-%m-%d %H:%M UTC"),
        "wall_seconds": round(time.monotonic() - t0, 1),
        "load_before": load_before,
        "load_after": [round(x, 2) for x in os.getloadavg()],
        "machine": f"{os.cpu_count()} cores, {platform.system()} {platform.machine()}, "
        f"Python {platform.python_version()}",
        "commit": _commit(),
        "result": result,
    }
    DATA.mkdir(parents=True, exist_ok=True)
    (DATA / f"{name}.json").write_text(json.dumps(rec, indent=1) + "\n")
    return rec


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("name", help="the record's name: docs/data/NAME.json")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="-- then the command")
    args = ap.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        ap.error("give the command after --")
    if command[0] == "python":
        command[0] = sys.executable
    rec = record(args.name, command)
    print(f"recorded docs/data/{args.name}.json ({rec['wall_seconds']} s)", file=sys.stderr)


if __name__ == "__main__":
    main()
