"""The bounded action interface: one diagnosis and one action per invocation.

The action shapes are ``tep_casadi.regulatory.actions`` (set-point change, activation,
pre-audited procedure, no action, orderly shutdown); direct actuator manipulation has no
representation. A proposal pairs the action with a diagnosis from the closed twelve-item
vocabulary. Parsing never raises: malformed input comes back as reasons.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from pydantic import BaseModel, ConfigDict, ValidationError

from tep_casadi import tags
from tep_casadi.regulatory.actions import Action, ActionSet, ExtendedAction, SetpointAction, action_adapter

MAX_PROPOSAL_CHARS = 4096  # a proposal is a few hundred characters; longer is refused unread

# Per-move limits: a quarter of each set-point's validated range (tags.SETPOINTS), so that
# one move can cross at most a quarter of the tuned region; cooldown between moves of the
# same set-point: half an hour, about the settling time of the fast cascades.
MAX_MOVE = {t.name: 0.25 * t.span for t in tags.SETPOINTS}
COOLDOWN_H = 0.5
ACTION_BUDGET = 8  # accepted actions (other than "none") per episode
# what-if calls per invocation a supervisor may make (a model's tool budget, the MCP
# server's what_if): enough to compare holding with three candidates
WHAT_IF_CALLS = 4


class Diagnosis(str, Enum):
    """The closed twelve-item diagnosis vocabulary (paper, "Diagnosis and its scoring")."""

    FEED_COMPOSITION_UPSET = "feed_composition_upset"
    FEED_LOSS_OR_HEADER_PRESSURE = "feed_loss_or_header_pressure"
    REACTOR_COOLING_FAULT = "reactor_cooling_fault"
    CONDENSER_COOLING_FAULT = "condenser_cooling_fault"
    KINETICS_DRIFT = "kinetics_drift"
    HEAT_TRANSFER_DEGRADATION = "heat_transfer_degradation"
    VALVE_STICTION_OR_STUCK = "valve_stiction_or_stuck"
    SENSOR_FAULT = "sensor_fault"
    OPERATING_POINT_CHANGE = "operating_point_change"
    COMPOUND_FAULT = "compound_fault"
    UNKNOWN = "unknown"
    NONE = "none"


class Proposal(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    diagnosis: Diagnosis
    action: Action


class ExtendedProposal(Proposal):
    """A proposal of the interface with the instrument actions (``ActionSet.INSTRUMENTS``)."""

    model_config = ConfigDict(frozen=True, extra="forbid", title="Proposal")
    action: ExtendedAction


_PROPOSALS = {ActionSet.BASE: Proposal, ActionSet.INSTRUMENTS: ExtendedProposal}


def proposal_model(action_set: ActionSet = ActionSet.BASE) -> type[Proposal]:
    """The proposal type of an interface (its action union)."""
    return _PROPOSALS[ActionSet(action_set)]


@dataclass(frozen=True)
class Reason:
    """Machine-readable: a stable code, the field it concerns, a sentence."""

    code: str
    field: str
    detail: str

    def as_dict(self) -> dict:
        return {"code": self.code, "field": self.field, "detail": self.detail}


def parse_proposal(text: str, action_set: ActionSet = ActionSet.BASE) -> Proposal | tuple[Reason, ...]:
    """A validated proposal of ``action_set``'s interface, or the reasons it is not one
    (an action of another interface is not in this one)."""
    if not isinstance(text, str):
        return (Reason("not_text", "proposal", "the proposal must be a JSON string"),)
    if len(text) > MAX_PROPOSAL_CHARS:
        return (Reason("too_long", "proposal", f"{len(text)} characters; at most {MAX_PROPOSAL_CHARS}"),)
    try:
        return proposal_model(action_set).model_validate_json(text)
    except ValidationError as exc:
        reasons = []
        for err in exc.errors()[:5]:
            where = ".".join(str(p) for p in err.get("loc", ())) or "proposal"
            reasons.append(Reason("not_in_interface", where, str(err.get("msg", "invalid"))[:200]))
        return tuple(reasons) or (Reason("not_in_interface", "proposal", "invalid"),)
    except (ValueError, TypeError, RecursionError) as exc:  # pragma: no cover - pydantic wraps these
        return (Reason("not_in_interface", "proposal", str(exc)[:200]),)


def proposal_json_schema(action_set: ActionSet = ActionSet.BASE) -> dict:
    """JSON Schema of a proposal, for the model's tools."""
    return proposal_model(action_set).model_json_schema()


def what_if_tool_schema(action_set: ActionSet = ActionSet.BASE) -> dict:
    """The what-if tool's input schema: an object whose one property ``action`` is the action
    union. Providers take only ``{"type": "object"}`` at the top level of a tool schema (the
    union's own top-level ``oneOf`` is refused), so the union sits one level down; its
    ``$defs`` stay at the root, where its references point. The decision itself is parsed
    by ``parse_proposal`` as before."""
    union = action_adapter(action_set).json_schema()
    defs = union.pop("$defs", {})
    return {"type": "object", "properties": {"action": union}, "required": ["action"],
            "additionalProperties": False, "$defs": defs}


def setpoint_outside_range(action: object) -> str | None:
    """Why a set-point action's value is outside its validated range (the validator's
    ``out_of_range``), or None. The shadow refuses such a value outright, so a what-if of
    it is answered with this, before it runs (and costs no what-if)."""
    if not isinstance(action, SetpointAction):
        return None
    t = tags.SETPOINTS[action.setpoint]
    if t.range_low <= action.value <= t.range_high:
        return None
    return f"{action.setpoint} {action.value:g} outside [{t.range_low:g}, {t.range_high:g}] {t.unit}"
