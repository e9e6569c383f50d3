"""Schemathesis fuzzing of the REST API against the app's own OpenAPI, in process (ASGI).

Every operation of ``/openapi.json`` gets hypothesis examples in schemathesis' positive
(schema-valid) and negative (schema-violating) generation modes. Each example is sent as
one of: no credentials, a guest, a registered user, the admin, or a junk bearer token;
half of the examples replace the generated path ids by real ones (a session of the
caller's, another user's session, a saved policy, a user), so the handlers behind the
404s are reached too. Checks: no 5xx (``not_a_server_error``) and, where the schema
declares the status, the body conforms (``response_schema_conformance``). Sessions the
fuzzer creates are ended at once (each would otherwise tick in the background).

The lifespan is run by schemathesis' ASGI client (once per app); :func:`fuzz_rest` stops
it when done.
"""

from __future__ import annotations

import secrets
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st
from hypothesis.errors import Unsatisfiable

ROLES = ("none", "guest", "user", "admin", "junk")
# Settings for a fuzzed app: the account routes' rate limits out of the way, so every
# example reaches its handler (a 429 is not what is under test here).
UNLIMITED = {"burst": 10**6, "per_minute": 10**6}
FUZZ_SETTINGS: dict[str, Any] = {
    **{
        f"rate_limit_{name}": UNLIMITED
        for name in ("login_ip", "login_account", "register_ip", "guest_ip")
    },
    # nor a session refused by admission control (one user makes several)
    "sessions_per_guest": None,
    "sessions_per_registered": None,
    "session_capacity": {},
}
REVOKING = ("/api/auth/logout", "/api/auth/password")  # a success revokes the caller's tokens
# Header-safe junk tokens: latin-1 (what HTTP headers carry), no control characters.
JUNK_TOKENS = st.text(
    alphabet=st.characters(min_codepoint=0x20, max_codepoint=0xFF, exclude_characters="\x7f"),
    max_size=80,
).map(str.strip) | st.tuples(
    st.text("abcXYZ09-_é", max_size=40), st.text("abc09é", max_size=40)
).map(".".join)


@dataclass
class Seeded:
    """Credentials and real resources the examples can use."""

    headers: dict[str, dict[str, str]]  # role -> Authorization header
    ids: dict[str, list[Any]]  # path parameter name -> real values
    logins: dict[str, tuple[str, str]]  # role -> (username, password), to log in again

    def reissue(self, client: Any, role: str) -> None:
        """A fresh token for ``role`` after an example revoked its tokens (logout)."""
        if role == "guest":
            r = client.post("/api/auth/guest")
        elif role in self.logins:
            name, password = self.logins[role]
            r = client.post("/api/auth/login", json={"username": name, "password": password})
        else:
            return
        if r.status_code < 300:
            self.headers[role] = {"Authorization": f"Bearer {r.json()['access_token']}"}


def _seed(client: Any, admin: tuple[str, str]) -> Seeded:
    def ok(r: Any) -> Any:
        if r.status_code >= 300:
            raise RuntimeError(f"seeding failed: {r.status_code} {r.text[:300]}")
        return r.json()

    guest = ok(client.post("/api/auth/guest"))
    name = f"fuzz-{secrets.token_hex(4)}"
    user = ok(client.post("/api/auth/register", json={"username": name, "password": "fuzz-pass-1"}))
    adm = ok(client.post("/api/auth/login", json={"username": admin[0], "password": admin[1]}))
    headers = {
        "guest": {"Authorization": f"Bearer {guest['access_token']}"},
        "user": {"Authorization": f"Bearer {user['access_token']}"},
        "admin": {"Authorization": f"Bearer {adm['access_token']}"},
    }
    spec = {"platform": "virtual", "learner_kind": "sogp", "seed": 1}
    s_guest = ok(client.post("/api/sessions", json=spec, headers=headers["guest"]))["id"]
    s_user = ok(
        client.post(
            "/api/sessions",
            json={"platform": "aibo", "task": "ugs", "learner_kind": "sogp", "seed": 2},
            headers=headers["user"],
        )
    )["id"]
    policy = ok(client.post("/api/policies", json={"session_id": s_user}, headers=headers["user"]))
    return Seeded(
        headers,
        {
            "session_id": [s_guest, s_user],
            "policy_id": [policy["id"]],
            "user_id": [guest["user"]["id"], user["user"]["id"], adm["user"]["id"]],
            "job_id": [1],
            "watch_id": [1],
        },
        logins={"user": (name, "fuzz-pass-1"), "admin": admin},
    )


def _violation_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]


def fuzz_rest(
    app: Any,
    *,
    admin: tuple[str, str],
    examples: int = 10,
    modes: tuple[str, ...] = ("positive", "negative"),
    seed: int | None = None,
    fail_fast: bool = True,
    only: str | None = None,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Fuzz every operation of ``app`` (not started yet: schemathesis runs its lifespan),
    or those whose path starts with ``only``.

    ``examples`` is per operation, generation mode and caller. Returns ``operations``,
    ``inputs`` (requests sent), ``errors_5xx``,
    ``schema_violations``, per-status counts, per-operation inputs and the first failures.
    With ``fail_fast`` the first 5xx or violation raises (hypothesis shrinks it first);
    ``seed`` None runs derandomised.
    """
    import schemathesis
    from schemathesis import GenerationMode
    from schemathesis.python import asgi
    from schemathesis.specs.openapi.checks import response_schema_conformance

    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    stats: Counter[str] = Counter()
    per_op: Counter[str] = Counter()
    first: list[str] = []

    def note(text: str) -> None:
        if len(first) < 20:
            first.append(text)
            if log is not None:
                log(text)

    try:
        with asgi.get_client(app) as client:
            seeded = _seed(client, admin)
        operations = [r.ok() for r in schema.get_all_operations()]
        operations = [op for op in operations if only is None or op.path.startswith(only)]
        for op in operations:
            label = f"{op.method.upper()} {op.path}"
            for mode in modes:
                gen_mode = (
                    GenerationMode.POSITIVE if mode == "positive" else GenerationMode.NEGATIVE
                )
                for role in ROLES:  # each caller alike (a drawn one would mostly be the first)
                    run = _runner(
                        op, label, gen_mode, role, seeded, stats, per_op, note, examples, seed,
                        fail_fast, response_schema_conformance,
                    )  # fmt: skip
                    try:
                        run()
                    except Unsatisfiable:  # nothing to violate (no parameters): negative mode
                        stats["modes_without_inputs"] += 1
                        break
    finally:
        asgi.shutdown_lifespans()
    return {
        "operations": len(operations),
        "inputs": stats["inputs"],
        "errors_5xx": stats["errors_5xx"],
        "schema_violations": stats["schema_violations"],
        "not_sent": stats["not_sent"],
        "modes_without_inputs": stats["modes_without_inputs"],
        "statuses": {k[7:]: v for k, v in sorted(stats.items()) if k.startswith("status:")},
        "by_role": {k[5:]: v for k, v in sorted(stats.items()) if k.startswith("role:")},
        "per_operation": dict(per_op),
        "first_failures": first,
    }


def _runner(
    op: Any,
    label: str,
    mode: Any,
    role: str,
    seeded: Seeded,
    stats: Counter[str],
    per_op: Counter[str],
    note: Callable[[str], None],
    examples: int,
    seed: int | None,
    fail_fast: bool,
    schema_check: Any,
) -> Callable[[], None]:
    import requests
    from schemathesis.python import asgi

    @settings(
        max_examples=examples,
        database=None,
        deadline=None,
        derandomize=seed is None,
        suppress_health_check=list(HealthCheck),
        print_blob=False,
    )
    @given(
        case=op.as_strategy(generation_mode=mode),
        real=st.booleans(),
        pick=st.integers(0, 7),
        junk=JUNK_TOKENS,
    )
    def run(case: Any, real: bool, pick: int, junk: str) -> None:
        if real and case.path_parameters:
            for name in list(case.path_parameters):
                values = seeded.ids.get(name)
                if values:
                    case.path_parameters[name] = values[pick % len(values)]
        headers = dict(seeded.headers.get(role, {}))
        if role == "junk":
            headers = {"Authorization": f"Bearer {junk}"}
        where = f"{label} [{mode.value}, {role}, real ids={real}]"
        failure = None
        try:
            response = case.call(headers=headers)
        except (requests.exceptions.InvalidHeader, UnicodeError):
            stats["not_sent"] += 1  # the client refused to send it (not the server's doing)
            return
        except Exception as exc:  # in process, an unhandled server exception surfaces here
            stats["inputs"] += 1
            per_op[label] += 1
            stats["errors_5xx"] += 1
            stats["status:raised"] += 1
            failure = f"{where}: server raised {_violation_text(exc)} for {case!r}"[:900]
            note(failure)
            if fail_fast:
                raise AssertionError(failure) from exc
            return
        stats["inputs"] += 1
        per_op[label] += 1
        stats[f"status:{response.status_code}"] += 1
        stats[f"role:{role}:{response.status_code}"] += 1
        if response.status_code >= 500:
            stats["errors_5xx"] += 1
            failure = f"{where}: {response.status_code} {response.text[:300]} for {case!r}"[:900]
        else:
            try:
                case.validate_response(response, checks=[schema_check], headers=headers)
            except (Exception, BaseExceptionGroup) as exc:  # schemathesis' FailureGroup
                stats["schema_violations"] += 1
                failure = f"{where}: schema: {_violation_text(exc)}"
        if (
            response.status_code == 201
            and op.method.upper() == "POST"
            and op.path == "/api/sessions"
        ):
            sid = response.json().get("id")
            with_client_end(case, sid, headers)
        if response.status_code < 300 and op.path in REVOKING:
            with asgi.get_client(case.operation.app) as client:
                seeded.reissue(client, role)
        if failure is not None:
            note(failure)
            if fail_fast:
                raise AssertionError(failure)

    return run if seed is None else hypothesis_seed(seed)(run)


def with_client_end(case: Any, session_id: str | None, headers: dict[str, str]) -> None:
    """End a session the fuzzer created (through the same in-process client)."""
    from schemathesis.python import asgi

    if session_id:
        with asgi.get_client(case.operation.app) as client:
            client.post(f"/api/sessions/{session_id}/end", headers=headers)
