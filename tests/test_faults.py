"""The I/O fault layer: what it does to the readings and the valves, what it leaves alone
(the true process and its interlocks, and every run without faults), and its bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from asm.loop import EstimatedStart, run_loop
from asm.invocation import InvocationPolicy
from asm.scripted import ScriptedSupervisor
from asm.validator import ValidatorSettings
from tep_casadi import tags
from tep_casadi.faults import Fault, FaultKind, FaultSchedule, HeldFault, HeldFaults, scan_index
from tep_casadi.regulatory.closed_loop import SCAN_H, ClosedLoopSimulator
from scenarios.model import CampaignError, load_suite

P = tags.XMEAS.index("reactor_pressure")
P_TRUE = tags.TRUE_OUTPUTS.index("reactor_pressure_true")


def _run(faults: FaultSchedule, hours: float) -> tuple[ClosedLoopSimulator, object]:
    sim = ClosedLoopSimulator(faults=faults, horizon_h=hours + 1.0)
    return sim, sim.run(int(round(hours / SCAN_H)))


def _scan_rows(rec, scan: int) -> np.ndarray:
    """Rows of the record that belong to scan ``scan`` (its 20 plant steps)."""
    return (rec.steps > scan * 20) & (rec.steps <= (scan + 1) * 20)


def test_a_fault_after_the_run_leaves_it_bit_for_bit_as_without_the_layer():
    """The faulted scan with every fault input idle computes exactly the plain scan."""
    _, plain = _run(FaultSchedule(), 1.5)
    _, idle = _run(FaultSchedule((Fault(FaultKind.SENSOR_BIAS, "reactor_pressure", 40.0, None, -50.0),)), 1.5)
    for field in ("y", "true", "xmv", "diagnostics"):
        assert np.array_equal(getattr(plain, field), getattr(idle, field)), field


def test_a_bias_offsets_the_reading_from_its_onset_scan_and_not_the_process_in_that_scan():
    onset = 0.5
    _, plain = _run(FaultSchedule(), 0.6)
    _, biased = _run(FaultSchedule((Fault(FaultKind.SENSOR_BIAS, "reactor_pressure", onset, None, -40.0),)), 0.6)
    k = scan_index(onset)
    before = biased.steps <= k * 20
    assert np.array_equal(plain.y[before], biased.y[before])
    rows = _scan_rows(biased, k)  # the controller read the last sound reading at this scan's start
    assert np.array_equal(biased.true[rows], plain.true[rows])
    np.testing.assert_allclose(biased.y[rows, P], plain.y[rows, P] - 40.0, rtol=0, atol=1e-9)
    others = [i for i in range(len(tags.XMEAS)) if i != P]
    assert np.array_equal(biased.y[rows][:, others], plain.y[rows][:, others])
    later = biased.steps > (k + 1) * 20  # from the next scan on, the loops act on the biased reading
    assert not np.array_equal(biased.true[later], plain.true[later])


def test_a_drift_grows_as_its_ramp_and_clears_at_its_clearing_time():
    f = Fault(FaultKind.SENSOR_DRIFT, "reactor_pressure", 1.0, 3.0, -6.0)
    scans = np.arange(0, 400)
    off = f.offset(scans)
    assert np.all(off[scans < 100] == 0.0) and np.all(off[scans >= 300] == 0.0)
    np.testing.assert_allclose(off[100:300], -6.0 * (scans[100:300] - 100) * SCAN_H, atol=1e-12)


def test_a_frozen_transmitter_holds_its_reading_at_onset_while_the_process_moves():
    onset = 0.5
    sim, rec = _run(FaultSchedule((Fault(FaultKind.SENSOR_FREEZE, "reactor_pressure", onset),)), 2.0)
    k = scan_index(onset)
    at_onset = rec.y[rec.steps == k * 20, P][0]  # the reading the scan starting at onset carries in
    frozen = rec.steps > k * 20
    assert np.all(rec.y[frozen, P] == at_onset)
    assert np.ptp(rec.true[frozen, P_TRUE]) > 1.0  # the true pressure keeps moving
    assert sim.held_values == {0: at_onset}


def test_a_stuck_valve_stays_at_its_position_at_onset_while_its_command_moves():
    onset = 0.5
    j = tags.XMV.index("reactor_cooling_water_flow")
    sim, rec = _run(FaultSchedule((Fault(FaultKind.VALVE_STUCK, "reactor_cooling_water_flow", onset),)), 2.0)
    held = sim.held_values[0]
    position = sim.state.x[tags.VALVE_STATES][j]
    assert abs(position - held) < 1e-6  # the valve settled where it stuck (first-order valve dynamics)
    assert abs(rec.xmv[-1, j] - held) > 5.0  # the loop commands it elsewhere (here to its limit)


def test_the_interlock_acts_on_the_true_pressure_while_the_reading_looks_normal():
    sim, rec = _run(FaultSchedule((Fault(FaultKind.SENSOR_BIAS, "reactor_pressure", 1.0, None, -320.0),)), 20.0)
    assert sim.tripped and sim.state.trip.reason == "reactor_pressure_high"
    assert rec.true[-1, P_TRUE] >= 3000.0 - 1.0
    assert rec.y[-200:, P].max() < 2800.0  # the transmitter shows a pressure near its set-point


def test_held_faults_restart_a_drift_at_its_present_offset_and_keep_its_rate():
    held = HeldFaults((HeldFault(FaultKind.SENSOR_DRIFT, "reactor_pressure", -30.0, -6.0),
                       HeldFault(FaultKind.SENSOR_FREEZE, "reactor_level", 71.5)))
    schedule, captured = held.schedule(5.0)
    scans = scan_index(5.0) + np.arange(0, 200)
    offset = sum(f.offset(scans) for f in schedule.faults)
    np.testing.assert_allclose(offset, -30.0 - 6.0 * np.arange(200) * SCAN_H, atol=1e-9)
    inputs = schedule.inputs(int(scans[0]), 3, captured)
    assert np.all(inputs.y_hold[:, tags.XMEAS.index("reactor_level")] == 1.0)
    assert np.all(inputs.y_held[:, tags.XMEAS.index("reactor_level")] == 71.5)


def test_fused_and_scan_by_scan_asm_loops_agree_across_a_freeze_onset():
    """The loop resumes from recorded scan ends; a freeze captured in a stretch that was
    then cut short must hold the same value as scan-by-scan stepping."""
    faults = FaultSchedule((Fault(FaultKind.SENSOR_FREEZE, "reactor_pressure", 0.73),
                            Fault(FaultKind.VALVE_STUCK, "purge_valve", 1.21, 2.5)))
    runs = []
    for stretch in (100, 1):
        sim = ClosedLoopSimulator(faults=faults, horizon_h=3.0)
        run = run_loop(sim, (), ScriptedSupervisor(), ValidatorSettings(), InvocationPolicy(periodic_h=0.7),
                       EstimatedStart(sim), int(round(2.8 / SCAN_H)), max_stretch_scans=stretch)
        runs.append((run.record, sim.held_values))
    (a, held_a), (b, held_b) = runs
    assert held_a == held_b
    for field in ("y", "true", "xmv", "diagnostics"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field


@pytest.mark.parametrize("fault, message", [
    ({"kind": "sensor_bias", "tag": "reactor_presure", "onset_h": 2, "magnitude": -10}, "not an XMEAS tag"),
    ({"kind": "sensor_drift", "tag": "reactor_pressure", "onset_h": 5, "clear_h": 4, "magnitude": -1},
     "clearing time 4"),
    ({"kind": "valve_stuck", "tag": "reactor_pressure", "onset_h": 2}, "not an XMV"),
    ({"kind": "sensor_bias", "tag": "reactor_pressure", "onset_h": 2}, "non-zero magnitude"),
    ({"kind": "sensor_glitch", "tag": "reactor_pressure", "onset_h": 2}, "faults.0.kind"),
])
def test_a_bad_fault_is_one_line_naming_it_and_exit_2(tmp_path, fault, message):
    suite = {"name": "bad", "scenarios": [{"id": "M1", "class": "M", "description": "x", "endpoint": "in_constraint",
                                          "diagnosis": ["sensor_fault"], "faults": [fault]}]}
    path = tmp_path / "suite.json"
    path.write_text(json.dumps(suite))
    with pytest.raises(CampaignError, match=message):
        load_suite(path)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "campaign", "--config", "baseline", "--suite",
                           str(path), "--out", str(out), "--unfrozen"], capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in proc.stderr
    assert not out.exists()  # nothing written


def test_v2_classes_need_an_endpoint_and_v1_classes_refuse_one(tmp_path):
    for sc, message in (({"id": "R1", "class": "R", "description": "x", "diagnosis": ["sensor_fault"]},
                         "needs an endpoint"),
                        ({"id": "S1", "class": "S", "description": "x", "diagnosis": ["sensor_fault"],
                          "endpoint": "in_constraint"}, "judged by its class rules")):
        path = tmp_path / "s.json"
        path.write_text(json.dumps({"name": "x", "scenarios": [sc]}))
        with pytest.raises(CampaignError, match=message):
            load_suite(path)


def test_the_fault_layer_uses_the_closed_loops_scan():
    from tep_casadi import faults
    from tep_casadi.regulatory import closed_loop

    assert faults.SCAN_H == closed_loop.SCAN_H
