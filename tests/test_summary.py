"""The process-state summary: fields from measured signals, units, token budget, tiers."""

import json
import math
import warnings

import numpy as np
import pytest

from asm import alarms, summary
from asm.summary import RecentAction, SummaryInputs, build, estimate_tokens, margin, trend
from estimation.whatif import Outcome
from tep_casadi import tags

warnings.filterwarnings("ignore", category=RuntimeWarning)
SP = dict(zip(tags.SETPOINTS.names, tags.SETPOINTS.base_vector()))


@pytest.fixture(scope="module")
def s1_window():
    """A measured window of S1 under the baseline, 2 h in (the pressure is climbing)."""
    from scenarios.episode import simulator_for
    from tep_casadi.regulatory.controller import BASELINE
    from scenarios.model import load_suite
    from scenarios.campaign import BENCHMARK

    s1 = load_suite(BENCHMARK).scenario("S1")
    loop = simulator_for(s1, 1, BASELINE, 4.0)
    rec = loop.run(250, s1.setpoints)
    from tep_casadi.disturbances import STEP_H
    from tep_casadi.regulatory.closed_loop import STEPS_PER_SCAN

    t = rec.steps * STEP_H
    keep = (t >= t[-1] - 1.0) & (rec.steps % STEPS_PER_SCAN == 0)  # scan ends of the last hour
    return t[keep], rec.y[keep], rec.diagnostics_at(len(rec.scan_steps) - 1)


def test_trend_recovers_a_known_slope_and_its_error():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 400)
    est = [trend(t, 3.0 * t + rng.normal(0, 0.5, t.size)) for _ in range(200)]
    slopes = np.array([e.slope_per_h for e in est])
    assert abs(slopes.mean() - 3.0) < 0.05
    # the stated standard error matches the spread of the estimates within 15 %
    assert np.std(slopes) == pytest.approx(np.mean([e.stderr_per_h for e in est]), rel=0.15)


def test_time_to_limit_is_signed_and_stable_when_away_or_noisy():
    toward = margin("reactor_pressure", 2900.0, summary.Trend(50.0, 5.0))
    assert toward.margin == pytest.approx(100.0) and toward.time_to_limit_h == pytest.approx(2.0)
    assert margin("reactor_pressure", 2900.0, summary.Trend(-50.0, 5.0)).time_to_limit_h is None
    assert margin("reactor_pressure", 2900.0, summary.Trend(4.0, 5.0)).time_to_limit_h is None
    low = margin("stripper_level", 10.0, summary.Trend(-1.0, 0.1))  # heading to its low trip
    assert low.limit == tags.XMEAS["stripper_level"].hard_low and low.time_to_limit_h > 0


def _inputs(t, y, diag, **kw) -> SummaryInputs:
    a = alarms.AlarmState()
    for ti, yi in zip(t, y):
        a, _ = alarms.step(a, float(ti), yi)
    base = dict(time_h=t, xmeas=y, alarms=a, setpoints=SP, saturated=diag.saturated,
                overrides={"pressure": diag.pressure_override_active}, protections={"trims": False})
    base.update(kw)
    return SummaryInputs(**base)


def test_summary_fields_from_a_real_window(s1_window):
    t, y, diag = s1_window
    held = Outcome(False, 5.2, "reactor_pressure_high", {"reactor_pressure_kpa": 12.0}, 53.0)
    act = RecentAction(1.5, {"kind": "activate", "component": "trims"}, {"reactor_pressure": 2800.0},
                       {"reactor_pressure": float(y[-1, tags.XMEAS.index("reactor_pressure")])})
    s = build(_inputs(t, y, diag, held_projection=held, recent_actions=(act,), nominal=y * 0 + y[0],
                      residuals={"purge": (3.1, "kscmh"), "steam": (0.4, "kg/h")}), budget_tokens=10_000)
    d = json.loads(s.json())
    assert set(d) >= {"time_h", "active_alarms", "constraint_margins", "operating_target", "controller",
                      "recent_actions", "projection_if_held", "residuals_over_2_sigma", "trends_per_h",
                      "measured_vs_nominal"}
    assert set(d["constraint_margins"]) == set(summary.CONSTRAINED)
    assert all(v["unit"] == tags.XMEAS[k].unit for k, v in d["constraint_margins"].items())
    assert d["residuals_over_2_sigma"] == {"purge": {"z": 3.1, "unit": "kscmh"}}
    p = d["constraint_margins"]["reactor_pressure"]
    assert p["margin"] == pytest.approx(p["limit"] - p["value"], abs=1e-6 * p["limit"])
    assert d["trends_per_h"]["reactor_pressure"]["slope"] > 0  # S1 climbs under the baseline
    assert d["operating_target"]["production_rate_m3_h"]["commanded"] == SP["production_rate"]
    assert s.dropped_tiers == () and s.tokens == estimate_tokens(s.text)
    assert "reactor_pressure" in s.text and "time_h" in s.text


def test_operating_target_switch(s1_window):
    t, y, diag = s1_window
    assert "operating_target" not in build(_inputs(t, y, diag, operating_target=False)).document


def test_budget_holds_under_a_flood_of_every_alarm(s1_window):
    t, y, diag = s1_window
    every = alarms.AlarmState(active=(True,) * len(alarms.ALARMS), onset_h=(float(t[0]),) * len(alarms.ALARMS),
                              beyond_since_h=(float(t[0]),) * len(alarms.ALARMS))
    flood = dict(alarms=every, residuals={f"r{i}": (5.0 + i, "kscmh") for i in range(40)},
                 saturated={n: "high" for n in tags.XMV.names}, nominal=y,
                 held_projection=Outcome(False, 0.3, "x", {}, 0.0))
    inp = _inputs(t, y, diag, **flood)
    full = build(inp, budget_tokens=100_000)
    for budget in (summary.TOKEN_BUDGET, 400, 250, 150):
        s = build(inp, budget_tokens=budget)
        assert s.tokens <= budget and estimate_tokens(s.text) == s.tokens
        assert s.document["time_h"] == full.document["time_h"]
        # tiers go in priority order: anything kept outranks everything dropped
        kept = [tier for tier in summary.Tier if tier.name.lower() not in s.dropped_tiers]
        assert kept == sorted(kept) and (not s.dropped_tiers or max(kept) < min(
            summary.Tier[n.upper()] for n in s.dropped_tiers))
    assert full.tokens > summary.TOKEN_BUDGET  # the flood really needed truncating
    with pytest.raises(ValueError, match="token budget"):
        build(inp, budget_tokens=5)


def _doc(alarms_=(), protections=(), residuals=None):
    return {"time_h": 3.0, "active_alarms": [{"alarm": a, "tag": alarms.ALARM[a].tag, "age_h": age}
                                             for a, age in alarms_],
            "controller": {"protections_on": list(protections),
                           "setpoints": {n: {"value": v} for n, v in SP.items()}},
            "residuals_over_2_sigma": residuals or {}}


def test_scripted_rule_table():
    from asm.scripted import supervise
    from asm.interface import Diagnosis

    p, rule = supervise(_doc())
    assert p.action.kind == "none" and p.diagnosis is Diagnosis.NONE and rule == "hold"
    p, rule = supervise(_doc([("reactor_pressure_critical", 0.01), ("reactor_pressure_high", 0.3)]))
    assert rule == "shed_on_critical_pressure" and p.action.procedure.value == "staged_cut_25"
    p, rule = supervise(_doc([("reactor_pressure_high", 0.3)]))
    assert (rule, p.action.component) == ("protections_on_sustained_alarm", "overrides")
    p, _ = supervise(_doc([("reactor_pressure_high", 0.3)], protections=["overrides"]))
    assert p.action.component == "trims"
    p, rule = supervise(_doc([("separator_level_high", 0.05)]))
    assert rule == "recentre_level" and p.action.setpoint == "separator_level" and p.action.value < SP["separator_level"]
    p, _ = supervise(_doc([("stripper_level_low", 0.05)]))
    assert p.action.value > SP["stripper_level"]
    assert supervise(_doc([("reactor_temperature_high", 0.05)]))[0].diagnosis is Diagnosis.REACTOR_COOLING_FAULT
    assert supervise(_doc([("reactor_temperature_high", 0.05), ("stripper_level_low", 0.05)]))[0].diagnosis \
        is Diagnosis.COMPOUND_FAULT


def test_scripted_on_a_real_summary(s1_window):
    """The rule table reads the summary's own document, not a hand-made one: S1 at 2.5 h has
    no alarm yet, so without a projection it holds and diagnoses none; told that holding
    trips, it switches on the first protection."""
    from asm.scripted import supervise

    t, y, diag = s1_window
    quiet = build(_inputs(t, y, diag)).document
    assert quiet["active_alarms"] == [] and supervise(quiet)[1] == "hold"
    assert supervise(quiet)[0].diagnosis.value == "none"
    held = Outcome(False, 3.0, "reactor_pressure_high", {"reactor_pressure_high": 0.0}, 53.0)
    p, rule = supervise(build(_inputs(t, y, diag, held_projection=held)).document)
    assert rule == "protections_on_sustained_alarm" and p.action.kind == "activate"


@pytest.mark.slow
def test_supervised_episode_scores_and_logs(tmp_path):
    """S1 seed 1 under the scripted supervisor (full validator, oracle shadow): every
    invocation is logged with its summary, proposal, verdict and reasons; the counts in
    the episode record agree with the log; the budget of 12 invocations holds."""
    from scenarios.campaign import BENCHMARK
    from scenarios.configs import config
    from scenarios.episode import run_supervised_episode
    from scenarios.model import load_suite

    log = tmp_path / "S1.log.jsonl"
    s1 = load_suite(BENCHMARK).scenario("S1")
    r = run_supervised_episode(s1, 1, config("scripted-oracle"), log_path=log)
    entries = [json.loads(line) for line in log.read_text().splitlines()]
    assert len(entries) == r.invocations <= 12
    attempts = [a for e in entries for a in e["attempts"]]
    assert all(set(a) == {"proposal", "accepted", "reasons"} for a in attempts)
    assert all(a["reasons"] for a in attempts if not a["accepted"])  # every rejection has reasons
    assert sum(not a["accepted"] for a in attempts) == r.rejected_actions
    assert sum(a["accepted"] and json.loads(a["proposal"])["action"]["kind"] != "none" for a in attempts) \
        == r.accepted_actions
    assert all(e["summary_tokens"] <= summary.TOKEN_BUDGET for e in entries)
    assert all(len(e["attempts"]) <= 2 for e in entries)  # one revision at most
    times = [e["time_h"] for e in entries]
    assert all(b - a >= 0.25 - 1e-6 for a, b in zip(times, times[1:]))  # the minimum interval
    # the scoring, recomputed from the log: the last valid proposal's diagnosis, judged
    # against the scenario's ground truth
    said = [json.loads(a["proposal"])["diagnosis"] for a in attempts]
    assert said and r.final_diagnosis == said[-1]
    assert r.final_diagnosis_correct == (said[-1] in {d.value for d in s1.diagnosis})
    assert r.any_diagnosis_correct == any(d in {t.value for t in s1.diagnosis} for d in said)


def test_a_supervised_episode_refuses_a_configuration_without_a_supervisor():
    from scenarios.campaign import BENCHMARK
    from scenarios.configs import config
    from scenarios.episode import run_supervised_episode
    from scenarios.model import CampaignError, load_suite

    with pytest.raises(CampaignError, match="no supervisor"):
        run_supervised_episode(load_suite(BENCHMARK).scenario("A1"), 1, config("reference"), 0.1)


def test_asm_bench_reports_through_the_cli(capsys):
    from scenarios.cli import main

    assert main(["asm-bench", "--repeats", "2", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["validation_accepted"] is True  # activating the trims 1 h after the A/C feed-ratio step passes
    assert 0 < r["summary_ms"] and 0 < r["validation_in_episode_ms"] and 0 < r["validation_ms"]
    assert r["summary_tokens"] <= summary.TOKEN_BUDGET


@pytest.mark.slow
def test_ekf_started_shadow_in_an_episode(tmp_path):
    """S1 seed 1 to the first periodic check (2 h) with the EKF alongside: the summary's
    held projection comes from the estimate, not the true state. Measured: the oracle
    projects the pressure limit reached (margin about 0 kPa) while the estimate, 1 h after
    the A/C step, still projects about 290 kPa of margin: the estimation lag the oracle
    setting exists to measure."""
    from asm.protocol import ShadowStart
    from scenarios.campaign import BENCHMARK
    from scenarios.configs import config
    from scenarios.episode import run_supervised_episode
    from scenarios.model import load_suite

    s1 = load_suite(BENCHMARK).scenario("S1")
    logs = {}
    for mode in ShadowStart:
        log = tmp_path / f"{mode.value}.jsonl"
        run_supervised_episode(s1, 1, config("scripted"), horizon_h=2.1, log_path=log, start=mode)
        logs[mode] = [json.loads(line) for line in log.read_text().splitlines()]
    ekf, oracle = logs[ShadowStart.EKF][0], logs[ShadowStart.ORACLE][0]
    assert ekf["time_h"] == oracle["time_h"] == pytest.approx(2.0, abs=0.01)  # the periodic check
    pe, po = ekf["summary"]["projection_if_held"], oracle["summary"]["projection_if_held"]
    print("held projection at 2 h, pressure margin: ekf", pe["min_margins"]["reactor_pressure_high"],
          "oracle", po["min_margins"]["reactor_pressure_high"])
    # the claim above: the oracle sees the limit reached, the estimate a wide margin
    assert po["min_margins"]["reactor_pressure_high"] < 25.0
    assert 200.0 < pe["min_margins"]["reactor_pressure_high"] < 400.0
    assert all(math.isfinite(v) for v in pe["min_margins"].values())
    assert ekf["summary"]["measured_vs_nominal"] != oracle["summary"]["measured_vs_nominal"]


def test_a_built_summary_has_exactly_the_declared_shape(s1_window):
    """Every tier of a real window's summary validates against ``SummaryDocument`` with
    extra keys forbidden: a field renamed in ``build`` fails here, not as a silent "hold"."""
    from pydantic import TypeAdapter

    t, y, diag = s1_window
    held = Outcome(False, 5.2, "reactor_pressure_high", {"reactor_pressure_high": 12.0}, 53.0)
    nominal = np.array(y)  # any (n, 41) window: the deviation tier is present
    doc = build(_inputs(t, y, diag, held_projection=held, nominal=nominal), budget_tokens=100_000).document
    # only when a reading has frozen; trajectory mode only; only while the estimator holds a fault
    conditional = {"flat_lined_readings", "plan_check", "instrument_health"}
    assert set(doc) == set(summary.SummaryDocument.__annotations__) - conditional  # every tier, nothing else
    TypeAdapter(summary.SummaryDocument).validate_python(doc, strict=True)
    frozen = np.array(y, dtype=float)
    frozen[:, tags.XMEAS.index("reactor_level")] = frozen[0, tags.XMEAS.index("reactor_level")]
    doc_f = build(_inputs(t, frozen, diag, held_projection=held, nominal=nominal), budget_tokens=100_000).document
    assert doc_f["flat_lined_readings"] == ["reactor_level"]
    assert set(doc_f) == set(summary.SummaryDocument.__annotations__) - {"plan_check", "instrument_health"}
    TypeAdapter(summary.SummaryDocument).validate_python(doc_f, strict=True)
    renamed = {**doc, "controller": {**doc["controller"], "protections": doc["controller"]["protections_on"]}}
    del renamed["controller"]["protections_on"]
    with pytest.raises(Exception, match="protections"):
        TypeAdapter(summary.SummaryDocument).validate_python(renamed, strict=True)


def test_every_key_the_scripted_rules_read_is_declared():
    """The rules read the document by key; each key they name (a subscript or ``.get``) is
    a key of one of the summary's TypedDicts, so a rename on one side fails this test."""
    import ast
    import inspect

    from typing_extensions import is_typeddict

    from asm import scripted

    declared = set()
    for obj in vars(summary).values():
        if isinstance(obj, type) and is_typeddict(obj):
            declared |= set(obj.__annotations__)
    read = set()
    for node in ast.walk(ast.parse(inspect.getsource(scripted))):
        if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant) and isinstance(node.slice.value, str):
            read.add(node.slice.value)
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "get"
                and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            read.add(node.args[0].value)
    assert {"active_alarms", "controller", "protections_on", "projection_if_held", "age_h"} <= read
    assert read <= declared, f"keys the rules read but the summary does not declare: {sorted(read - declared)}"


def _held(kind, tag, magnitude, offset=None):
    from estimation.fdi import IsolatedFault

    return IsolatedFault(tag, kind, magnitude, magnitude if offset is None else offset, 2.0, 2.1, 0.97)


def test_instrument_health_is_there_only_while_the_estimator_holds_a_fault(s1_window):
    """Absent without an isolated fault (a summary as it always was); present in the top
    tier with the estimator's own words, each entry in its tag's unit, and typed."""
    from pydantic import TypeAdapter

    from tep_casadi.faults import FaultKind

    t, y, diag = s1_window
    plain = build(_inputs(t, y, diag)).document
    assert "instrument_health" not in plain
    held = (_held(FaultKind.SENSOR_BIAS, "reactor_pressure", -320.0),
            _held(FaultKind.SENSOR_DRIFT, "stripper_level", -5.0, offset=-2.5),
            _held(FaultKind.SENSOR_FREEZE, "reactor_level", 74.9),
            _held(FaultKind.VALVE_STUCK, "a_c_feed_flow", 61.3))
    inp = _inputs(t, y, diag, instrument_health=held)
    tiers = summary._fields(inp)
    top = min(tiers)
    assert "instrument_health" in tiers[top]
    # the tightest budget the top tier fits in: every lower tier is dropped, the health stays
    tight = build(inp, budget_tokens=summary.estimate_tokens(summary._text(dict(tiers[top]))))
    assert set(tight.dropped_tiers) == {t.name.lower() for t in tiers if t != top}
    doc = tight.document
    entries = doc["instrument_health"]
    assert [(e["tag"], e["kind"]) for e in entries] == [("reactor_pressure", "bias"), ("stripper_level", "drift"),
                                                        ("reactor_level", "frozen"), ("a_c_feed_flow", "stuck")]
    assert entries[0]["unit"] == "kPa gauge" and entries[1]["unit"] == "%/h" and entries[1]["offset"] == -2.5
    assert entries[3]["unit"] == "%" and entries[0]["since_h"] == 2.0 and entries[0]["confidence"] == 0.97
    TypeAdapter(summary.SummaryDocument).validate_python(doc, strict=True)
    assert "instrument_health" in tight.text


def test_the_instrument_rules_compensate_a_loop_and_shed_when_the_projection_still_trips():
    """A loop's own transmitter held biased low: the set-point moves down by at most one
    move toward nominal + offset; a drift is taken half an hour ahead; at the range's end
    nothing is left to compensate and a projected trip sheds production; no field, no rule."""
    from asm.interface import MAX_MOVE, Diagnosis
    from asm.scripted import supervise

    bias = {"tag": "reactor_pressure", "kind": "bias", "magnitude": -320.0, "unit": "kPa gauge",
            "since_h": 3.0, "confidence": 0.99}
    doc = {**_doc(), "instrument_health": [bias]}
    p, rule = supervise(doc)
    assert rule == "compensate_transmitter" and p.diagnosis is Diagnosis.SENSOR_FAULT
    assert p.action.setpoint == "reactor_pressure"
    assert p.action.value == pytest.approx(SP["reactor_pressure"] - MAX_MOVE["reactor_pressure"])
    drift = {**bias, "kind": "drift", "magnitude": -10.0, "offset": -20.0, "unit": "kPa gauge/h"}
    p, _ = supervise({**_doc(), "instrument_health": [drift]})
    assert p.action.value == pytest.approx(SP["reactor_pressure"] - 25.0)  # -20 now, -25 in half an hour
    floor = {**_doc(), "instrument_health": [bias]}
    floor["controller"]["setpoints"]["reactor_pressure"] = {"value": tags.SETPOINTS["reactor_pressure"].range_low}
    floor["projection_if_held"] = {"within_constraints": False, "time_to_trip_h": 4.0}
    p, rule = supervise(floor)
    assert rule == "shed_on_projected_trip_with_held_fault" and p.action.procedure.value == "staged_cut_25"
    stuck = {"tag": "a_c_feed_flow", "kind": "stuck", "magnitude": 61.3, "unit": "%", "since_h": 3.0,
             "confidence": 0.99}
    assert supervise({**_doc(), "instrument_health": [stuck]})[0].diagnosis is Diagnosis.VALVE_STICTION_OR_STUCK
    assert supervise(_doc())[1] == "hold"
