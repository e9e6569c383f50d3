"""Entry parameters: what a crowd platform puts in the study link's URL.

Prolific sends ``PROLIFIC_PID``, ``STUDY_ID`` and ``SESSION_ID``; MTurk sends ``workerId``,
``assignmentId``, ``hitId`` and ``turkSubmitTo``, and ``assignmentId=ASSIGNMENT_ID_NOT_
AVAILABLE`` while a worker only previews the HIT (then no one is assigned). A link without
either is a direct entry.

Values are stored as received — characters are data, not markup — within bounds: at most
:data:`MAX_PARAMS` parameters, names of letters, digits and ``_`` up to 32 characters,
values of printable characters up to :data:`MAX_VALUE_CHARS` (``turkSubmitTo`` up to
:data:`MAX_URL_CHARS`). The API returns them JSON-escaped; a page shows them as text
(``textContent``), never as HTML.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

MAX_PARAMS = 20
MAX_VALUE_CHARS = 128
MAX_URL_CHARS = 256
MTURK_PREVIEW = "ASSIGNMENT_ID_NOT_AVAILABLE"
PROLIFIC_PARAMS = ("PROLIFIC_PID", "STUDY_ID", "SESSION_ID")
MTURK_PARAMS = ("workerId", "assignmentId", "hitId", "turkSubmitTo")
_NAME = re.compile(r"^[A-Za-z0-9_]{1,32}$")
# Where an ExternalQuestion HIT is submitted: MTurk's hosts only, whatever turkSubmitTo says.
MTURK_HOSTS = ("https://www.mturk.com", "https://workersandbox.mturk.com")


class EntryError(ValueError):
    """A malformed entry parameter; ``param`` names it."""

    def __init__(self, param: str, message: str) -> None:
        super().__init__(message)
        self.param = param


@dataclass(frozen=True)
class Entry:
    """A parsed study link: the platform, its ids, and the parameters to record."""

    platform: str  # "prolific", "mturk" or "direct"
    pid: str | None = None  # PROLIFIC_PID / workerId
    platform_study: str | None = None  # STUDY_ID / hitId
    platform_session: str | None = None  # SESSION_ID / assignmentId
    submit_to: str | None = None  # turkSubmitTo
    preview: bool = False  # MTurk preview: show the study, assign no one
    recorded: dict[str, str] = field(default_factory=dict)


def _check(name: str, value: object) -> str:
    if not _NAME.match(name):
        raise EntryError(name[:32], "parameter names are letters, digits and _ (at most 32)")
    if not isinstance(value, str):
        raise EntryError(name, f"{name} must be a string")
    most = MAX_URL_CHARS if name == "turkSubmitTo" else MAX_VALUE_CHARS
    if len(value) > most:
        raise EntryError(name, f"{name} is longer than {most} characters")
    if not value.isprintable():
        raise EntryError(name, f"{name} contains control characters")
    return value


def parse_entry(params: Mapping[str, object], record: Sequence[str] = ()) -> Entry:
    """The :class:`Entry` of a link's query parameters; ``record`` names the extra ones
    the study keeps (the platform's own are always kept).

    Raises
    ------
    EntryError
        Too many parameters, a bad name, a value too long or with control characters, or
        an MTurk link that names a worker but no assignment.

    Examples
    --------
    >>> e = parse_entry({"PROLIFIC_PID": "5f1a", "STUDY_ID": "s1", "SESSION_ID": "x"})
    >>> (e.platform, e.pid, e.platform_study, e.platform_session)
    ('prolific', '5f1a', 's1', 'x')
    >>> parse_entry({"assignmentId": "ASSIGNMENT_ID_NOT_AVAILABLE", "hitId": "h"}).preview
    True
    """
    if len(params) > MAX_PARAMS:
        raise EntryError("params", f"at most {MAX_PARAMS} entry parameters")
    p = {name: _check(name, value) for name, value in params.items()}
    keep = set(record) | set(PROLIFIC_PARAMS) | set(MTURK_PARAMS)
    recorded = {k: v for k, v in p.items() if k in keep}

    def get(name: str) -> str | None:
        return p.get(name) or None  # an empty value is no value

    if get("PROLIFIC_PID"):
        return Entry(
            "prolific",
            pid=get("PROLIFIC_PID"),
            platform_study=get("STUDY_ID"),
            platform_session=get("SESSION_ID"),
            recorded=recorded,
        )
    if get("workerId") or get("assignmentId"):
        assignment = get("assignmentId")
        if assignment == MTURK_PREVIEW:
            return Entry("mturk", platform_study=get("hitId"), preview=True, recorded=recorded)
        if not get("workerId"):
            raise EntryError("workerId", "an MTurk link must carry workerId with assignmentId")
        return Entry(
            "mturk",
            pid=get("workerId"),
            platform_study=get("hitId"),
            platform_session=assignment,
            submit_to=get("turkSubmitTo"),
            recorded=recorded,
        )
    return Entry("direct", recorded=recorded)


def mturk_submit_url(submit_to: str | None) -> str | None:
    """The HIT's submit address for a ``turkSubmitTo`` value, if it is one of MTurk's
    hosts (production or the sandbox); None otherwise.

    Examples
    --------
    >>> mturk_submit_url("https://workersandbox.mturk.com")
    'https://workersandbox.mturk.com/mturk/externalSubmit'
    >>> mturk_submit_url("https://evil.example/") is None
    True
    """
    if submit_to is None:
        return None
    base = submit_to.rstrip("/")
    return f"{base}/mturk/externalSubmit" if base in MTURK_HOSTS else None
