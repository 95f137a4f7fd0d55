"""The search supervisor: its candidate set is the admissible interface, its pick follows
the paper's objective order, its batched what-if is the single one, and from the true
state it holds a plant that the reference controller alone loses."""

from __future__ import annotations

import numpy as np
import pytest

from asm.interface import MAX_MOVE
from asm.protocol import ShadowContext
from asm.search import MOVES, SearchSupervisor, candidates, objective
from asm.validator import ValidatorState, static_reasons, ValidatorSettings
from asm.interface import Proposal
from estimation.whatif import Outcome
from scenarios.campaign import BENCHMARK_V2
from scenarios.configs import config
from scenarios.episode import run_episode
from scenarios.model import load_suite
from tep_casadi import tags
from tep_casadi.faults import FaultKind, HeldFault, HeldFaults
from tep_casadi.regulatory.actions import ActivateAction, NoAction, ProcedureAction, SetpointAction
from tep_casadi.regulatory.closed_loop import ClosedLoopSimulator

SP = {t.name: t.base_value for t in tags.SETPOINTS}


def _doc(protections=(), recent=()):
    return {"controller": {"setpoints": {n: {"value": v, "unit": ""} for n, v in SP.items()},
                           "protections_on": list(protections)},
            "recent_actions": list(recent)}


def test_every_candidate_passes_the_validators_static_rules_and_the_set_is_the_stated_grid():
    doc = _doc(protections=("overrides",))
    acts = candidates(doc, 5.0)
    settings, state = ValidatorSettings(), ValidatorState()
    for a in acts:
        assert not static_reasons(Proposal(diagnosis="unknown", action=a), settings, state, 5.0, SP,
                                  {"overrides": True, "trims": False}), a
    sp_moves = [a for a in acts if isinstance(a, SetpointAction)]
    assert len(sp_moves) <= len(tags.SETPOINTS) * len(MOVES)
    assert {a.component for a in acts if isinstance(a, ActivateAction)} == {"trims"}
    assert len([a for a in acts if isinstance(a, ProcedureAction)]) == 4
    for a in sp_moves:
        t = tags.SETPOINTS[a.setpoint]
        assert t.range_low <= a.value <= t.range_high and abs(a.value - SP[a.setpoint]) <= MAX_MOVE[a.setpoint] + 1e-9


def test_a_full_move_from_a_set_point_shown_rounded_is_within_the_limit_from_the_set_point_itself():
    """The summary shows four significant digits (a pressure set-point of 2748.125 kPa as
    2748): a full move from what it shows must pass the validator, which measures the move
    from the set-point itself, wherever within the shown digit that lies."""
    from asm.summary import _round, shown_half_unit

    rng = np.random.default_rng(5)
    settings, state = ValidatorSettings(), ValidatorState()
    for _ in range(40):
        true = {t.name: float(rng.uniform(t.range_low + MAX_MOVE[t.name], t.range_high - MAX_MOVE[t.name]))
                for t in tags.SETPOINTS}
        shown = {n: _round(v) for n, v in true.items()}
        assert all(abs(true[n] - shown[n]) <= shown_half_unit(shown[n]) + 1e-12 for n in true)
        doc = {"controller": {"setpoints": {n: {"value": v, "unit": ""} for n, v in shown.items()},
                              "protections_on": []}, "recent_actions": []}
        moves = [a for a in candidates(doc, 5.0) if isinstance(a, SetpointAction)]
        assert {a.setpoint for a in moves} == set(tags.SETPOINTS.names)
        for a in moves:
            assert not static_reasons(Proposal(diagnosis="unknown", action=a), settings, state, 5.0, true,
                                      {"overrides": False, "trims": False}), (a, true[a.setpoint])
            # shortening keeps every move a move: none shrinks below the smallest fraction offered
            assert abs(a.value - shown[a.setpoint]) >= (
                min(abs(f) for f in MOVES) * MAX_MOVE[a.setpoint] - 1e-9)


def test_a_set_point_in_its_cooldown_is_not_a_candidate_nor_is_any_procedure():
    recent = [{"time_h": 4.8, "action": {"kind": "setpoint", "setpoint": "reactor_pressure", "value": 2650.0}}]
    acts = candidates(_doc(recent=recent), 5.0)
    assert not [a for a in acts if isinstance(a, SetpointAction) and a.setpoint == "reactor_pressure"]
    assert not [a for a in acts if isinstance(a, ProcedureAction)]
    assert [a for a in candidates(_doc(recent=recent), 5.4) if isinstance(a, SetpointAction)
            and a.setpoint == "reactor_pressure"]  # after 0.5 h it is one again


def _o(ok=True, t=None, p=200.0, temp=30.0, g=53.7):
    m = {"reactor_pressure_high": p, "reactor_temperature_high": temp}
    return Outcome(ok, t, None if ok else "reactor_pressure_high", m, g)


def test_the_objective_order_is_trip_then_margins_then_grade_then_throughput_and_holding_wins_ties():
    move = SetpointAction(kind="setpoint", setpoint="reactor_pressure", value=2650.0)
    cut = SetpointAction(kind="setpoint", setpoint="production_rate", value=20.0)
    k = lambda o, a=None: objective(o, a, SP, 22.9)  # noqa: E731
    assert k(_o(ok=True, p=1.0)) < k(_o(ok=False, t=5.0, p=300.0))  # no trip beats any margin
    assert k(_o(ok=False, t=5.0)) < k(_o(ok=False, t=2.0))  # a later trip beats an earlier one
    assert k(_o(p=60.0, g=40.0)) < k(_o(p=20.0, g=53.7))  # a margin above its floor beats the grade
    assert k(_o(p=30.0), move) < k(_o(p=10.0))  # a smaller shortfall below the floor wins
    assert k(_o(g=53.7), cut) < k(_o(g=50.0))  # the grade beats throughput
    assert k(_o()) < k(_o(), move)  # equal outcomes: holding
    assert k(_o(), cut) > k(_o())  # a cut below the order costs throughput


def test_the_supervisor_acts_only_when_acting_is_better_and_revises_to_its_next_best():
    class Summary:
        document = _doc()

    hold = _o(p=20.0)
    better = {"reactor_pressure": _o(p=40.0), "production_rate": _o(p=30.0)}

    def many(actions):
        out = []
        for a in actions:
            if isinstance(a, SetpointAction) and a.value < SP[a.setpoint] and a.setpoint in better:
                out.append(better[a.setpoint])
            else:
                out.append(hold)
        return out

    from asm.protocol import Request
    sup = SearchSupervisor()
    req = Request(Summary(), 5.0, lambda a: many([a])[0], what_if_many=many)
    first = Proposal.model_validate_json(sup.propose(req).text).action
    assert isinstance(first, SetpointAction) and first.setpoint == "reactor_pressure" and first.value < 2705.0
    from asm.interface import Reason
    second = Proposal.model_validate_json(sup.propose(Request(Summary(), 5.0, req.what_if, (Reason("x", "y", "z"),),
                                                              what_if_many=many)).text).action
    assert second != first and isinstance(second, SetpointAction)
    flat = SearchSupervisor()
    r = flat.propose(Request(Summary(), 5.0, lambda a: hold, what_if_many=lambda xs: [hold] * len(xs)))
    assert isinstance(Proposal.model_validate_json(r.text).action, NoAction)


def test_the_batched_what_if_with_held_faults_is_the_single_one_bit_for_bit():
    sim = ClosedLoopSimulator(horizon_h=2.0)
    sim.run(20)
    faults = HeldFaults((HeldFault(FaultKind.SENSOR_DRIFT, "reactor_pressure", -20.0, -30.0),
                         HeldFault(FaultKind.VALVE_STUCK, "purge_valve", float(sim.state.x[tags.VALVE_STATES][5]))))
    ctx = ShadowContext(sim.state, sim.controller.copy(), sim.setpoints.copy(), None, ValidatorState(),
                        {"trims": False, "overrides": False}, sim.time_h, faults=faults)
    acts = [None, ActivateAction(kind="activate", component="overrides"),
            SetpointAction(kind="setpoint", setpoint="reactor_pressure", value=2650.0),
            ProcedureAction(kind="procedure", procedure="staged_cut_25")]
    single = [ctx.predictor(1.0)(a) for a in acts]
    batch = ctx.batch_predictor(1.0)(acts)
    assert single == batch
    plain = ShadowContext(sim.state, sim.controller.copy(), sim.setpoints.copy(), None, ValidatorState(),
                          {"trims": False, "overrides": False}, sim.time_h)
    assert plain.predictor(1.0)(None) != single[0]  # the held faults change the prediction
    assert np.isfinite(single[0].min_margins["reactor_pressure_high"])


@pytest.mark.slow
def test_from_the_true_state_it_holds_a_biased_pressure_transmitter_that_trips_the_reference():
    suite = load_suite(BENCHMARK_V2)
    sc = next(s for s in suite.scenarios if any(f.kind is FaultKind.SENSOR_BIAS and f.clear_h is None
                                                for f in s.faults) and not s.disturbances)
    ref = run_episode(sc, 1, config("reference"), horizon_h=16.0)
    oracle = run_episode(sc, 1, config("search-oracle"), horizon_h=16.0)
    assert ref.trip and ref.trip_reason == "reactor_pressure_high"
    assert oracle.success and oracle.accepted_actions >= 1
