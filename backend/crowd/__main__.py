"""``python -m backend.crowd [--once] [--holder NAME]``: run the crowd trainer (docs/crowd.md).

Settings come from the environment like the server's (``DATABASE_URL``,
``RGAME_CROWD_MODE``, ``RGAME_CROWD_MIN_NEW_PAIRS``, …; ``backend/core/config.py``). Run it
on a machine of its own beside the servers, or let the server start it
(``RGAME_CROWD_TRAINER=true``); a lease in the database keeps one trainer at a time.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from collections.abc import Sequence

import backend.blas_threads  # noqa: F401 - before anything loads numpy


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m backend.crowd", description=__doc__)
    ap.add_argument("--once", action="store_true", help="one pass over the scopes, then exit")
    ap.add_argument("--holder", default=None, help="name on the lease (default: host:pid:…)")
    ap.add_argument("--log-level", default="info", choices=["debug", "info", "warning"])
    args = ap.parse_args(argv)
    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s crowd %(levelname)s %(message)s"
    )
    from backend.core.config import get_settings
    from backend.crowd.worker import run_worker

    stop = threading.Event()

    def request_stop(sig: int, _frame: object) -> None:
        logging.getLogger("backend.crowd").info("signal %d: stopping after this step", sig)
        stop.set()

    signal.signal(signal.SIGTERM, request_stop)
    signal.signal(signal.SIGINT, request_stop)
    return run_worker(get_settings(), stop, once=args.once, holder=args.holder)


if __name__ == "__main__":
    raise SystemExit(main())
