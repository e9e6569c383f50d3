"""Which web origins may open the session websocket.

Browsers send an ``Origin`` header on every websocket upgrade and let any page open a
socket to any host, so without this check a page on another site could drive a session
with a token it got hold of (cross-site websocket hijacking). Allowed:

* no ``Origin`` at all: not a browser (bots, the CLI, ``websockets``), which could set any
  header it likes anyway, so refusing it would protect nothing and break the bots;
* the service's own origin: the ``Origin``'s host and port equal the ``Host`` the request
  was sent to (the scheme is not compared: behind a TLS-terminating proxy the page is
  ``https`` while the server sees plain ``http``). A ``Host`` without a port is compared by
  name only: proxies that pass nginx's ``$host`` drop the port the browser used (the page
  at ``http://localhost:8080`` arrives as ``Host: localhost``), and a page on another port
  of the same name is the same site to a browser's cookie rules anyway;
* an origin in the ``allowed_origins`` setting (exact scheme, host and port), or any origin
  if the list holds ``"*"``.

``Origin: null`` (sandboxed frames, ``file:`` pages) and anything unparsable are refused.
"""

from __future__ import annotations

from collections.abc import Sequence
from urllib.parse import urlsplit

DEFAULT_PORTS = {"http": 80, "https": 443, "ws": 80, "wss": 443}


def normalize_origin(origin: str) -> tuple[str, str, int] | None:
    """``(scheme, host, port)`` of a ``scheme://host[:port]`` origin, None if it is not one.

    Examples
    --------
    >>> normalize_origin("HTTPS://Example.org")
    ('https', 'example.org', 443)
    >>> normalize_origin("null") is None
    True
    """
    try:
        parts = urlsplit(origin.strip())
        port = parts.port
    except ValueError:
        return None
    scheme = parts.scheme.lower()
    if scheme not in DEFAULT_PORTS or not parts.hostname:
        return None
    if parts.path not in ("", "/") or parts.query or parts.fragment or parts.username:
        return None
    return scheme, parts.hostname.lower(), port if port is not None else DEFAULT_PORTS[scheme]


def _host_port(host: str) -> tuple[str, int | None] | None:
    """Name and port (None if absent) of a ``Host`` header."""
    try:
        parts = urlsplit(f"//{host.strip()}")
        port = parts.port
    except ValueError:
        return None
    if not parts.hostname:
        return None
    return parts.hostname.lower(), port


def origin_allowed(origin: str | None, host: str | None, allowed: Sequence[str] = ()) -> bool:
    """Whether a websocket upgrade with this ``Origin`` and ``Host`` header may proceed.

    Examples
    --------
    >>> origin_allowed(None, "rgame.example")
    True
    >>> origin_allowed("https://rgame.example", "rgame.example")
    True
    >>> origin_allowed("https://evil.example", "rgame.example")
    False
    >>> origin_allowed("https://app.example", "api.example", ["https://app.example"])
    True
    """
    if origin is None:
        return True
    if "*" in allowed:
        return True
    parsed = normalize_origin(origin)
    if parsed is None:
        return False
    _, o_host, o_port = parsed
    own = None if host is None else _host_port(host)
    if own is not None and own[0] == o_host and own[1] in (None, o_port):
        return True
    return any(normalize_origin(a) == parsed for a in allowed)
