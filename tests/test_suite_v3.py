"""The third suite (scenarios/data/benchmark_v3.json): frozen by its own hash beside the
first two, as broad as the breadth rules ask (read from the frozen file), in the interface
with the instrument actions, and with a pilot that shares none of its scenarios."""

from __future__ import annotations

import json

import pytest

from scenarios.breadth import violations
from scenarios.campaign import BENCHMARK, BENCHMARK_V2, BENCHMARK_V3, CampaignError, check_frozen, load_frozen
from scenarios.model import Endpoint, ScenarioClass, load_suite
from tep_casadi.regulatory.actions import ActionSet

V3 = load_suite(BENCHMARK_V3)
PILOT_V3 = load_suite(BENCHMARK_V3.with_name("pilot_v3.json"))


def test_v3_is_frozen_by_its_own_hash_and_the_first_two_keep_theirs():
    assert check_frozen(V3, unfrozen=False).sha256 == V3.sha256()
    assert load_frozen("tep-asm-benchmark-v1").sha256.startswith("686e08a1")
    assert load_frozen("tep-asm-benchmark-v2").sha256.startswith("aaada98e")
    assert check_frozen(load_suite(BENCHMARK), unfrozen=False) and check_frozen(load_suite(BENCHMARK_V2), unfrozen=False)
    with pytest.raises(CampaignError, match="refreeze"):
        check_frozen(V3.model_copy(update={"horizon_h": 47.0}), unfrozen=False)


def test_the_frozen_suite_meets_every_breadth_rule_with_its_pilot():
    assert violations(V3, PILOT_V3) == []


def test_every_scenario_offers_the_instrument_actions_and_the_analyzer_faults_are_judged_on_the_grade():
    assert {s.interface for s in V3.scenarios} == {ActionSet.INSTRUMENTS}
    analyzer = [s for s in V3.scenarios if any(f.tag == "product_g" for f in s.faults)]
    assert analyzer and all(s.endpoint is Endpoint.GRADE for s in analyzer)
    # the grade endpoint needs the %G loop: each analyzer scenario commands a grade change
    assert all(any(sp.name == "pct_g" for sp in s.setpoints) for s in analyzer)
    assert any(s.scenario_class is ScenarioClass.UNANTICIPATED for s in V3.scenarios)


def test_the_pilot_is_development_only():
    assert len(PILOT_V3.scenarios) >= 6 and all(s.scenario_class is ScenarioClass.PILOT for s in PILOT_V3.scenarios)
    assert PILOT_V3.sha256() != V3.sha256() and load_frozen(PILOT_V3.name) is None


def test_every_scenario_is_one_of_the_screened_candidates():
    """The suite's scenarios are candidates as screened (scenarios/data/candidates_v3.json,
    docs/results/v3_screening.md): the same plant, faults and endpoint, renumbered."""
    cands = load_suite(BENCHMARK_V3.with_name("candidates_v3.json"))
    what = lambda s: json.dumps(s.model_dump(mode="json", include={"faults", "disturbances", "setpoints",  # noqa: E731
                                                                   "production_rate", "endpoint"}), sort_keys=True)
    screened = {what(c) for c in cands.scenarios}
    assert all(what(s) in screened for s in V3.scenarios + PILOT_V3.scenarios)
