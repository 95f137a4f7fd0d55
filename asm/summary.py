"""The process-state summary (paper, Methods: "Process-state summary").

Built only from measured signals and the layer's own records: every field is named after
the schema (tags.XMEAS, tags.SETPOINTS) and carries its unit. It is bounded in tokens,
counted by ``estimate_tokens`` (one token per four characters, rounded up: the usual
rule of thumb for English and JSON under BPE tokenizers, conservative for digits-heavy
text). When a rendering would exceed the budget, whole tiers are dropped from the least
important upwards, then the alarm list itself is cut, so the top tier always fits.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing_extensions import NotRequired, TypedDict  # pydantic validates only these on Python < 3.12

import numpy as np
from pydantic import ConfigDict, with_config

from asm.alarms import ALARM, AlarmState
from asm.validator import Recheck
from estimation.fdi import IsolatedFault
from estimation.whatif import Outcome
from tep_casadi import tags
from tep_casadi.faults import FaultKind

TOKEN_BUDGET = 900
TREND_WINDOW_H = 1.0
TRENDED = ("reactor_pressure", "reactor_temperature", "reactor_level", "separator_level", "stripper_level",
           "stripper_underflow", "product_g", "compressor_work", "purge_rate")
CONSTRAINED = tuple(t.name for t in tags.XMEAS if t.hard_low is not None or t.hard_high is not None)
# the regulatory layer's overrides the summary reports by name (``SummaryInputs.overrides``)
OVERRIDES = ("pressure", "recycle", "feed_saturation")
RECENT_ACTIONS_SHOWN = 3  # the summary lists the last three accepted actions whose paths still run


def estimate_tokens(text: str) -> int:
    """Documented estimator: ceil(characters / 4)."""
    return math.ceil(len(text) / 4)


class Tier(IntEnum):
    """Priority order of the summary's fields; lower survives truncation longer."""

    ALARMS_AND_MARGINS = 0
    OPERATING_TARGET = 1
    CONTROLLER = 2
    ACTIONS_AND_PROJECTION = 3
    RESIDUALS = 4
    TRENDS = 5
    NOMINAL = 6


@dataclass(frozen=True)
class Trend:
    slope_per_h: float
    stderr_per_h: float


def trend(time_h: np.ndarray, y: np.ndarray) -> Trend:
    """Least-squares slope of y on time with its standard error."""
    t = np.asarray(time_h, float)
    v = np.asarray(y, float)
    ok = np.isfinite(v)
    t, v = t[ok], v[ok]
    if t.size < 3 or np.ptp(t) <= 0:
        return Trend(0.0, math.inf)
    tc = t - t.mean()
    sxx = float(tc @ tc)
    slope = float(tc @ (v - v.mean())) / sxx
    resid = v - v.mean() - slope * tc
    se = math.sqrt(float(resid @ resid) / (t.size - 2) / sxx)
    return Trend(slope, se)


@dataclass(frozen=True)
class Margin:
    """Distance to the nearer trip limit, in the signal's unit; signed time to reach it."""

    limit: float
    margin: float
    time_to_limit_h: float | None  # None: stable (slope away from the limit or within its s.e.)


def margin(name: str, value: float, tr: Trend) -> Margin:
    t = tags.XMEAS[name]
    candidates = []
    if t.hard_high is not None:
        candidates.append((t.hard_high - value, t.hard_high, +1.0))
    if t.hard_low is not None:
        candidates.append((value - t.hard_low, t.hard_low, -1.0))
    m, limit, sense = min(candidates)
    toward = sense * tr.slope_per_h
    ttl = None
    if toward > 0 and abs(tr.slope_per_h) > tr.stderr_per_h:
        ttl = m / toward
    return Margin(limit, m, ttl)


@dataclass(frozen=True)
class RecentAction:
    """One of the layer's own accepted actions and whether the plant did what was predicted."""

    time_h: float
    action: dict
    predicted: dict[str, float]  # XMEAS name -> predicted value at now
    observed: dict[str, float]

    def converged(self) -> bool:
        """Within 2 % of each variable's span of what the shadow predicted."""
        return all(abs(self.observed[k] - v) <= 0.02 * tags.XMEAS[k].span for k, v in self.predicted.items())


@dataclass(frozen=True)
class PlanCheck:
    """Trajectory mode: the standing commitment (the last accepted action whose expected
    path still covers now) against what the plant did, and the re-check's recommendation."""

    since_h: float  # when the action was accepted
    action: dict
    observed: dict[str, float]  # constrained XMEAS name -> measured now (the summary shows the deviated ones)
    expected: dict[str, float]  # -> the action's expected path at now
    deviated: tuple[str, ...]  # tags beyond their tolerance (ValidatorSettings.deviation_*)
    recheck: Recheck
    revert_action: dict | None = None  # the reversion, when the re-check recommends it


@dataclass(frozen=True)
class SummaryInputs:
    """What the summary is built from: measured window, alarms and the layer's records."""

    time_h: np.ndarray  # per sample of the window
    xmeas: np.ndarray  # (n, len(tags.XMEAS)) measured
    alarms: AlarmState
    setpoints: dict[str, float]  # commanded, by tags.SETPOINTS name
    saturated: dict[str, str] = field(default_factory=dict)  # XMV name -> "low" | "high"
    overrides: dict[str, bool] = field(default_factory=dict)  # override name -> active
    protections: dict[str, bool] = field(default_factory=dict)  # "trims", "overrides" -> on
    residuals: dict[str, tuple[float, str]] = field(default_factory=dict)  # name -> (z, unit), any z
    recent_actions: tuple[RecentAction, ...] = ()
    held_projection: Outcome | None = None
    nominal: np.ndarray | None = None  # nominal-model XMEAS over the same window, (n, 41)
    operating_target: bool = True  # off for the paper's Table 2 ablation
    plan_check: PlanCheck | None = None  # trajectory mode only, when a commitment stands
    instrument_health: tuple[IsolatedFault, ...] = ()  # what the estimator's fault isolation holds
    substituted: tuple[str, ...] = ()  # transmitters out of service (their loops read the estimate)


# --- the document: one typed shape for its producer (``build``) and its readers (the
# scripted rules, the prompt, the viewer). Plain dicts at run time, so the JSON and the
# model's text rendering are what they always were; ``tests/test_summary.py`` validates a
# built document against these types with extra keys forbidden, and checks that every
# key the scripted rules read is declared here.
_STRICT = ConfigDict(extra="forbid")


@with_config(_STRICT)
class ActiveAlarm(TypedDict):
    alarm: str  # or "more_alarms_truncated", alone, when the list was cut to the budget
    tag: NotRequired[str]
    priority: NotRequired[str]
    age_h: NotRequired[float | None]


@with_config(_STRICT)
class ConstraintMargin(TypedDict):
    value: float | None
    limit: float | None
    margin: float | None
    unit: str
    time_to_limit_h: float | str | None  # "stable", or signed hours


@with_config(_STRICT)
class CommandedDelivered(TypedDict):
    commanded: float | None
    delivered: float | None


@with_config(_STRICT)
class OperatingTarget(TypedDict):
    production_rate_m3_h: CommandedDelivered
    pct_g_mol_pct: CommandedDelivered


@with_config(_STRICT)
class SetpointValue(TypedDict):
    value: float | None
    unit: str


@with_config(_STRICT)
class ControllerStatus(TypedDict):
    saturated_valves: dict[str, str]
    active_overrides: list[str]
    protections_on: list[str]
    setpoints: dict[str, SetpointValue]
    # transmitters out of service, their loops on the estimate: only while any is. The
    # values read are left out: an oracle's loop reads the true variable, which no summary shows
    substituted: NotRequired[list[str]]


@with_config(_STRICT)
class RecentActionEntry(TypedDict):
    time_h: float | None
    action: dict
    converged: bool


@with_config(_STRICT)
class HeldProjection(TypedDict):
    within_constraints: bool
    time_to_trip_h: float | None
    trip_reason: str | None
    min_margins: dict[str, float | None]


@with_config(_STRICT)
class PlanCheckEntry(TypedDict):
    since_h: float | None
    action: dict
    deviated: list[str]
    observed: dict[str, float | None]
    expected: dict[str, float | None]
    recheck: str  # "hold" | "revert"
    revert_action: dict | None


@with_config(_STRICT)
class InstrumentHealthEntry(TypedDict):
    """One instrument the estimator has isolated as faulty: ``magnitude`` is a bias's offset,
    a drift's rate per hour (``offset``: where it stands now), a frozen reading's value or a
    stuck valve's position, in ``unit``; ``since_h`` the estimated onset; ``confidence``
    the posterior probability of the isolation."""

    tag: str
    kind: str  # "bias" | "drift" | "frozen" | "stuck"
    magnitude: float | None
    unit: str
    since_h: float | None
    confidence: float | None
    offset: NotRequired[float | None]


@with_config(_STRICT)
class ResidualEntry(TypedDict):
    z: float | None
    unit: str


@with_config(_STRICT)
class TrendEntry(TypedDict):
    slope: float | None
    stderr: float | None
    unit: str


@with_config(_STRICT)
class NominalDeviation(TypedDict):
    mean_deviation: float | None
    end_deviation: float | None
    unit: str


@with_config(_STRICT)
class SummaryDocument(TypedDict):
    """The summary's content by tier; lower tiers may be dropped to fit the budget."""

    time_h: float | None
    active_alarms: list[ActiveAlarm]
    constraint_margins: dict[str, ConstraintMargin]
    instrument_health: NotRequired[list[InstrumentHealthEntry]]  # only while the estimator holds a fault
    operating_target: NotRequired[OperatingTarget]
    controller: NotRequired[ControllerStatus]
    recent_actions: NotRequired[list[RecentActionEntry]]
    projection_if_held: NotRequired[HeldProjection | None]
    plan_check: NotRequired[PlanCheckEntry]  # trajectory mode only, when a commitment stands
    residuals_over_2_sigma: NotRequired[dict[str, ResidualEntry]]
    flat_lined_readings: NotRequired[list[str]]  # continuous readings with no change at all: only when any
    trends_per_h: NotRequired[dict[str, TrendEntry]]
    measured_vs_nominal: NotRequired[dict[str, NominalDeviation]]


SHOWN_DIGITS = 4  # significant digits of the numbers the summary shows


def _round(x: float, digits: int = SHOWN_DIGITS) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return float(f"{x:.{digits}g}")


def shown_half_unit(shown: float, digits: int = SHOWN_DIGITS) -> float:
    """Half the last digit the summary shows of a number it shows as ``shown``: the value
    itself lies within this of it (a set-point of 2748.125 kPa is shown as 2748)."""
    if shown == 0.0 or not math.isfinite(shown):
        return 0.0
    return 0.5 * 10.0 ** (math.floor(math.log10(abs(shown))) - (digits - 1))


def _col(inp: SummaryInputs, name: str) -> np.ndarray:
    return inp.xmeas[:, tags.XMEAS.index(name)]


FLAT_WINDOW_H = 0.25  # a continuous transmitter's noise changes every reading; a quarter-hour unchanged is a freeze
CONTINUOUS = tags.CONTINUOUS  # the analyzers hold each sample by design


def flat_lined(inp: SummaryInputs) -> list[str]:
    """Continuous readings that have not changed at all over the last quarter hour
    (flat-line detection, an instrument check of alarm-management practice)."""
    recent = inp.time_h >= inp.time_h[-1] - FLAT_WINDOW_H + 1e-9
    if recent.sum() < 3 or inp.time_h[-1] - inp.time_h[0] < FLAT_WINDOW_H - 1e-9:
        return []
    return [n for n in CONTINUOUS if np.ptp(_col(inp, n)[recent]) == 0.0]


# the estimator's words for what it isolated (not the fault layer's names)
HEALTH_KINDS = {FaultKind.SENSOR_BIAS: "bias", FaultKind.SENSOR_DRIFT: "drift", FaultKind.SENSOR_FREEZE: "frozen",
                FaultKind.VALVE_STUCK: "stuck"}


def _health(f: IsolatedFault) -> dict:
    unit = tags.XMV[f.tag].unit if f.kind.on_valve else tags.XMEAS[f.tag].unit
    entry = {"tag": f.tag, "kind": HEALTH_KINDS[f.kind], "magnitude": _round(f.magnitude),
             "unit": f"{unit}/h" if f.kind is FaultKind.SENSOR_DRIFT else unit, "since_h": _round(f.onset_h, 4),
             "confidence": _round(f.confidence, 3)}
    if f.kind is FaultKind.SENSOR_DRIFT:
        entry["offset"] = _round(f.offset)
    return entry


def _fields(inp: SummaryInputs) -> dict[Tier, dict]:
    now = float(inp.time_h[-1])
    win = inp.time_h >= now - TREND_WINDOW_H
    out: dict[Tier, dict] = {}
    alarms = sorted(inp.alarms.active_alarms(now).items(), key=lambda kv: (ALARM[kv[0]].priority, -kv[1]))
    trends = {n: trend(inp.time_h[win], _col(inp, n)[win]) for n in set(TRENDED) | set(CONSTRAINED)}
    margins = {}
    for n in CONSTRAINED:
        v = float(np.nanmean(_col(inp, n)[win][-5:]))
        m = margin(n, v, trends[n])
        margins[n] = {"value": _round(v, 6), "limit": _round(m.limit, 6), "margin": _round(m.margin, 6),
                      "unit": tags.XMEAS[n].unit,
                      "time_to_limit_h": "stable" if m.time_to_limit_h is None else _round(m.time_to_limit_h, 3)}
    out[Tier.ALARMS_AND_MARGINS] = {
        "time_h": _round(now, 5),
        "active_alarms": [{"alarm": a, "tag": ALARM[a].tag, "priority": ALARM[a].priority.name.lower(),
                           "age_h": _round(age, 3)} for a, age in alarms],
        "constraint_margins": margins,
    }
    if inp.instrument_health:  # absent while nothing is isolated: such a summary is as it always was
        out[Tier.ALARMS_AND_MARGINS]["instrument_health"] = [_health(f) for f in inp.instrument_health]
    if inp.operating_target:
        delivered_rate = float(np.nanmean(_col(inp, "stripper_underflow")[win]))
        delivered_g = float(np.nanmean(_col(inp, "product_g")[win]))
        out[Tier.OPERATING_TARGET] = {"operating_target": {
            "production_rate_m3_h": {"commanded": _round(inp.setpoints["production_rate"]),
                                     "delivered": _round(delivered_rate)},
            "pct_g_mol_pct": {"commanded": _round(inp.setpoints["pct_g"]), "delivered": _round(delivered_g)}}}
    out[Tier.CONTROLLER] = {"controller": {
        "saturated_valves": dict(sorted(inp.saturated.items())),
        "active_overrides": sorted(k for k, v in inp.overrides.items() if v),
        "protections_on": sorted(k for k, v in inp.protections.items() if v),
        "setpoints": {n: {"value": _round(v), "unit": tags.SETPOINTS[n].unit} for n, v in inp.setpoints.items()}}}
    if inp.substituted:  # absent while every loop reads its transmitter: such a summary is as it always was
        out[Tier.CONTROLLER]["controller"]["substituted"] = sorted(inp.substituted)
    proj = None
    if inp.held_projection is not None:
        h = inp.held_projection
        proj = {"within_constraints": h.within_constraints, "time_to_trip_h": _round(h.time_to_trip_h or math.nan, 3),
                "trip_reason": h.trip_reason, "min_margins": {k: _round(v) for k, v in h.min_margins.items()}}
    out[Tier.ACTIONS_AND_PROJECTION] = {
        "recent_actions": [{"time_h": _round(a.time_h, 4), "action": a.action, "converged": a.converged()}
                           for a in inp.recent_actions[-RECENT_ACTIONS_SHOWN:]],
        "projection_if_held": proj}
    if inp.plan_check is not None:  # never in the other modes: their summaries are as they were
        pc = inp.plan_check
        out[Tier.ACTIONS_AND_PROJECTION]["plan_check"] = {
            "since_h": _round(pc.since_h, 4), "action": pc.action, "deviated": list(pc.deviated),
            # the deviated tags' values only: the key costs tokens in every trajectory-mode summary
            "observed": {k: _round(pc.observed[k]) for k in pc.deviated},
            "expected": {k: _round(pc.expected[k]) for k in pc.deviated},
            "recheck": pc.recheck.value, "revert_action": pc.revert_action}
    flagged = {k: {"z": _round(z, 3), "unit": u} for k, (z, u) in sorted(inp.residuals.items()) if abs(z) > 2.0}
    out[Tier.RESIDUALS] = {"residuals_over_2_sigma": flagged}
    flat = flat_lined(inp)
    if flat:  # a first-suite summary never has one (every continuous reading carries noise)
        out[Tier.RESIDUALS]["flat_lined_readings"] = flat
    out[Tier.TRENDS] = {"trends_per_h": {n: {"slope": _round(trends[n].slope_per_h, 3),
                                             "stderr": _round(trends[n].stderr_per_h, 2),
                                             "unit": tags.XMEAS[n].unit} for n in TRENDED}}
    if inp.nominal is not None:
        dev = {}
        for n in TRENDED:
            d = _col(inp, n)[win] - inp.nominal[win, tags.XMEAS.index(n)]
            dev[n] = {"mean_deviation": _round(float(np.nanmean(d)), 3),
                      "end_deviation": _round(float(d[-1]), 3), "unit": tags.XMEAS[n].unit}
        out[Tier.NOMINAL] = {"measured_vs_nominal": dev}
    return out


def _text(doc: dict) -> str:
    """Compact text for the model: one line per field group."""
    lines = []
    for key, value in doc.items():
        if isinstance(value, dict) and value and all(isinstance(v, dict) for v in value.values()):
            parts = [f"{k}(" + ",".join(f"{kk}={vv}" for kk, vv in v.items()) + ")" for k, v in value.items()]
            lines.append(f"{key}: " + "; ".join(parts))
        elif isinstance(value, list):
            items = [",".join(f"{kk}={vv}" for kk, vv in v.items()) if isinstance(v, dict) else str(v) for v in value]
            lines.append(f"{key}: " + ("; ".join(items) if items else "none"))
        else:
            lines.append(f"{key}: {json.dumps(value, separators=(',', ':'))}")
    return "\n".join(lines)


@dataclass(frozen=True)
class Summary:
    document: SummaryDocument  # the JSON rendering's content
    text: str  # the model's rendering
    tokens: int  # estimate_tokens(text)
    dropped_tiers: tuple[str, ...]

    def json(self) -> str:
        return json.dumps(self.document, sort_keys=False, separators=(",", ":"))


def build(inp: SummaryInputs, budget_tokens: int = TOKEN_BUDGET) -> Summary:
    """The summary within ``budget_tokens`` of its text rendering."""
    tiers = _fields(inp)
    keep = sorted(tiers)
    dropped: list[str] = []
    while True:
        doc: SummaryDocument = {}  # type: ignore[typeddict-item]  # filled tier by tier below
        for t in keep:
            doc.update(tiers[t])
        text = _text(doc)
        if estimate_tokens(text) <= budget_tokens or len(keep) == 1:
            break
        dropped.append(keep.pop().name.lower())
    alarms = doc["active_alarms"]
    while estimate_tokens(text) > budget_tokens and alarms:
        alarms = alarms[:-1]
        doc["active_alarms"] = alarms + [{"alarm": "more_alarms_truncated"}]
        text = _text(doc)
    if estimate_tokens(text) > budget_tokens:
        raise ValueError(f"token budget {budget_tokens} is below the summary's irreducible top tier")
    return Summary(doc, text, estimate_tokens(text), tuple(dropped))
