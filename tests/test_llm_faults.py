"""The fault table (docs/llm.md, "Faults"): each row a short real episode against a
loopback provider that misbehaves. The episode completes, the layer holds, the log
records the reason; nothing crashes."""

from __future__ import annotations

import json

import pytest

from asm.llm.cache import CacheMode
from asm.llm.configs import configuration
from asm.llm.supervisor import LLMSupervisor
from fake_provider import (FakeProvider, Reply, anthropic_error, anthropic_message, anthropic_stream, anthropic_text,
                           openai_completion, openai_error, openai_tool_call)
from llm_support import decision_text
from scenarios.campaign import BENCHMARK
from scenarios.configs import model_config
from scenarios.episode import run_supervised_episode
from scenarios.model import load_suite

HORIZON_H = 2.1  # one periodic invocation, at 2.0 h
FAST = ("retry-after-ms", "5")


@pytest.fixture(autouse=True)
def keys(monkeypatch):
    monkeypatch.setenv("ANTHROPIC_API_KEY", "sk-ant-test")
    monkeypatch.setenv("OPENROUTER_API_KEY", "sk-or-test")


@pytest.fixture(scope="module")
def scenario():
    return next(s for s in load_suite(BENCHMARK).scenarios if s.id == "S1")


def episode(scenario, tmp_path, url, name="glm-5.2", **update):
    config = configuration(name).model_copy(update={"base_url": url, **update})
    sup = LLMSupervisor(config, None, CacheMode.OFF, episode="S1_seed1")
    log = tmp_path / "log.jsonl"
    result = run_supervised_episode(scenario, 1, model_config(config), HORIZON_H, supervisor=sup, log_path=log)
    entries = [json.loads(line) for line in log.read_text().splitlines()]
    assert result.hours_simulated == pytest.approx(HORIZON_H) and not result.trip  # completed
    assert result.invocations == 1 and len(entries) == 1
    assert result.accepted_actions == 0  # held
    return result, entries[0]


def codes(entry):
    return [r["code"] for a in entry["attempts"] for r in a["reasons"]]


def test_timeout(scenario, tmp_path):
    with FakeProvider(responder=lambda s: Reply(delay_s=2.0, body={})) as fp:
        result, entry = episode(scenario, tmp_path, fp.url, timeout_s=0.3, max_retries=1)
    assert codes(entry) == ["provider_timeout"] and entry["attempts"][0]["held"]
    assert result.supervisor_faults == 1 and entry["attempts"][0]["transcript"]["fault"] == "provider_timeout"


def test_rate_limit_storm_past_retries(scenario, tmp_path):
    with FakeProvider(responder=lambda s: openai_error(429, "slow down", FAST)) as fp:
        result, entry = episode(scenario, tmp_path, fp.url, max_retries=2)
    assert codes(entry) == ["provider_rate_limited"] and len(fp.seen) == 3


def test_rate_limit_storm_anthropic(scenario, tmp_path):
    with FakeProvider(responder=lambda s: anthropic_error(529, "overloaded_error", "overloaded", FAST)) as fp:
        result, entry = episode(scenario, tmp_path, fp.url, name="sonnet5-high", max_retries=2)
    assert codes(entry) == ["provider_http_529"] and len(fp.seen) == 3


def test_malformed_output(scenario, tmp_path):
    with FakeProvider(responder=lambda s: Reply(body=openai_completion("I think we should wait and see."))) as fp:
        result, entry = episode(scenario, tmp_path, fp.url)
    assert codes(entry) == ["no_decision"]
    assert len(fp.seen) == 2  # the answer and one re-prompt
    assert "exactly one JSON object" in fp.seen[1].json()["messages"][-1]["content"]


def test_truncated_output(scenario, tmp_path):
    cut = Reply(body=openai_completion('{"diagnosis": "feed_comp', finish_reason="length"))
    with FakeProvider(responder=lambda s: cut) as fp:
        result, entry = episode(scenario, tmp_path, fp.url)
    assert codes(entry) == ["no_decision"]
    assert "truncated at the output-token limit" in entry["attempts"][0]["reasons"][0]["detail"]


def test_truncated_response_body(scenario, tmp_path):
    body = json.dumps(openai_completion(decision_text())).encode()
    with FakeProvider(responder=lambda s: Reply(body=body, truncate_to=40)) as fp:
        result, entry = episode(scenario, tmp_path, fp.url, max_retries=1)
    assert codes(entry) == ["provider_connection"]


def test_malformed_response_body(scenario, tmp_path):
    with FakeProvider(responder=lambda s: Reply(body=b"<html>gateway</html>",
                                                headers=(("content-type", "application/json"),))) as fp:
        result, entry = episode(scenario, tmp_path, fp.url, max_retries=0)
    assert codes(entry)[0].startswith("provider_")


def test_unknown_tool(scenario, tmp_path):
    bad = openai_completion(None, [openai_tool_call("c1", "open_valve", {"xmv": "a_feed_flow", "value": 100})],
                            finish_reason="tool_calls")
    hold = {"diagnosis": "unknown", "action": {"kind": "none"}}
    with FakeProvider([Reply(body=bad), Reply(body=openai_completion(decision_text(hold)))]) as fp:
        result, entry = episode(scenario, tmp_path, fp.url)
    tool_msg = fp.seen[1].json()["messages"][-1]
    assert tool_msg["role"] == "tool" and json.loads(tool_msg["content"])["error"] == "unknown_tool"
    attempt = entry["attempts"][0]
    assert attempt["accepted"] and "unknown tool 'open_valve'" in attempt["transcript"]["notes"]
    assert result.final_diagnosis == "unknown"


def test_too_many_tool_calls(scenario, tmp_path):
    counter = iter(range(100))

    def always_tools(seen):
        i = next(counter)
        return Reply(body=openai_completion(None, [openai_tool_call(f"c{i}", "what_if", {"kind": "none"})],
                                            finish_reason="tool_calls"))

    with FakeProvider(responder=always_tools) as fp:
        result, entry = episode(scenario, tmp_path, fp.url, max_tool_calls=3)
    tr = entry["attempts"][0]["transcript"]
    ran = [u for t in tr["turns"] for u in t["tool_uses"] if not u["is_error"]]
    assert len(ran) == 3  # the what-if ran exactly its budget
    assert "tool budget exhausted" in tr["notes"]
    # past the budget the requests offer no tools (a server that calls one anyway gets budget errors)
    assert all(s.json()["tool_choice"] == "auto" for s in fp.seen[:3])
    assert all("tools" not in s.json() and "tool_choice" not in s.json() for s in fp.seen[3:])
    assert codes(entry) == ["turn_limit"]


@pytest.mark.parametrize("value", [31.0, 1e308, -5.0])
def test_a_what_if_outside_the_validated_range_is_answered_and_costs_nothing(scenario, tmp_path, value):
    """The shadow refuses a set-point outside its validated range outright: the tool
    answers out_of_range with the range, as the MCP server's does, and the model keeps
    its whole what-if budget."""
    outside = {"kind": "setpoint", "setpoint": "production_rate", "value": value}
    calls = [outside] + [{"kind": "none"}] * 2
    replies = [Reply(body=openai_completion(None, [openai_tool_call(f"c{i}", "what_if", a)],
                                            finish_reason="tool_calls")) for i, a in enumerate(calls)]
    hold = {"diagnosis": "unknown", "action": {"kind": "none"}}
    with FakeProvider(replies + [Reply(body=openai_completion(decision_text(hold)))]) as fp:
        result, entry = episode(scenario, tmp_path, fp.url, max_tool_calls=2)
    answer = json.loads(fp.seen[1].json()["messages"][-1]["content"])
    assert answer["error"] == "out_of_range" and "production_rate" in answer["detail"]
    tr = entry["attempts"][0]["transcript"]
    ran = [u for t in tr["turns"] for u in t["tool_uses"] if not u["is_error"]]
    assert len(ran) == 2 and "tool budget exhausted" not in tr["notes"]  # the refused one cost nothing
    assert entry["attempts"][0]["accepted"] and result.final_diagnosis == "unknown"


def test_out_of_vocabulary_diagnosis(scenario, tmp_path):
    bad = {"diagnosis": "pump_failure", "action": {"kind": "none"}}
    with FakeProvider(responder=lambda s: Reply(body=openai_completion(decision_text(bad)))) as fp:
        result, entry = episode(scenario, tmp_path, fp.url)
    assert [a["accepted"] for a in entry["attempts"]] == [False, False]  # the proposal and its one revision
    assert set(codes(entry)) == {"not_in_interface"} and entry["attempts"][0]["reasons"][0]["field"] == "diagnosis"
    assert "The validator rejected your proposal" in fp.seen[1].json()["messages"][-1]["content"]
    assert result.rejected_actions == 2


def test_action_outside_the_interface(scenario, tmp_path):
    bad = {"diagnosis": "feed_composition_upset", "action": {"kind": "valve", "xmv": "a_feed_flow", "value": 100}}
    body = anthropic_message([anthropic_text(decision_text(bad))])
    with FakeProvider(responder=lambda s: anthropic_stream(body)) as fp:
        result, entry = episode(scenario, tmp_path, fp.url, name="sonnet5-high")
    assert set(codes(entry)) == {"not_in_interface"} and result.rejected_actions == 2
    second = fp.seen[1].json()["messages"]
    assert second[-1]["role"] == "user" and "not_in_interface" in second[-1]["content"]
    assert second[-2]["role"] == "assistant"  # the revision continues the same conversation
