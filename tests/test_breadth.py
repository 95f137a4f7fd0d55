"""The breadth rules (scenarios/breadth.py) on suites built here: a suite that meets every
rule passes, and each rule, broken on its own, is named. The third suite's own test reads
the frozen suite once it exists."""

from __future__ import annotations

import pytest

from scenarios.breadth import violations
from scenarios.model import Suite

TAGS = ("reactor_level", "stripper_level", "separator_temperature", "a_feed", "e_feed", "purge_rate",
        "reactor_temperature", "product_g")


def _scenario(i: int, faults: list[dict], cls: str = "M", **more) -> dict:
    return {"id": f"{cls}{i + 1}", "class": cls, "description": f"candidate {i}", "diagnosis": ["sensor_fault"],
            "faults": faults, "endpoint": "in_constraint", "interface": "instruments", **more}


def _broad() -> list[dict]:
    """24 scenarios over 8 tags, three each: every kind, both signs, an analyzer, a frozen
    loop transmitter, a compound, a restoration, an unanticipated class."""
    out = []
    for i in range(24):
        tag = TAGS[i % len(TAGS)]
        kind = ("sensor_bias", "sensor_drift", "sensor_freeze")[i % 3]
        mag = {"sensor_bias": 0.5, "sensor_drift": 0.1, "sensor_freeze": 0.0}[kind] * (1 if i % 2 else -1)
        out.append(_scenario(i, [{"kind": kind, "tag": tag, "onset_h": 2.0, "magnitude": mag}]))
    out[0]["faults"] = [{"kind": "sensor_freeze", "tag": "reactor_level", "onset_h": 2.0}]
    out[1] = _scenario(1, [{"kind": "valve_stuck", "tag": "a_c_feed_flow", "onset_h": 2.0}],
                       disturbances=[{"channel": 1, "onset_h": 1.0}], diagnosis=["compound_fault"])
    out[2]["faults"][0]["clear_h"] = 12.0
    out[2]["endpoint"] = "restoration"
    out[3] = _scenario(3, [{"kind": "sensor_bias", "tag": "a_feed", "onset_h": 2.0, "magnitude": 0.05}], cls="U")
    for x in out:
        if any(f["tag"] == "product_g" for f in x["faults"]):
            x["endpoint"] = "grade"  # an analyzer fault is judged on the true composition
    return out


def _suite(scenarios: list[dict], **more) -> Suite:
    return Suite.model_validate({"name": "candidate", "scenarios": scenarios, **more})


def test_a_suite_that_meets_every_rule_passes():
    assert violations(_suite(_broad())) == []


def _without(change):
    s = _broad()
    change(s)
    return violations(_suite(s))


@pytest.mark.parametrize("change, named", [
    (lambda s: s.pop(), "23 scenarios; at least 24"),
    (lambda s: [f.update(tag="reactor_level") for x in s[4:10] for f in x["faults"]], "reactor_level ("),
    (lambda s: [f.update(tag=TAGS[i % 4]) for i, x in enumerate(s) for f in x["faults"] if f["kind"] != "valve_stuck"],
     "distinct faulted tags"),
    (lambda s: s.__setitem__(1, _scenario(1, [{"kind": "sensor_bias", "tag": "stripper_level", "onset_h": 2.0,
                                                "magnitude": 1.0}])), "no valve_stuck fault"),
    (lambda s: [f.update(magnitude=abs(f["magnitude"])) for x in s for f in x["faults"]
                if f["kind"] == "sensor_drift"], "sensor_drift of one sign only"),
    (lambda s: [f.update(tag="d_feed") for x in s for f in x["faults"] if f["tag"] == "product_g"], "no analyzer"),
    (lambda s: [x.update(endpoint="in_constraint") for x in s if x["endpoint"] == "grade"],
     "no analyzer fault judged by the grade endpoint"),
    (lambda s: [f.update(kind="sensor_bias", magnitude=0.01) for x in s for f in x["faults"]
                if f["kind"] == "sensor_freeze" and f["tag"] in ("reactor_level", "stripper_level",
                                                                 "separator_temperature", "a_feed", "e_feed",
                                                                 "purge_rate", "reactor_temperature", "product_g")],
     "no frozen transmitter that a loop reads"),
    (lambda s: s[1].update(disturbances=[]), "no compound scenario"),
    (lambda s: s[2].update(endpoint="in_constraint"), "no restoration scenario"),
    (lambda s: s[3].update({"class": "M", "id": "M4"}), "no unanticipated"),
    (lambda s: [x.update(interface="base") for x in s], "interface"),
])
def test_each_rule_broken_alone_is_named(change, named):
    found = _without(change)
    assert any(named in v for v in found), found


def test_the_seeds_the_horizon_and_a_shared_pilot_are_named():
    assert any("2 seeds" in v for v in violations(_suite(_broad(), seeds=[1, 2])))
    assert any("24-h horizon" in v for v in violations(_suite(_broad(), horizon_h=24.0)))
    copy = dict(_broad()[5], description="a pilot copy")
    copy.update({"id": "P1", "class": "P", "endpoint": None})
    pilot = _suite([copy])
    assert any("not disjoint" in v and "P1" in v for v in violations(_suite(_broad()), pilot))
    other = _suite([_scenario(99, [{"kind": "sensor_bias", "tag": "recycle_flow", "onset_h": 2.0,
                                    "magnitude": 0.5}], cls="P")])
    assert violations(_suite(_broad()), other) == []


def test_the_second_suite_is_named_for_its_narrowness():
    """The second suite is mostly one fault in many forms (docs/benchmark.md): the rules name
    the reactor-pressure transmitter in most of its scenarios, offsets of one sign, and no
    frozen transmitter and no analyzer fault."""
    from scenarios.campaign import BENCHMARK_V2
    from scenarios.model import load_suite

    found = violations(load_suite(BENCHMARK_V2))
    for named in ("reactor_pressure (", "sensor_bias of one sign only", "sensor_drift of one sign only",
                  "no sensor_freeze fault", "no analyzer fault", "no frozen transmitter that a loop reads",
                  "no unanticipated"):
        assert any(named in v for v in found), (named, found)
