"""The second suite as data: frozen by its own hash, its pilot disjoint, its endpoints
judged and reported without touching a first-suite line, its calibration rules."""

from __future__ import annotations

import json

import pytest

from scenarios.calibrate import judge, table
from scenarios.campaign import BENCHMARK, BENCHMARK_V2, FROZEN_MANIFESTS, CampaignError, check_frozen, load_frozen
from scenarios.compare import met
from scenarios.configs import config
from scenarios.episode import LATER_RESULT_FIELDS, EpisodeResult, run_episode
from scenarios.model import V2_CLASSES, Endpoint, load_suite
from scenarios.results import LATER_SUMMARY_FIELDS, summarize

V2 = load_suite(BENCHMARK_V2)
PILOT_V2 = load_suite(BENCHMARK_V2.with_name("pilot_v2.json"))


def test_v2_is_frozen_by_its_own_hash_and_v1_keeps_its_own():
    frozen = load_frozen(V2.name)
    assert frozen.sha256 == V2.sha256() and frozen.suite == V2.name
    assert load_frozen().sha256 == load_suite(BENCHMARK).sha256()
    assert FROZEN_MANIFESTS["tep-asm-benchmark-v1"].name == "manifest.json"
    with pytest.raises(CampaignError, match="frozen manifest"):
        check_frozen(V2.model_copy(update={"horizon_h": 47.0}), unfrozen=False)


def test_v2_has_at_least_15_scenarios_of_the_new_classes_each_with_an_endpoint_and_a_fault():
    assert len(V2.scenarios) >= 15 and len(V2.seeds) >= 3 and V2.horizon_h == 48.0
    assert all(s.scenario_class in V2_CLASSES and s.endpoint is not None and s.faults for s in V2.scenarios)
    assert {s.endpoint for s in V2.scenarios} == {Endpoint.IN_CONSTRAINT, Endpoint.RESTORATION}
    assert any(len({f.onset_h for f in s.faults} | {d.onset_h for d in s.disturbances}) > 1 for s in V2.scenarios)
    assert any(f.clear_h is not None for s in V2.scenarios for f in s.faults)


def test_the_v2_pilot_is_disjoint_from_the_suite():
    key = lambda s: (s.faults, s.disturbances, s.setpoints, s.production_rate)  # noqa: E731
    assert len(PILOT_V2.scenarios) >= 6 and all(s.id.startswith("P") for s in PILOT_V2.scenarios)
    assert not {key(s) for s in V2.scenarios} & {key(s) for s in PILOT_V2.scenarios}


def test_a_first_suite_line_carries_none_of_the_second_suites_fields_and_a_second_suite_line_all():
    v1 = load_suite(BENCHMARK).scenario("S1")
    line = json.loads(run_episode(v1, 1, config("reference"), horizon_h=2.0).to_json())
    assert not set(LATER_RESULT_FIELDS) & set(line)
    sc = V2.scenarios[0]
    r = run_episode(sc, 1, config("baseline"), horizon_h=4.0)
    line2 = json.loads(r.to_json())
    assert set(LATER_RESULT_FIELDS) <= set(line2) and line2["endpoint_met"] == r.success
    s1 = summarize(None, [EpisodeResult.model_validate(line)], "v1", "x", True, "reference")
    assert not set(LATER_SUMMARY_FIELDS) & set(json.loads(s1.to_json()))
    s2 = summarize(None, [r], V2.name, V2.sha256(), False, "baseline")
    assert {"endpoint_met", "endpoint_met_fraction", "lost_production_m3_per_episode"} <= set(json.loads(s2.to_json()))


def _result(sc, seed, cfg, ok, restored=True):
    return EpisodeResult(scenario=sc.id, **{"class": sc.scenario_class.value}, seed=seed, config=cfg, success=ok,
                         trip=not ok, trip_reason=None if ok else "reactor_pressure_high",
                         time_to_trip_h=None if ok else 10.0, shutdown_ordered=False, hours_simulated=48.0,
                         peak_reactor_pressure_kpa=2800.0, constraint_violation={}, operating_cost_usd=0.0,
                         mean_operating_cost_usd_per_h=0.0, off_spec_product_kmol=0.0, grade_offset_mol_pct=None,
                         commanded_pct_g=53.7, endpoint_met=ok and restored, restored=restored,
                         lost_production_m3=0.0)


def test_calibration_rules_discriminating_and_solvable_on_every_seed():
    sc = next(s for s in V2.scenarios if s.endpoint is Endpoint.RESTORATION)
    seeds = V2.seeds
    ref = [_result(sc, s, "reference", False) for s in seeds]
    good = [_result(sc, s, "search-oracle", True) for s in seeds]
    v = judge(sc, ref, ref, good)
    assert v.consistent
    v = judge(sc, ref, ref, good[:-1] + [_result(sc, seeds[-1], "search-oracle", True, restored=False)])
    assert not v.consistent and f"misses it on seeds [{seeds[-1]}]" in v.why
    held = ref[:1] + [_result(sc, seeds[1], "reference", True)] + ref[2:]
    v = judge(sc, held, held, good)
    assert not v.consistent and "not discriminating" in v.why
    assert "| NO | yes |" in table([v])
    with pytest.raises(CampaignError, match="missing"):
        judge(sc, ref, ref, good[:1])


def test_the_binary_endpoint_is_the_scenarios_own():
    sc = next(s for s in V2.scenarios if s.endpoint is Endpoint.RESTORATION)
    in_constraint_not_restored = _result(sc, 1, "x", True, restored=False)
    assert in_constraint_not_restored.success and not met(in_constraint_not_restored)


def test_detection_of_a_biased_pressure_transmitter_by_the_bias_state_and_no_flag_before_it():
    from scenarios.studies.detection import detect

    sc = next(s for s in V2.scenarios if any(f.kind.value == "sensor_bias" for f in s.faults) and not s.disturbances)
    row = detect(sc, 1, 12.0)
    assert row.bias_delay_h is not None and row.bias_delay_h <= 0.05  # a few hundred kPa: the first scans
    assert row.bias_false_flag_scans == 0 and row.bias_scans_before_onset > 100
    assert row.residual_false_flag_rate == 0.0 and 0.0 < row.residual_raw_flag_rate < 0.15


def test_detection_measures_the_size_of_a_stuck_valve_against_what_the_fault_layer_held():
    """A valve that sticks and frees: the FDI's size is judged against the position the
    fault layer captured at its onset (the study once looked it up under the suite's own
    fault type and stopped there)."""
    from scenarios.studies.detection import detect

    sc = next(s for s in V2.scenarios if any(f.kind.value == "valve_stuck" and f.clear_h is not None for f in s.faults)
              and not s.disturbances)
    row = detect(sc, 1, 6.0)
    assert row.fdi_delay_h is not None, row  # this valve's loop loses its level: the evidence is there
    assert row.fdi_magnitude_error is not None and row.fdi_magnitude_error < 0.05, row


def test_class_u_is_answered_by_set_point_moves_alone_on_every_seed():
    """Class U: discriminating and solvable, and the oracle's answer on every seed is
    set-point moves alone (no protection, procedure or instrument action)."""
    from scenarios.model import Scenario

    sc = Scenario.model_validate({"id": "U1", "class": "U", "description": "x", "diagnosis": ["kinetics_drift"],
                                  "disturbances": [{"channel": 13, "onset_h": 2.0}], "endpoint": "in_constraint"})
    seeds = V2.seeds
    ref = [_result(sc, s, "reference", False) for s in seeds]
    good = [_result(sc, s, "search-oracle", True) for s in seeds]
    moves = [("setpoint", "setpoint")] * len(seeds)
    assert judge(sc, ref, ref, good, moves).consistent
    v = judge(sc, ref, ref, good, moves[:-1] + [("setpoint", "procedure")])
    assert not v.consistent and f"not set-point moves alone on seeds [{seeds[-1]}]" in v.why
    assert not judge(sc, ref, ref, good, moves[:-1] + [()]).consistent  # holding alone is not an answer
    with pytest.raises(CampaignError, match="invocation logs"):
        judge(sc, ref, ref, good)


def test_the_kinds_of_the_accepted_actions_are_read_from_the_log(tmp_path):
    from scenarios.calibrate import accepted_kinds

    log = tmp_path / "e.log.jsonl"
    attempts = [[{"accepted": True, "proposal": '{"diagnosis":"none","action":{"kind":"none"}}'}],
                [{"accepted": False, "proposal": '{"action":{"kind":"procedure","procedure":"staged_cut_25"}}'},
                 {"accepted": True, "proposal": '{"action":{"kind":"setpoint","setpoint":"pct_g","value":50}}'}],
                [{"accepted": True, "proposal": '{"action":{"kind":"substitute","tag":"reactor_level"}}'}]]
    log.write_text("".join(json.dumps({"time_h": i, "attempts": a}) + "\n" for i, a in enumerate(attempts)))
    assert accepted_kinds(log) == ("setpoint", "substitute")
