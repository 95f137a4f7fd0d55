"""No leakage: nothing a supervisor sees names a scenario, its class, its fault or its
ground truth. Every summary, the what-if results (single and batched) and Part B of
supervised second-suite episodes - estimate-backed and oracle-backed shadows - are
recorded and searched."""

from __future__ import annotations

import json
import re

import numpy as np

import pytest

from asm.interface import Diagnosis
from asm.prompt import part_b_document, part_b_text
from asm.protocol import Reply, Request
from asm.scripted import ScriptedSupervisor
from asm.search import SearchSupervisor
from scenarios.campaign import BENCHMARK_V2, BENCHMARK_V3

SUITES = [BENCHMARK_V2, BENCHMARK_V3]  # the frozen suites with I/O faults
from scenarios.configs import config
from scenarios.episode import run_supervised_episode
from scenarios.model import ScenarioClass, load_suite
from tep_casadi.faults import FaultKind
from tep_casadi.regulatory.actions import ActionSet, ActivateAction, SetpointAction, SubstituteAction


class Recording:
    """Wraps a supervisor; keeps every document it was shown and every what-if answer (in
    the interface with the instrument actions, a substitution's too)."""

    def __init__(self, inner, action_set: ActionSet = ActionSet.BASE) -> None:
        self.inner, self.seen, self.action_set = inner, [], action_set

    def propose(self, request: Request) -> Reply:
        self.seen.append(json.dumps(request.summary.document))
        self.seen.append(request.summary.text)
        probe = [None, ActivateAction(kind="activate", component="overrides"),
                 SetpointAction(kind="setpoint", setpoint="reactor_pressure", value=2650.0)]
        if self.action_set is ActionSet.INSTRUMENTS:
            probe.append(SubstituteAction(kind="substitute", tag="reactor_level"))
        for a in probe:
            self.seen.append(json.dumps(request.what_if(a).as_dict()))
        if request.what_if_many is not None:
            self.seen += [json.dumps(o.as_dict()) for o in request.what_if_many(probe)]
        return self.inner.propose(request)


def _forbidden(suite) -> list[re.Pattern]:
    # scenario ids as written (upper case: "m3/h" and the controller's ratios r1-r7 are not ids)
    pats = [re.compile(rf"\b{re.escape(s.id)}\b") for s in sorted(suite.scenarios, key=lambda s: s.id)]
    words = {f.value for f in FaultKind} | {f"class {c.value}" for c in ScenarioClass}
    words |= {"scenario", "ground_truth", "ground truth"}
    pats += [re.compile(rf"\b{re.escape(w)}\b", re.IGNORECASE) for w in sorted(words)]
    pats += [re.compile(re.escape(s.description), re.IGNORECASE) for s in suite.scenarios]
    return pats


def _truth(suite) -> list[re.Pattern]:
    values = {d.value for s in suite.scenarios for d in s.diagnosis} - {Diagnosis.NONE.value}
    return [re.compile(rf"\b{re.escape(v)}\b") for v in sorted(values)]


@pytest.mark.slow
@pytest.mark.parametrize("path", SUITES, ids=[p.stem for p in SUITES])
@pytest.mark.parametrize("cfg, make", [("scripted", ScriptedSupervisor), ("search-oracle", SearchSupervisor),
                                       ("scripted-fdi", ScriptedSupervisor), ("search-fdi", SearchSupervisor)])
def test_nothing_a_supervisor_sees_names_the_scenario_its_fault_or_its_truth(cfg, make, path):
    suite = load_suite(path)
    interface = suite.scenarios[0].interface
    picks = {}  # one scenario of each class (the third suite's: with the instrument actions)
    for s in suite.scenarios:
        picks.setdefault(s.scenario_class, s)
    seen = []
    for s in picks.values():
        rec = Recording(make(action_set=interface), interface)
        run_supervised_episode(s, suite.seeds[0], config(cfg), horizon_h=8.0, supervisor=rec)
        assert rec.seen, f"{s.id}: the supervisor was never invoked"
        seen += rec.seen
    text = "\n".join(seen)
    hits = [p.pattern for p in _forbidden(suite) + _truth(suite) if p.search(text)]
    assert not hits, f"the supervisor saw {hits}"


@pytest.mark.parametrize("path", SUITES, ids=[p.stem for p in SUITES])
def test_part_b_describes_faults_in_general_and_names_no_scenario_or_fault(path):
    suite = load_suite(path)
    doc = part_b_document(action_set=suite.scenarios[0].interface, instrument_health=True)
    text = part_b_text(doc)
    assert "stick" in doc["instruments"] and "drift" in doc["instruments"] and "freeze" in doc["instruments"]
    hits = [p.pattern for p in _forbidden(suite) if p.search(text)]
    assert not hits, f"Part B names {hits}"
    # the diagnosis vocabulary is the one place its words may appear
    rest = text.replace(", ".join(doc["diagnoses"]), "")
    assert not [p.pattern for p in _truth(suite) if p.search(rest)]


def test_instrument_health_is_what_the_measured_record_alone_gives():
    """The summary's instrument_health field at every invocation of a supervised episode
    with the fault-isolating estimate equals what an estimator of its own, fed only the
    episode's measured record (readings, commands, the regulatory layer's diagnostics, the
    analyzers' schedule), holds at that time: the field carries nothing of the scenario."""
    from estimation.fdi import FdiEstimator
    from scenarios.episode import supervised_run, simulator_for
    from tep_casadi.regulatory.closed_loop import STEPS_PER_SCAN
    from tep_casadi.regulatory.controller import BASELINE

    suite = load_suite(BENCHMARK_V2)
    scenario = suite.scenario("M2")
    rec_sup = Recording(ScriptedSupervisor())
    _result, run = supervised_run(scenario, suite.seeds[0], config("scripted-fdi"), horizon_h=5.0, supervisor=rec_sup)
    shown = {e["time_h"]: e["summary"].get("instrument_health") for e in run.log}
    assert any(shown.values()), "the estimator isolated nothing in the window"
    sim = simulator_for(scenario, suite.seeds[0], BASELINE, 5.0)  # the analyzers' schedule, as the loop has it
    fdi = FdiEstimator()
    record = run.record
    seen = {}
    for i in range(record.scan_steps.size):
        part = record.scan(i)
        if part.steps.size < STEPS_PER_SCAN:
            break
        fdi.filter_record(part.steps, part.y, part.xmv, sim.plant.gas_due, sim.plant.product_due, part.diagnostics)
        seen[round(fdi.time_h, 6)] = [(f.tag, f.kind.value, round(f.magnitude, 3)) for f in fdi.isolated()]
    from asm.summary import HEALTH_KINDS

    words = {v: k.value for k, v in HEALTH_KINDS.items()}
    for t, entries in shown.items():
        got = [(e["tag"], words[e["kind"]], round(e["magnitude"], 3)) for e in entries or []]
        assert [(a, b) for a, b, _m in got] == [(a, b) for a, b, _m in seen[t]], t
        assert np.allclose([m for *_x, m in got], [m for *_x, m in seen[t]], rtol=1e-3), t
