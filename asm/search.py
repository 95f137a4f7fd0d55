"""The search supervisor: every admissible action rolled out in the shadow, picked by the
paper's objective order.

At each invocation it builds the bounded interface's candidate set - holding; each
set-point moved by a half and a whole per-move limit either way (clipped to the
validated range); each standing protection not yet on; each pre-audited procedure; the
reversion the trajectory validator's plan check recommends, if any - drops
what the validator would refuse statically (range, cooldown, protections already on),
rolls every candidate out in the same shadow the validator uses (one batched call,
``Request.what_if_many``), and picks lexicographically (paper, "Objective"): no trip,
or the latest one; then the shortfall below the validator's pressure and temperature
margin floors; then the product grade against its set-point; then throughput against
the production order; holding wins a tie, so it acts only when acting is better.

Its compute budget per invocation is the candidate set: at most
``len(SETPOINTS) x len(MOVES) + 2 + len(Procedure) + 1`` = 43 rollouts of the
validator's horizon (6 h; one more with a recommended reversion), about 3 s on this machine (docs/asm.md). It never asks for a shutdown (an
ordered shutdown fails every endpoint). On a rejection it proposes its next best.

With its shadow started from the true state (the benchmark's oracle configuration) it is
the ceiling a language model is measured against; from the EKF estimate it is the
strongest non-language baseline that sees only what the layer sees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from asm.interface import COOLDOWN_H, MAX_MOVE, Diagnosis, proposal_model
from asm.protocol import Reply, Request
from asm.scripted import diagnose
from asm.summary import SummaryDocument, shown_half_unit
from asm.validator import ValidatorSettings
from estimation.whatif import Outcome
from tep_casadi import tags
from tep_casadi.regulatory.actions import (Action, ActionSet, ActivateAction, NoAction, Procedure, ProcedureAction,
                                           RestoreAction, SetpointAction, SubstituteAction, setpoint_changes)
from tep_casadi.regulatory.loops import SUBSTITUTABLE

MOVES = (-1.0, -0.5, 0.5, 1.0)  # fractions of the per-move limit (asm.interface.MAX_MOVE)
PRESSURE_FLOOR_KPA = ValidatorSettings().pressure_margin_floor_kpa  # the validator's default floors
TEMPERATURE_FLOOR_C = ValidatorSettings().temperature_margin_floor_c
GRADE_RESOLUTION_MOL_PCT = 0.5  # one analyzer standard deviation: finer grade differences are ties
RATE_RESOLUTION_M3H = 0.05  # throughput differences below this are ties


@dataclass(frozen=True)
class Scored:
    action: Action
    outcome: Outcome
    key: tuple


def _setpoints(doc: SummaryDocument) -> dict[str, float]:
    return {n: v["value"] for n, v in doc.get("controller", {}).get("setpoints", {}).items()}


def _recently_moved(doc: SummaryDocument, now_h: float) -> set[str]:
    """Set-points the summary shows moved within the cooldown (its recent actions)."""
    out = set()
    for a in doc.get("recent_actions", []):
        act = a.get("action", {})
        if now_h - a.get("time_h", -math.inf) < COOLDOWN_H - 1e-9:
            if act.get("kind") == "setpoint":
                out.add(act.get("setpoint"))
            elif act.get("kind") == "procedure":
                out.update(tags.SETPOINTS.names)  # a procedure's stages move several set-points
    return out


def candidates(doc: SummaryDocument, now_h: float, action_set: ActionSet = ActionSet.BASE,
               doubted: tuple[str, ...] = ()) -> list[Action]:
    """The admissible actions other than holding, in a fixed order. In the interface with
    the instrument actions, also the substitution of each loop transmitter the summary's
    instrument health or the shadow (``doubted``, ``Request.doubted``) holds faulty (a
    sound one's substitution changes nothing the shadow can see: its loop reads the same
    value) and the restoration of each substituted one."""
    sp = _setpoints(doc)
    moved = _recently_moved(doc, now_h)
    on = set(doc.get("controller", {}).get("protections_on", []))
    out: list[Action] = []
    for t in tags.SETPOINTS:
        if t.name not in sp or t.name in moved or sp[t.name] is None:
            continue
        seen = {sp[t.name]}
        # the set-point itself may lie half a shown digit from what the summary shows, and
        # the candidate is rounded to 1e-3: a full move is shortened by both, so that it is
        # within the limit from wherever the set-point really is
        reach = MAX_MOVE[t.name] - shown_half_unit(sp[t.name]) - 5e-4
        for f in MOVES:
            move = max(-reach, min(reach, f * MAX_MOVE[t.name]))
            v = round(min(max(sp[t.name] + move, t.range_low), t.range_high), 3)
            if v not in seen and abs(v - sp[t.name]) <= MAX_MOVE[t.name] + 1e-9:
                seen.add(v)
                out.append(SetpointAction(kind="setpoint", setpoint=t.name, value=v))
    for component in ("overrides", "trims"):
        if component not in on:
            out.append(ActivateAction(kind="activate", component=component))
    if not moved:
        out += [ProcedureAction(kind="procedure", procedure=p) for p in Procedure]
    if action_set is ActionSet.INSTRUMENTS:
        out_of_service = doc.get("controller", {}).get("substituted", {})
        for name in dict.fromkeys([*(h["tag"] for h in doc.get("instrument_health", [])), *doubted]):
            if name in SUBSTITUTABLE and name not in out_of_service:
                out.append(SubstituteAction(kind="substitute", tag=name))
        out += [RestoreAction(kind="restore", tag=name) for name in sorted(out_of_service)]
    revert = (doc.get("plan_check") or {}).get("revert_action")  # trajectory mode: exempt from the cooldown
    if revert is not None:
        back = SetpointAction.model_validate(revert)
        if back not in out:
            out.append(back)
    return out


def objective(o: Outcome, action: Action | None, sp: dict[str, float], order_m3h: float) -> tuple:
    """The paper's objective order as a sort key (smaller is better)."""
    trip = (0, 0.0) if o.within_constraints else (1, -(o.time_to_trip_h or 0.0))
    deficit = (max(0.0, PRESSURE_FLOOR_KPA - o.min_margins["reactor_pressure_high"]) / PRESSURE_FLOOR_KPA
               + max(0.0, TEMPERATURE_FLOOR_C - o.min_margins["reactor_temperature_high"]) / TEMPERATURE_FLOOR_C)
    grade = abs(o.pct_g_end - sp["pct_g"]) if math.isfinite(o.pct_g_end) else math.inf
    rate = sp["production_rate"] if action is None else setpoint_changes(action, sp).get(
        "production_rate", sp["production_rate"])  # where the action leaves the production order
    return (*trip, round(deficit, 3), round(grade / GRADE_RESOLUTION_MOL_PCT),
            round(abs(rate - order_m3h) / RATE_RESOLUTION_M3H), 0 if action is None else 1)


class SearchSupervisor:
    """Rolls out every admissible action each invocation and proposes the best. Keeps
    the production order it was first shown (the commanded rate at its first
    invocation): what it restores to after a cut. One instance per episode."""

    def __init__(self, action_set: ActionSet = ActionSet.BASE) -> None:
        self._order_m3h: float | None = None
        self._ranked: list[Scored] = []
        self.action_set = ActionSet(action_set)
        self._proposal = proposal_model(self.action_set)

    def propose(self, request: Request) -> Reply:
        doc = request.summary.document
        diagnosis = _diagnosis(doc)
        if request.rejected and self._ranked:  # the next best that is not the refused one
            self._ranked = self._ranked[1:]
            best = self._ranked[0].action if self._ranked else NoAction(kind="none")
            return Reply(self._proposal(diagnosis=diagnosis, action=best).model_dump_json())
        sp = _setpoints(doc)
        if self._order_m3h is None:
            self._order_m3h = float(doc.get("operating_target", {}).get("production_rate_m3_h", {}).get(
                "commanded", sp["production_rate"]))
        acts: list[Action | None] = [None, *candidates(doc, request.time_h, self.action_set, request.doubted)]
        many = request.what_if_many or (lambda xs: [request.what_if(x) for x in xs])
        outcomes = many(acts)
        scored = sorted((Scored(a if a is not None else NoAction(kind="none"), o,
                                objective(o, a, sp, self._order_m3h)) for a, o in zip(acts, outcomes)),
                        key=lambda s: s.key)
        # holding first among equals (the last key element), then the candidates' fixed order
        hold_key = next(s.key for s in scored if isinstance(s.action, NoAction))
        self._ranked = [s for s in scored if s.key < hold_key]
        best = self._ranked[0].action if self._ranked else NoAction(kind="none")
        return Reply(self._proposal(diagnosis=diagnosis, action=best).model_dump_json())


def _diagnosis(doc: SummaryDocument) -> Diagnosis:
    """The rule table's diagnosis, except that residuals flagged with no alarm - the
    measurement and the model disagree while nothing is in alarm - name a sensor fault."""
    d = diagnose(doc)
    if d is Diagnosis.NONE and doc.get("residuals_over_2_sigma"):
        return Diagnosis.SENSOR_FAULT
    return d
