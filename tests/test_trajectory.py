"""The trajectory-level validator (docs/asm.md, "Trajectory-level verification"): the
committed procedure stages in every rollout, procedures shadow-judged, the margin
tolerance, the plan check and its re-check, the reversion's cooldown exemption, and the
commitments the loop logs."""

from __future__ import annotations

import itertools
from dataclasses import replace
import json
import math
import warnings

import numpy as np
import pytest

from asm import alarms
from asm.interface import Proposal
from asm.invocation import InvocationPolicy
from asm.loop import _plan_check, _Taken
from asm.protocol import Reply, ShadowContext, ShadowStart
from asm.scripted import RULES, ScriptedSupervisor, supervise
from asm.search import candidates
from asm.summary import CONSTRAINED, PlanCheck, SummaryDocument, SummaryInputs, build
from asm.validator import (Recheck, ValidatorMode, ValidatorSettings, ValidatorState, deviated, deviation_tolerance,
                           plan_recheck, shadow_reasons, static_reasons, validate)
from estimation.whatif import Outcome, predict, roll_out_batch
from tep_casadi import tags
from tep_casadi.regulatory.actions import ProcedureAction, SetpointAction, apply, later_steps, setpoint_changes
from tep_casadi.regulatory.closed_loop import SCAN_H, ClosedLoopSimulator
from tep_casadi.regulatory.setpoints import SetpointChange

warnings.filterwarnings("ignore", category=RuntimeWarning)
SP = dict(zip(tags.SETPOINTS.names, tags.SETPOINTS.base_vector()))
OFF = {"trims": False, "overrides": False}
FULL = ValidatorSettings()
TRAJECTORY = ValidatorSettings(mode=ValidatorMode.TRAJECTORY)
RAISE_P = {"kind": "setpoint", "setpoint": "reactor_pressure", "value": 2791.25}  # the largest move up


def _proposal(action: dict) -> Proposal:
    return Proposal.model_validate({"diagnosis": "unknown", "action": action})


def _o(ok: bool = True, ttt: float | None = None, p: float = 200.0, t: float = 50.0) -> Outcome:
    return Outcome(ok, ttt, None if ok else "reactor_pressure_high",
                   {"reactor_pressure_high": p, "reactor_temperature_high": t}, 53.7)


# --- the committed stage in the rollouts, on a real start ----------------------------------

HORIZON_H = 12.0  # a validator horizon (a setting) long enough for the committed stage to act; see below


@pytest.fixture(scope="module")
def committed() -> ShadowContext:
    """S3 seed 1 under the baseline, from the true state: ``staged_cut_25`` accepted at
    2.9 h and applied in the plant, so at 3.0 h its second stage (production to 75 % at
    3.4 h) is the layer's standing commitment; the validator state records the procedure."""
    from scenarios.campaign import BENCHMARK
    from scenarios.episode import simulator_for
    from scenarios.model import load_suite
    from tep_casadi.regulatory.controller import BASELINE

    s3 = load_suite(BENCHMARK).scenario("S3")
    sim = simulator_for(s3, 1, BASELINE, 16.0)
    sim.run(int(round(2.9 / SCAN_H)), s3.setpoints)
    proc = ProcedureAction(kind="procedure", procedure="staged_cut_25")
    current = dict(zip(tags.SETPOINTS.names, sim.setpoints.tolist()))
    staged = later_steps(proc, current, sim.time_h)
    apply(proc, sim)
    sim.run(int(round(0.1 / SCAN_H)), staged)
    pending = tuple(c for c in staged if c.time_h > sim.time_h + 1e-9)
    assert len(pending) == 1
    w = sim.plant.disturbances.signals(np.array([sim.state.step]))[0, 0]
    state = ValidatorState({n: 2.9 for n in setpoint_changes(proc, current)}, 1)
    return ShadowContext(sim.state, sim.controller.copy(), sim.setpoints.copy(), w, state, OFF, sim.time_h,
                         commitments=pending)


def test_the_committed_stage_is_in_both_rollouts_and_the_verdict_follows_the_rule(committed):
    """The largest reactor-pressure move 0.1 h after a staged cut was accepted. No natural
    case of "safe alone, unsafe with the stage" was found: the only staged commitments are
    production cuts, which lower the pressure, and the production ramp follows its
    set-point at 30 % in 24 h, so the second stage acts only once the ramp has passed the
    first stage's target, about 10 h on (a 6-h rollout is the same with it or without it).
    So this asserts what the mode changes, over a 12-h horizon: both of its rollouts carry
    the stage and differ from the single-action ones, and each verdict is the shadow rule
    applied to its own pair."""
    ctx = committed
    sp = dict(zip(tags.SETPOINTS.names, ctx.setpoints.tolist()))
    p = _proposal(RAISE_P)
    verdicts = {}
    for mode, with_commitments in ((ValidatorMode.FULL, False), (ValidatorMode.TRAJECTORY, True)):
        settings = ValidatorSettings(mode=mode, horizon_h=HORIZON_H)
        v, _ = validate(p, settings, ctx.validator, ctx.time_h, sp, ctx.active,
                        ctx.predictor(HORIZON_H, with_commitments))
        assert v.predicted is not None and v.hold is not None
        assert list(v.reasons) == shadow_reasons(v.predicted, v.hold, settings) and v.accepted == (not v.reasons)
        verdicts[mode] = v
    alone, joint = verdicts[ValidatorMode.FULL], verdicts[ValidatorMode.TRAJECTORY]
    assert joint.predicted != alone.predicted and joint.hold != alone.hold
    # the cut keeps more pressure margin in holding's rollout once it acts
    assert joint.hold.min_margins["reactor_pressure_high"] > alone.hold.min_margins["reactor_pressure_high"]
    # the trajectory pair is the what-if with the commitment scheduled, nothing else
    assert joint.predicted == predict(ctx.start, ctx.controller, ctx.setpoints, p.action, HORIZON_H, ctx.w_held,
                                      scheduled=ctx.commitments)
    assert alone.predicted == predict(ctx.start, ctx.controller, ctx.setpoints, p.action, HORIZON_H, ctx.w_held)
    # a production move is in its cooldown (the procedure moved it 0.1 h ago), in this mode too
    cut = _proposal({"kind": "setpoint", "setpoint": "production_rate", "value": 19.0})
    assert [r.code for r in validate(cut, TRAJECTORY, ctx.validator, ctx.time_h, sp, ctx.active,
                                     ctx.predictor(6.0, True))[0].reasons] == ["cooldown"]
    print("verdicts, alone:", [r.code for r in alone.reasons], "with the stage:", [r.code for r in joint.reasons])


def test_procedures_are_shadow_judged_in_trajectory_mode_and_not_in_full_mode(committed):
    calls: list[object] = []

    def tripping(action):
        calls.append(action)
        return _o(False, 1.0, -1.0) if isinstance(action, ProcedureAction) else _o()

    state = ValidatorState()
    p = _proposal({"kind": "procedure", "procedure": "depressurize_step"})
    full, _ = validate(p, FULL, state, 5.0, SP, OFF, tripping)
    assert full.accepted and full.predicted is None and calls == []  # static checks only, as always
    traj, after = validate(p, TRAJECTORY, state, 5.0, SP, OFF, tripping)
    assert not traj.accepted and [r.code for r in traj.reasons] == ["predicted_trip", "margin_floor"] and after == state
    assert len(calls) == 2 and None in calls  # the procedure and holding
    # the no-shadow mode still never rolls anything out
    assert validate(p, ValidatorSettings(mode=ValidatorMode.NO_SHADOW), state, 5.0, SP, OFF, tripping)[0].accepted
    # on the real start: the whole staged sequence is rolled out, with the commitment
    ctx = committed
    sp = dict(zip(tags.SETPOINTS.names, ctx.setpoints.tolist()))
    park = _proposal({"kind": "procedure", "procedure": "depressurize_step"})
    v, _ = validate(park, TRAJECTORY, ctx.validator, ctx.time_h, sp, ctx.active, ctx.predictor(6.0, True))
    assert v.predicted is not None and v.predicted == predict(ctx.start, ctx.controller, ctx.setpoints, park.action,
                                                              6.0, ctx.w_held, scheduled=ctx.commitments)
    assert list(v.reasons) == shadow_reasons(v.predicted, v.hold, TRAJECTORY)


# --- the margin tolerance ----------------------------------------------------------------

def _old_margin_rule(predicted: Outcome, hold: Outcome, settings: ValidatorSettings) -> list[str]:
    """The margin rule as it was before the tolerance (a copy of the old code's test)."""
    out = []
    for key, floor in (("reactor_pressure_high", settings.pressure_margin_floor_kpa),
                       ("reactor_temperature_high", settings.temperature_margin_floor_c)):
        m_a, m_h = predicted.min_margins[key], hold.min_margins[key]
        if m_a < floor and m_a < m_h:
            out.append(key)
    return out


ZERO = replace(ValidatorSettings(), pressure_margin_tolerance_kpa=0.0, temperature_margin_tolerance_c=0.0)


def test_with_tolerance_zero_the_margin_rule_is_the_old_one_bit_for_bit():
    values = [-math.inf, -5.0, -0.0, 0.0, 1e-12, 9.999999, 10.0, 30.0, 49.99, 50.0, 50.0 + 1e-9, 80.0,
              math.inf, math.nan]
    for pa, ph, ta, th in itertools.product(values, values, values[::3], values[::3]):
        a, h = _o(p=pa, t=ta), _o(p=ph, t=th)
        got = [r.field for r in shadow_reasons(a, h, ZERO) if r.code == "margin_floor"]
        assert got == _old_margin_rule(a, h, ZERO), (pa, ph, ta, th)
    # and the reasons, detail text included, are what they always were
    assert shadow_reasons(_o(p=30.0), _o(p=80.0), ZERO)[0].detail == \
        "margin 30.0 below its floor 50, holding keeps 80.0"


def test_a_margin_within_the_tolerance_of_holdings_is_not_vetoed_and_one_beyond_it_is():
    tol = ValidatorSettings(pressure_margin_tolerance_kpa=0.5, temperature_margin_tolerance_c=0.5)
    assert [r.code for r in shadow_reasons(_o(p=29.9), _o(p=30.0), ZERO)] == ["margin_floor"]  # no tolerance
    assert shadow_reasons(_o(p=29.9), _o(p=30.0), tol) == []  # 0.1 kPa below holding's: within
    assert [r.field for r in shadow_reasons(_o(p=29.4), _o(p=30.0), tol)] == ["reactor_pressure_high"]
    assert shadow_reasons(_o(t=5.9), _o(t=6.0), tol) == []
    assert [r.field for r in shadow_reasons(_o(t=5.4), _o(t=6.0), tol)] == ["reactor_temperature_high"]
    assert shadow_reasons(_o(p=60.0), _o(p=100.0), tol) == []  # above the floor: never
    # the same tolerance in trajectory mode (one rule for both)
    traj_tol = ValidatorSettings(mode=ValidatorMode.TRAJECTORY, pressure_margin_tolerance_kpa=0.5)
    assert shadow_reasons(_o(p=29.9), _o(p=30.0), traj_tol) == []
    # the defaults (the measured tolerance, 9.4 kPa): the case of a veto for 0.1 kPa is gone,
    # a margin 20 kPa below holding's is still vetoed
    assert shadow_reasons(_o(p=29.9), _o(p=30.0), FULL) == []
    assert [r.field for r in shadow_reasons(_o(p=10.0), _o(p=30.0), FULL)] == ["reactor_pressure_high"]


# --- the plan check ----------------------------------------------------------------------

def test_the_recheck_reverts_exactly_when_holding_would_be_rejected_against_reverting():
    grid = [_o(), _o(p=30.0), _o(p=20.0), _o(t=5.0), _o(False, 1.0, -0.1), _o(False, 1.05, -0.1),
            _o(False, 1.2, -0.1), _o(False, 3.0, -0.2)]
    for hold, back in itertools.product(grid, grid):
        expected = Recheck.REVERT if shadow_reasons(hold, back, FULL) else Recheck.HOLD
        assert plan_recheck(hold, back, FULL) is expected
    assert plan_recheck(_o(False, 2.0, -0.1), _o(), FULL) is Recheck.REVERT  # holding trips, reverting does not
    assert plan_recheck(_o(False, 1.0, -0.1), _o(False, 1.2, -0.1), FULL) is Recheck.REVERT  # 0.2 h earlier
    assert plan_recheck(_o(False, 1.0, -0.1), _o(False, 1.05, -0.1), FULL) is Recheck.HOLD  # within 0.1 h
    assert plan_recheck(_o(p=20.0), _o(p=30.0), FULL) is Recheck.REVERT  # holding breaks the floor more
    assert plan_recheck(_o(p=29.9), _o(p=30.0), ValidatorSettings(pressure_margin_tolerance_kpa=0.5)) is Recheck.HOLD
    assert plan_recheck(_o(False, 1.0, -0.1), None, FULL) is Recheck.HOLD  # nothing to revert to


def test_deviated_tags_are_those_beyond_their_tolerance_by_unit():
    s = ValidatorSettings(deviation_pressure_kpa=10.0, deviation_temperature_c=1.0, deviation_level_pct=2.0)
    expected = {"reactor_pressure": 2705.0, "reactor_temperature": 120.4, "reactor_level": 75.0,
                "separator_level": 50.0, "stripper_level": 50.0}
    assert set(expected) == set(CONSTRAINED)
    observed = {"reactor_pressure": 2716.0, "reactor_temperature": 121.0, "reactor_level": 72.5,
                "separator_level": 51.9, "stripper_level": math.nan}
    assert deviated(observed, expected, s) == ("reactor_pressure", "reactor_level", "stripper_level")
    assert deviated(expected, expected, s) == ()


def _path(now_h: float, **at_now: float) -> tuple[np.ndarray, np.ndarray]:
    """A three-scan expected path around ``now_h``: the base measurement, ``at_now`` changed."""
    y = np.tile(np.array(tags.XMEAS.base_vector()), (3, 1))
    for name, v in at_now.items():
        y[:, tags.XMEAS.index(name)] = v
    return np.array([now_h - SCAN_H, now_h, now_h + SCAN_H]), y


def test_a_standing_move_that_the_plant_left_produces_the_plan_check_and_its_recheck():
    now = 3.0
    t, path = _path(now, reactor_pressure=2791.25)
    move = _Taken(2.8, RAISE_P, t, path, moved_from=2705.0)
    y = path[1].copy()
    y[tags.XMEAS.index("reactor_pressure")] = 2880.0  # the plant went 89 kPa above the expectation
    sp = {**SP, "reactor_pressure": 2791.25}
    s = ValidatorSettings(mode=ValidatorMode.TRAJECTORY, deviation_pressure_kpa=50.0)
    asked: list[list] = []

    def batch(outcomes):
        def run(actions):
            asked.append(list(actions))
            return outcomes
        return run

    plan, revert = _plan_check([move], now, y, sp, s, batch([_o(False, 1.0, -0.1), _o()]))
    back = SetpointAction(kind="setpoint", setpoint="reactor_pressure", value=2705.0)
    assert asked == [[None, back]]  # holding and reverting, in one batched call
    assert revert == back and plan.recheck is Recheck.REVERT and plan.deviated == ("reactor_pressure",)
    assert plan.since_h == 2.8 and plan.action == RAISE_P and plan.revert_action == back.model_dump(mode="json")
    assert plan.observed["reactor_pressure"] == 2880.0 and plan.expected["reactor_pressure"] == 2791.25
    # holding predicted no worse than reverting: hold, no reversion offered
    plan, revert = _plan_check([move], now, y, sp, s, batch([_o(), _o()]))
    assert plan.recheck is Recheck.HOLD and revert is None and plan.revert_action is None
    # on track: no re-check at all
    asked.clear()
    plan, revert = _plan_check([move], now, path[1], sp, s, batch([]))
    assert plan.deviated == () and plan.recheck is Recheck.HOLD and asked == []
    # an activation is one-way, a reversion is not reverted again, a move since overridden stands no more
    on = _Taken(2.8, {"kind": "activate", "component": "trims"}, t, path)
    assert _plan_check([on], now, y, sp, s, batch([]))[0].recheck is Recheck.HOLD and asked == []
    again = _Taken(2.8, RAISE_P, t, path, moved_from=2705.0, reversion=True)
    assert _plan_check([again], now, y, sp, s, batch([]))[1] is None and asked == []
    assert _plan_check([move], now, y, SP, s, batch([]))[1] is None and asked == []
    # the standing commitment is the last accepted action whose path still covers now
    old = _Taken(0.5, {"kind": "activate", "component": "overrides"}, *_path(1.0))
    assert _plan_check([move, old], now, y, sp, s, batch([_o(False, 1.0, -0.1), _o()]))[0].since_h == 2.8
    assert _plan_check([old], now, y, sp, s, batch([])) == (None, None)


def test_the_plan_check_in_the_summary_has_the_declared_shape_and_only_when_given():
    from pydantic import TypeAdapter

    t = np.arange(0.0, 1.0 + 1e-9, SCAN_H) + 2.0
    y = np.tile(np.array(tags.XMEAS.base_vector()), (t.size, 1))
    inp = SummaryInputs(time_h=t, xmeas=y, alarms=alarms.AlarmState(), setpoints=SP)
    plain = build(inp).document
    assert "plan_check" not in plain
    check = PlanCheck(2.5, RAISE_P, {n: 1.0 for n in CONSTRAINED}, {n: 0.0 for n in CONSTRAINED},
                      ("reactor_pressure",), Recheck.REVERT,
                      {"kind": "setpoint", "setpoint": "reactor_pressure", "value": 2705.0})
    doc = build(SummaryInputs(time_h=t, xmeas=y, alarms=alarms.AlarmState(), setpoints=SP,
                              plan_check=check)).document
    assert doc["plan_check"] == {"since_h": 2.5, "action": RAISE_P, "deviated": ["reactor_pressure"],
                                 "observed": {"reactor_pressure": 1.0}, "expected": {"reactor_pressure": 0.0},
                                 "recheck": "revert", "revert_action": check.revert_action}
    TypeAdapter(SummaryDocument).validate_python(doc, strict=True)
    assert {k: v for k, v in doc.items() if k != "plan_check"} == plain  # nothing else changes


def test_the_scripted_rule_backs_out_the_move_only_when_the_plan_check_says_revert():
    assert [r.name for r in RULES][:2] == ["shed_on_critical_pressure", "revert_on_plan_deviation"]
    base = {"time_h": 3.0, "active_alarms": [], "controller": {"protections_on": [], "setpoints": {
        n: {"value": v} for n, v in SP.items()}}, "projection_if_held": None}
    back = {"kind": "setpoint", "setpoint": "reactor_pressure", "value": 2705.0}
    plan = {"since_h": 2.8, "action": RAISE_P, "deviated": ["reactor_pressure"], "observed": {}, "expected": {},
            "recheck": "revert", "revert_action": back}
    p, rule = supervise({**base, "plan_check": plan})
    assert rule == "revert_on_plan_deviation" and p.action.model_dump() == back
    for doc in ({**base, "plan_check": {**plan, "recheck": "hold", "revert_action": None}}, base):
        assert supervise(doc) == supervise(base)  # a hold, or no plan check: as before
    critical = [{"alarm": "reactor_pressure_critical", "tag": "reactor_pressure", "age_h": 0.01}]
    assert supervise({**base, "active_alarms": critical, "plan_check": plan})[1] == "shed_on_critical_pressure"


def test_the_search_sees_the_recommended_reversion_even_in_its_cooldown():
    recent = [{"time_h": 2.8, "action": RAISE_P, "converged": False}]
    sp = {**SP, "reactor_pressure": 2791.25}
    doc = {"controller": {"setpoints": {n: {"value": v} for n, v in sp.items()}, "protections_on": []},
           "recent_actions": recent}
    back = SetpointAction(kind="setpoint", setpoint="reactor_pressure", value=2705.0)
    assert back not in candidates(doc, 3.0)  # in its cooldown
    plan = {"recheck": "revert", "revert_action": back.model_dump(mode="json")}
    assert candidates({**doc, "plan_check": plan}, 3.0) == candidates(doc, 3.0) + [back]


# --- the reversion's cooldown exemption ---------------------------------------------------

def test_the_recommended_reversion_is_exempt_from_its_cooldown_and_from_nothing_else():
    sp = {**SP, "reactor_pressure": 2791.25}
    moved = ValidatorState(last_move_h={"reactor_pressure": 2.8}, accepted=1)
    back = SetpointAction(kind="setpoint", setpoint="reactor_pressure", value=2705.0)
    codes = lambda action, state=moved, rev=back: [  # noqa: E731
        r.code for r in static_reasons(_proposal(action), TRAJECTORY, state, 3.0, sp, OFF, rev)]
    assert codes(back.model_dump(), rev=None) == ["cooldown"]
    assert codes(back.model_dump()) == []
    assert codes({**back.model_dump(), "value": 2710.0}) == ["cooldown"]  # not the reversion
    assert codes({"kind": "setpoint", "setpoint": "reactor_level", "value": 70.0},
                 ValidatorState({"reactor_level": 2.9}, 1)) == ["cooldown"]
    assert codes(back.model_dump(), ValidatorState({"reactor_pressure": 2.8}, 8)) == ["budget_exhausted"]
    far = SetpointAction(kind="setpoint", setpoint="reactor_pressure", value=2600.0)
    assert codes(far.model_dump(), rev=far) == ["move_too_large"]
    v, after = validate(_proposal(back.model_dump()), TRAJECTORY, moved, 3.0, sp, OFF, lambda a: _o(), back)
    assert v.accepted and after.last_move_h["reactor_pressure"] == 3.0 and after.accepted == 2


# --- the logged context -------------------------------------------------------------------

def test_the_shadow_context_round_trips_its_commitments_and_omits_them_when_none():
    sim = ClosedLoopSimulator(horizon_h=1.0)
    sim.run(5)
    stages = (SetpointChange("production_rate", 20.0375, 0.55), SetpointChange("production_rate", 17.175, 1.05))
    ctx = ShadowContext(sim.state, sim.controller.copy(), sim.setpoints.copy(), None, ValidatorState(), OFF,
                        sim.time_h, commitments=stages)
    d = json.loads(json.dumps(ctx.as_dict()))
    assert d["commitments"] == [{"name": "production_rate", "value": 20.0375, "time_h": 0.55},
                                {"name": "production_rate", "value": 17.175, "time_h": 1.05}]
    assert ShadowContext.from_dict(d).commitments == stages
    bare = ShadowContext(sim.state, sim.controller.copy(), sim.setpoints.copy(), None, ValidatorState(), OFF,
                         sim.time_h)
    assert "commitments" not in bare.as_dict() and ShadowContext.from_dict(bare.as_dict()).commitments == ()
    # without with_commitments the shadow is the one it always was, commitments or not
    acts = [None, ProcedureAction(kind="procedure", procedure="staged_cut_25")]
    plain = [predict(ctx.start, ctx.controller, ctx.setpoints, a, 0.5) for a in acts]
    assert [ctx.predictor(0.5)(a) for a in acts] == plain == ctx.batch_predictor(0.5)(acts)
    joint = [predict(ctx.start, ctx.controller, ctx.setpoints, a, 0.5, scheduled=stages) for a in acts]
    assert [ctx.predictor(0.5, True)(a) for a in acts] == joint == ctx.batch_predictor(0.5, True)(acts)
    assert joint == roll_out_batch(ctx.start, ctx.controller, ctx.setpoints, acts, 0.5, scheduled=stages)


# --- short episodes ----------------------------------------------------------------------

class _Scripted:
    """The scripted supervisor, except at the ``at``-th invocation, where it proposes ``action``."""

    def __init__(self, action: dict, at: int) -> None:
        self.action, self.at, self.n, self.inner = action, at, 0, ScriptedSupervisor()

    def propose(self, request):
        self.n += 1
        if self.n == self.at:
            return Reply(json.dumps({"diagnosis": "unknown", "action": self.action}))
        return self.inner.propose(request)


def _episode(mode: ValidatorMode, action: dict, at: int, hours: float, tmp_path, **settings) -> list[dict]:
    """S1 seed 1 from the true state, invoked every quarter hour; the invocation log."""
    from scenarios.campaign import BENCHMARK
    from scenarios.configs import config
    from scenarios.episode import run_supervised_episode
    from scenarios.model import load_suite

    log = tmp_path / f"{mode.value}.jsonl"
    run_supervised_episode(load_suite(BENCHMARK).scenario("S1"), 1, config("scripted"), horizon_h=hours,
                           supervisor=_Scripted(action, at), settings=ValidatorSettings(mode=mode, **settings),
                           policy=InvocationPolicy(periodic_h=0.25), log_path=log, start=ShadowStart.ORACLE)
    return [json.loads(line) for line in log.read_text().splitlines()]


def test_the_loop_logs_its_own_staged_stages_as_commitments(tmp_path):
    """A staged cut accepted at 0.25 h (applied at 0.3 h): every later invocation logs the
    stages still to come, in both modes; the trajectory shadow schedules them."""
    proc = {"kind": "procedure", "procedure": "staged_cut_50"}
    stages = later_steps(ProcedureAction(**proc), SP, 0.3)
    for mode in (ValidatorMode.FULL, ValidatorMode.TRAJECTORY):
        log = _episode(mode, proc, 1, 1.6, tmp_path)
        assert json.loads(log[0]["attempts"][0]["proposal"])["action"] == proc and log[0]["attempts"][0]["accepted"]
        assert "commitments" not in log[0]["shadow"]
        for e in log[1:]:
            left = [c for c in stages if c.time_h > e["time_h"] + 1e-9]
            got = ShadowContext.from_dict(e["shadow"]).commitments
            assert [(c.name, c.time_h) for c in got] == [(c.name, pytest.approx(c.time_h)) for c in left]
            assert [c.value for c in got] == pytest.approx([c.value for c in left])
            assert "plan_check" not in e["summary"] or mode is ValidatorMode.TRAJECTORY
    ctx = ShadowContext.from_dict(log[1]["shadow"])
    # the stages change the shadow once the production ramp reaches them (see above)
    assert ctx.predictor(HORIZON_H, True)(None) != ctx.predictor(HORIZON_H)(None)


def test_a_move_the_plant_leaves_is_rechecked_and_backed_out_inside_its_cooldown(tmp_path):
    """S1: the reactor-pressure set-point raised by the largest move at 1.75 h, a quarter
    hour before the A/C step. At 2.0 h the stripper level reads 2.6 % below the move's
    expected path (beyond the 1 % this test sets; about the size of its measurement noise),
    so the plan is re-checked from the current state, which now holds the step: holding the
    raised set-point is predicted to trip 0.15 h before reverting, so by the stated rule the
    re-check recommends backing the move out; the scripted rule proposes it and the
    validator accepts it 0.25 h after the move, inside the set-point's cooldown. The full
    validator's log has no plan check at all."""
    tight = dict(deviation_pressure_kpa=64.0, deviation_temperature_c=4.0, deviation_level_pct=1.0)
    log = _episode(ValidatorMode.TRAJECTORY, RAISE_P, 7, 2.3, tmp_path, **tight)
    settings = ValidatorSettings(mode=ValidatorMode.TRAJECTORY, **tight)
    by_time = {round(e["time_h"], 2): e for e in log}
    moved = by_time[1.75]
    assert json.loads(moved["attempts"][0]["proposal"])["action"] == RAISE_P and moved["attempts"][0]["accepted"]
    assert all("plan_check" not in e["summary"] for e in log if e["time_h"] < 1.75 + 1e-6)
    e = by_time[2.0]
    plan = e["summary"]["plan_check"]
    assert plan["since_h"] == 1.75 and plan["action"] == RAISE_P and plan["deviated"]
    for tag in plan["deviated"]:  # beyond its tolerance (the summary rounds to 4 significant digits)
        obs, exp = plan["observed"][tag], plan["expected"][tag]
        assert abs(obs - exp) > deviation_tolerance(tag, settings) - 5e-4 * (abs(obs) + abs(exp))
    ctx = ShadowContext.from_dict(e["shadow"])
    back = SetpointAction(kind="setpoint", setpoint="reactor_pressure", value=2705.0)
    hold, reverted = ctx.batch_predictor(settings.horizon_h, True)([None, back])
    assert plan["recheck"] == plan_recheck(hold, reverted, settings).value == "revert"
    assert plan["revert_action"] == back.model_dump(mode="json")
    attempt = e["attempts"][0]
    assert json.loads(attempt["proposal"])["action"] == plan["revert_action"] and attempt["accepted"]
    sp = dict(zip(tags.SETPOINTS.names, ctx.setpoints.tolist()))
    assert [r.code for r in static_reasons(_proposal(plan["revert_action"]), settings, ctx.validator, ctx.time_h, sp,
                                           ctx.active)] == ["cooldown"]  # what the exemption lifted
    full = _episode(ValidatorMode.FULL, RAISE_P, 7, 2.3, tmp_path)
    assert full[6]["attempts"][0]["accepted"] and all("plan_check" not in f["summary"] for f in full)
