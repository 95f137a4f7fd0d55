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
