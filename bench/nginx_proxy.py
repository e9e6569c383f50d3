"""The real nginx in front of RGame replicas on loopback, for tests and benchmarks.

The configuration and the process live in the product (:mod:`backend.proxy`:
``deploy/nginx.conf`` unchanged plus the generated upstream file); this module keeps the
names the tests and benches import and starts nginx on a free loopback port under
``timeout``, so it stops by itself, e.g. in front of two
:func:`backend.local_server.local_server` processes.

``python -m bench.nginx_proxy`` prints ``replicas_conf(COMPOSE_REPLICAS)``.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from backend.core.config import REPO_ROOT as REPO
from backend.local_server import free_port
from backend.proxy import (
    COMPOSE_API,
    COMPOSE_REPLICAS,
    COMPOSE_SHARDS,
    NGINX_CONF,
    NginxProxy,
    Replica,
    check_config,
    listen_conf,
    nginx_binary,
    replicas_conf,
    run_nginx,
    write_prefix,
)

__all__ = [
    "COMPOSE_API",
    "COMPOSE_REPLICAS",
    "COMPOSE_SHARDS",
    "NGINX_CONF",
    "REPO",
    "NginxProxy",
    "check_config",
    "listen_conf",
    "nginx_binary",
    "nginx_proxy",
    "replicas_conf",
    "write_prefix",
]


@contextmanager
def nginx_proxy(
    replicas: Sequence[Replica],
    prefix: Path,
    *,
    api: Sequence[Replica] = (),
    lifetime_s: float = 300,
    start_timeout_s: float = 20,
) -> Iterator[NginxProxy]:
    """Run nginx on a free loopback port in front of ``replicas`` (and API-only ``api``
    processes) until the block ends."""
    with run_nginx(
        replicas,
        prefix,
        free_port(),
        api=api,
        lifetime_s=lifetime_s,
        start_timeout_s=start_timeout_s,
    ) as proxy:
        yield proxy


def main() -> None:
    print(replicas_conf(COMPOSE_REPLICAS), end="")


if __name__ == "__main__":
    main()
