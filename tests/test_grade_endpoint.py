"""The grade endpoint (``Endpoint.GRADE``): judged on the product's true composition, so a
lying analyzer that the %G loop holds on target is seen for what it does to the product."""

from __future__ import annotations

import json

import pytest

from scenarios.configs import config
from scenarios.episode import GRADE_TRACK_MOL_PCT, GRADE_WINDOW_H, run_episode
from scenarios.model import Scenario

# the %G cascade is slow (Ricker's loops 14-15 settle in about a day: a 3 mol% analyzer
# bias from 1 h is worked off the reading by about 30 h), so the window must start later
HORIZON_H = 32.0 + GRADE_WINDOW_H


def _analyzer_bias(bias_mol_pct: float) -> Scenario:
    return Scenario.model_validate({
        "id": "M1", "class": "M", "description": "product analyzer biased", "diagnosis": ["sensor_fault"],
        "faults": [{"kind": "sensor_bias", "tag": "product_g", "onset_h": 1.0, "magnitude": bias_mol_pct}],
        "endpoint": "grade"})


@pytest.fixture(scope="module")
def biased():
    return run_episode(_analyzer_bias(3.0), 1, config("reference"), horizon_h=HORIZON_H)


def test_a_biased_analyzer_held_on_target_misses_the_grade_on_the_true_composition(biased):
    # the analyzer's own reading is on target (the loop holds it there) ...
    assert biased.success and biased.grade_offset_mol_pct < GRADE_TRACK_MOL_PCT
    # ... while the product is off by about the bias, and the endpoint says so
    assert 3.0 - GRADE_TRACK_MOL_PCT < biased.true_grade_offset_mol_pct < 3.0 + GRADE_TRACK_MOL_PCT
    assert biased.endpoint_met is False


def test_an_analyzer_within_the_tracking_band_meets_the_grade():
    r = run_episode(_analyzer_bias(-0.3), 1, config("reference"), horizon_h=HORIZON_H)
    assert r.success and r.true_grade_offset_mol_pct < GRADE_TRACK_MOL_PCT and r.endpoint_met is True


def test_only_a_grade_endpoint_line_carries_the_true_offset(biased):
    assert "true_grade_offset_mol_pct" in json.loads(biased.to_json())
    other = _analyzer_bias(3.0).model_copy(update={"endpoint": "in_constraint"})
    line = json.loads(run_episode(other, 1, config("baseline"), horizon_h=2.0).to_json())
    assert "true_grade_offset_mol_pct" not in line and "endpoint_met" in line
