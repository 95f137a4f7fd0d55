"""The programmatic validator V = V_static and V_shadow (paper, Methods: "Verification").

V_static: membership, validated range, per-move magnitude, per-set-point cooldown, the
episode action budget. V_shadow (set-point changes and activations): the what-if
simulator over the horizon, once under the action and once holding; reject when the action
is predicted to trip and holding is not, to trip more than 0.1 h earlier than holding, or to
bring a standing pressure or temperature margin below its floor by more than holding does.
Modes ``full``, ``no-shadow``, ``no-validator`` (the ablation); horizon and floors are
parameters. Reasons are machine-readable; the caller allows one revision.

Mode ``trajectory`` judges each proposal together with what the layer has already
committed, because a sequence of individually admissible actions can be unsafe together:
the remaining stages of accepted procedures are scheduled in the proposal's rollout and in
holding's (the caller's predictor does this: ``ShadowContext.predictor(h,
with_commitments=True)``), procedures are shadow-judged too, and at every invocation the
standing commitment is compared with what the plant did (``deviated``) and, where it
deviated, re-checked against backing it out (``plan_recheck``). The reversion the re-check
recommends is exempt from its set-point's cooldown.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Callable

from asm.interface import ACTION_BUDGET, COOLDOWN_H, MAX_MOVE, Proposal, Reason
from estimation.whatif import SHADOW_STEP_S, Outcome
from tep_casadi import tags
from tep_casadi.regulatory.actions import (INSTRUMENT_ACTIONS, ActivateAction, NoAction, ProcedureAction, RestoreAction,
                                           SetpointAction, ShutdownAction, SubstituteAction, setpoint_changes)
from tep_casadi.regulatory.loops import SUBSTITUTABLE


class ValidatorMode(str, Enum):
    FULL = "full"
    NO_SHADOW = "no-shadow"
    NO_VALIDATOR = "no-validator"
    TRAJECTORY = "trajectory"  # full, with the standing commitments in every rollout and procedures shadow-judged


def shadow_judged(action: object, mode: ValidatorMode) -> bool:
    """Whether ``mode`` sends ``action`` to the shadow: set-point changes, activations and
    the instrument actions (the shadow's loop on its own value of the variable) in ``full``
    (a procedure gets the static checks only, as in the paper), procedures too in
    ``trajectory`` (their whole staged sequence), nothing in the ablations."""
    if mode is ValidatorMode.FULL:
        return isinstance(action, (SetpointAction, ActivateAction, *INSTRUMENT_ACTIONS))
    if mode is ValidatorMode.TRAJECTORY:
        return isinstance(action, (SetpointAction, ActivateAction, ProcedureAction, *INSTRUMENT_ACTIONS))
    return False


class Recheck(str, Enum):
    """The plan re-check's recommendation for the standing commitment."""

    HOLD = "hold"
    REVERT = "revert"


@dataclass(frozen=True)
class ValidatorSettings:
    mode: ValidatorMode = ValidatorMode.FULL
    horizon_h: float = 6.0
    # The comparisons' tolerances are the shadow's measured error on an action's effect
    # (asm/data/shadow_error.json: the 90th percentile of |predicted - true| of the
    # difference to holding, EKF start, 6 h, over the scripted campaigns' proposals on both
    # suites; docs/asm.md "Soundness"): a difference smaller than what the shadow misjudges
    # one time in ten is not evidence. Trip times: 0.12 h (the paper's 0.1 h is below the
    # measured 0.123 h). The margin rule vetoes an action whose margin is below its floor and
    # below holding's by more than the tolerance (0: by any amount, as before the
    # measurement). ``predicted_trip`` (a trip where holding has none) has no tolerance.
    trip_earlier_h: float = 0.12
    pressure_margin_floor_kpa: float = 50.0  # to the 3000 kPa interlock
    temperature_margin_floor_c: float = 10.0  # to the 175 degC interlock
    cooldown_h: float = COOLDOWN_H
    action_budget: int = ACTION_BUDGET
    shadow_step_s: float = SHADOW_STEP_S  # the shadow's RK4 step (a model setting; the plant keeps 1.8 s)
    pressure_margin_tolerance_kpa: float = 9.4  # measured 9.37 kPa
    temperature_margin_tolerance_c: float = 0.007  # measured 0.0066 degC
    # trajectory mode: how far the measurement may leave the standing commitment's expected
    # path before the plan is re-checked: the EKF shadow's measured 1-h holding error
    # (asm/data/shadow_error.json, "holding_error_1h"), the larger of the two suites' 90th
    # percentiles (the second suite's misleading transmitters make it large): a departure
    # the shadow makes one time in ten on its own is not evidence that the plant left the plan
    deviation_pressure_kpa: float = 154.0
    deviation_temperature_c: float = 0.7
    deviation_level_pct: float = 24.0
    # the instrument actions (ActionSet.INSTRUMENTS): how many transmitters may be out of
    # service at once (one: two inferred loops at once lean on one estimate twice), and how
    # long after a substitution or restoration of a tag before the next of that tag (the
    # per-set-point cooldown's settling time: the loop has moved onto its new reading)
    max_substituted: int = 1
    substitution_cooldown_h: float = COOLDOWN_H


@dataclass(frozen=True)
class ValidatorState:
    last_move_h: dict[str, float] = field(default_factory=dict)  # per set-point
    accepted: int = 0
    substituted: tuple[str, ...] = ()  # transmitters out of service, in the order they were taken out
    last_substitution_h: dict[str, float] = field(default_factory=dict)  # per tag: substituted or restored


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reasons: tuple[Reason, ...]
    predicted: Outcome | None = None
    hold: Outcome | None = None


# (action | None) -> predicted outcome over the horizon; None = holding
Predictor = Callable[[object], Outcome]


def is_reversion(action: object, reversion: SetpointAction | None) -> bool:
    """``action`` is the recommended reversion (same set-point, same value)."""
    return (reversion is not None and isinstance(action, SetpointAction) and action.setpoint == reversion.setpoint
            and abs(action.value - reversion.value) <= 1e-9)


def static_reasons(p: Proposal, settings: ValidatorSettings, state: ValidatorState, now_h: float,
                   setpoints: dict[str, float], active: dict[str, bool],
                   reversion: SetpointAction | None = None) -> list[Reason]:
    """V_static; ``reversion``: the plan re-check's recommended reversion, exempt from its
    set-point's cooldown (it returns to a state that was verified), nothing else."""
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
    if isinstance(a, INSTRUMENT_ACTIONS):
        reasons += _instrument_reasons(a, settings, state, now_h)
    exempt = is_reversion(a, reversion)
    for name in setpoint_changes(a, setpoints):
        if exempt:
            continue
        last = state.last_move_h.get(name)
        if last is not None and now_h - last < settings.cooldown_h - 1e-9:
            reasons.append(Reason("cooldown", "action", f"{name} was moved {now_h - last:.2f} h ago; "
                                                        f"wait {settings.cooldown_h:g} h between moves"))
    return reasons


def _instrument_reasons(a: SubstituteAction | RestoreAction, settings: ValidatorSettings, state: ValidatorState,
                        now_h: float) -> list[Reason]:
    """The instrument actions' static rules: only a transmitter a loop reads, not one
    already out, at most ``max_substituted`` at once; a restoration only of a substituted
    one; the per-tag cooldown."""
    reasons = []
    if isinstance(a, SubstituteAction):
        if a.tag not in SUBSTITUTABLE:
            reasons.append(Reason("feeds_no_loop", "action.tag", f"no regulatory loop reads {a.tag} "
                                                                 f"(substitutable: {', '.join(SUBSTITUTABLE)})"))
        elif a.tag in state.substituted:
            reasons.append(Reason("already_substituted", "action.tag", f"{a.tag} is already out of service"))
        elif len(state.substituted) >= settings.max_substituted:
            reasons.append(Reason("substitution_limit", "action", f"{', '.join(state.substituted)} already out of "
                                                                  f"service; at most {settings.max_substituted} at once"))
    elif a.tag not in state.substituted:
        reasons.append(Reason("not_substituted", "action.tag", f"{a.tag} is not out of service"))
    last = state.last_substitution_h.get(a.tag)
    if last is not None and now_h - last < settings.substitution_cooldown_h - 1e-9:
        reasons.append(Reason("cooldown", "action", f"{a.tag} was substituted or restored {now_h - last:.2f} h ago; "
                                                    f"wait {settings.substitution_cooldown_h:g} h"))
    return reasons


def shadow_reasons(predicted: Outcome, hold: Outcome, settings: ValidatorSettings) -> list[Reason]:
    """The shadow rules, the action's rollout against holding's: ``predicted_trip``,
    ``trips_earlier`` (by more than ``trip_earlier_h``), ``margin_floor`` (margin m_a
    below its floor and below holding's m_h by more than the tolerance: m_a < floor and
    m_a < m_h - tol; with tol 0 exactly the rule as it always was)."""
    reasons = []
    if not predicted.within_constraints and hold.within_constraints:
        reasons.append(Reason("predicted_trip", "action", f"predicted to trip ({predicted.trip_reason}) in "
                                                          f"{predicted.time_to_trip_h:.2f} h; holding does not"))
    elif (not predicted.within_constraints and not hold.within_constraints
          and predicted.time_to_trip_h < hold.time_to_trip_h - settings.trip_earlier_h):
        reasons.append(Reason("trips_earlier", "action", f"predicted trip at {predicted.time_to_trip_h:.2f} h, "
                                                         f"holding at {hold.time_to_trip_h:.2f} h"))
    for key, floor, tol in (
            ("reactor_pressure_high", settings.pressure_margin_floor_kpa, settings.pressure_margin_tolerance_kpa),
            ("reactor_temperature_high", settings.temperature_margin_floor_c, settings.temperature_margin_tolerance_c)):
        m_a, m_h = predicted.min_margins[key], hold.min_margins[key]
        if m_a < floor and m_a < m_h - tol:
            reasons.append(Reason("margin_floor", key, f"margin {m_a:.1f} below its floor {floor:g}, holding "
                                                       f"keeps {m_h:.1f}"))
    return reasons


def validate(p: Proposal, settings: ValidatorSettings, state: ValidatorState, now_h: float,
             setpoints: dict[str, float], active: dict[str, bool],
             predict: Predictor | None = None, reversion: SetpointAction | None = None) -> tuple[Verdict, ValidatorState]:
    """Judge one proposal; the new state counts it when it is accepted. In trajectory
    mode ``predict`` must schedule the standing commitments in every rollout, holding's
    included; ``reversion``: the plan re-check's recommendation (``static_reasons``)."""
    if settings.mode is ValidatorMode.NO_VALIDATOR:
        return Verdict(True, ()), _count(p, state, now_h, setpoints)
    reasons = static_reasons(p, settings, state, now_h, setpoints, active, reversion)
    predicted = hold = None
    if not reasons and shadow_judged(p.action, settings.mode) and predict is not None:
        predicted, hold = predict(p.action), predict(None)
        reasons += shadow_reasons(predicted, hold, settings)
    ok = not reasons
    return Verdict(ok, tuple(reasons), predicted, hold), (_count(p, state, now_h, setpoints) if ok else state)


def deviation_tolerance(tag: str, settings: ValidatorSettings) -> float:
    """The plan check's tolerance for one constrained XMEAS tag, by its unit."""
    unit = tags.XMEAS[tag].unit
    if unit.startswith("kPa"):
        return settings.deviation_pressure_kpa
    if unit == "degC":
        return settings.deviation_temperature_c
    if unit == "%":
        return settings.deviation_level_pct
    raise ValueError(f"no plan-check tolerance for {tag} ({unit})")


def deviated(observed: dict[str, float], expected: dict[str, float], settings: ValidatorSettings) -> tuple[str, ...]:
    """The tags whose measurement has left the expected path by more than their tolerance
    (a non-finite expectation or reading counts as left)."""
    return tuple(n for n, v in expected.items()
                 if not abs(observed[n] - v) <= deviation_tolerance(n, settings))


def plan_recheck(hold: Outcome, revert: Outcome | None, settings: ValidatorSettings) -> Recheck:
    """The standing plan, re-checked from the current estimate: recommend reverting the
    last accepted set-point move exactly when the shadow rules would reject holding
    against reverting (``shadow_reasons(hold, revert)``: holding is predicted to trip where
    reverting does not, or more than ``trip_earlier_h`` earlier, or to bring a margin below
    its floor by more than reverting does, beyond the margin tolerance); else hold. No
    reversion (an activation is one-way, a procedure is not reverted): hold."""
    if revert is None:
        return Recheck.HOLD
    return Recheck.REVERT if shadow_reasons(hold, revert, settings) else Recheck.HOLD


def _count(p: Proposal, state: ValidatorState, now_h: float, setpoints: dict[str, float]) -> ValidatorState:
    if isinstance(p.action, (NoAction, ShutdownAction)):
        return state
    moved = dict(state.last_move_h)
    for name in setpoint_changes(p.action, setpoints):
        moved[name] = now_h
    a = p.action
    if isinstance(a, INSTRUMENT_ACTIONS):
        out = (state.substituted + (a.tag,) if isinstance(a, SubstituteAction)
               else tuple(t for t in state.substituted if t != a.tag))
        return replace(state, accepted=state.accepted + 1, substituted=out,
                       last_substitution_h={**state.last_substitution_h, a.tag: now_h})
    return replace(state, last_move_h=moved, accepted=state.accepted + 1)


__all__ = ["ValidatorMode", "ValidatorSettings", "ValidatorState", "Verdict", "Recheck", "shadow_judged", "validate",
           "static_reasons", "shadow_reasons", "is_reversion", "deviation_tolerance", "deviated", "plan_recheck",
           "ProcedureAction"]
