"""Sensor-bias states in the EKF: validation of the tags, the
default filter unchanged (bit for bit against the filter before bias states), the shadow
source's held biases, and (slow) a biased reactor-pressure transmitter estimated in the
closed loop. The structured-vs-reference agreement with a bias state is in
tests/test_ekf_compiled.py."""

import importlib
import inspect
import subprocess
import sys
import warnings
from dataclasses import astuple
from pathlib import Path

import numpy as np
import pytest

from asm import loop as L
from estimation import ekf as E
from estimation import ekf_compiled as C
from estimation.whatif import predict
from tep_casadi import tags
from tep_casadi.disturbances import IdvEvent, IdvSchedule
from tep_casadi.faults import Fault, FaultKind, FaultSchedule
from tep_casadi.regulatory.closed_loop import ClosedLoopSimulator
from tep_casadi.regulatory.controller import REFERENCE

warnings.filterwarnings("ignore", category=RuntimeWarning)

# The last commit before bias states: the default filter must estimate exactly as it did.
BASE_COMMIT = "ae9681f66ea0ff8b2032aadee00d8b632b364030"
ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("cls", [E.PlantEKF, E.ReferenceEKF])
@pytest.mark.parametrize("bad, words", [
    (("reactor_presure",), "'reactor_presure': not an XMEAS tag"),
    ((tags.ANALYZED[0],), f"{tags.ANALYZED[0]!r}: an analyzer tag"),
    ((tags.PRODUCT_ANALYZER[-1],), f"{tags.PRODUCT_ANALYZER[-1]!r}: an analyzer tag"),
    (("reactor_pressure", "reactor_pressure"), "repeated"),
])
def test_bias_tags_are_validated(cls, bad, words):
    with pytest.raises(ValueError, match=words):
        cls(bias_tags=bad)
    with pytest.raises(TypeError, match="not the string"):
        cls(bias_tags="reactor_pressure")


def test_bias_states_are_appended_with_their_prior():
    """One state per tag after the shown samples, at 0 (or bias0) with the stated prior
    std and random-walk variance; the rest of the filter as without them."""
    plain = E.PlantEKF()
    names = ("reactor_pressure", "stripper_level")
    f = E.PlantEKF(bias_tags=names, bias0=np.array([-5.0, 1.0]))
    span = np.array([tags.XMEAS[t].span for t in names])
    assert plain.filter.x.shape == (E.N,) and plain.filter.P.shape == (E.N, E.N)
    assert f.filter.x.shape == (E.N + 2,) and f.filter.P.shape == (E.N + 2, E.N + 2)
    assert np.array_equal(f.filter.x[: E.N], plain.filter.x) and np.array_equal(f.filter.x[E.N:], [-5.0, 1.0])
    assert np.array_equal(f.filter.P[: E.N, : E.N], plain.filter.P)
    assert np.array_equal(np.diag(f.filter.P)[E.N:], (E.BIAS_INITIAL_STD_SPAN_FRACTION * span) ** 2)
    assert not f.filter.P[E.N:, : E.N].any()
    assert np.array_equal(f._q[: E.N], plain._q)
    assert np.array_equal(f._q[E.N:], (E.BIAS_WALK_SPAN_FRACTION_PER_SQRT_H * span) ** 2 * E.SCAN_H)
    assert np.all(np.isinf(f._lo[E.N:])) and np.all(np.isinf(f._hi[E.N:]))
    est, plain_est = f.estimate(), plain.estimate()
    assert est.sensor_bias == {"reactor_pressure": -5.0, "stripper_level": 1.0}
    assert est.sensor_bias_std == dict(zip(names, (E.BIAS_INITIAL_STD_SPAN_FRACTION * span).tolist()))
    assert plain_est.sensor_bias == {} and plain_est.sensor_bias_std == {} and plain_est.std.shape == (E.N,)


def _base_ekf(tmp_path):
    """estimation.ekf as it was at BASE_COMMIT (its own ekf_compiled), with the compiled
    CasADi functions of this checkout - after checking that the code they are built from
    is unchanged, so that the comparison does not rebuild them."""
    try:
        src = {n: subprocess.run(["git", "-C", str(ROOT), "show", f"{BASE_COMMIT}:estimation/{n}"], check=True,
                                 capture_output=True, text=True).stdout for n in ("ekf.py", "ekf_compiled.py")}
    except (OSError, subprocess.CalledProcessError):
        pytest.skip(f"commit {BASE_COMMIT[:7]} not available (no git history)")
    pkg = tmp_path / "estimation_before_bias"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "ekf_compiled.py").write_text(src["ekf_compiled.py"])
    old_import = "from estimation import ekf_compiled as C"
    assert src["ekf.py"].count(old_import) == 1
    (pkg / "ekf.py").write_text(src["ekf.py"].replace(old_import, "from estimation_before_bias import ekf_compiled as C"))
    sys.path.insert(0, str(tmp_path))
    try:
        base = importlib.import_module("estimation_before_bias.ekf")
    finally:
        sys.path.remove(str(tmp_path))
    for name in ("_w_of", "_symbols", "_step_jacobian_function", "_outputs_function", "_scan_function"):
        assert inspect.getsource(getattr(base, name)) == inspect.getsource(getattr(E, name)), name
    assert inspect.getsource(base.C._stage_jacobians) == inspect.getsource(C._stage_jacobians)
    assert [astuple(d) for d in base.ESTIMATED_DISTURBANCES] == [astuple(d) for d in E.ESTIMATED_DISTURBANCES]
    base._outputs, base._scan, base._step_jacobian = E._outputs, E._scan, E._step_jacobian
    base.C.stage_jacobians = lambda nx, nd, nu, _w_of: C.stage_jacobians(nx, nd, nu, E._w_of)
    return base


def _fields(e) -> list[np.ndarray]:
    return [np.array([e.time_h]), e.x, np.array(list(e.disturbances.values())), e.pending_sample, e.shown_sample,
            e.std, np.array([e.projected])]


def test_default_filter_is_bit_identical_to_the_filter_before_bias_states(tmp_path):
    """Without bias states (the default, and bias_tags=() said explicitly) both filters
    give exactly the estimates and covariance of the code at BASE_COMMIT over a record
    whose estimates are projected: 300 scans of PlantEKF, 100 of ReferenceEKF."""
    base = _base_ekf(tmp_path)
    try:
        sim = ClosedLoopSimulator(IdvSchedule((IdvEvent(1, 1.0, 1.0),)), horizon_h=3.0, configuration=REFERENCE)
        rec = sim.advance(300)
        due = (sim.plant.gas_due, sim.plant.product_due)
        for new_cls, base_cls, scans in ((E.PlantEKF, base.PlantEKF, 300), (E.ReferenceEKF, base.ReferenceEKF, 100)):
            n = scans * E.STEPS_PER_SCAN
            args = (rec.steps[:n], rec.y[:n], rec.xmv[:n], *due)
            filters = (base_cls(), new_cls(), new_cls(bias_tags=()))
            runs = [E.filter_record(f, *args) for f in filters]
            assert sum(e.projected for e in runs[0]) > 0  # the projection is exercised
            for run in runs[1:]:
                assert len(run) == len(runs[0]) == scans
                for a, b in zip(runs[0], run):
                    assert all(np.array_equal(u, v) for u, v in zip(_fields(a), _fields(b))), a.time_h
                    assert b.sensor_bias == {} and b.sensor_bias_std == {}
            for f in filters[1:]:
                assert np.array_equal(f.filter.P, filters[0].filter.P) and np.array_equal(f.filter.x, filters[0].filter.x)
    finally:
        for name in [m for m in sys.modules if m.startswith("estimation_before_bias")]:
            del sys.modules[name]


def test_joseph_update_with_bias_columns_equals_filterpy():
    """The structured update with rows that also select a bias column: filterpy's on the
    full H."""
    from filterpy.kalman import ExtendedKalmanFilter

    rng = np.random.default_rng(11)
    n, ncols = 14, 7
    b = rng.standard_normal((n, n))
    P = b @ b.T + np.eye(n)
    s = rng.standard_normal(n)
    hc = rng.standard_normal((3, ncols))
    shown, bias_rows, bias_cols = np.array([9, 11]), np.array([2, 0]), np.array([12, 13])
    H = np.zeros((5, n))
    H[:3, :ncols] = hc
    H[3, 9] = H[4, 11] = 1.0
    H[bias_rows, bias_cols] = 1.0
    r = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    resid = rng.standard_normal(5)
    f = ExtendedKalmanFilter(dim_x=n, dim_z=5)
    f.x, f.P = s.copy(), P.copy()
    f.update(resid, lambda _s: H, lambda _s: np.zeros(5), R=np.diag(r))
    x, Pn = C.joseph_update(s, P, hc, ncols, shown, resid, r, bias_rows, bias_cols)
    assert np.allclose(x, f.x, rtol=1e-12, atol=1e-12)
    assert np.allclose(Pn, f.P, rtol=1e-12, atol=1e-12)


def _biased_sim(hours: float, onset_h: float, magnitude: float = -300.0) -> ClosedLoopSimulator:
    return ClosedLoopSimulator(IdvSchedule(), horizon_h=hours, configuration=REFERENCE, faults=FaultSchedule(
        (Fault(FaultKind.SENSOR_BIAS, "reactor_pressure", onset_h, None, magnitude),)))


def test_estimated_start_holds_no_fault_without_bias_states():
    sim = _biased_sim(0.2, 0.05)
    source = L.EstimatedStart(sim)
    for _ in range(20):
        source.observe(sim.advance(1, keep_ends=True))
    assert source.held_faults() == L.HeldFaults() and source.estimate.sensor_bias == {}


def test_estimated_start_restarts_with_its_bias_estimate(monkeypatch):
    """A breakdown restarts the filter at the last good estimate, bias states included."""
    sim = _biased_sim(0.5, 0.1)
    source = L.EstimatedStart(sim, bias_tags=("reactor_pressure",))
    for _ in range(30):
        source.observe(sim.advance(1, keep_ends=True))
    before = source.estimate

    def broken(*_a, **_k):
        raise np.linalg.LinAlgError("broken update")

    monkeypatch.setattr(L, "filter_record", broken)
    source.observe(sim.advance(1, keep_ends=True))
    assert source.restarts == 1
    after = source.estimate
    assert np.array_equal(after.x, before.x) and after.sensor_bias == before.sensor_bias


def _z(est: E.Estimate) -> float:
    return est.sensor_bias["reactor_pressure"] / est.sensor_bias_std["reactor_pressure"]


@pytest.mark.slow
def test_a_biased_reactor_pressure_transmitter_is_estimated_and_held(capsys):
    """The closed loop with the reactor-pressure transmitter reading 300 kPa low from 3 h,
    driven scan by scan as asm.loop drives its shadow source, for 8 h: before onset the
    bias is never flagged; after it the estimate converges to within 25 % of -300 kPa
    within 2 h and stays there, and the flagged bias is what the shadow holds."""
    onset_h, hours, magnitude = 3.0, 8.0, -300.0
    sim = _biased_sim(hours, onset_h, magnitude)
    source = L.EstimatedStart(sim, bias_tags=("reactor_pressure",))
    t, b, sd, held = [], [], [], []
    while sim.time_h < hours - 1e-9 and not sim.tripped:
        source.observe(sim.advance(1, keep_ends=True))
        est = source.estimate
        t.append(sim.time_h)
        b.append(est.sensor_bias["reactor_pressure"])
        sd.append(est.sensor_bias_std["reactor_pressure"])
        held.append(source.held_faults())
    t, b, sd = np.array(t), np.array(b), np.array(sd)
    assert not sim.tripped and t[-1] >= hours - 1e-9 and source.restarts == 0
    before = t <= onset_h + 1e-9  # the fault acts from the first scan starting at its onset
    flagged = np.array([bool(h) for h in held])
    z = b / sd
    after = np.flatnonzero(~before)
    first_flag = after[flagged[after]][0] if flagged[after].any() else None
    within = np.abs(b - magnitude) <= 0.25 * abs(magnitude)
    settled = next((i for i in after if within[i:].all()), None)
    with capsys.disabled():
        print(f"\nreactor-pressure bias {magnitude:g} kPa from {onset_h:g} h (PlantEKF, bias state on, 8 h):")
        print(f"  before onset: max |b|/sigma {np.abs(z[before]).max():.2f}, scans flagged {int(flagged[before].sum())}"
              f" of {int(before.sum())}, sigma {sd[before][-1]:.2f} kPa at onset")
        if first_flag is not None:
            print(f"  first flagged {t[first_flag] - onset_h:.3f} h after onset (b = {b[first_flag]:.1f} +- "
                  f"{sd[first_flag]:.2f} kPa)")
        if settled is not None:
            print(f"  within 25 % of {magnitude:g} for good from {t[settled] - onset_h:.3f} h after onset")
        print(f"  after onset: scans flagged {int(flagged[after].sum())} of {after.size}; "
              f"mean b {b[after].mean():.1f}, max |b - {magnitude:g}| {np.abs(b[after] - magnitude).max():.1f} kPa")
        for h in (2.0, 3.01, 3.05, 3.25, 3.5, 4.0, 5.0, 6.0, 7.0, 8.0):
            i = int(np.argmin(np.abs(t - h)))
            print(f"    t {t[i]:5.2f} h  b {b[i]:8.1f} +- {sd[i]:5.2f} kPa  flagged {flagged[i]}")
    assert not flagged[before].any()
    assert first_flag is not None and settled is not None
    assert t[settled] - onset_h <= 2.0
    last = held[-1].faults
    assert len(last) == 1 and last[0].kind is FaultKind.SENSOR_BIAS and last[0].tag == "reactor_pressure"
    assert last[0].value == b[-1] and last[0].rate_per_h == 0.0


@pytest.mark.slow
def test_the_shadow_holding_the_estimated_bias_predicts_the_coming_trip(capsys):
    """The motivating case: with the reactor-pressure transmitter 300 kPa low from 3 h
    the regulatory layer drives the true pressure up until it trips (run here to find
    when). A 6-h shadow started at 8 h from the estimate with the bias state, holding the
    flagged bias, predicts that trip (same reason, within half an hour); started from the
    filter without bias states it misses it."""
    onset_h, magnitude, at_h = 3.0, -300.0, 8.0
    actual = _biased_sim(20.0, onset_h, magnitude)
    actual.advance(2000)
    assert actual.tripped, "the biased loop does not trip within 20 h: no coming trip to predict"
    trip_h, reason = actual.state.trip_step * E.STEP_H, actual.state.trip.reason
    sim = _biased_sim(20.0, onset_h, magnitude)
    sources = {"bias state": L.EstimatedStart(sim, bias_tags=("reactor_pressure",)), "none": L.EstimatedStart(sim)}
    while sim.time_h < at_h - 1e-9:
        rec = sim.advance(1, keep_ends=True)
        for s in sources.values():
            s.observe(rec)
    assert trip_h > at_h + 0.5 and trip_h < at_h + 6.0  # a trip inside the shadow's horizon
    out = {}
    for name, s in sources.items():
        out[name] = predict(s.snapshot()(), sim.controller.copy(), sim.setpoints.copy(), None, 6.0,
                            s.held_disturbances(), faults=s.held_faults())
    with capsys.disabled():
        print(f"\nbiased reactor pressure: the loop trips at {trip_h:.2f} h ({reason}); 6-h shadows from {at_h:g} h:")
        for name, o in out.items():
            when = "no trip" if o.time_to_trip_h is None else f"trip at {at_h + o.time_to_trip_h:.2f} h ({o.trip_reason})"
            print(f"  {name:10s}: {when}, held {[h.as_dict() for h in sources[name].held_faults().faults]}, "
                  f"filter restarts {sources[name].restarts}")
    held = out["bias state"]
    assert held.trip_reason == reason and abs(at_h + held.time_to_trip_h - trip_h) <= 0.5
    assert out["none"].time_to_trip_h is None
