"""Rate limits of the account routes: login, registration and guest creation.

Token buckets in memory, one per key: a bucket holds up to ``burst`` tokens and refills at
``per_minute``; an attempt takes one token, and an empty bucket answers with the seconds
until the next token (the ``Retry-After`` of the 429). The state is per process: a server
with several worker processes or replicas multiplies the limits by their number (a reverse
proxy in front can enforce one limit across them, see ``docs/service.md``).

Login counts failures, not attempts: a token is taken before the password is checked (so
concurrent guesses cannot all slip through) and given back when the login succeeds.

* ``login_ip``: failed logins per client address.
* ``login_account``: failed logins per username from addresses that have not logged in to
  that account successfully within ``trust_seconds``. A password guesser spread over many
  addresses is held to the account's rate, and the account's owner, logging in from an
  address where they logged in before, is not locked out by the guesser's failures; from a
  new address they wait like everyone else while the attack goes on.
* ``register_ip``, ``guest_ip``: account creations per client address (every attempt).

Memory is bounded: each table keeps at most ``max_keys`` keys and forgets the least recently
used (a forgotten bucket is a full one, so eviction only ever loosens a limit).
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass

from backend.core.config import RateLimit, Settings

Clock = Callable[[], float]
DEFAULT_MAX_KEYS = 100_000


class TokenBuckets:
    """A token bucket per key (thread-safe).

    Examples
    --------
    >>> t = [0.0]
    >>> b = TokenBuckets(burst=2, per_minute=60, clock=lambda: t[0])
    >>> b.take("k"), b.take("k"), b.take("k")
    (0.0, 0.0, 1.0)
    >>> t[0] = 1.0
    >>> b.take("k")
    0.0
    """

    def __init__(
        self,
        burst: int,
        per_minute: float,
        clock: Clock = time.monotonic,
        max_keys: int = DEFAULT_MAX_KEYS,
    ) -> None:
        if burst < 1 or per_minute <= 0:
            raise ValueError("burst must be >= 1 and per_minute > 0")
        self.burst = float(burst)
        self.rate = per_minute / 60.0  # tokens per second
        self.clock = clock
        self.max_keys = max_keys
        self._buckets: OrderedDict[Hashable, tuple[float, float]] = OrderedDict()
        self._lock = threading.Lock()

    @classmethod
    def of(cls, limit: RateLimit, clock: Clock = time.monotonic) -> TokenBuckets:
        return cls(limit.burst, limit.per_minute, clock)

    def _level(self, key: Hashable, now: float) -> float:
        tokens, t = self._buckets.get(key, (self.burst, now))
        return min(self.burst, tokens + (now - t) * self.rate)

    def _store(self, key: Hashable, tokens: float, now: float) -> None:
        if tokens >= self.burst:
            self._buckets.pop(key, None)  # a full bucket is the default: keep no entry
            return
        self._buckets[key] = (tokens, now)
        self._buckets.move_to_end(key)
        while len(self._buckets) > self.max_keys:
            self._buckets.popitem(last=False)

    def take(self, key: Hashable) -> float:
        """Take a token: 0.0 if there was one, else the seconds until there will be."""
        with self._lock:
            now = self.clock()
            tokens = self._level(key, now)
            if tokens >= 1.0:
                self._store(key, tokens - 1.0, now)
                return 0.0
            self._store(key, tokens, now)
            return (1.0 - tokens) / self.rate

    def give_back(self, key: Hashable) -> None:
        """Return a token taken by :meth:`take` (the attempt did not count)."""
        with self._lock:
            now = self.clock()
            self._store(key, self._level(key, now) + 1.0, now)

    def __len__(self) -> int:
        return len(self._buckets)


@dataclass(frozen=True, slots=True)
class Refusal:
    """Why an attempt was refused and when to try again (seconds, rounded up)."""

    message: str
    retry_after: int


@dataclass(frozen=True, slots=True)
class LoginAttempt:
    """A login let through; hand it to :meth:`AuthRateLimits.login_succeeded` on success."""

    ip: str
    username: str
    account_token: bool  # whether the account's bucket paid for it (untrusted address)


def _refusal(what: str, wait: float) -> Refusal:
    seconds = max(1, math.ceil(wait))
    return Refusal(f"{what}; retry in {seconds} s", seconds)


class AuthRateLimits:
    """The account routes' limits of one process (made by the app's lifespan)."""

    def __init__(
        self,
        login_ip: TokenBuckets,
        login_account: TokenBuckets,
        register_ip: TokenBuckets,
        guest_ip: TokenBuckets,
        trust_seconds: float,
        clock: Clock = time.monotonic,
        max_trusted: int = DEFAULT_MAX_KEYS,
    ) -> None:
        self.login_ip = login_ip
        self.login_account = login_account
        self.register_ip = register_ip
        self.guest_ip = guest_ip
        self.trust_seconds = trust_seconds
        self.clock = clock
        self.max_trusted = max_trusted
        self._trusted: OrderedDict[tuple[str, str], float] = OrderedDict()
        self._lock = threading.Lock()

    @classmethod
    def from_settings(cls, settings: Settings, clock: Clock = time.monotonic) -> AuthRateLimits:
        return cls(
            TokenBuckets.of(settings.rate_limit_login_ip, clock),
            TokenBuckets.of(settings.rate_limit_login_account, clock),
            TokenBuckets.of(settings.rate_limit_register_ip, clock),
            TokenBuckets.of(settings.rate_limit_guest_ip, clock),
            settings.login_trust_seconds,
            clock,
        )

    def _is_trusted(self, username: str, ip: str) -> bool:
        with self._lock:
            until = self._trusted.get((username, ip))
            return until is not None and until > self.clock()

    def begin_login(self, ip: str, username: str) -> LoginAttempt | Refusal:
        """Take the tokens of one login attempt; a :class:`Refusal` if a limit is reached."""
        wait = self.login_ip.take(ip)
        if wait:
            return _refusal("too many failed logins from this address", wait)
        if self._is_trusted(username, ip):
            return LoginAttempt(ip, username, account_token=False)
        wait = self.login_account.take(username)
        if wait:
            self.login_ip.give_back(ip)  # not attempted: it costs the address nothing
            return _refusal("too many failed logins for this account", wait)
        return LoginAttempt(ip, username, account_token=True)

    def login_succeeded(self, attempt: LoginAttempt) -> None:
        """Give back the attempt's tokens and trust its address for its account."""
        if attempt.account_token:
            self.login_account.give_back(attempt.username)
        self.login_ip.give_back(attempt.ip)
        key = (attempt.username, attempt.ip)
        with self._lock:
            self._trusted[key] = self.clock() + self.trust_seconds
            self._trusted.move_to_end(key)
            while len(self._trusted) > self.max_trusted:
                self._trusted.popitem(last=False)

    def register(self, ip: str) -> Refusal | None:
        wait = self.register_ip.take(ip)
        return _refusal("too many registrations from this address", wait) if wait else None

    def guest(self, ip: str) -> Refusal | None:
        wait = self.guest_ip.take(ip)
        return _refusal("too many guest accounts from this address", wait) if wait else None
