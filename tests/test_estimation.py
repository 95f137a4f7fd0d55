"""The EKF, the what-if simulator and the whatif command."""

import json
import warnings

import numpy as np
import pytest

from estimation import ekf as E
from scenarios.cli import main
from estimation.whatif import shadow_loop, state_from_estimate
from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.disturbances import IdvEvent, IdvSchedule
from tep_casadi.msflag import DEFAULT_MSFLAG, MSFlag
from tep_casadi.regulatory.actions import parse_action
from tep_casadi.regulatory.closed_loop import ClosedLoopSimulator
from tep_casadi.regulatory.controller import BASELINE, REFERENCE

warnings.filterwarnings("ignore", category=RuntimeWarning)

GROUPS = {
    "reactor holdups": [i for i, n in enumerate(tags.STATES.names) if n.startswith("reactor_holdup")],
    "separator holdups": [i for i, n in enumerate(tags.STATES.names) if n.startswith("separator_holdup")],
    "stripper holdups": [i for i, n in enumerate(tags.STATES.names) if n.startswith("stripper_holdup")],
    "header holdups": [i for i, n in enumerate(tags.STATES.names) if n.startswith("header_holdup")],
    "internal energies": [i for i, n in enumerate(tags.STATES.names) if n.endswith("internal_energy")],
    "coolant temperatures": [i for i, n in enumerate(tags.STATES.names) if n.endswith("outlet_temperature")],
    "valves": list(range(tags.VALVE_STATES.start, tags.VALVE_STATES.stop)),
}


def test_what_if_equals_the_true_plant_with_the_true_state():
    """No disturbance, noise off, estimate = true state: same model, same step, same result."""
    true = ClosedLoopSimulator(IdvSchedule((), DEFAULT_MSFLAG | MSFlag.NO_MEASUREMENT_NOISE), horizon_h=10.0,
                               configuration=BASELINE)
    true.advance(200)
    shadow = shadow_loop(true.state, true.controller.copy(), true.setpoints.copy(), 6.0)
    a, b = true.run(600), shadow.run(600)
    assert np.abs(a.true - b.true).max() <= 1e-9 * np.abs(a.true).max()
    assert np.abs(a.y - b.y).max() <= 1e-9 * np.abs(a.y).max()


def _scan_by_scan(sim, n):
    recs, xs = [], []
    for _ in range(n):
        recs.append(sim.advance(1))
        xs.append(sim.state.x.copy())
    cat = lambda f: np.concatenate([getattr(r, f) for r in recs])  # noqa: E731
    return cat("steps"), cat("y"), cat("xmv"), np.array(xs)


def test_ekf_converges_from_a_perturbed_estimate(capsys):
    sim = ClosedLoopSimulator(IdvSchedule(), horizon_h=3.0, configuration=REFERENCE)
    steps, y, xmv, xs = _scan_by_scan(sim, 200)
    rng = np.random.default_rng(7)
    x0 = np.array(k.INITIAL_STATE)
    x0_bad = x0 + E._initial_state_std(x0, 0.02) * rng.standard_normal(x0.size)
    ekf = E.PlantEKF(x0_bad, x0_rel_std=0.02)
    est = E.filter_record(ekf, steps, y, xmv, sim.plant.gas_due, sim.plant.product_due)
    ex = np.array([e.x for e in est])
    sd = np.array([e.std[E.SLICE_X] for e in est])
    z = np.abs(ex - xs) / sd
    assert np.all(z[-1] < 3.0), tags.STATES.names[int(z[-1].argmax())]
    with capsys.disabled():
        print("\nEKF from a 2 % perturbed estimate, at 2 h (max |error|/sigma, max relative error) by state group:")
        for name, idx in GROUPS.items():
            rel = np.abs(ex[-1, idx] - xs[-1, idx]) / np.maximum(np.abs(xs[-1, idx]), 1e-9)
            print(f"  {name:22s} {z[-1, idx].max():5.2f}   {rel.max():.2e}")
    P = ekf.filter.P  # symmetric positive definite after 200 updates
    assert np.allclose(P, P.T) and np.linalg.eigvalsh(P).min() > 0


@pytest.mark.parametrize("idv, at_h, gain", [(1, 3.5, 10.0), (6, 3.0, 2.0)])
def test_inferred_disturbance_beats_nominal_prediction(idv, at_h, gain, capsys):
    sim = ClosedLoopSimulator(IdvSchedule((IdvEvent(idv, 1.0, 2.0),)), horizon_h=at_h + 6.5, configuration=BASELINE)
    rec = sim.advance(int(at_h * 100))
    est = E.filter_record(E.PlantEKF(), rec.steps, rec.y, rec.xmv, sim.plant.gas_due, sim.plant.product_due)[-1]
    start = state_from_estimate(est, sim.state.step, sim.state.y, rec.xmv[-1])
    inferred = shadow_loop(start, sim.controller, sim.setpoints, 6.0, est.disturbance_vector()).run(600)
    nominal = shadow_loop(start, sim.controller, sim.setpoints, 6.0, None).run(600)
    actual = sim.run(600)
    p = tags.TRUE_OUTPUTS.index("reactor_pressure_true")
    n = min(len(actual.true), len(inferred.true), len(nominal.true))
    rms_i = float(np.sqrt(np.mean((inferred.true[:n, p] - actual.true[:n, p]) ** 2)))
    rms_n = float(np.sqrt(np.mean((nominal.true[:n, p] - actual.true[:n, p]) ** 2)))
    with capsys.disabled():
        print(f"\nIDV {idv}: 6-h reactor-pressure prediction RMS, inferred {rms_i:.1f} kPa, nominal {rms_n:.1f} kPa")
    assert rms_i * gain < rms_n


@pytest.mark.slow
def test_covariance_stays_spd_over_48_h():
    sim = ClosedLoopSimulator(IdvSchedule((IdvEvent(8, 1.0, 1.0),)), horizon_h=48.0, configuration=REFERENCE)
    rec = sim.advance(4800)
    f = E.PlantEKF()
    for i, e in enumerate(E.filter_record(f, rec.steps, rec.y, rec.xmv, sim.plant.gas_due, sim.plant.product_due)):
        assert np.all(np.isfinite(e.x))
    P = f.filter.P
    assert np.allclose(P, P.T) and np.linalg.eigvalsh(P).min() > 0


def test_projection_restores_bounds():
    f = E.PlantEKF()
    s = f.filter.x.copy()
    s[E.NX + 2] = -0.3  # A-feed loss below 0
    s[tags.STATES.index("stripper_holdup_b")] = -0.01
    f.filter.x = s
    f._project()
    assert f.projected and np.all(f.filter.x >= f._lo - 1e-12) and np.all(f.filter.x <= f._hi + 1e-12)


def test_whatif_command(capsys):
    code = main(["whatif", "--scenario", "S1", "--seed", "1", "--at", "3", "--action",
                 '{"kind": "activate", "component": "trims"}', "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    for key in ("predicted", "hold", "actual"):
        for field in ("within_constraints", "time_to_trip_h", "trip_reason", "min_margins", "pct_g_end"):
            assert field in out[key]
    assert out["predicted"]["within_constraints"] and out["actual"]["within_constraints"]
    assert not out["hold"]["within_constraints"] and out["hold"]["trip_reason"] == "reactor_pressure_high"


@pytest.mark.parametrize("args, words", [
    (["--action", '{"kind": "valve", "xmv": 3}'], "not an action"),
    (["--action", '{"kind": "setpoint", "setpoint": "speed", "value": 1}'], "not an action"),
    (["--action", "not json"], "not an action"),
    (["--at", "60"], "--at"),
    (["--scenario", "Z9"], "unknown scenario"),
])
def test_whatif_bad_input(args, words, capsys):
    base = {"--scenario": "S1", "--at": "3", "--action": '{"kind": "none"}'}
    for flag, value in zip(args[::2], args[1::2]):
        base[flag] = value
    argv = ["whatif"] + [x for kv in base.items() for x in kv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0]


def test_actions_parse():
    assert parse_action('{"kind": "procedure", "procedure": "staged_cut_25"}').procedure.value == "staged_cut_25"
    assert parse_action('{"kind": "setpoint", "setpoint": "production_rate", "value": 20.5}').value == 20.5


def test_the_estimators_bench_module_reports_its_two_timings():
    """``tep-asm bench``'s estimator figures come from estimation.bench (each layer times
    itself): one EKF step, one 6-h rollout at 1.8 and 3.6 s, 16 rollouts batched and
    alone, all positive, in milliseconds (and the batch's ratio to one rollout)."""
    from estimation.bench import run_estimation_benchmark

    r = run_estimation_benchmark()
    assert set(r) == {"ekf_step_ms", "whatif_6h_ms", "whatif_6h_3p6s_step_ms", "batch_16x6h_ms",
                      "batch_16x6h_over_one", "sixteen_alone_16x6h_ms"} and all(v > 0 for v in r.values())
