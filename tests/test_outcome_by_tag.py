"""The outcome table by faulted tag (scenarios.results.outcome_by_tag): a compound
scenario counts under each tag it faults, a scenario of process disturbances alone under
its own row, and each cell is the configuration's endpoint met out of its episodes."""

from __future__ import annotations

from scenarios.episode import EpisodeResult
from scenarios.model import Suite
from scenarios.results import PROCESS_ONLY, outcome_by_tag, outcome_by_tag_markdown


def _sc(i, faults, cls="M", **more):
    return {"id": f"{cls}{i}", "class": cls, "description": "x", "diagnosis": ["sensor_fault"], "faults": faults,
            "endpoint": "in_constraint", **more}


def _ep(sid, seed, cfg, ok):
    return EpisodeResult(scenario=sid, **{"class": sid[0]}, seed=seed, config=cfg, success=ok, trip=not ok,
                         trip_reason=None if ok else "reactor_pressure_high", time_to_trip_h=None if ok else 9.0,
                         shutdown_ordered=False, hours_simulated=48.0, peak_reactor_pressure_kpa=2800.0,
                         constraint_violation={}, operating_cost_usd=0.0, mean_operating_cost_usd_per_h=0.0,
                         off_spec_product_kmol=0.0, grade_offset_mol_pct=None, commanded_pct_g=53.7, endpoint_met=ok)


def test_each_tag_counts_its_scenarios_and_a_compound_counts_in_both():
    suite = Suite.model_validate({"name": "t", "seeds": [1, 2], "scenarios": [
        _sc(1, [{"kind": "sensor_freeze", "tag": "reactor_level", "onset_h": 2.0}]),
        _sc(2, [{"kind": "sensor_freeze", "tag": "separator_level", "onset_h": 2.0},
                {"kind": "sensor_bias", "tag": "reactor_level", "onset_h": 5.0, "magnitude": 1.0}]),
        {**_sc(1, [], cls="U"), "diagnosis": ["kinetics_drift"], "disturbances": [{"channel": 13, "onset_h": 2.0}]}]})
    runs = {"a": [_ep("M1", 1, "a", True), _ep("M1", 2, "a", False), _ep("M2", 1, "a", True), _ep("M2", 2, "a", True),
                  _ep("U1", 1, "a", False), _ep("U1", 2, "a", False)],
            "b": [_ep("M1", 1, "b", False)]}
    rows = {r.tag: r for r in outcome_by_tag(suite, runs)}
    assert list(rows) == ["reactor_level", "separator_level", PROCESS_ONLY]
    assert rows["reactor_level"].scenarios == ("M1", "M2") and rows["reactor_level"].met == {"a": (3, 4), "b": (0, 1)}
    assert rows["separator_level"].met == {"a": (2, 2), "b": (0, 0)}
    assert rows[PROCESS_ONLY].met["a"] == (0, 2)
    md = outcome_by_tag_markdown(list(rows.values()))
    assert "| reactor_level | M1, M2 | 3/4 | 0/1 |" in md and "| separator_level | M2 | 2/2 | -- |" in md
