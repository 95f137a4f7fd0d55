"""The scripted supervisor: a deterministic rule table over the summary and the interface.

Written from generic alarm-response practice, not from the benchmark: shed production on a
critical pressure, back out a change the plant did not respond to as predicted (when the
trajectory validator's plan check recommends it), compensate a loop whose own transmitter
the estimator holds as biased or drifting through that loop's set-point, shed production
when the projection shows a trip while an instrument is held faulty and no compensation is
left, switch on the standing protections when an alarm persists or the projection shows a
trip if nothing is done, move the matching set-point back toward the middle of its band on
a level alarm. The instrument rules read only the summary's instrument_health field, which
is present only where the estimate isolates faults, so without it the table is as before.
In the interface with the instrument actions, a frozen transmitter a loop reads is
substituted by the estimate, and put back once the estimator no longer holds it faulty. It sees only the
summary (no scenario labels) and names a diagnosis by simple rules. Rules are data,
tried in order; the first that matches proposes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from asm.interface import COOLDOWN_H, MAX_MOVE, Diagnosis, Proposal, proposal_model
from asm.protocol import Reply, Request
from asm.summary import SummaryDocument
from tep_casadi import tags
from tep_casadi.regulatory.actions import ActionSet
from tep_casadi.regulatory.loops import SUBSTITUTABLE

SUSTAINED_H = 0.25  # an alarm older than this is "sustained"
LEVELS = ("reactor_level", "separator_level", "stripper_level")  # XMEAS tags that are also set-points


def _alarms(doc: SummaryDocument) -> dict[str, dict]:
    return {a["alarm"]: a for a in doc.get("active_alarms", []) if "tag" in a}


def _protections(doc: SummaryDocument) -> set[str]:
    return set(doc.get("controller", {}).get("protections_on", []))


def diagnose(doc: SummaryDocument) -> Diagnosis:
    """Simple rules: an instrument the estimator holds as faulty names itself; otherwise
    which signal is in alarm, and whether anything is at all."""
    health = {h["kind"] for h in doc.get("instrument_health", [])}
    if health:
        if len(health) > 1 and "stuck" in health:
            return Diagnosis.COMPOUND_FAULT
        return Diagnosis.VALVE_STICTION_OR_STUCK if health == {"stuck"} else Diagnosis.SENSOR_FAULT
    active = _alarms(doc)
    tags_in_alarm = {a["tag"] for a in active.values()}
    if not active:
        return Diagnosis.NONE
    if len(tags_in_alarm) > 1:
        return Diagnosis.COMPOUND_FAULT
    tag = next(iter(tags_in_alarm))
    if tag == "reactor_temperature":
        return Diagnosis.REACTOR_COOLING_FAULT
    if tag == "reactor_pressure":
        return Diagnosis.FEED_COMPOSITION_UPSET if doc.get("residuals_over_2_sigma") else Diagnosis.UNKNOWN
    return Diagnosis.UNKNOWN


@dataclass(frozen=True)
class Rule:
    name: str
    why: str
    propose: Callable[[SummaryDocument], dict | None]  # summary document -> action JSON or None
    interface: ActionSet = ActionSet.BASE  # the interface whose kinds the rule proposes (it is skipped in others)


def _shed_on_critical_pressure(doc: SummaryDocument) -> dict | None:
    if "reactor_pressure_critical" in _alarms(doc):
        return {"kind": "procedure", "procedure": "staged_cut_25"}
    return None


def _revert_on_plan_deviation(doc: SummaryDocument) -> dict | None:
    plan = doc.get("plan_check")  # trajectory mode only
    if plan is not None and plan.get("recheck") == "revert" and plan.get("revert_action") is not None:
        return dict(plan["revert_action"])
    return None


# A compensation smaller than this share of the set-point's range is not worth a move (one
# per cent: a quarter of the finest move a search tries, MAX_MOVE / 25).
COMPENSATION_DEADBAND = 0.01


def _compensation(doc: SummaryDocument, entry: dict) -> dict | None:
    """The move that puts a loop's true variable back on its nominal target while its own
    transmitter reads ``offset`` off: the loop holds the reading at the set-point, so the
    true value sits at set-point - offset; a drift's offset is taken half an hour ahead
    (the cooldown before the next move)."""
    name = entry["tag"]
    setpoints = doc.get("controller", {}).get("setpoints", {})
    if entry["kind"] not in ("bias", "drift") or name not in setpoints or setpoints[name]["value"] is None:
        return None
    t = tags.SETPOINTS[name]
    offset = entry.get("offset", entry["magnitude"]) if entry["kind"] == "drift" else entry["magnitude"]
    if offset is None:
        return None
    if entry["kind"] == "drift":
        offset += (entry["magnitude"] or 0.0) * COOLDOWN_H
    current = setpoints[name]["value"]
    want = min(max(t.base_value + offset, t.range_low), t.range_high)
    if abs(want - current) <= COMPENSATION_DEADBAND * t.span:
        return None
    step = max(-MAX_MOVE[name], min(MAX_MOVE[name], want - current))
    return {"kind": "setpoint", "setpoint": name, "value": round(current + step, 3)}


def _compensate_transmitter(doc: SummaryDocument) -> dict | None:
    for entry in doc.get("instrument_health", []):
        action = _compensation(doc, entry)
        if action is not None:
            return action
    return None


def _substituted(doc: SummaryDocument) -> set[str]:
    return set(doc.get("controller", {}).get("substituted", {}))


def _substitute_frozen_transmitter(doc: SummaryDocument) -> dict | None:
    """A loop's own transmitter held frozen leaves the loop open, and no set-point move
    closes it (the loop acts on a constant): run the loop on the estimate instead."""
    out = _substituted(doc)
    for entry in doc.get("instrument_health", []):
        if entry["kind"] == "frozen" and entry["tag"] in SUBSTITUTABLE and entry["tag"] not in out:
            return {"kind": "substitute", "tag": entry["tag"]}
    return None


def _restore_recovered_transmitter(doc: SummaryDocument) -> dict | None:
    """A substituted transmitter the estimator no longer holds faulty reads true again:
    put it back in service (the estimate is the weaker measurement)."""
    held = {entry["tag"] for entry in doc.get("instrument_health", [])}
    for name in sorted(_substituted(doc) - held):
        return {"kind": "restore", "tag": name}
    return None


def _shed_on_projected_trip_with_held_fault(doc: SummaryDocument) -> dict | None:
    held = doc.get("projection_if_held") or {}
    if doc.get("instrument_health") and not held.get("within_constraints", True):
        return {"kind": "procedure", "procedure": "staged_cut_25"}
    return None


def _protections_on_sustained_alarm(doc: SummaryDocument) -> dict | None:
    sustained = [a for a in _alarms(doc).values() if (a.get("age_h") or 0.0) >= SUSTAINED_H]
    held = doc.get("projection_if_held") or {}
    if not sustained and held.get("within_constraints", True):
        return None
    on = _protections(doc)
    if "overrides" not in on:
        return {"kind": "activate", "component": "overrides"}
    if "trims" not in on:
        return {"kind": "activate", "component": "trims"}
    return None


def _recentre_level(doc: SummaryDocument) -> dict | None:
    setpoints = doc.get("controller", {}).get("setpoints", {})
    for alarm in _alarms(doc).values():
        name = alarm["tag"]
        if name not in LEVELS or name not in setpoints:
            continue
        t = tags.SETPOINTS[name]
        current = setpoints[name]["value"]
        # lower the level target on a high alarm, raise it on a low one, by half a move
        sign = -1.0 if alarm["alarm"].endswith("_high") else 1.0
        target = min(max(current + sign * 0.5 * MAX_MOVE[name], t.range_low), t.range_high)
        if target != current:
            return {"kind": "setpoint", "setpoint": name, "value": round(target, 3)}
    return None


RULES: tuple[Rule, ...] = (
    Rule("shed_on_critical_pressure", "reduce throughput before the 3000 kPa interlock", _shed_on_critical_pressure),
    Rule("revert_on_plan_deviation",
         "the plant did not respond to the last move as predicted and holding is predicted worse than backing "
         "it out: back it out", _revert_on_plan_deviation),
    Rule("substitute_frozen_transmitter",
         "a loop's own transmitter is held frozen: no set-point move closes the loop again; run it on the estimate",
         _substitute_frozen_transmitter, ActionSet.INSTRUMENTS),
    Rule("restore_recovered_transmitter",
         "a substituted transmitter is no longer held faulty: put it back in service", _restore_recovered_transmitter,
         ActionSet.INSTRUMENTS),
    Rule("compensate_transmitter",
         "a loop's own transmitter is held biased or drifting: move its set-point by the offset, so that the true "
         "variable returns to its nominal target", _compensate_transmitter),
    Rule("shed_on_projected_trip_with_held_fault",
         "an instrument is held faulty and the projection still trips: reduce throughput in stages",
         _shed_on_projected_trip_with_held_fault),
    Rule("protections_on_sustained_alarm",
         "a persisting alarm, or a trip projected if held: switch on the standing protections",
         _protections_on_sustained_alarm),
    Rule("recentre_level", "level alarm: move the level target away from the alarm", _recentre_level),
)


def supervise(doc: SummaryDocument, action_set: ActionSet = ActionSet.BASE) -> tuple[Proposal, str]:
    """A proposal for this summary document and the name of the rule that made it; only
    the rules of ``action_set``'s interface are tried (the base table is the rules of the
    first two suites, unchanged)."""
    diagnosis = diagnose(doc)
    model = proposal_model(action_set)
    for rule in RULES:
        if rule.interface is not ActionSet.BASE and rule.interface is not action_set:
            continue
        action = rule.propose(doc)
        if action is not None:
            return model.model_validate({"diagnosis": diagnosis, "action": action}), rule.name
    return model.model_validate({"diagnosis": diagnosis, "action": {"kind": "none"}}), "hold"


@dataclass(frozen=True)
class ScriptedSupervisor:
    """The rule table as a supervisor; on a revision it holds (its rules have no alternative).
    ``action_set``: the interface it proposes in."""

    action_set: ActionSet = ActionSet.BASE

    def propose(self, request: Request) -> Reply:
        proposal, _ = supervise(request.summary.document, self.action_set)
        if request.rejected:
            proposal = Proposal.model_validate({"diagnosis": proposal.diagnosis, "action": {"kind": "none"}})
        return Reply(proposal.model_dump_json())
