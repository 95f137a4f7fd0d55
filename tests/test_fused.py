"""Fused scans and batched rollouts change the speed, never the run.

The closed loop run many scans per compiled call, the ASM loop run to its next event in
one call, and K shadow rollouts run in one batched call must each give, bit for bit,
what stepping one scan or one rollout at a time gives.
"""

from __future__ import annotations

import numpy as np
import pytest

from asm.invocation import InvocationPolicy
from asm.loop import run_loop
from asm.validator import ValidatorSettings
from estimation.whatif import predict, roll_out_batch, roll_out_horizons
from scenarios.campaign import BENCHMARK
from scenarios.configs import config
from scenarios.episode import _source, simulator_for, supervisor_for
from scenarios.model import load_suite
from tep_casadi.disturbances import IdvEvent, IdvSchedule
from tep_casadi.regulatory.actions import parse_action
from tep_casadi.regulatory.closed_loop import SCAN_H, ClosedLoopSimulator, ScanRecord
from tep_casadi.regulatory.controller import BASELINE, REFERENCE

FIELDS = ("steps", "y", "true", "xmv", "scan_steps", "diagnostics")


def _same_record(a: ScanRecord, b: ScanRecord) -> None:
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


def test_many_scans_per_call_equal_one_scan_per_call_and_their_ends_resume_exactly():
    schedule = IdvSchedule((IdvEvent(1, 1.0, 0.5), IdvEvent(13, 1.0, 1.5)))
    fused = ClosedLoopSimulator(schedule, horizon_h=4.0, configuration=REFERENCE, noise_seed=7.0)
    single = ClosedLoopSimulator(schedule, horizon_h=4.0, configuration=REFERENCE, noise_seed=7.0)
    rec = fused.advance(250, keep_ends=True)
    parts = []
    for i in range(250):
        parts.append(single.advance(1))
        end = rec.ends[i]
        np.testing.assert_array_equal(end.plant.x, single.state.x)
        np.testing.assert_array_equal(end.controller, single.controller)
        np.testing.assert_array_equal(end.plant.y, single.state.y)
        _same_record(rec.scan(i), parts[-1])
    _same_record(rec, ScanRecord.concat(parts))
    # resuming from a recorded end continues exactly as the loop that stopped there
    resumed = ClosedLoopSimulator(schedule, horizon_h=4.0, configuration=REFERENCE, noise_seed=7.0)
    resumed.advance(250, keep_ends=True)
    resumed.resume(rec.ends[99])
    _same_record(resumed.advance(20), ScanRecord.concat(parts[100:120]))


def test_a_tripping_loop_records_the_same_trip_fused_and_scan_by_scan():
    """S1 under the baseline alone trips on high reactor pressure near 5.7 h."""
    s1 = next(s for s in load_suite(BENCHMARK).scenarios if s.id == "S1")
    fused, single = (simulator_for(s1, 1, BASELINE, 8.0) for _ in range(2))
    rec = fused.advance(800, keep_ends=True)
    parts = []
    while not single.tripped and len(parts) < 800:
        parts.append(single.advance(1))
    assert fused.tripped and single.tripped
    assert fused.state.trip_step == single.state.trip_step and fused.state.trip == single.state.trip
    _same_record(rec, ScanRecord.concat(parts))
    assert rec.ends[-1].plant.trip_step == fused.state.trip_step


@pytest.mark.parametrize("name, key, hours, acts", [("scripted", "S1_seed1", 6.0, True),
                                                    ("scripted-oracle", "S2_seed2", 6.0, True),
                                                    ("scripted", "Q1_seed1", 5.0, False)])
def test_the_fused_asm_loop_runs_exactly_the_scan_by_scan_loop(name, key, hours, acts):
    """Periodic and alarm invocations, accepted activations and set-point moves, a
    scheduled set-point change; the EKF-started and the true-state shadow."""
    suite = load_suite(BENCHMARK)
    sid, seed = key.split("_seed")
    scenario = next(s for s in suite.scenarios if s.id == sid)
    cfg = config(name)
    runs = []
    for stretch in (100, 1):
        sim = simulator_for(scenario, int(seed), cfg.regulatory.configuration, hours)
        runs.append(run_loop(sim, scenario.setpoints, supervisor_for(cfg, scenario, int(seed)),
                             ValidatorSettings(mode=cfg.validator), InvocationPolicy(),
                             _source(cfg.shadow_start, sim), int(round(hours / SCAN_H)), cfg.operating_target,
                             max_stretch_scans=stretch))
    fused, single = runs
    assert len(single.log) >= 2, "the window should hold invocations"
    assert fused.log == single.log
    assert fused.accepted_actions == single.accepted_actions
    assert (single.accepted_actions > 0) == acts
    _same_record(fused.record, single.record)


ACTIONS = (None, '{"kind":"activate","component":"trims"}', '{"kind":"activate","component":"overrides"}',
           '{"kind":"setpoint","setpoint":"reactor_pressure","value":2750}',
           '{"kind":"procedure","procedure":"staged_cut_25"}', '{"kind":"procedure","procedure":"depressurize_step"}',
           '{"kind":"shutdown"}', '{"kind":"setpoint","setpoint":"production_rate","value":26}')


@pytest.fixture(scope="module")
def upset():
    from asm.bench import upset_fixture

    return upset_fixture()


def test_a_batch_of_rollouts_equals_each_rollout_alone(upset):
    actions = [None if a is None else parse_action(a) for a in ACTIONS]
    alone = [predict(upset.start, upset.controller, upset.setpoint_vector, a, 6.0, upset.w) for a in actions]
    batch = roll_out_batch(upset.start, upset.controller, upset.setpoint_vector, actions, 6.0, upset.w)
    assert batch == alone
    # the fixture exercises both branches: some copies trip inside the horizon, some hold
    assert {o.within_constraints for o in alone if not o.shutdown_ordered} == {True, False}


def test_shorter_horizons_are_the_first_part_of_the_longest_rollout(upset):
    actions = [None if a is None else parse_action(a) for a in ACTIONS[:5]]
    horizons = (0.5, 3.0, 1.0)
    table = roll_out_horizons(upset.start, upset.controller, upset.setpoint_vector, actions, horizons, upset.w)
    for h, row in zip(horizons, table):
        assert row == [predict(upset.start, upset.controller, upset.setpoint_vector, a, h, upset.w) for a in actions]


def test_a_batch_records_each_copy_as_its_own_shadow_loop_would(upset):
    """Trajectories, not only outcomes: every model step's true outputs of each batched
    copy equal those of a shadow loop given that action alone."""
    from estimation.whatif import batched_paths, shadow_loop
    from tep_casadi import tags
    from tep_casadi.regulatory.actions import apply, later_steps

    actions = [None if a is None else parse_action(a) for a in ACTIONS]
    paths = batched_paths(upset.start, upset.controller, upset.setpoint_vector, actions, 3.0, upset.w)
    for action, path in zip(actions, paths):
        loop = shadow_loop(upset.start, upset.controller, upset.setpoint_vector, 3.0, upset.w)
        later = ()
        if action is not None:
            later = later_steps(action, dict(zip(tags.SETPOINTS.names, loop.setpoints.tolist())), loop.time_h)
            if apply(action, loop):
                assert path is None  # a shutdown is not rolled out
                continue
        rec = loop.run(int(round(3.0 / SCAN_H)), later)
        np.testing.assert_array_equal(path.true, rec.true)
