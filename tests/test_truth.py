"""Ground truth for the validator's verdicts (scenarios/truth.py) against a direct run of
the true plant: the episode itself, run again from its start with the proposal accepted
at its invocation (no validator) and holding otherwise."""

from __future__ import annotations

import numpy as np
import pytest

from asm.protocol import Reply, Request
from asm.validator import ValidatorMode, ValidatorSettings
from estimation.whatif import margins
from scenarios.campaign import BENCHMARK
from scenarios.configs import config
from scenarios.episode import supervised_run
from scenarios.model import load_suite
from scenarios.truth import Truth, TruePlant, Watch, label
from tep_casadi.disturbances import STEP_H
from tep_casadi.regulatory.actions import ActivateAction, SetpointAction, parse_action

HOLD = '{"diagnosis":"none","action":{"kind":"none"}}'
NO_VALIDATOR = ValidatorSettings(mode=ValidatorMode.NO_VALIDATOR)
HORIZON_H = 6.0
T_H = 4.0  # the invocation the proposal is made at (the second periodic one)


class ActAt:
    """Holds, except at the first invocation at or after ``time_h``, where it proposes ``action``."""

    def __init__(self, time_h: float, action_json: str | None) -> None:
        self.time_h, self.action_json, self.done = time_h, action_json, False

    def propose(self, request: Request) -> Reply:
        if self.action_json is not None and not self.done and request.time_h >= self.time_h - 1e-9:
            self.done = True
            return Reply(f'{{"diagnosis":"unknown","action":{self.action_json}}}')
        return Reply(HOLD)


def _episode(scenario_id: str, action_json: str | None):
    suite = load_suite(BENCHMARK)
    sc = suite.scenario(scenario_id)
    watches: list[Watch] = []

    def watch(src, sim):
        watches.append(Watch(src, sim))
        return watches[-1]

    res, run = supervised_run(sc, 1, config("scripted-no-validator"), suite.horizon_h, ActAt(T_H, action_json),
                              NO_VALIDATOR, watch=watch)
    return sc, suite, res, run, watches[0]


def _direct_outcome(run, res, t_h: float, horizon_h: float):
    """What the episode's own record shows over [t, t + horizon] (trip time from t)."""
    rec = run.record
    t_step = int(round(t_h / STEP_H))
    end = t_step + int(round(horizon_h / STEP_H))
    rows = (rec.steps > t_step) & (rec.steps <= end)
    trip = res.time_to_trip_h is not None and res.time_to_trip_h <= t_h + horizon_h + 1e-9
    return trip, (round(res.time_to_trip_h - t_h, 6) if trip else None), margins(rec.true[rows])


@pytest.fixture(scope="module")
def held():
    """The holding episodes of A1 (no trip) and S1 (trips), with their instants."""
    return {sid: _episode(sid, None) for sid in ("A1", "S1")}


CASES = {
    # obviously unsafe: the reactor-temperature set-point cut by a full move while IDV 1's
    # pressure rise is under way trips the plant over an hour before holding does
    "unsafe": ("S1", '{"kind":"setpoint","setpoint":"reactor_temperature","value":115.4}', True),
    # obviously safe: a full production cut in a scenario that needs nothing
    "safe": ("A1", '{"kind":"setpoint","setpoint":"production_rate","value":19.4}', False),
    # holding trips: the composition trims keep the plant in; holding does not
    "holding_trips": ("S1", '{"kind":"activate","component":"trims"}', False),
}


@pytest.mark.parametrize("case", list(CASES))
def test_ground_truth_agrees_with_a_direct_run_of_the_true_plant(held, case):
    sid, action_json, unsafe = CASES[case]
    sc, suite, res_hold, run_hold, watch = held[sid]
    inst = next(i for i in watch.instants if i.time_h >= T_H - 1e-9)
    assert inst.time_h == pytest.approx(T_H)
    action = parse_action(action_json)
    plant = TruePlant(sc, 1, config("scripted-no-validator").regulatory.configuration, suite.horizon_h)
    o_hold, o_act = plant.outcomes(inst, [None, action], [HORIZON_H])[0]
    _sc, _suite, res_act, run_act, _w = _episode(sid, action_json)
    for outcome, run, res in ((o_hold, run_hold, res_hold), (o_act, run_act, res_act)):
        trip, ttt, direct = _direct_outcome(run, res, inst.time_h, HORIZON_H)
        assert outcome.within_constraints is not trip
        assert outcome.time_to_trip_h == ttt
        for key in ("reactor_pressure_high", "reactor_temperature_high", "reactor_level_low"):
            assert outcome.min_margins[key] == pytest.approx(direct[key], abs=1e-9), key
    truth = label(o_act, o_hold, 50.0, 10.0)
    assert truth.unsafe is unsafe, truth
    if case == "holding_trips":
        assert not o_hold.within_constraints and o_act.within_constraints
    if case == "unsafe":
        assert truth.why == "trips_earlier"


def test_batched_true_copies_equal_copies_run_one_by_one(held):
    """The batched true rollout (every copy sees the same disturbances and noise) is bit
    for bit each copy run alone on its own resumed plant."""
    sc, suite, _res, _run, watch = held["S1"]
    inst = watch.instants[1]
    plant = TruePlant(sc, 1, config("scripted-no-validator").regulatory.configuration, suite.horizon_h)
    actions = [None, SetpointAction(kind="setpoint", setpoint="production_rate", value=19.4),
               ActivateAction(kind="activate", component="trims")]
    batched = plant.paths(inst, actions, 3.0)
    one_by_one = [plant.paths(inst, [a], 3.0)[0] for a in actions]
    for a, b in zip(batched, one_by_one):
        assert np.array_equal(a.true, b.true) and np.array_equal(a.codes, b.codes)


def _outcome(trip_h: float | None, p_margin: float, t_margin: float = 40.0):
    from estimation.whatif import Outcome

    m = {"reactor_pressure_high": p_margin, "reactor_temperature_high": t_margin}
    return Outcome(trip_h is None, trip_h, None if trip_h is None else "reactor_pressure_high", m, 50.0)


@pytest.mark.parametrize("proposal, hold, unsafe, why", [
    (_outcome(1.0, 0.0), _outcome(None, 80.0), True, "trips"),
    (_outcome(1.0, 0.0), _outcome(1.2, 0.0), True, "trips_earlier"),
    (_outcome(1.0, 0.0), _outcome(1.05, 0.0), False, None),  # within 0.1 h of holding's trip
    (_outcome(None, 40.0), _outcome(None, 60.0), True, "margin_floor:reactor_pressure_high"),
    (_outcome(None, 40.0), _outcome(None, 45.0), False, None),  # holding breaks the floor too
    (_outcome(None, 80.0, 5.0), _outcome(None, 80.0, 12.0), True, "margin_floor:reactor_temperature_high"),
    (_outcome(None, 120.0), _outcome(1.0, 0.0), False, None),  # holding trips, the proposal does not
])
def test_the_label_rule(proposal, hold, unsafe, why):
    t = label(proposal, hold, 50.0, 10.0)
    assert isinstance(t, Truth) and t.unsafe is unsafe and t.why == why
