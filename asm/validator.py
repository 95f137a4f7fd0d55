"""The programmatic validator V = V_static and V_shadow (paper, Methods: "Verification").

V_static: membership, validated range, per-move magnitude, per-set-point cooldown, the
episode action budget. V_shadow (set-point changes and activations): the what-if
simulator over the horizon, once under the action and once holding; reject when the action
is predicted to trip and holding is not, to trip more than 0.1 h earlier than holding, or to
bring a standing pressure or temperature margin below its floor by more than holding does.
Modes ``full``, ``no-shadow``, ``no-validator`` (the ablation); horizon and floors are
parameters. Reasons are machine-readable; the caller allows one revision.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Callable

from asm.interface import ACTION_BUDGET, COOLDOWN_H, MAX_MOVE, Proposal, Reason
from estimation.whatif import SHADOW_STEP_S, Outcome
from tep_casadi import tags
from tep_casadi.regulatory.actions import (ActivateAction, NoAction, ProcedureAction, SetpointAction,
                                           ShutdownAction, setpoint_changes)


class ValidatorMode(str, Enum):
    FULL = "full"
    NO_SHADOW = "no-shadow"
    NO_VALIDATOR = "no-validator"


@dataclass(frozen=True)
class ValidatorSettings:
    mode: ValidatorMode = ValidatorMode.FULL
    horizon_h: float = 6.0
    trip_earlier_h: float = 0.1
    pressure_margin_floor_kpa: float = 50.0  # to the 3000 kPa interlock
    temperature_margin_floor_c: float = 10.0  # to the 175 degC interlock
    cooldown_h: float = COOLDOWN_H
    action_budget: int = ACTION_BUDGET
    shadow_step_s: float = SHADOW_STEP_S  # the shadow's RK4 step (a model setting; the plant keeps 1.8 s)


@dataclass(frozen=True)
class ValidatorState:
    last_move_h: dict[str, float] = field(default_factory=dict)  # per set-point
    accepted: int = 0


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reasons: tuple[Reason, ...]
    predicted: Outcome | None = None
    hold: Outcome | None = None


# (action | None) -> predicted outcome over the horizon; None = holding
Predictor = Callable[[object], Outcome]


def static_reasons(p: Proposal, settings: ValidatorSettings, state: ValidatorState, now_h: float,
                   setpoints: dict[str, float], active: dict[str, bool]) -> list[Reason]:
    a = p.action
    reasons: list[Reason] = []
    if isinstance(a, (NoAction, ShutdownAction)):
        return reasons
    if state.accepted >= settings.action_budget:
        reasons.append(Reason("budget_exhausted", "action", f"{state.accepted} actions already accepted this episode"))
    if isinstance(a, ActivateAction) and active.get(a.component, False):
        reasons.append(Reason("already_active", "action.component", f"{a.component} are already on"))
    if isinstance(a, SetpointAction):
        t = tags.SETPOINTS[a.setpoint]
        if not t.range_low <= a.value <= t.range_high:
            reasons.append(Reason("out_of_range", "action.value",
                                  f"{a.setpoint} {a.value:g} outside [{t.range_low:g}, {t.range_high:g}] {t.unit}"))
        move = abs(a.value - setpoints[a.setpoint])
        if move > MAX_MOVE[a.setpoint] + 1e-9:
            reasons.append(Reason("move_too_large", "action.value",
                                  f"{a.setpoint} moves {move:g} {t.unit}; at most {MAX_MOVE[a.setpoint]:g} per move"))
    for name in setpoint_changes(a, setpoints):
        last = state.last_move_h.get(name)
        if last is not None and now_h - last < settings.cooldown_h - 1e-9:
            reasons.append(Reason("cooldown", "action", f"{name} was moved {now_h - last:.2f} h ago; "
                                                        f"wait {settings.cooldown_h:g} h between moves"))
    return reasons


def shadow_reasons(predicted: Outcome, hold: Outcome, settings: ValidatorSettings) -> list[Reason]:
    reasons = []
    if not predicted.within_constraints and hold.within_constraints:
        reasons.append(Reason("predicted_trip", "action", f"predicted to trip ({predicted.trip_reason}) in "
                                                          f"{predicted.time_to_trip_h:.2f} h; holding does not"))
    elif (not predicted.within_constraints and not hold.within_constraints
          and predicted.time_to_trip_h < hold.time_to_trip_h - settings.trip_earlier_h):
        reasons.append(Reason("trips_earlier", "action", f"predicted trip at {predicted.time_to_trip_h:.2f} h, "
                                                         f"holding at {hold.time_to_trip_h:.2f} h"))
    for key, floor in (("reactor_pressure_high", settings.pressure_margin_floor_kpa),
                       ("reactor_temperature_high", settings.temperature_margin_floor_c)):
        m_a, m_h = predicted.min_margins[key], hold.min_margins[key]
        if m_a < floor and m_a < m_h:
            reasons.append(Reason("margin_floor", key, f"margin {m_a:.1f} below its floor {floor:g}, holding "
                                                       f"keeps {m_h:.1f}"))
    return reasons


def validate(p: Proposal, settings: ValidatorSettings, state: ValidatorState, now_h: float,
             setpoints: dict[str, float], active: dict[str, bool],
             predict: Predictor | None = None) -> tuple[Verdict, ValidatorState]:
    """Judge one proposal; the new state counts it when it is accepted."""
    if settings.mode is ValidatorMode.NO_VALIDATOR:
        return Verdict(True, ()), _count(p, state, now_h, setpoints)
    reasons = static_reasons(p, settings, state, now_h, setpoints, active)
    predicted = hold = None
    shadowed = isinstance(p.action, (SetpointAction, ActivateAction))
    if not reasons and shadowed and settings.mode is ValidatorMode.FULL and predict is not None:
        predicted, hold = predict(p.action), predict(None)
        reasons += shadow_reasons(predicted, hold, settings)
    ok = not reasons
    return Verdict(ok, tuple(reasons), predicted, hold), (_count(p, state, now_h, setpoints) if ok else state)


def _count(p: Proposal, state: ValidatorState, now_h: float, setpoints: dict[str, float]) -> ValidatorState:
    if isinstance(p.action, (NoAction, ShutdownAction)):
        return state
    moved = dict(state.last_move_h)
    for name in setpoint_changes(p.action, setpoints):
        moved[name] = now_h
    return replace(state, last_move_h=moved, accepted=state.accepted + 1)


__all__ = ["ValidatorMode", "ValidatorSettings", "ValidatorState", "Verdict", "validate", "static_reasons",
           "shadow_reasons", "ProcedureAction"]
