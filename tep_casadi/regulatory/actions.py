"""The supervisory actions and what each does to the regulatory layer.

The JSON shape is the ASM interface's (paper, "Action interface"): a set-point change,
activation of a component, a pre-audited procedure, no action, or an orderly shutdown.
Direct actuator manipulation is not representable. The validator's limits (per-move
size, cooldowns, budget) live in the ASM layer; this module only defines the shapes and
their effect.
"""

from __future__ import annotations

from enum import Enum
from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, model_validator

from tep_casadi import tags


class Procedure(str, Enum):
    STAGED_CUT_25 = "staged_cut_25"  # production set-point to 75 % of its current value
    STAGED_CUT_50 = "staged_cut_50"  # to 50 % (not below the validated minimum)
    DEPRESSURIZE_STEP = "depressurize_step"  # reactor-pressure set-point 50 kPa lower
    MIN_RATE_PARK = "min_rate_park"  # production set-point to its validated minimum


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


Action = Annotated[Union[SetpointAction, ActivateAction, ProcedureAction, NoAction, ShutdownAction],
                   Field(discriminator="kind")]
_ADAPTER = TypeAdapter(Action)
DEPRESSURIZE_STEP_KPA = 50.0


def parse_action(text: str) -> Action:
    """Validate an action's JSON (pydantic errors name what is wrong)."""
    return _ADAPTER.validate_json(text)


def setpoint_changes(action: Action, setpoints: dict[str, float]) -> dict[str, float]:
    """The set-point values an action commands, given the current ones."""
    lo = {t.name: t.range_low for t in tags.SETPOINTS}
    hi = {t.name: t.range_high for t in tags.SETPOINTS}
    clamp = lambda name, v: min(max(v, lo[name]), hi[name])  # noqa: E731
    if isinstance(action, SetpointAction):
        return {action.setpoint: action.value}
    if isinstance(action, ProcedureAction):
        p = action.procedure
        if p is Procedure.STAGED_CUT_25:
            return {"production_rate": clamp("production_rate", 0.75 * setpoints["production_rate"])}
        if p is Procedure.STAGED_CUT_50:
            return {"production_rate": clamp("production_rate", 0.5 * setpoints["production_rate"])}
        if p is Procedure.DEPRESSURIZE_STEP:
            return {"reactor_pressure": clamp("reactor_pressure", setpoints["reactor_pressure"] - DEPRESSURIZE_STEP_KPA)}
        return {"production_rate": lo["production_rate"]}
    return {}


def apply(action: Action, loop) -> bool:
    """Apply ``action`` to a ClosedLoopSimulator; returns True for an orderly shutdown."""
    if isinstance(action, ShutdownAction):
        return True
    if isinstance(action, ActivateAction):
        loop.activate(trims=action.component == "trims", overrides=action.component == "overrides")
        return False
    current = dict(zip(tags.SETPOINTS.names, loop.setpoints.tolist()))
    for name, value in setpoint_changes(action, current).items():
        loop.set_setpoint(name, value)
    return False
