"""A transmitter taken out of service for the controller (ClosedLoopSimulator.substitute):
its loop reads the value given in its place, the record keeps what the transmitter reads,
and only the loops' own transmitters can be substituted."""

from __future__ import annotations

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
