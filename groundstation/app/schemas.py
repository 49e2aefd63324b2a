"""API schemas (pydantic): what goes over the wire, not what sits in the database."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import math

from pydantic import BaseModel, ConfigDict, Field, field_validator

__all__ = [
    "ErrorBody", "Me", "Health", "Approval", "ManoeuvreSummary", "ManoeuvreDetail", "Preview",
    "ProposalCreate", "ProposalPublic", "ApprovalCreate", "CardCreate", "CardEntry", "CardPublic",
    "FlightCreate", "FlightPublic", "Recording", "RunCreate", "RunPublic", "RunHistoryEntry",
    "AbortRequest", "AbortResult", "AuditEntry", "RehearsalCreate", "RehearsalResult",
    "RehearsalEntry", "IdentificationCreate", "IdentificationPublic", "Verdict", "RUN_STATES", "RunState", "PREVIEW_RATE_MIN_HZ", "PREVIEW_RATE_MAX_HZ", "MANOEUVRE_ID_PATTERN", "CARD_ID_PATTERN",
]

RUN_STATES = ("planned", "uploading", "verified", "armed", "running", "completed", "aborted", "failed")
RunState = Literal["planned", "uploading", "verified", "armed", "running", "completed", "aborted", "failed"]
#: Range of the preview's table rate, Hz (the player runs at 100 Hz; below 1 Hz no manoeuvre has a sample).
PREVIEW_RATE_MIN_HZ = 1.0
PREVIEW_RATE_MAX_HZ = 1000.0
MANOEUVRE_ID_PATTERN = r"^[a-z0-9][a-z0-9-]{0,63}$"
CARD_ID_PATTERN = r"^[a-z0-9][a-z0-9-]{0,63}$"


class _In(BaseModel):
    """Request bodies refuse unknown keys so a typo is a 422, not silently ignored."""

    model_config = ConfigDict(extra="forbid")


class ErrorItem(BaseModel):
    field: str | None
    detail: str


class FailedCheck(BaseModel):
    check: str
    detail: str


class ErrorBody(BaseModel):
    """Every error answer (docs/api.md "Errors"): ``error``, ``detail``, ``field`` and some optional keys."""

    model_config = ConfigDict(extra="allow")

    error: str = Field(description="stable machine code, e.g. `invalid`, `wrong_state`, `unauthenticated`")
    detail: str = Field(description="one sentence naming the value and the limit")
    field: str | None = Field(description="dotted path of the offending input (`query.rate_hz`) or null")
    errors: list[ErrorItem] | None = Field(None, description="every validation problem, when there is more than one")
    allowed: list[str] | None = Field(None, description="`wrong_state`: the states the step is allowed from")
    state: str | None = Field(None, description="`wrong_state`: the current state")
    run_id: int | None = Field(None, description="`run_active`: the run in the way")
    flight_id: int | None = Field(None, description="`flight_open` / `flight_closed`: the flight")
    check: str | None = Field(None, description="`vehicle_refused`: what failed")
    failed_checks: list[FailedCheck] | None = Field(None, description="`prestart_failed`: the failed checks")


class Me(BaseModel):
    name: str
    role: str


class Health(BaseModel):
    """``vehicle_link``: the vehicle's heartbeat is fresh. ``vehicle``: the vehicle side (safety
    process, identity, foreign senders, recorder); ``storage``: can the service write its disk."""

    status: str
    version: str
    vehicle_link: bool
    vehicle: dict[str, Any] | None = None
    storage: dict[str, Any] | None = None


class Approval(BaseModel):
    approved_by: str
    approved_at: str
    basis: str
    content_hash: str
    approved_by_id: int | None = Field(None, description="person id of the approver (null for packaged approvals)")


class ManoeuvreSummary(BaseModel):
    id: str
    surface: str | None = None
    kind: str | None = None
    direction: str | None = None
    content_hash: str
    approved: bool
    source: Literal["packaged", "proposal"]
    pending_proposals: int = 0


class ManoeuvreDetail(ManoeuvreSummary):
    spec: dict[str, Any]
    approval: Approval | None
    properties: dict[str, Any]


class Preview(BaseModel):
    id: str
    rate_hz: float
    ideal: bool
    content_hash: str
    columns: list[str]
    t_s: list[float]
    stabiliser_deg: list[float]
    aileron_deg: list[float]
    rudder_deg: list[float]
    properties: dict[str, Any]


class ProposalCreate(_In):
    spec: dict[str, Any] = Field(max_length=64, description="a ManoeuvreSpec as a dict (validated by manoeuvre_lib)")
    note: str = Field("", max_length=2000)


class ApprovalCreate(_In):
    basis: str = Field(min_length=1, max_length=2000)
    content_hash: str = Field(min_length=1, max_length=200)


class ProposalPublic(BaseModel):
    proposal_id: int
    manoeuvre_id: str
    kind: Literal["new", "change"]
    spec: dict[str, Any]
    content_hash: str
    note: str
    author: str
    author_id: int | None = Field(None, description="person id of the author (four-eyes compares these)")
    created_at: str
    status: Literal["pending", "approved", "superseded"]
    approval: Approval | None


class CardCreate(_In):
    id: str = Field(pattern=CARD_ID_PATTERN)
    name: str = Field(min_length=1, max_length=200)
    entries: list[Annotated[str, Field(pattern=MANOEUVRE_ID_PATTERN)]] = Field(min_length=1, max_length=100)


class CardEntry(BaseModel):
    index: int
    manoeuvre_id: str
    last_run_id: int | None = None
    last_run_state: str | None = None


class CardPublic(BaseModel):
    id: str
    name: str
    builtin: bool
    created_by: str
    created_at: str
    entries: list[CardEntry]
    next_index: int | None = None


def _non_finite_path(value: Any, path: str) -> str | None:
    """The dotted path of the first NaN/Infinity inside ``value`` (JSON cannot carry them back)."""
    if isinstance(value, float) and not math.isfinite(value):
        return path
    if isinstance(value, dict):
        items = value.items()
    elif isinstance(value, list):
        items = enumerate(value)
    else:
        return None
    for key, item in items:
        found = _non_finite_path(item, f"{path}.{key}")
        if found:
            return found
    return None


class FlightCreate(_In):
    name: str = Field(min_length=1, max_length=200)
    notes: str = Field("", max_length=5000)
    metadata: dict[Annotated[str, Field(min_length=1, max_length=200)], Any] = Field(default_factory=dict, max_length=100)

    @field_validator("metadata")
    @classmethod
    def _finite(cls, value: dict[str, Any]) -> dict[str, Any]:
        where = _non_finite_path(value, "metadata")
        if where:
            raise ValueError(f"{where} is not a finite number (NaN/Infinity cannot be stored)")
        return value


class Recording(BaseModel):
    file: str | None
    files: list[str]
    size_bytes: int
    messages: int | None = None
    error: str | None = None
    truncated: bool = False
    recover: str | None = None


class FlightPublic(BaseModel):
    id: int
    name: str
    notes: str
    metadata: dict[str, Any]
    state: Literal["open", "closed"]
    opened_by: str
    opened_at: str
    closed_at: str | None
    recording: Recording


class RunCreate(_In):
    manoeuvre_id: str | None = Field(None, pattern=MANOEUVRE_ID_PATTERN)
    card_id: str | None = Field(None, pattern=CARD_ID_PATTERN)
    card_index: int | None = Field(None, ge=0, le=99)
    flight_id: int | None = Field(None, ge=1, le=2**53)


class RunHistoryEntry(BaseModel):
    state: str
    at: str
    by: str
    reason: str | None


class VerdictCheck(BaseModel):
    name: str
    estimate: float | None
    relative_std: float | None
    threshold: float
    ok: bool


class Verdict(BaseModel):
    """The quick-look verdict of a completed run (docs/api.md "Quick-look verdict")."""

    model_config = ConfigDict(extra="allow")

    status: Literal["pending", "done", "error"]
    verdict: Literal["adequate", "repeat"] | None = None
    reason: str | None = None
    manoeuvre_id: str | None = None
    manoeuvre_class: str | None = None
    checks: list[VerdictCheck] = []
    method: str | None = None
    duration_s: float | None = None


class RunPublic(BaseModel):
    id: int
    manoeuvre_id: str
    content_hash: str
    flight_id: int | None
    card_id: str | None
    card_index: int | None
    state: RunState
    reason: str | None
    interrupted: bool
    created_by: str
    created_at: str
    updated_at: str
    upload: dict[str, Any] | None
    history: list[RunHistoryEntry]
    persisted: bool = True
    recording_error: str | None = None
    verdict: Verdict | None = Field(None, description="quick-look verdict; null until the run has completed")


class AbortRequest(_In):
    reason: str = Field("operator abort", max_length=500)


class AbortResult(BaseModel):
    run_id: int | None
    run_state: str | None
    acked: bool
    attempts: int
    latency_ms: float | None
    reason: str | None = None
    reason_usable: bool = True
    persisted: bool = True


class AuditEntry(BaseModel):
    id: int
    at: str
    actor: str
    actor_id: int | None = Field(None, description="person id of a token holder; null for the service's own actors")
    role: str | None
    action: str
    target: str | None
    result: str
    detail: dict[str, Any]


class RehearsalCreate(_In):
    card_id: str | None = Field(None, pattern=CARD_ID_PATTERN)
    manoeuvre_ids: list[Annotated[str, Field(pattern=MANOEUVRE_ID_PATTERN)]] | None = Field(None, min_length=1, max_length=40)
    turbulence: bool = False
    seed: int = Field(0, ge=0, le=2**31 - 1)
    plots: bool = True


class RehearsalEntry(BaseModel):
    manoeuvre_id: str
    approved: bool
    peaks: dict[str, float]
    limits: dict[str, float]
    would_abort: bool
    abort_reason: str | None
    abort_t_s: float | None
    alerts: list[dict[str, Any]] = []
    history: dict[str, list[float]]
    plot_png_base64: str | None


class RehearsalResult(BaseModel):
    card_id: str | None
    turbulence: bool
    seed: int
    results: list[RehearsalEntry]


#: An element of the state-space model, 1-based as in the paper (``a_4_4``, ``b_2_1``, ``c_17_2``), or ``table6``.
ELEMENT_PATTERN = r"^(table6|[abcd]_[1-9][0-9]?_[1-9][0-9]?)$"


class IdentificationCreate(_In):
    """``POST /flights/{id}/identification``: what to estimate (every field optional)."""

    method: Literal["fem", "oe"] = Field("fem", description="fem: filter error (process noise for turbulence); "
                                                             "oe: output error, as the paper")
    free: list[Annotated[str, Field(pattern=ELEMENT_PATTERN)]] = Field(
        ["table6"], min_length=1, max_length=60, description="elements to estimate, or `table6` (the paper's 20)")
    start: Literal["linear", "initial", "estimated"] = Field(
        "linear", description="start of the free elements: Table 6 linear model, the paper's falsified "
                              "initial values, or its estimates")
    manoeuvres: list[Annotated[str, Field(pattern=MANOEUVRE_ID_PATTERN)]] | None = Field(
        None, min_length=1, max_length=100, description="only these flown manoeuvres (default: all)")
    amplitude_check: bool = Field(True, description="check elements for amplitude dependence (about doubles the time)")
    level: Literal["cg", "sensor"] = Field("cg", description="c.g. quantities or the instruments' own data")
    qbar_terms: list[Literal["p", "r"]] = Field(
        [], max_length=2, description="moment rows that get the dynamic-pressure terms (ΔV/V₀)·(β, p, r, ξ, ζ) "
                                      "as free pseudo-input elements: `r` (yaw), `p` (roll); default none")


class IdentificationPublic(BaseModel):
    id: int
    flight_id: int
    state: Literal["queued", "running", "completed", "failed"]
    options: dict[str, Any]
    requested_by: str
    created_at: str
    started_at: str | None
    finished_at: str | None
    interrupted: bool
    error: str | None
    plots: list[str] = Field(description="paths of the PNG plots (GET with the token)")
    result: dict[str, Any] | None = Field(None, description="rows, estimate, timings_s, manoeuvres; null until completed")
