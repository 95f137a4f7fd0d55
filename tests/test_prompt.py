"""The two-part prompt: Part A frozen and process-agnostic, Part B generated from the plant
configuration; ``tep-asm describe``; the decision parser."""

from __future__ import annotations

import json
import subprocess
import sys

from asm import prompt
from asm.alarms import ALARMS
from asm.llm.supervisor import extract_decision
from asm.interface import Diagnosis
from tep_casadi import tags
from tep_casadi.regulatory.actions import Procedure
from tep_casadi.regulatory.loops import LOOPS


def test_part_a_is_frozen_and_process_agnostic():
    text = prompt.part_a()
    assert prompt.sha256(text) == json.loads(prompt.FREEZE.read_text())["part_a_sha256"]
    order = ["Process safety", "Equipment integrity", "Plant availability", "Product quality", "Economics"]
    positions = [text.index(o) for o in order]
    assert positions == sorted(positions)  # the lexicographic order, in that order
    for duty in ("inadmissible", "accumulation", "Simulate before you act", "Verify before you shut down",
                 "Restraint"):
        assert duty in text
    # nothing of the plant: no tag, set-point, loop or plant name
    lowered = text.lower()
    for word in ("tennessee", "reactor", "stripper", "separator", "kpa", "xmeas", *tags.SETPOINTS.names):
        assert word not in lowered, word
    assert "example" not in lowered  # zero-shot


def test_part_b_holds_the_plant_configuration():
    text = prompt.system_prompt().part_b
    for t in tags.SETPOINTS:
        assert f"- {t.name}: unit {t.unit}" in text and f"range [{t.range_low}, {t.range_high}]" in text
    for a in ALARMS:
        assert f"- {a.name}: tag {a.tag}, direction {a.direction.value}, limit {a.limit}" in text
    for loop in LOOPS:
        assert f"- {loop.number}: measured {loop.measured}, moves {loop.moves}" in text
    for p in Procedure:
        assert f"- {p.value}:" in text
    assert ", ".join(d.value for d in Diagnosis) in text
    assert "trip above 3000" in text  # the reactor-pressure interlock
    gains = text.split("## Sensitivity of the nominal model")[1]
    assert "- production_rate:" in gains and "product_g" in gains


def test_part_b_is_deterministic_and_its_hash_is_reported():
    a = prompt.part_b_text(prompt.part_b_document())
    prompt.system_prompt.cache_clear()
    b = prompt.system_prompt().part_b
    assert a == b
    out = subprocess.run([sys.executable, "-m", "scenarios.cli", "describe", "--json"], capture_output=True, text=True,
                         timeout=300, check=True).stdout
    doc = json.loads(out)
    assert doc["part_b_sha256"] == prompt.sha256(a)
    assert {"measurements", "setpoints", "loops", "alarms", "sensitivity", "validator"} <= set(doc)
    text = subprocess.run([sys.executable, "-m", "scenarios.cli", "describe"], capture_output=True, text=True,
                          timeout=300, check=True).stdout
    assert text == a


def test_decision_parser():
    decision = '{"diagnosis": "none", "action": {"kind": "none"}}'
    assert extract_decision(decision) == decision
    assert extract_decision(f"I hold.\n```json\n{decision}\n```\n") == decision
    assert extract_decision('{"note": 1} then ' + decision) == decision  # the decision, not any object
    escaped = decision.replace('"', "&#34;")
    assert extract_decision(escaped) == decision  # a server's escaped template imitated by the model
    assert extract_decision("no JSON here") is None
    assert extract_decision('{"diagnosis": "none", "action": {"kind": ') is None  # truncated


def test_part_b_describes_instrument_health_only_for_the_isolating_estimate(tmp_path):
    """The fdi configurations' Part B says what the summary's instrument_health field is;
    every other configuration's Part B is what it was (its hash unchanged), and a model
    configuration with the fdi shadow start gets the former."""
    from scenarios.configs import ModelOptions, config
    from scenarios.episode import supervisor_for
    from scenarios.campaign import BENCHMARK_V2
    from scenarios.model import load_suite

    plain, health = prompt.system_prompt(), prompt.system_prompt(instrument_health=True)
    assert "instrument_health" not in plain.part_b and "instrument_health" in health.part_b
    assert plain.part_b_sha256 == prompt.system_prompt(prompt.BASELINE).part_b_sha256
    assert health.part_b.replace(" " + prompt.INSTRUMENT_HEALTH_NOTE, "") == plain.part_b
    scenario = load_suite(BENCHMARK_V2).scenario("M2")
    replay = ModelOptions(cache_dir=str(tmp_path), mode="replay")  # no key, no network
    fdi = supervisor_for(config("sonnet5-high-fdi"), scenario, 1, replay)
    assert fdi.prompt.part_b_sha256 == health.part_b_sha256
    assert supervisor_for(config("sonnet5-high"), scenario, 1, replay).prompt.part_b_sha256 == plain.part_b_sha256
    out = subprocess.run([sys.executable, "-m", "scenarios.cli", "describe", "--instrument-health"], capture_output=True,
                         text=True, check=True).stdout
    assert "instrument_health" in out
