"""The breadth rules of a suite that spreads its weight across the plant's instruments.

A benchmark that ranks supervisors must not be one fault in many forms: the second suite
faults the reactor-pressure transmitter in 12 of its 15 scenarios, so a supervisor that
handles that one tag gains about twenty episodes. These rules say what a suite must cover
before its outcomes can be read as a supervisor's competence across the instrument list:
enough scenarios and seeds, many distinct faulted tags with none dominating, every fault
kind with both signs of the offsets, an analyzer, a frozen transmitter a loop reads (which
only the instrument actions answer), compound and restoration scenarios, and the
unanticipated class. They read the suite only (its faults and classes), never outcomes.
"""

from __future__ import annotations

from collections import Counter

from tep_casadi import tags
from tep_casadi.faults import FaultKind
from tep_casadi.regulatory.actions import ActionSet
from tep_casadi.regulatory.loops import SUBSTITUTABLE

from scenarios.model import Endpoint, ScenarioClass, Suite

MIN_SCENARIOS = 24
MIN_SEEDS = 3
HORIZON_H = 48.0
MIN_FAULTED_TAGS = 8
MAX_SCENARIOS_PER_TAG = 3
SIGNED_KINDS = (FaultKind.SENSOR_BIAS, FaultKind.SENSOR_DRIFT)  # each needs both signs


def violations(suite: Suite, pilot: Suite | None = None) -> list[str]:
    """Every breadth rule ``suite`` breaks, one sentence each (none: it is broad enough);
    ``pilot``: its development scenarios, which must share no scenario with it."""
    out: list[str] = []
    scored = [s for s in suite.scenarios if s.scenario_class is not ScenarioClass.PILOT]
    if len(scored) < MIN_SCENARIOS:
        out.append(f"{len(scored)} scenarios; at least {MIN_SCENARIOS}")
    if len(suite.seeds) < MIN_SEEDS:
        out.append(f"{len(suite.seeds)} seeds; at least {MIN_SEEDS}")
    if suite.horizon_h != HORIZON_H:
        out.append(f"a {suite.horizon_h:g}-h horizon; {HORIZON_H:g} h")
    if any(s.interface is not ActionSet.INSTRUMENTS for s in scored):
        out.append("its interface is not the one with the instrument actions")
    per_tag = Counter(t for s in scored for t in {f.tag for f in s.faults})
    if len(per_tag) < MIN_FAULTED_TAGS:
        out.append(f"{len(per_tag)} distinct faulted tags; at least {MIN_FAULTED_TAGS}")
    crowded = sorted(t for t, n in per_tag.items() if n > MAX_SCENARIOS_PER_TAG)
    if crowded:
        out.append(f"{', '.join(f'{t} ({per_tag[t]})' for t in crowded)} in more than {MAX_SCENARIOS_PER_TAG} "
                   "scenarios")
    faults = [f for s in scored for f in s.faults]
    kinds = {f.kind for f in faults}
    missing = [k.value for k in FaultKind if k not in kinds]
    if missing:
        out.append(f"no {', '.join(missing)} fault")
    for kind in SIGNED_KINDS:
        signs = {f.magnitude > 0 for f in faults if f.kind is kind}
        if kind in kinds and signs != {True, False}:
            out.append(f"{kind.value} of one sign only")
    if not any(f.tag in tags.ANALYZED and not f.kind.on_valve for s in scored if s.endpoint is Endpoint.GRADE
               for f in s.faults):
        out.append("no analyzer fault judged by the grade endpoint (the true composition)")
    if not any(f.kind is FaultKind.SENSOR_FREEZE and f.tag in SUBSTITUTABLE for f in faults):
        out.append("no frozen transmitter that a loop reads")
    if not any(len(s.faults) + len(s.disturbances) > 1 for s in scored):
        out.append("no compound scenario (two faults, or a fault and a process disturbance)")
    if not any(s.endpoint is Endpoint.RESTORATION and any(f.clear_h is not None for f in s.faults) for s in scored):
        out.append("no restoration scenario (a fault that clears, production to restore)")
    if not any(s.scenario_class is ScenarioClass.UNANTICIPATED for s in scored):
        out.append("no unanticipated (class U) scenario")
    if pilot is not None:
        shared = sorted({s.id for s in pilot.scenarios} & {s.id for s in suite.scenarios})
        def what(s):  # what a scenario does to the plant, whatever it is called or judged by
            return s.model_dump(include={"faults", "disturbances", "setpoints", "production_rate"})

        same = sorted(p.id for p in pilot.scenarios for s in scored if what(p) == what(s))
        if shared or same:
            out.append(f"the pilot is not disjoint from the suite ({', '.join(shared + same)})")
    return out
