"""Pydantic schemas of the study routes: the researcher's (``/api/studies``) and the
participant's (``/api/participate``).

The participant's views carry only what a participant may see: never the learner kind,
its parameters, τ, seeds, start-location indices, the task's code (its human title
instead) or the condition's name (``tests/test_studies_api.py`` searches the JSON for
them, ``tests/test_browser_study.py`` the pages and every answer they were sent). Text
fields are returned as stored (JSON-escaped by the encoder); a page shows platform ids as
text, never as HTML, and renders the Markdown texts through a sanitiser.
"""

from __future__ import annotations

import re
from typing import Any, Literal

from pydantic import AwareDatetime, BaseModel, ConfigDict, Field, field_validator, model_validator

from backend.api.ids import RowId
from backend.api.timestamps import UtcDateTime
from backend.learners.registry import kinds
from backend.protocol import Frame

CODE_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"
Device = Literal["gamepad", "keyboard", "touch"]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


class LikertItem(_In):
    prompt: str = Field(min_length=1, max_length=500)
    points: int = Field(5, ge=2, le=11)
    low: str = Field("Strongly disagree", max_length=100)
    high: str = Field("Strongly agree", max_length=100)


class Questionnaire(_In):
    likert: list[LikertItem] = Field(default_factory=list, max_length=12)
    free_text: str | None = Field(None, max_length=500, description="prompt of the text box")


class Locations(_In):
    """Start locations: a fixed list (trial k at ``indices[(k-1) % len]``, numbered from
    1 as everywhere) or seeded random draws per participant and trial."""

    scheme: Literal["fixed", "random"] = "random"
    indices: list[int] = Field(default_factory=list, max_length=100)
    seed: int = Field(0, ge=0, lt=2**62)

    @model_validator(mode="after")
    def _fixed_has_indices(self) -> Locations:
        if self.scheme == "fixed" and not self.indices:
            raise ValueError("a fixed scheme needs at least one start-location index")
        if any(i < 1 for i in self.indices):
            raise ValueError("start locations are numbered from 1")
        return self


class CompletionCodes(_In):
    completed: str = Field(max_length=64, description="shown when the rules hold")
    declined: str | None = Field(None, max_length=64, description="shown on declining")

    @field_validator("completed", "declined")
    @classmethod
    def _a_code(cls, v: str | None) -> str | None:
        # A sentence for the form (the pattern's own message is a regular expression).
        if v is not None and not re.fullmatch(CODE_PATTERN, v):
            raise ValueError(
                "enter the code the platform gave you: 1-64 letters, digits, _ or -"
                if v.strip() == ""
                else "a code is 1-64 letters, digits, _ or - (no spaces)"
            )
        return v


class ConditionIn(_In):
    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9 _.-]{0,63}$")
    learner_kind: str = Field("sogp", max_length=32, description="a kind of GET /api/learners")
    learner_params: dict[str, Any] = Field(default_factory=dict)
    tau: float = Field(0.1, ge=0, le=1)
    hgc_offered: bool = Field(False, description="participants get the human-gated controller")
    start_policy: Literal["fresh", "policy", "crowd"] = "fresh"
    start_policy_id: RowId | None = None

    @field_validator("learner_kind")
    @classmethod
    def _known_kind(cls, v: str) -> str:
        # the registry's kinds, so a learner registered for live sessions is one for studies
        if v not in kinds():
            raise ValueError(f"unknown learner kind; known: {', '.join(kinds())}")
        return v


class StudyFields(_In):
    """Everything of a study but its conditions (all optional in an edit)."""

    title: str = Field(min_length=1, max_length=200)
    description: str = Field("", max_length=5000, description="shown to participants")
    expected_minutes: int = Field(10, ge=1, le=240)
    platform: Literal["aibo", "virtual"] = "aibo"
    task: Literal["ugs", "mgs", "goalie"] | None = "ugs"
    trials_per_participant: int = Field(3, ge=1, le=50)
    trial_seconds: float = Field(60.0, ge=1, le=1800)
    extra_trials: int = Field(1, ge=0, le=10)
    locations: Locations = Field(default_factory=Locations)
    practice: bool = True
    practice_seconds: float = Field(30.0, ge=1, le=600)
    consent_md: str = Field("", max_length=20_000)
    instructions_md: str = Field("", max_length=20_000)
    questionnaire: Questionnaire | None = None
    target_per_condition: int = Field(10, ge=1, le=10_000)
    opens_at: AwareDatetime | None = None
    closes_at: AwareDatetime | None = None
    completion_codes: CompletionCodes
    completion_redirect: str | None = Field(
        None,
        max_length=500,
        description="URL template with {code}, e.g. "
        "https://app.prolific.com/submissions/complete?cc={code}",
    )
    entry_params: list[str] = Field(default_factory=list, max_length=20)
    min_active_share: float | None = Field(None, ge=0, le=1, description="default: settings")
    abandon_after_seconds: float | None = Field(None, ge=60, le=7 * 86400)
    keep_trial_learners: bool = Field(
        True,
        description="save each real trial's learner as a policy at its end (off: a large "
        "study's learners, up to tens of MB each, are not kept)",
    )

    @field_validator("completion_redirect")
    @classmethod
    def _redirect(cls, v: str | None) -> str | None:
        if v is None:
            return v
        if not v.startswith(("https://", "http://")):
            raise ValueError("the redirect must be an http(s) URL")
        rest = v.replace("{code}", "")
        if "{" in rest or "}" in rest:
            raise ValueError("the only placeholder of the redirect is {code}")
        return v

    @field_validator("entry_params")
    @classmethod
    def _names(cls, v: list[str] | None) -> list[str] | None:
        for name in v or ():
            if not re.fullmatch(r"[A-Za-z0-9_]{1,32}", name):
                raise ValueError(f"not a parameter name: {name!r}")
        return v


class StudyCreate(StudyFields):
    slug: str = Field(pattern=r"^[a-z0-9][a-z0-9-]{1,62}$", description="the link: /s/<slug>")
    conditions: list[ConditionIn] = Field(min_length=1, max_length=10)


class StudyUpdate(_In):
    """An edit: only the fields given change. Conditions, platform, task and slug only
    while the study is a draft."""

    slug: str | None = Field(None, pattern=r"^[a-z0-9][a-z0-9-]{1,62}$")
    title: str | None = Field(None, min_length=1, max_length=200)
    description: str | None = Field(None, max_length=5000)
    expected_minutes: int | None = Field(None, ge=1, le=240)
    platform: Literal["aibo", "virtual"] | None = None
    task: Literal["ugs", "mgs", "goalie"] | None = None
    trials_per_participant: int | None = Field(None, ge=1, le=50)
    trial_seconds: float | None = Field(None, ge=1, le=1800)
    extra_trials: int | None = Field(None, ge=0, le=10)
    locations: Locations | None = None
    practice: bool | None = None
    practice_seconds: float | None = Field(None, ge=1, le=600)
    consent_md: str | None = Field(None, max_length=20_000)
    instructions_md: str | None = Field(None, max_length=20_000)
    questionnaire: Questionnaire | None = None
    target_per_condition: int | None = Field(None, ge=1, le=10_000)
    opens_at: AwareDatetime | None = None
    closes_at: AwareDatetime | None = None
    completion_codes: CompletionCodes | None = None
    completion_redirect: str | None = Field(None, max_length=500)
    entry_params: list[str] | None = Field(None, max_length=20)
    min_active_share: float | None = Field(None, ge=0, le=1)
    abandon_after_seconds: float | None = Field(None, ge=60, le=7 * 86400)
    keep_trial_learners: bool | None = None
    conditions: list[ConditionIn] | None = Field(None, min_length=1, max_length=10)

    _redirect = field_validator("completion_redirect")(StudyFields._redirect.__func__)  # type: ignore[attr-defined]
    _names = field_validator("entry_params")(StudyFields._names.__func__)  # type: ignore[attr-defined]


class ConditionOut(ConditionIn):
    model_config = ConfigDict(extra="ignore")
    id: int
    position: int


class StudyOut(BaseModel):
    id: int
    slug: str
    link: str = Field(description="the participants' page: /s/<slug>")
    state: Literal["draft", "open", "paused", "closed"]
    owner_id: int | None
    created_at: UtcDateTime | None
    updated_at: UtcDateTime | None
    title: str
    description: str
    expected_minutes: int
    platform: str
    task: str | None
    trials_per_participant: int
    trial_seconds: float
    extra_trials: int
    locations: Locations
    practice: bool
    practice_seconds: float
    consent_md: str
    instructions_md: str
    questionnaire: Questionnaire | None
    target_per_condition: int
    opens_at: UtcDateTime | None
    closes_at: UtcDateTime | None
    completion_codes: CompletionCodes
    completion_redirect: str | None
    entry_params: list[str]
    min_active_share: float
    abandon_after_seconds: float
    keep_trial_learners: bool
    conditions: list[ConditionOut]


class StudyStateChange(_In):
    state: Literal["open", "paused", "closed"]


class ConditionCounts(BaseModel):
    condition_id: int
    name: str
    target: int
    holding: int = Field(description="completed + unfinished and not timed out (assignment)")
    by_status: dict[str, int]


class StudyCounts(BaseModel):
    study_id: int
    state: str
    conditions: list[ConditionCounts]
    totals: dict[str, int]


class ParticipantRow(BaseModel):
    id: int
    platform: str
    platform_pid: str | None
    platform_study: str | None
    platform_session: str | None
    condition_id: int
    condition: str
    status: str
    current_trial: int
    trials_played: int
    trials_counted: int
    active_share: float | None
    lag_p50: float | None = Field(description="reaction lag p50 in frames over real trials")
    reliability: float | None = Field(
        None,
        description="data-based reliability in (0, 1]: agreement of their demonstrations "
        "with the other participants' (null: too few demonstrated frames, or alone)",
    )
    reliability_frames: int | None = Field(
        None, description="the demonstrated frames the reliability estimate rests on"
    )
    flags: list[str]
    device: str | None
    arrived_at: UtcDateTime | None
    last_seen_at: UtcDateTime | None
    completed_at: UtcDateTime | None
    completion_code: str | None
    session_id: str | None = Field(description="the live session of the current trial, if any")


class ParticipantPage(BaseModel):
    total: int
    limit: int
    offset: int
    items: list[ParticipantRow]


class LiveTrial(BaseModel):
    """A participant's live trial as the researcher watches it (read-only): the newest
    frame the participant was shown, and the session's clock and state."""

    participant_id: int
    trial_index: int | None = Field(description="0: practice; null: no trial being played")
    practice: bool | None
    session_id: str | None
    state: str | None = Field(description="created, running, paused or ended; null: none")
    time_left: float | None
    clients: int = Field(0, description="connections of the participant's page")
    frame: Frame | None = Field(description="the newest frame, as the websocket sends it")
    age_seconds: float | None = Field(
        None,
        description="set when another process ticks the trial (a shard): the age of the "
        "snapshot it publishes about once a second, which this view was read from",
    )


class ExcludeBody(_In):
    reason: str = Field("", max_length=500)


class TimelinePoint(BaseModel):
    t: UtcDateTime
    arrived: int
    completed: int


class ResearcherGrant(_In):
    researcher: bool


class ResearcherOut(BaseModel):
    user_id: int
    username: str
    role: str


# -- the participant's side ----------------------------------------------------------------
class Refusal(BaseModel):
    """Why the study cannot take the participant (or this step) now, in a sentence."""

    detail: str
    reason: Literal["not_open", "closed", "paused", "full", "finished", "capacity", "conflict"]
    retry_after: float | None = Field(description="seconds until trying again makes sense")


class PublicStudy(BaseModel):
    slug: str
    title: str
    description: str
    expected_minutes: int
    platform: str
    task_title: str | None = Field(
        description="the task's human title (GET /api/tasks), never its code"
    )
    goal: str | None = Field(description="what to do in a trial, in one sentence (the task's)")
    accepting: bool = Field(description="takes new participants now")
    trials: int
    trial_seconds: float
    practice: bool
    practice_seconds: float
    consent_md: str
    instructions_md: str
    questionnaire: Questionnaire | None


class EntryBody(_In):
    params: dict[str, str] = Field(
        default_factory=dict, description="the link's query parameters, as the page read them"
    )
    device: Device | None = None


class TrialView(BaseModel):
    index: int = Field(description="0: the practice trial; 1.. the real trials")
    practice: bool
    seconds: float
    session_id: str | None = Field(description="join it on the websocket with your token")
    websocket: str | None
    live: bool
    time_left: float | None = None
    nudge: bool = Field(False, description="no input for a while: remind the participant")
    started_at: UtcDateTime | None
    ended_at: UtcDateTime | None
    active_share: float | None
    counted: bool | None
    inactive: bool
    score: int | None
    success: bool | None


class MturkSubmit(BaseModel):
    """How an MTurk worker's page submits the HIT: a form POST to ``action`` with
    ``assignmentId`` and the completion ``code`` (MTurk's ExternalQuestion protocol)."""

    action: str
    assignment_id: str


class CompletionView(BaseModel):
    code: str
    redirect_url: str | None
    mturk_submit: MturkSubmit | None = Field(
        None, description="an MTurk worker's HIT submit form (MTurk hosts only)"
    )


NextStep = Literal[
    "consent", "practice", "trial", "questionnaire", "complete", "done", "declined", "ended"
]


class AssignmentView(BaseModel):
    study: PublicStudy
    status: str
    next_step: NextStep
    detail: str
    trial_k: int = Field(description="the current real trial, 1-based (0: none yet)")
    trials_needed: int
    trials_counted: int
    trials_left: int
    helper_available: bool = Field(description="the human-gated helper is offered")
    questionnaire_needed: bool
    questionnaire_done: bool
    current: TrialView | None
    trials: list[TrialView]
    completion: CompletionView | None = Field(
        description="the completion code once completed; a declined participant's is the "
        "study's declined code, if it has one"
    )


class EntryOut(BaseModel):
    preview: bool = Field(description="an MTurk preview: nobody is assigned")
    resumed: bool
    token: str | None = Field(description="bearer token of the participant's guest account")
    study: PublicStudy
    assignment: AssignmentView | None


class ConsentBody(_In):
    accept: bool


class ConsentOut(BaseModel):
    assignment: AssignmentView
    completion: CompletionView | None = Field(description="the declined code, if the study has one")


class HeartbeatBody(_In):
    device: Device | None = None


class QuestionnaireBody(_In):
    likert: list[int] = Field(default_factory=list, max_length=12)
    free_text: str | None = Field(None, max_length=5000)


class TrialLearnersOut(BaseModel):
    """The learners a study's trials saved (``GET``), or those just deleted (``DELETE``)."""

    count: int = Field(description="saved trial learners (deleted ones, for DELETE)")
    bytes: int = Field(description="their saved size")
    in_use: int = Field(
        description="of them, held by a study condition's start, a crowd version or a "
        "shootout (never deleted here)"
    )
    keep_trial_learners: bool = Field(description="whether the study's trials save theirs")
