"""The structured EKF (PlantEKF) against the filterpy/osqp reference (ReferenceEKF).

Agreement, at every scan, for each group (plant states, disturbances, pending and shown
analyzer samples, standard deviations): a relative norm with an absolute floor,
max|a - b| <= REL * max(max|b|, FLOOR), REL = 1e-9, FLOOR = 1e-6 (in the group's units);
and the projection happens in the same scans. Measured over 48 h (docs/estimation.md):
1e-14 to 2e-14 by this norm. Entry by entry the differences are 1e-16 to 1e-14 absolute;
relative to their own value they reach 2e-9 only for disturbances crossing zero (the
reactor heat-transfer walk at -2.8e-6, a difference of 5.5e-15 on a quantity of range
1.5), where the reference itself moves by 3.8e-9 when only its osqp projection is
replaced by the exact one, so an entrywise relative test there measures round-off.
"""

import warnings

import numpy as np
import pytest

from estimation import ekf as E
from estimation import ekf_compiled as C
from tep_casadi.disturbances import IdvEvent, IdvSchedule
from tep_casadi.faults import Fault, FaultKind, FaultSchedule
from tep_casadi.regulatory.closed_loop import ClosedLoopSimulator
from tep_casadi.regulatory.controller import REFERENCE

warnings.filterwarnings("ignore", category=RuntimeWarning)

REL = 1e-9
FLOOR = 1e-6


def _vectors(e: E.Estimate) -> dict[str, np.ndarray]:
    out = {"x": e.x, "disturbances": np.array(list(e.disturbances.values())), "pending": e.pending_sample,
           "shown": e.shown_sample, "std": e.std}
    if e.sensor_bias:  # the std of the bias states is in "std" (their last entries)
        out["sensor_bias"] = np.array(list(e.sensor_bias.values()))
    return out


def _compare_over(hours: float, bias_tags: tuple[str, ...] = (), faults: FaultSchedule = FaultSchedule()
                  ) -> dict[str, float]:
    """Run both filters scan by scan over an S1-like closed-loop record (IDV 1 from 1 h;
    ``faults`` on its instruments; ``bias_tags`` given bias states) and return the
    largest scaled difference by group (the module's norm; must stay <= 1)."""
    sim = ClosedLoopSimulator(IdvSchedule((IdvEvent(1, 1.0, 1.0),)), horizon_h=hours, configuration=REFERENCE,
                              faults=faults)
    rec = sim.advance(int(round(hours * 100)))
    ref, fast = E.ReferenceEKF(bias_tags=bias_tags), E.PlantEKF(bias_tags=bias_tags)
    due = (sim.plant.gas_due, sim.plant.product_due)
    worst = dict.fromkeys(("x", "disturbances", "pending", "shown", "std") + (("sensor_bias",) if bias_tags else ()),
                          0.0)
    projected = 0
    for i in range(rec.steps.size // E.STEPS_PER_SCAN):
        rows = slice(i * E.STEPS_PER_SCAN, (i + 1) * E.STEPS_PER_SCAN)
        a = E.filter_record(ref, rec.steps[rows], rec.y[rows], rec.xmv[rows], *due)[-1]
        b = E.filter_record(fast, rec.steps[rows], rec.y[rows], rec.xmv[rows], *due)[-1]
        assert a.projected == b.projected, f"scan {i}"
        projected += a.projected
        assert list(a.sensor_bias) == list(b.sensor_bias) == list(bias_tags)
        for name, u in _vectors(a).items():
            v = _vectors(b)[name]
            worst[name] = max(worst[name], float(np.abs(v - u).max() / (REL * max(np.abs(u).max(), FLOOR))))
    assert projected > 0  # the projection is exercised
    return worst


def test_compiled_ekf_equals_reference_over_3_h(capsys):
    worst = _compare_over(3.0)
    with capsys.disabled():
        print("\nPlantEKF vs ReferenceEKF over 3 h, max|a - b| / (1e-9 max(max|b|, 1e-6)):", worst)
    assert max(worst.values()) <= 1.0, worst


def test_compiled_ekf_equals_reference_with_a_bias_state(capsys):
    """The same agreement with a reactor-pressure bias state, over 2 h in which that
    transmitter reads 300 kPa low from 1.5 h (the bias state moves from 0 to the offset)."""
    faults = FaultSchedule((Fault(FaultKind.SENSOR_BIAS, "reactor_pressure", 1.5, None, -300.0),))
    worst = _compare_over(2.0, ("reactor_pressure",), faults)
    with capsys.disabled():
        print("\nPlantEKF vs ReferenceEKF with a reactor-pressure bias state over 2 h:", worst)
    assert max(worst.values()) <= 1.0, worst


@pytest.mark.slow
def test_compiled_ekf_equals_reference_over_48_h(capsys):
    worst = _compare_over(48.0)
    with capsys.disabled():
        print("\nPlantEKF vs ReferenceEKF over 48 h, max|a - b| / (1e-9 max(max|b|, 1e-6)):", worst)
    assert max(worst.values()) <= 1.0, worst


def test_step_jacobian_equals_casadi_jacobian_of_the_step():
    """The chain rule through the stage Jacobians gives CasADi's Jacobian of the whole step."""
    ekf = E.PlantEKF()
    x, d = ekf.filter.x[E.SLICE_X], ekf.filter.x[E.SLICE_D]
    u = np.linspace(20.0, 60.0, 12)
    j_ref = E._step_jacobian()(x, d, u)[0].T.copy()
    j = C.step_jacobian(ekf._stages(x, d, u)[0], E.NX)
    assert np.abs(j - j_ref).max() <= 1e-12 * np.abs(j_ref).max()


def test_power_by_squaring_on_the_top_rows_equals_matrix_power():
    rng = np.random.default_rng(3)
    t1 = np.eye(5, 8) + 0.1 * rng.standard_normal((5, 8))
    m = np.eye(8)
    m[:5] = t1
    got = C.top_rows_power(t1, {1, 7, 13, 20})
    for p, t in got.items():
        full = np.linalg.matrix_power(m, p)
        assert np.allclose(t, full[:5], rtol=1e-13, atol=1e-13)
        assert np.allclose(full[5:], np.eye(8)[5:])


def test_joseph_update_equals_filterpy():
    from filterpy.kalman import ExtendedKalmanFilter

    rng = np.random.default_rng(5)
    n, ncols = 12, 7
    b = rng.standard_normal((n, n))
    P = b @ b.T + np.eye(n)
    s = rng.standard_normal(n)
    hc = rng.standard_normal((3, ncols))
    shown = np.array([9, 11])
    H = np.zeros((5, n))
    H[:3, :ncols] = hc
    H[3, 9] = H[4, 11] = 1.0
    r = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    resid = rng.standard_normal(5)
    f = ExtendedKalmanFilter(dim_x=n, dim_z=5)
    f.x, f.P = s.copy(), P.copy()
    f.update(resid, lambda _s: H, lambda _s: np.zeros(5), R=np.diag(r))
    x, Pn = C.joseph_update(s, P, hc, ncols, shown, resid, r)
    assert np.allclose(x, f.x, rtol=1e-12, atol=1e-12)
    assert np.allclose(Pn, f.P, rtol=1e-12, atol=1e-12)


def test_exact_projection_equals_osqp_with_an_inactive_row():
    """A bound that the projection of another satisfies leaves the active set (the
    multiplier would have the wrong sign); osqp on the same QP agrees."""
    ref = E.ReferenceEKF()
    fast = E.PlantEKF()
    s = ref.filter.x.copy()
    s[E.NX + 2] = -0.3  # A-feed loss below 0
    s[E.NX + 3] = -1e-4  # C-header loss just below 0
    P = ref.filter.P.copy()
    i, j = E.NX + 2, E.NX + 3  # strongly correlated: moving the first up lifts the second
    P[i, j] = P[j, i] = 0.95 * np.sqrt(P[i, i] * P[j, j])
    for f in (ref, fast):
        f.filter.x, f.filter.P = s.copy(), P.copy()
        f._project()
    assert ref.projected and fast.projected
    assert np.abs(fast.filter.x - ref.filter.x).max() <= REL * np.abs(ref.filter.x).max()
    assert np.abs(fast.filter.x[E.SLICE_D] - ref.filter.x[E.SLICE_D]).max() <= REL * np.abs(ref.filter.x[E.SLICE_D]).max()
    assert fast.filter.x[j] > 0  # off its bound: the row is inactive
