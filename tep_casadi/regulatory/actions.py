"""The supervisory actions and what each does to the regulatory layer.

The JSON shape is the ASM interface's (paper, "Action interface"): a set-point change,
activation of a component, a pre-audited procedure, no action, or an orderly shutdown.
Direct actuator manipulation is not representable. The validator's limits (per-move
size, cooldowns, budget) live in the ASM layer; this module only defines the shapes and
their effect.
"""

from __future__ import annotations

from enum import Enum
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, field_validator, model_validator

from tep_casadi import tags
from tep_casadi.regulatory.setpoints import SetpointChange

PROCEDURES_JSON = Path(__file__).with_name("data") / "procedures.json"


class Procedure(str, Enum):
    """The four pre-audited procedures; their set-point sequences are data (PROCEDURES_JSON)."""

    STAGED_CUT_25 = "staged_cut_25"
    STAGED_CUT_50 = "staged_cut_50"
    DEPRESSURIZE_STEP = "depressurize_step"
    MIN_RATE_PARK = "min_rate_park"


class StepRule(str, Enum):
    FRACTION_OF_START = "fraction_of_start"  # value x the set-point when the procedure starts
    DELTA_FROM_START = "delta_from_start"  # that set-point + value
    RANGE_LOW = "range_low"  # the validated minimum (value unused)


class ProcedureStep(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
    after_h: Annotated[float, Field(ge=0.0)]
    setpoint: str
    rule: StepRule
    value: float

    @field_validator("setpoint")
    @classmethod
    def _known(cls, v: str) -> str:
        if v not in tags.SETPOINTS.names:
            raise ValueError(f"unknown set-point {v!r}")
        return v


class ProcedureSpec(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    name: Procedure
    description: str
    steps: tuple[ProcedureStep, ...] = Field(min_length=1)


class _ProcedureFile(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    source: str
    procedures: tuple[ProcedureSpec, ...]


@lru_cache(maxsize=1)
def procedures() -> dict[Procedure, ProcedureSpec]:
    """The procedure table, read once; every Procedure must be defined exactly once."""
    table = _ProcedureFile.model_validate_json(PROCEDURES_JSON.read_text()).procedures
    out = {p.name: p for p in table}
    if len(out) != len(table) or set(out) != set(Procedure):
        raise ValueError(f"{PROCEDURES_JSON} must define each of {[p.value for p in Procedure]} once")
    return out


class _Action(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class SetpointAction(_Action):
    kind: Literal["setpoint"]
    setpoint: str
    value: float

    @model_validator(mode="after")
    def _known(self) -> "SetpointAction":
        if self.setpoint not in tags.SETPOINTS.names:
            raise ValueError(f"unknown set-point {self.setpoint!r} (one of {', '.join(tags.SETPOINTS.names)})")
        return self


class ActivateAction(_Action):
    kind: Literal["activate"]
    component: Literal["trims", "overrides"]


class ProcedureAction(_Action):
    kind: Literal["procedure"]
    procedure: Procedure


class NoAction(_Action):
    kind: Literal["none"]


class ShutdownAction(_Action):
    kind: Literal["shutdown"]


def _known_transmitter(v: str) -> str:
    if v not in tags.XMEAS.names:
        raise ValueError(f"unknown transmitter {v!r}")
    return v


class SubstituteAction(_Action):
    """Take a transmitter out of service for its loop, which then reads the operator's
    estimate of the variable (ClosedLoopSimulator.substitute). Which transmitters may be,
    how many at once and how often is the ASM layer's to check; a transmitter no loop
    reads is refused there with a reason, not here."""

    kind: Literal["substitute"]
    tag: str
    _known = field_validator("tag")(_known_transmitter)


class RestoreAction(_Action):
    """Put a substituted transmitter back in service for its loop."""

    kind: Literal["restore"]
    tag: str
    _known = field_validator("tag")(_known_transmitter)


class ActionSet(str, Enum):
    """The interface's kinds: ``base``, the five of the first two suites (their
    interface, frozen with them), or ``instruments``, those and substitute/restore."""

    BASE = "base"
    INSTRUMENTS = "instruments"


Action = Annotated[Union[SetpointAction, ActivateAction, ProcedureAction, NoAction, ShutdownAction],
                   Field(discriminator="kind")]
ExtendedAction = Annotated[Union[SetpointAction, ActivateAction, ProcedureAction, NoAction, ShutdownAction,
                                 SubstituteAction, RestoreAction], Field(discriminator="kind")]
INSTRUMENT_ACTIONS = (SubstituteAction, RestoreAction)  # the kinds that move no set-point
_ADAPTERS = {ActionSet.BASE: TypeAdapter(Action), ActionSet.INSTRUMENTS: TypeAdapter(ExtendedAction)}


def action_adapter(action_set: ActionSet = ActionSet.BASE) -> TypeAdapter:
    """The validator (and JSON Schema) of one interface's actions."""
    return _ADAPTERS[ActionSet(action_set)]


def parse_action(text: str, action_set: ActionSet = ActionSet.BASE) -> Action:
    """Validate an action's JSON (pydantic errors name what is wrong)."""
    return action_adapter(action_set).validate_json(text)


def _clamp(name: str, v: float) -> float:
    t = tags.SETPOINTS[name]
    return min(max(v, t.range_low), t.range_high)


def procedure_steps(procedure: Procedure, setpoints: dict[str, float]) -> tuple[tuple[float, str, float], ...]:
    """(hours after the start, set-point, value) of a procedure started at ``setpoints``."""
    out = []
    for st in procedures()[procedure].steps:
        start = setpoints[st.setpoint]
        if st.rule is StepRule.FRACTION_OF_START:
            v = st.value * start
        elif st.rule is StepRule.DELTA_FROM_START:
            v = start + st.value
        else:
            v = tags.SETPOINTS[st.setpoint].range_low
        out.append((st.after_h, st.setpoint, _clamp(st.setpoint, v)))
    return tuple(out)


def setpoint_changes(action: Action, setpoints: dict[str, float]) -> dict[str, float]:
    """The set-point values an action finally commands, given the current ones."""
    if isinstance(action, SetpointAction):
        return {action.setpoint: action.value}
    if isinstance(action, ProcedureAction):
        return {name: v for _after, name, v in procedure_steps(action.procedure, setpoints)}
    return {}


def later_steps(action: Action, setpoints: dict[str, float], now_h: float) -> tuple[SetpointChange, ...]:
    """The set-point changes of a procedure after its first instant, in absolute time."""
    if not isinstance(action, ProcedureAction):
        return ()
    return tuple(SetpointChange(name, v, now_h + after) for after, name, v in procedure_steps(action.procedure, setpoints)
                 if after > 0)


def apply(action: Action, loop) -> bool:
    """Apply ``action``'s immediate part to a ClosedLoopSimulator (a procedure's later
    steps: ``later_steps``); returns True for an orderly shutdown."""
    if isinstance(action, ShutdownAction):
        return True
    if isinstance(action, INSTRUMENT_ACTIONS):
        # what the loop reads instead is an estimate of the variable, which this layer has not:
        # the caller that has one substitutes it (ClosedLoopSimulator.substitute), a shadow
        # drops the transmitter's fault (estimation.whatif.effective_faults)
        raise TypeError(f"{action.kind} {action.tag}: an instrument action needs the operator's estimate; "
                        "its caller applies it")
    if isinstance(action, ActivateAction):
        loop.activate(trims=action.component == "trims", overrides=action.component == "overrides")
        return False
    current = dict(zip(tags.SETPOINTS.names, loop.setpoints.tolist()))
    if isinstance(action, ProcedureAction):
        for after, name, value in procedure_steps(action.procedure, current):
            if after == 0:
                loop.set_setpoint(name, value)
        return False
    for name, value in setpoint_changes(action, current).items():
        loop.set_setpoint(name, value)
    return False
