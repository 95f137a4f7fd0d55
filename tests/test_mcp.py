"""The supervisory task as an MCP server: an episode driven over stdio by the official SDK's
client equals the same policy run in process; bad arguments get the interface's error."""

from __future__ import annotations

import asyncio
import importlib.util
import json
from pathlib import Path

import pytest
from mcp import Client

from asm.interface import WHAT_IF_CALLS
from asm.protocol import Reply, Request
from scenarios.campaign import BENCHMARK
from scenarios.cli import main
from scenarios.configs import config
from scenarios.episode import supervised_run
from scenarios.mcp_server import EPISODE_LINE, EPISODE_LOG, SUPERVISOR_RECORD, SupervisoryTask, WhatIfOut, build_server
from scenarios.model import load_suite
from tep_casadi.regulatory.actions import parse_action

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("mcp_client_example", ROOT / "docs" / "examples" / "mcp_client.py")
example = importlib.util.module_from_spec(spec)
spec.loader.exec_module(example)

SCENARIO, SEED, HORIZON_H, CONFIG = "S1", 1, 6.0, "scripted"
MALFORMED = {"kind": "setpoint", "setpoint": "no_such_setpoint", "value": 1.0}


class Probing:
    """The example's policy, plus what a client may get wrong: at its first invocation it
    asks the what-if once more than the budget allows; at its second it first proposes an
    action outside the interface, then revises. Async, as an MCP client's policy is."""

    def __init__(self) -> None:
        self.invocation = 0
        self.answers: list[dict] = []  # every what-if answer the policy saw

    async def __call__(self, document: dict, rejected: list, what_if) -> dict:
        if not rejected:
            self.invocation += 1
        if self.invocation == 1 and not rejected:
            for _ in range(WHAT_IF_CALLS + 1):
                self.answers.append(await what_if({"kind": "activate", "component": "trims"}))
            return {"diagnosis": "none", "action": {"kind": "none"}}
        if self.invocation == 2 and not rejected:
            return {"diagnosis": "unknown", "action": MALFORMED}
        return await example.protect_on_alarm(document, rejected, what_if)


class InProcess:
    """The same async policy as a Python supervisor (``asm.protocol``), its what-if answers
    shaped as the server's (the budget counted the same way)."""

    def __init__(self, policy) -> None:
        self.policy = policy
        self.used = 0

    def propose(self, request: Request) -> Reply:
        if request.previous is None:
            self.used = 0

        async def what_if(action):
            if self.used >= WHAT_IF_CALLS:
                return WhatIfOut(error="tool_budget_exhausted", what_if_left=0).model_dump(exclude={"detail"})
            self.used += 1
            out = request.what_if(None if action is None else parse_action(json.dumps(action)))
            return WhatIfOut(outcome=json.loads(json.dumps(out.as_dict())),
                             what_if_left=WHAT_IF_CALLS - self.used).model_dump()

        rejected = [r.as_dict() for r in request.rejected]
        document = json.loads(request.summary.json())
        return Reply(json.dumps(asyncio.run(self.policy(document, rejected, what_if))))


def test_an_episode_over_stdio_equals_the_same_policy_in_process(tmp_path):
    out = tmp_path / "mcp"
    server = example.server_for(SCENARIO, SEED, HORIZON_H, str(out), config=CONFIG)
    over_stdio = Probing()
    status = asyncio.run(example.drive(server, over_stdio))
    assert status["finished"] and status["supervisor"] == {"kind": "mcp-client", "name": "protect-on-alarm",
                                                           "version": "1.0"}
    in_process = Probing()
    suite = load_suite(BENCHMARK)
    result, run = supervised_run(suite.scenario(SCENARIO), SEED, config(CONFIG), HORIZON_H, InProcess(in_process),
                                 log_path=tmp_path / "in_process.log.jsonl")
    line = (out / EPISODE_LINE).read_text()
    assert line == result.to_json() + "\n"  # the episodes.jsonl line, byte for byte
    assert (out / EPISODE_LOG).read_bytes() == (tmp_path / "in_process.log.jsonl").read_bytes()
    assert json.loads((out / SUPERVISOR_RECORD).read_text())["name"] == "protect-on-alarm"
    # the episode exercised what it claims: the budget, a rejection with its revision, actions
    assert [a.get("error") for a in over_stdio.answers] == [None] * WHAT_IF_CALLS + ["tool_budget_exhausted"]
    for a in over_stdio.answers:
        a.pop("detail") if a.get("error") else None  # the server's sentence is not the policy's business
    assert over_stdio.answers == in_process.answers
    second = run.log[1]["attempts"]
    assert len(second) == 2 and not second[0]["accepted"] and second[0]["reasons"][0]["code"] == "not_in_interface"
    assert result.invocations >= 3 and result.rejected_actions >= 1
    assert status["invocation"] == result.invocations and status["tripped"] == result.trip


def test_the_served_episode_takes_the_clients_choice_of_blas_kernels(monkeypatch):
    # OpenBLAS's kernels for one processor family round differently from another's; the SDK's
    # default environment drops OPENBLAS_CORETYPE, and the served episode's estimate then
    # differs from the in-process one in its last digits (seen on a machine that sets it)
    monkeypatch.setenv("OPENBLAS_CORETYPE", "Haswell")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setenv("HOSTNAME", "not-passed-on")
    env = example.server_for(SCENARIO, SEED, HORIZON_H, "out").env
    assert env["OPENBLAS_CORETYPE"] == "Haswell" and env["OMP_NUM_THREADS"] == "1"
    assert "HOSTNAME" not in env  # only what decides the numbers: the rest is the SDK's default


def _tool(client: Client, name: str, **arguments):
    return client.call_tool(name, arguments)


def test_bad_tool_arguments_get_the_interfaces_error_and_the_server_goes_on(tmp_path):
    suite = load_suite(BENCHMARK)
    task = SupervisoryTask(suite.scenario("A1"), 1, config("scripted-oracle"), 2.5, tmp_path / "out")

    async def session() -> None:
        async with Client(build_server(task)) as client:
            tools = {t.name: t for t in (await client.list_tools()).tools}
            assert set(tools) == {"summary", "describe", "what_if", "propose", "status"}
            schema = json.dumps(tools["propose"].input_schema)
            assert "$ref" not in schema and '"setpoint"' in schema  # the action union, inlined
            bad = await _tool(client, "what_if", action={"kind": "teleport"})
            assert json.loads(bad.content[0].text)["error"] == "not_in_interface"
            assert json.loads((await _tool(client, "status")).content[0].text)["what_if_left"] == WHAT_IF_CALLS - 1
            r = json.loads((await _tool(client, "propose", action="garbage", diagnosis=42)).content[0].text)
            assert not r["accepted"] and r["revision_allowed"] and not r["finished"]
            assert {x["code"] for x in r["reasons"]} == {"not_in_interface"}
            revision = json.loads((await _tool(client, "summary")).content[0].text)
            assert revision["revision"] and revision["rejected"] == r["reasons"]
            missing = await client.call_tool("propose", {"action": {"kind": "none"}})  # no diagnosis
            assert missing.is_error and "diagnosis" in missing.content[0].text
            done = json.loads((await _tool(client, "propose", action={"kind": "none"}, diagnosis="none"))
                              .content[0].text)
            assert done["accepted"] and done["finished"]  # 2.5 h: one periodic invocation at 2 h
            ended = await _tool(client, "summary")
            assert ended.is_error and "ended" in ended.content[0].text
            status = json.loads((await _tool(client, "status")).content[0].text)
            assert status["finished"] and status["tripped"] is False

    asyncio.run(session())
    assert task.result is not None and task.result.rejected_actions == 1
    assert (tmp_path / "out" / EPISODE_LINE).read_text() == task.result.to_json() + "\n"


def test_nothing_a_tool_returns_names_the_scenario(tmp_path):
    suite = load_suite(BENCHMARK)
    scenario = suite.scenario("S1")
    task = SupervisoryTask(scenario, 1, config("scripted"), 2.5)
    seen = [task.summary().model_dump_json(), task.describe(), task.status().model_dump_json(),
            task.what_if({"kind": "activate", "component": "trims"}).model_dump_json(),
            task.propose({"kind": "none"}, "none").model_dump_json(), task.status().model_dump_json()]
    text = "\n".join(seen)
    # the diagnosis vocabulary is in Part B for every scenario alike: not a leak
    for secret in (f'"{scenario.id}"', f" {scenario.id} ", scenario.description, "scenario"):
        assert secret not in text, secret


@pytest.mark.parametrize("argv, says", [
    (["--scenario", "ZZ9"], "unknown scenario 'ZZ9'"),
    (["--scenario", "S1", "--config", "baseline"], "has no supervisor"),
    (["--scenario", "S1", "--horizon-h", "0"], "--horizon-h"),
])
def test_the_mcp_command_refuses_bad_input_in_one_line(argv, says, capsys):
    assert main(["mcp", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0]


def test_a_non_empty_out_is_refused_and_left_alone(tmp_path, capsys):
    (tmp_path / "keep.txt").write_text("mine")
    assert main(["mcp", "--scenario", "S1", "--out", str(tmp_path)]) == 2
    assert "not empty" in capsys.readouterr().err and [p.name for p in tmp_path.iterdir()] == ["keep.txt"]


def test_a_client_that_leaves_early_leaves_nothing(tmp_path):
    out = tmp_path / "episode"

    async def leave() -> dict:
        async with Client(example.server_for("S1", 1, 6.0, str(out), config="scripted-oracle")) as client:
            return json.loads((await client.call_tool("status", {})).content[0].text)

    status = asyncio.run(leave())
    assert not status["finished"] and status["invocation"] == 1
    assert not out.exists() or not any(out.iterdir())


def test_an_instrument_interface_episode_offers_and_judges_the_instrument_actions(tmp_path):
    """A scenario in the interface with the instrument actions gets them in the tools'
    schema, Part A's and Part B's sections on them, and a what-if of a substitution; a
    first-suite scenario's tools neither offer nor accept them."""
    from asm.prompt import part_a, part_a_for
    from scenarios.model import Scenario
    from tep_casadi.regulatory.actions import ActionSet

    frozen = Scenario.model_validate({
        "id": "M1", "class": "M", "description": "level transmitter frozen", "diagnosis": ["sensor_fault"],
        "faults": [{"kind": "sensor_freeze", "tag": "reactor_level", "onset_h": 1.0}], "endpoint": "in_constraint",
        "interface": "instruments"})
    wide = SupervisoryTask(frozen, 1, config("scripted-oracle"), 2.5)
    narrow = SupervisoryTask(load_suite(BENCHMARK).scenario("A1"), 1, config("scripted-oracle"), 2.5)
    substitute = {"kind": "substitute", "tag": "reactor_level"}

    async def schemas(task):
        async with Client(build_server(task)) as client:
            tools = {t.name: json.dumps(t.input_schema) for t in (await client.list_tools()).tools}
            return tools, client.instructions

    (wide_tools, wide_text), (narrow_tools, narrow_text) = asyncio.run(schemas(wide)), asyncio.run(schemas(narrow))
    for name in ("what_if", "propose"):
        assert '"substitute"' in wide_tools[name] and '"restore"' in wide_tools[name]
        assert '"substitute"' not in narrow_tools[name] and '"setpoint"' in narrow_tools[name]
    assert wide_text == part_a_for(ActionSet.INSTRUMENTS) and narrow_text == part_a()
    assert "substitute" in wide.describe() and "substitute" not in narrow.describe()
    answer = wide.what_if(substitute)
    assert answer.error is None and answer.outcome is not None
    assert narrow.what_if(substitute).error == "not_in_interface"
