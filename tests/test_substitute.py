"""A transmitter taken out of service for the controller (ClosedLoopSimulator.substitute):
its loop reads the value given in its place, the record keeps what the transmitter reads,
and only the loops' own transmitters can be substituted. At the ASM layer, the instrument
actions (substitute, restore) belong to their own interface, and the validator's static
rules refuse each misuse with a reason."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from tep_casadi import tags
from tep_casadi.disturbances import STEP_H
from tep_casadi.regulatory.closed_loop import ClosedLoopSimulator
from tep_casadi.regulatory.loops import LOOPS, SUBSTITUTABLE

PRESSURE = tags.XMEAS.index("reactor_pressure")
E12 = tags.CONTROLLER_DIAGNOSTICS.index("error_loop12")


def _sim() -> ClosedLoopSimulator:
    return ClosedLoopSimulator(horizon_h=2.0, noise_seed=7.0, disturbance_seed=11.0)


def test_the_loop_reads_the_substitute_and_the_record_keeps_the_transmitter():
    sim = _sim()
    sim.advance(20)
    setpoint = sim.setpoints[tags.SETPOINTS.index("reactor_pressure")]
    value = float(sim.measurement[PRESSURE]) - 30.0
    sim.substitute("reactor_pressure", value)
    rec = sim.advance(5)
    # loop 12's error is the set-point less the substitute on every scan, not the reading
    np.testing.assert_array_equal(rec.diagnostics[:, E12], np.full(5, setpoint - value))
    # the record is the transmitter's: 30 kPa above the substitute, within its noise
    assert np.all(np.abs(rec.y[:, PRESSURE] - (value + 30.0)) < 5.0)
    assert sim.substituted == {"reactor_pressure": value}
    sim.restore("reactor_pressure")
    again = sim.advance(1)
    assert sim.substituted == {}
    assert again.diagnostics[0, E12] == setpoint - rec.y[-1, PRESSURE]  # the transmitter again


def test_substituting_the_transmitters_own_reading_changes_nothing():
    """Fed, scan by scan, exactly what the transmitter reads, the substituted loop runs the
    plain loop's trajectory bit for bit: the substitution replaces the controller's input
    and nothing else."""
    plain, fed = _sim(), _sim()
    a = plain.advance(30)
    parts = []
    for _ in range(30):
        for name in ("reactor_pressure", "stripper_level"):
            fed.substitute(name, float(fed.measurement[tags.XMEAS.index(name)]))
        parts.append(fed.advance(1))
    np.testing.assert_array_equal(np.vstack([p.y for p in parts]), a.y)
    np.testing.assert_array_equal(np.vstack([p.xmv for p in parts]), a.xmv)
    np.testing.assert_array_equal(fed.controller, plain.controller)
    np.testing.assert_array_equal(fed.state.x, plain.state.x)


def test_only_a_loops_own_transmitter_can_be_substituted():
    measured = {spec.measured for spec in LOOPS}
    assert set(SUBSTITUTABLE) == measured & set(tags.XMEAS.names)
    assert "reactor_pressure" in SUBSTITUTABLE and "recycle_flow" not in SUBSTITUTABLE
    sim = _sim()
    with pytest.raises(ValueError, match="'recycle_flow' feeds no regulatory loop"):
        sim.substitute("recycle_flow", 30.0)
    with pytest.raises(ValueError, match="not finite"):
        sim.substitute("reactor_pressure", float("nan"))
    with pytest.raises(ValueError, match="'reactor_level' is not substituted"):
        sim.restore("reactor_level")


# -- the instrument actions at the ASM layer: parsed by interface, refused by static rules --

def _proposal(kind: str, tag: str):
    from asm.interface import parse_proposal
    from tep_casadi.regulatory.actions import ActionSet

    p = parse_proposal(json.dumps({"diagnosis": "sensor_fault", "action": {"kind": kind, "tag": tag}}),
                       ActionSet.INSTRUMENTS)
    assert not isinstance(p, tuple), p
    return p


def _judge(p, state=None, now_h=10.0):
    from asm.validator import ValidatorSettings, ValidatorState, validate

    sp = dict(zip(tags.SETPOINTS.names, tags.SETPOINTS.base_vector()))
    verdict, after = validate(p, ValidatorSettings(), state or ValidatorState(), now_h, sp,
                              {"trims": False, "overrides": False})
    return verdict, after


def test_the_first_two_suites_interface_has_no_instrument_action():
    """The base interface (the one the frozen suites ran) refuses them as it always did,
    and its schemas are the bytes they were before the instrument actions existed."""
    from asm.interface import parse_proposal, proposal_json_schema, what_if_tool_schema

    text = json.dumps({"diagnosis": "sensor_fault", "action": {"kind": "substitute", "tag": "reactor_pressure"}})
    reasons = parse_proposal(text)
    assert isinstance(reasons, tuple) and reasons[0].code == "not_in_interface" and "'shutdown'" in reasons[0].detail
    digest = lambda d: hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()  # noqa: E731
    assert digest(proposal_json_schema()) == "cc568d7d2063840e3cf678a94cca5b880925060337bfc43094f132648974f54e"
    assert digest(what_if_tool_schema()) == "2e84047f669fb9d2ff441d6b50906e266ce1b05fee0b13829d417cd5f8f41d89"
    kinds = {d["properties"]["kind"]["const"] for d in proposal_json_schema("instruments")["$defs"].values()
             if "kind" in d.get("properties", {})}
    assert {"substitute", "restore"} <= kinds
    bad = parse_proposal(json.dumps({"diagnosis": "sensor_fault", "action": {"kind": "restore", "tag": "nope"}}),
                         "instruments")
    assert isinstance(bad, tuple) and "unknown transmitter 'nope'" in bad[0].detail


def test_a_substitution_is_accepted_counted_and_restored():
    verdict, state = _judge(_proposal("substitute", "reactor_pressure"))
    assert verdict.accepted and state.substituted == ("reactor_pressure",) and state.accepted == 1
    verdict, state = _judge(_proposal("restore", "reactor_pressure"), state, now_h=11.0)
    assert verdict.accepted and state.substituted == () and state.accepted == 2


def test_a_transmitter_no_loop_reads_is_refused():
    verdict, state = _judge(_proposal("substitute", "recycle_flow"))
    assert not verdict.accepted and [r.code for r in verdict.reasons] == ["feeds_no_loop"]
    assert state.substituted == ()


def test_substituting_twice_is_refused():
    _, state = _judge(_proposal("substitute", "reactor_pressure"))
    verdict, _ = _judge(_proposal("substitute", "reactor_pressure"), state, now_h=12.0)
    assert [r.code for r in verdict.reasons] == ["already_substituted"]


def test_a_second_transmitter_beyond_the_limit_is_refused():
    _, state = _judge(_proposal("substitute", "reactor_pressure"))
    verdict, _ = _judge(_proposal("substitute", "stripper_level"), state, now_h=12.0)
    assert [r.code for r in verdict.reasons] == ["substitution_limit"]
    assert "at most 1 at once" in verdict.reasons[0].detail


def test_restoring_a_transmitter_that_is_in_service_is_refused():
    verdict, _ = _judge(_proposal("restore", "reactor_level"))
    assert [r.code for r in verdict.reasons] == ["not_substituted"]


def test_a_restoration_inside_the_cooldown_is_refused():
    _, state = _judge(_proposal("substitute", "reactor_pressure"))
    verdict, _ = _judge(_proposal("restore", "reactor_pressure"), state, now_h=10.2)
    assert [r.code for r in verdict.reasons] == ["cooldown"]


def test_the_instrument_state_is_logged_only_once_an_instrument_action_was_taken():
    from asm.protocol import ShadowContext
    from asm.validator import ValidatorState

    sim = _sim()
    base = ShadowContext(sim.state, sim.controller, sim.setpoints, None, ValidatorState(), {"trims": False}, 0.0)
    assert set(base.as_dict()["validator"]) == {"last_move_h", "accepted"}  # the logs of the frozen suites
    _, state = _judge(_proposal("substitute", "reactor_pressure"))
    ctx = ShadowContext(sim.state, sim.controller, sim.setpoints, None, state, {"trims": False}, 10.0)
    back = ShadowContext.from_dict(json.loads(json.dumps(ctx.as_dict())))
    assert back.validator == state


# -- the substitution in the loop: a frozen level transmitter, isolated, substituted ----------

class _SubstituteOnIsolation:
    """A supervisor that substitutes a transmitter once the summary's instrument health
    names it, and otherwise holds (it reads only the summary)."""

    def __init__(self, tag: str) -> None:
        self.tag, self.done = tag, False
        self.seen: list[tuple[dict, str]] = []  # every summary it was shown: document and text

    def propose(self, request):
        from asm.protocol import Reply

        self.seen.append((request.summary.document, request.summary.text))
        health = request.summary.document.get("instrument_health", [])
        if not self.done and any(h["tag"] == self.tag for h in health):
            self.done = True
            return Reply(json.dumps({"diagnosis": "sensor_fault", "action": {"kind": "substitute", "tag": self.tag}}))
        return Reply(json.dumps({"diagnosis": "none", "action": {"kind": "none"}}))


@pytest.fixture(scope="module")
def frozen_level():
    """The reactor-level transmitter freezes at 3 h; the fault-isolating estimate isolates
    it, the supervisor substitutes it; and the same plant run without the substitution."""
    from asm.invocation import InvocationPolicy
    from asm.loop import IsolatingStart, run_loop
    from asm.validator import ValidatorSettings
    from tep_casadi.faults import Fault, FaultKind, FaultSchedule
    from tep_casadi.regulatory.actions import ActionSet
    from tep_casadi.regulatory.controller import Configuration

    runs = {}
    for substitute in (True, False):
        sim = ClosedLoopSimulator(horizon_h=10.0, configuration=Configuration(True, True), noise_seed=5.0,
                                  faults=FaultSchedule((Fault(FaultKind.SENSOR_FREEZE, "reactor_level", 3.0, None,
                                                              0.0),)))
        source = IsolatingStart(sim)
        supervisor = _SubstituteOnIsolation("reactor_level" if substitute else "none of them")
        run = run_loop(sim, (), supervisor, ValidatorSettings(), InvocationPolicy(), source, 1000,
                       action_set=ActionSet.INSTRUMENTS)
        runs[substitute] = (sim, source, run)
        runs[("seen", substitute)] = supervisor.seen
    return runs


def _level(true_row: np.ndarray) -> float:
    from scenarios.studies.soundness import _level_pct

    return _level_pct("reactor_level", true_row)


def test_the_loop_reads_the_estimate_while_its_transmitter_is_substituted(frozen_level):
    from tep_casadi.regulatory.loops import LOOP

    sim, source, run = frozen_level[True]
    accepted = [(e["time_h"], a) for e in run.log for a in e["attempts"] if a["accepted"] and "substitute" in a["proposal"]]
    assert len(accepted) == 1 and 3.0 < accepted[0][0] < 3.5  # isolated and substituted within half an hour
    assert sim.substituted.keys() == {"reactor_level"} and not sim.tripped
    rec = run.record
    after = rec.steps * STEP_H > accepted[0][0] + 0.1
    level = tags.XMEAS.index("reactor_level")
    assert np.ptp(rec.y[after, level]) == 0.0  # the transmitter still reads its frozen value
    e11 = tags.CONTROLLER_DIAGNOSTICS.index("error_loop11")
    sp = sim.setpoints[tags.SETPOINTS.index(LOOP[11].measured)]
    read = sp - rec.diagnostics[:, e11]  # what loop 11 read, scan by scan
    scan_h = rec.scan_steps * STEP_H
    late = scan_h > accepted[0][0] + 0.1
    true_level = np.array([_level(rec.true[np.searchsorted(rec.steps, s)]) for s in rec.scan_steps[late]])
    assert np.ptp(read[late]) > 0.05  # not the frozen value: the estimate, which moves
    assert np.max(np.abs(read[late] - true_level)) < 1.0  # and tracks the true level within a percent
    # the loop closed again: the true level stays at its set-point, where without the
    # substitution the open loop lets it wander off
    _, _, held = frozen_level[False]
    end_sub, end_held = _level(rec.true[-1]), _level(held.record.true[-1])
    assert abs(end_sub - sp) < 1.5 and abs(end_held - sp) > 3 * abs(end_sub - sp)


def test_the_what_if_of_a_substitution_is_the_plants_response_within_the_shadows_error(frozen_level):
    """The shadow's rule (its loop on its own value of the variable, the transmitter's
    fault dropped) against the true plant under the substitution: 1 h after the
    invocation, within the measured holding error of the EKF shadow on the first suite
    (asm/data/shadow_error.json, its 90th percentiles); and holding's what-if, which keeps
    the frozen loop, predicts the wandering level the substituted plant does not show."""
    from pathlib import Path

    from asm.protocol import ShadowContext
    from estimation.whatif import batched_paths
    from tep_casadi.regulatory.actions import SubstituteAction
    from tep_casadi.regulatory.closed_loop import SCAN_H, STEPS_PER_SCAN

    _, _, run = frozen_level[True]
    entry = next(e for e in run.log if any(a["accepted"] and "substitute" in a["proposal"] for a in e["attempts"]))
    ctx = ShadowContext.from_dict(entry["shadow"])
    assert ctx.faults and ctx.faults.faults[0].tag == "reactor_level"  # the shadow holds the frozen reading
    act = SubstituteAction(kind="substitute", tag="reactor_level")
    sub, hold = batched_paths(ctx.start, ctx.controller, ctx.setpoints, [act, None], 6.0, ctx.w_held, ctx.step_s,
                              ctx.faults, substituted=ctx.validator.substituted)
    doc = json.loads((Path(__file__).resolve().parent.parent / "asm" / "data" / "shadow_error.json").read_text())
    tol = doc["holding_error_1h"]["first_suite"]
    rows = int(round(1.0 / SCAN_H)) * (STEPS_PER_SCAN // sub.stride)
    true_row = run.record.true[np.searchsorted(run.record.steps, ctx.start.step + int(round(1.0 / STEP_H)))]
    p, t = tags.TRUE_OUTPUTS.index("reactor_pressure_true"), tags.TRUE_OUTPUTS.index("reactor_temperature_true")
    assert abs(sub.true[rows - 1, p] - true_row[p]) < tol["pressure_kpa_p90"]
    assert abs(sub.true[rows - 1, t] - true_row[t]) < tol["temperature_c_p90"]
    assert abs(_level(sub.true[rows - 1]) - _level(true_row)) < tol["level_pct_p90"]
    # at the horizon: the substitution's level holds, holding's wanders
    end_true = run.record.true[np.searchsorted(run.record.steps, ctx.start.step + int(round(6.0 / STEP_H)))]
    assert abs(_level(sub.true[-1]) - _level(end_true)) < abs(_level(hold.true[-1]) - _level(end_true))


# -- the supervisors and the prompt in the interface with the instrument actions --------------

def _doc(health=(), substituted=()):
    doc = {"time_h": 5.0, "active_alarms": [], "constraint_margins": {},
           "controller": {"saturated_valves": {}, "active_overrides": [], "protections_on": [],
                          "setpoints": {n: {"value": v, "unit": tags.SETPOINTS[n].unit}
                                        for n, v in zip(tags.SETPOINTS.names, tags.SETPOINTS.base_vector())}},
           "recent_actions": [], "projection_if_held": {"within_constraints": True}}
    if health:
        doc["instrument_health"] = [{"tag": t, "kind": k, "magnitude": 1.0, "unit": "%", "since_h": 4.0,
                                     "confidence": 1.0} for t, k in health]
    if substituted:
        doc["controller"]["substituted"] = list(substituted)
    return doc


def test_the_rule_table_substitutes_a_frozen_loop_transmitter_and_restores_it():
    from asm.scripted import supervise
    from tep_casadi.regulatory.actions import ActionSet

    frozen = _doc(health=[("stripper_level", "frozen")])
    proposal, rule = supervise(frozen, ActionSet.INSTRUMENTS)
    assert rule == "substitute_frozen_transmitter" and proposal.action.model_dump() == {"kind": "substitute",
                                                                                        "tag": "stripper_level"}
    assert supervise(frozen)[1] != "substitute_frozen_transmitter"  # the base interface's table is as it was
    assert supervise(_doc(health=[("recycle_flow", "frozen")]), ActionSet.INSTRUMENTS)[1] != \
        "substitute_frozen_transmitter"  # no loop reads it
    assert supervise(_doc(health=[("stripper_level", "frozen")], substituted=["stripper_level"]),
                     ActionSet.INSTRUMENTS)[1] == "hold"
    proposal, rule = supervise(_doc(substituted=["stripper_level"]), ActionSet.INSTRUMENTS)
    assert rule == "restore_recovered_transmitter" and proposal.action.tag == "stripper_level"


def test_the_search_rolls_out_the_substitution_of_each_loop_transmitter_held_faulty():
    from asm.search import candidates
    from tep_casadi.regulatory.actions import ActionSet, RestoreAction, SubstituteAction

    doc = _doc(health=[("reactor_level", "frozen"), ("recycle_flow", "bias")], substituted=["stripper_level"])
    base = candidates(doc, 5.0)
    extended = candidates(doc, 5.0, ActionSet.INSTRUMENTS)
    assert extended[:len(base)] == base and not any(isinstance(a, (SubstituteAction, RestoreAction)) for a in base)
    assert extended[len(base):] == [SubstituteAction(kind="substitute", tag="reactor_level"),
                                    RestoreAction(kind="restore", tag="stripper_level")]
    # the shadow's own doubts add theirs: each loop transmitter once, none out of service twice
    shadow = candidates(doc, 5.0, ActionSet.INSTRUMENTS, ("separator_level", "reactor_level", "stripper_level"))
    assert shadow[len(base):] == [SubstituteAction(kind="substitute", tag="reactor_level"),
                                  SubstituteAction(kind="substitute", tag="separator_level"),
                                  RestoreAction(kind="restore", tag="stripper_level")]


def test_the_request_names_the_transmitters_the_shadow_holds_faulty():
    """``Request.doubted``: the oracle's start holds the true faults, so after the freeze its
    shadow doubts the frozen transmitter, and before it none; the summary shows nothing of it."""
    from asm.invocation import InvocationPolicy
    from asm.loop import run_loop
    from asm.protocol import Reply
    from asm.validator import ValidatorSettings
    from scenarios.episode import TrueStart
    from tep_casadi.faults import Fault, FaultKind, FaultSchedule
    from tep_casadi.regulatory.controller import Configuration

    seen = []

    class Recording:
        def propose(self, request):
            seen.append((request.time_h, request.doubted, request.summary.text))
            return Reply(json.dumps({"diagnosis": "none", "action": {"kind": "none"}}))

    sim = ClosedLoopSimulator(horizon_h=5.0, configuration=Configuration(True, True), noise_seed=3.0,
                              faults=FaultSchedule((Fault(FaultKind.SENSOR_FREEZE, "reactor_level", 3.0, None, 0.0),)))
    run_loop(sim, (), Recording(), ValidatorSettings(), InvocationPolicy(), TrueStart(sim), 500)
    before = [d for t, d, _ in seen if t < 3.0]
    after = [d for t, d, _ in seen if t >= 3.1]
    assert before and after and set(before) == {()} and set(after) == {("reactor_level",)}
    assert all("frozen" not in text and "sensor_freeze" not in text for _, _, text in seen)


def test_the_prompt_of_the_instrument_actions_extends_the_frozen_suites_prompt():
    from asm.interface import what_if_tool_schema
    from asm.prompt import PART_A_INSTRUMENTS, system_prompt
    from tep_casadi.regulatory.actions import ActionSet
    from tep_casadi.regulatory.controller import BASELINE

    base, ext = system_prompt(BASELINE), system_prompt(BASELINE, action_set=ActionSet.INSTRUMENTS)
    assert base.part_b_sha256.startswith("e882c2920853")  # the frozen suites' Part B, as it was
    assert ext.part_a.startswith(base.part_a.rstrip("\n")) and PART_A_INSTRUMENTS.read_text() in ext.part_a
    assert '{"kind": "substitute", "tag": <transmitter a loop reads>}' in ext.part_b
    assert '"substitute"' not in base.part_b and "substitute" in json.dumps(what_if_tool_schema("instruments"))


def test_a_changed_instruments_section_is_refused_until_refrozen(tmp_path, monkeypatch):
    import asm.prompt as prompt

    edited = tmp_path / "section.md"
    edited.write_text(prompt.PART_A_INSTRUMENTS.read_text() + "Always substitute.\n")
    monkeypatch.setattr(prompt, "PART_A_INSTRUMENTS", edited)
    with pytest.raises(prompt.PromptError, match="instruments section"):
        prompt.part_a_for("instruments")
    assert prompt.part_a_for("base") == prompt.part_a()  # the base interface's Part A does not read it


def test_the_summary_names_the_substituted_transmitter_and_nothing_of_the_fault(frozen_level):
    """After the substitution the summary's controller lists the transmitter out of service
    (and no value: an oracle's loop would read the truth); before it, the field is absent.
    Nothing shown names the fault layer's kind, or a value only the true plant has."""
    import re

    from tep_casadi.faults import FaultKind

    seen = frozen_level[("seen", True)]
    _, _, run = frozen_level[True]
    at = next(e["time_h"] for e in run.log if any(a["accepted"] and "substitute" in a["proposal"]
                                                  for a in e["attempts"]))
    before = [d for d, _t in seen if d["time_h"] <= at]
    after = [d for d, _t in seen if d["time_h"] > at + 0.05]
    assert before and after
    assert all("substituted" not in d.get("controller", {}) for d in before)
    assert all(d["controller"]["substituted"] == ["reactor_level"] for d in after)
    text = "\n".join(json.dumps(d) + t for d, t in seen)
    assert not [k.value for k in FaultKind if re.search(rf"\b{k.value}\b", text)]
    sim, _, _ = frozen_level[True]
    inferred = sim.substituted["reactor_level"]  # what the loop reads, to full precision
    assert f"{inferred:.6g}" not in text
