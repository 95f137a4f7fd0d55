"""The plant instance: chunking, snapshot/restore, trips and non-finite states."""

import numpy as np
import pytest

from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.disturbances import IdvEvent, IdvSchedule
from tep_casadi.plant import Trip
from tep_casadi.simulator import NonFiniteStateError, PlantSimulator

XMV0 = np.array(k.INITIAL_STATE)[tags.VALVE_STATES]
SCHEDULE = IdvSchedule((IdvEvent(8, 1.0), IdvEvent(14, 1.0, 0.05)))


def test_result_does_not_depend_on_how_time_is_chunked():
    a, b = PlantSimulator(SCHEDULE, 1.0), PlantSimulator(SCHEDULE, 1.0)
    ra = a.advance(XMV0, 260)
    rb = [b.advance(XMV0, n) for n in (1, 20, 39, 200)]
    assert np.array_equal(a.state.x, b.state.x)
    assert np.array_equal(ra.y, np.concatenate([r.y for r in rb]))
    assert np.array_equal(a.state.an_held, b.state.an_held)


def test_snapshot_restore_replays_exactly():
    sim = PlantSimulator(SCHEDULE, 1.0)
    sim.advance(XMV0, 100)
    snap = sim.snapshot()
    first = sim.advance(XMV0 + 1.0, 300)
    sim.restore(snap)
    again = sim.advance(XMV0 + 1.0, 300)
    assert np.array_equal(first.y, again.y)


def test_trip_stops_the_run_with_its_reason():
    sim = PlantSimulator(IdvSchedule((IdvEvent(6, 1.0),)), 2.0)
    res = sim.advance(XMV0, 4000)
    assert sim.state.trip is Trip.REACTOR_PRESSURE_HIGH
    assert sim.state.trip.reason == "reactor_pressure_high"
    assert res.steps[-1] == sim.state.trip_step < 4000
    assert sim.state.true[tags.TRUE_OUTPUTS.index("reactor_pressure_true")] > 3000.0
    before = sim.state
    assert sim.advance(XMV0, 20).y.shape[0] == 0 and sim.state is before


def test_non_finite_state_names_time_and_tag():
    x0 = np.array(k.INITIAL_STATE)
    x0[tags.STATES.index("stripper_internal_energy")] = np.nan
    sim = PlantSimulator(IdvSchedule(), 0.1, x0=x0)
    with pytest.raises(NonFiniteStateError, match=r"t = 0\.0005 h: first non-finite state X\(\d+\) \w+"):
        sim.advance(XMV0, 20)


def test_noise_seed_changes_only_the_noise():
    a = PlantSimulator(SCHEDULE, 0.5, noise_seed=11.0)
    b = PlantSimulator(SCHEDULE, 0.5, noise_seed=12.0)
    ya, yb = a.advance(XMV0, 200).y, b.advance(XMV0, 200).y
    assert not np.allclose(ya, yb)
    assert np.allclose(a.state.x, b.state.x, rtol=0, atol=0)  # open loop: noise never reaches the state


def test_noise_statistics_match_the_kernel_amplitudes():
    sim = PlantSimulator(IdvSchedule(), 2.0)
    y = sim.advance(XMV0, 4000).y
    clean = sim.state.true[tags.TRUE_OUTPUTS.index("reactor_temperature_true")]
    i = tags.XMEAS.index("reactor_temperature")
    resid = y[-200:, i] - clean
    assert 0.005 < resid.std() < 0.02  # xns(9) = 0.01 degC
