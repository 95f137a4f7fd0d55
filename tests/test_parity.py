"""Parity of the CasADi model with the reference C kernel shipped in tep-studio 0.2.0.

Both run open loop from the base case with the same seed (noise and process-disturbance
generators both seeded with it, as teinit does) and MSFlag 224 (bits 5, 6, 7: separate
generators, timed disturbance updates, scaled IDV magnitudes), for 2 h, with every IDV
channel alone and with none. Compared at every 0.01 h: each XMEAS within 1e-6 of its
instrument range, each state within 1e-6 relative; the shutdown reason equal and the
shutdown time within one step.
"""

import numpy as np
import pytest

tep_studio = pytest.importorskip("tep_studio.simulation.native", reason="tep-studio (test extra) not installed")

from kernel_harness import ReferenceKernel  # noqa: E402

from tep_casadi import constants as k  # noqa: E402
from tep_casadi import tags  # noqa: E402
from tep_casadi.disturbances import STEP_H, IdvEvent, IdvSchedule  # noqa: E402
from tep_casadi.msflag import DEFAULT_MSFLAG  # noqa: E402
from tep_casadi.plant import Trip  # noqa: E402
from tep_casadi.simulator import PlantSimulator  # noqa: E402

HOURS = 2.0
RECORD = 20  # 0.01 h
SEED = 4242.0
SPAN = np.array([t.span for t in tags.XMEAS])
TOL = 1e-6


def run_both(schedule: IdvSchedule, seed: float = SEED, hours: float = HOURS):
    n = int(round(hours / STEP_H))
    x0 = np.array(k.INITIAL_STATE)
    xmv = x0[tags.VALVE_STATES]
    ref = ReferenceKernel(x0, seed, int(schedule.msflag)).run(schedule, xmv, n, RECORD)
    sim = PlantSimulator(schedule, horizon_h=hours, noise_seed=seed, disturbance_seed=seed)
    ys, xs, steps = [sim.state.y], [sim.state.x], [0]
    while sim.state.step < n and sim.state.trip_step is None:
        sim.advance(xmv, RECORD)
        ys.append(sim.state.y)
        xs.append(sim.state.x)
        steps.append(sim.state.step)
    return ref, sim, np.array(steps), np.array(ys), np.array(xs)


def assert_parity(schedule: IdvSchedule, seed: float = SEED):
    ref, sim, steps, ys, xs = run_both(schedule, seed)
    assert Trip(int(ref.shutdown_code)).reason == sim.state.trip.reason
    if ref.shutdown_step is not None:
        assert abs(ref.shutdown_step - sim.state.trip_step) <= 1
    # compare on the common 0.01 h grid (a trip step is recorded by both)
    common = np.intersect1d(ref.steps, steps)
    ri = np.searchsorted(ref.steps, common)
    mi = np.searchsorted(steps, common)
    y_err = np.abs(ys[mi] - ref.xmeas[ri]) / SPAN
    x_err = np.abs(xs[mi] - ref.states[ri]) / np.maximum(np.abs(ref.states[ri]), 1e-12)
    worst_y = np.unravel_index(np.argmax(y_err), y_err.shape)
    worst_x = np.unravel_index(np.argmax(x_err), x_err.shape)
    assert y_err.max() <= TOL, f"XMEAS({worst_y[1] + 1}) off by {y_err.max():.2e} of range at t={common[worst_y[0]] * STEP_H} h"
    assert x_err.max() <= TOL, f"{tags.STATES.tags[worst_x[1]].symbol} off by {x_err.max():.2e} at t={common[worst_x[0]] * STEP_H} h"
    return y_err.max(), x_err.max()


def test_no_disturbance():
    assert_parity(IdvSchedule((), DEFAULT_MSFLAG))


FAST_CHANNELS = {1, 6, 8, 13, 14, 26}  # step, feed loss, random, drift, sticking, worst-conditioned


@pytest.mark.parametrize(
    "channel", [c if c in FAST_CHANNELS else pytest.param(c, marks=pytest.mark.slow) for c in range(1, 29)]
)
def test_each_idv_alone(channel):
    assert_parity(IdvSchedule((IdvEvent(channel, 1.0, 0.0),), DEFAULT_MSFLAG))


def test_magnitudes_and_onsets():
    schedule = IdvSchedule((IdvEvent(6, 0.5, 0.3), IdvEvent(8, 0.7, 0.0), IdvEvent(13, 0.4, 0.25),
                            IdvEvent(14, 0.6, 0.05)), DEFAULT_MSFLAG)
    assert_parity(schedule)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1.0, 123456789.0])
def test_other_seeds(seed):
    assert_parity(IdvSchedule((IdvEvent(8, 1.0, 0.0), IdvEvent(12, 1.0, 0.0)), DEFAULT_MSFLAG), seed)


@pytest.mark.parametrize("msflag", [0x20, 0x60 | 0x10, 0xE1])
def test_other_flags(msflag):
    """Index-order disturbance updates, noise off, extra-measurement draws."""
    from tep_casadi.msflag import parse_msflag

    assert_parity(IdvSchedule((IdvEvent(8, 1.0, 0.0), IdvEvent(9, 1.0, 0.0)), parse_msflag(msflag)))
