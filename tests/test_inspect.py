"""The benchmark as inspect_ai tasks: an episode run through inspect equals the same policy
run natively, its log reads as a campaign, samples run side by side, bad task parameters
get inspect's own one-line error.

Every model here is inspect's: its mock provider (with usage on each output, so it never
counts tokens with tiktoken, whose vocabulary is a download) or a provider registered in
this module that wraps the scripted rule table as a model API.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("inspect_ai")

from inspect_ai import eval as inspect_eval  # noqa: E402
from inspect_ai.model import (ChatMessageTool, GenerateConfig, ModelAPI, ModelOutput, ModelUsage,  # noqa: E402
                              get_model, modelapi)

from asm.interface import WHAT_IF_CALLS, Proposal  # noqa: E402
from asm.scripted import supervise  # noqa: E402
from scenarios.campaign import BENCHMARK_V2, CampaignManifest, write_jsonl  # noqa: E402
from scenarios.compare import compare  # noqa: E402
from scenarios.configs import config  # noqa: E402
from scenarios.episode import EpisodeResult, supervised_run  # noqa: E402
from scenarios.inspect_log import EPISODE_STORE_KEY, LOG_STORE_KEY, load_inspect_log  # noqa: E402
from scenarios.model import CampaignError, load_suite  # noqa: E402
from tep_asm.tasks import MODEL_USAGE_FIELDS, benchmark_v2  # noqa: E402
from tep_casadi.regulatory.actions import ActionSet  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SUITE = load_suite(BENCHMARK_V2)
# one scenario of each of the second suite's classes: a misleading transmitter, a compound
# fault, a stuck valve that frees (restoration); 14 h takes each past its fault and R5's release
PARITY = ("M1_seed1", "C2_seed1", "R5_seed1")
HORIZON_H = 14.0
USAGE = ModelUsage(input_tokens=100, output_tokens=20, total_tokens=120)


class RuleTable(ModelAPI):
    """The scripted supervisor as an inspect model: it reads the summary document the
    solver attaches to the invocation's first message (metadata no provider is sent) and
    answers the rule table's proposal; on a revision it holds, as the native one does."""

    def __init__(self, model_name: str, base_url: str | None = None, api_key: str | None = None,
                 config: GenerateConfig = GenerateConfig(), **model_args) -> None:
        super().__init__(model_name, base_url, api_key, [], config)

    async def generate(self, input, tools, tool_choice, config):
        first = next(m for m in reversed(input) if m.role == "user" and m.metadata and "summary" in m.metadata)
        proposal, _ = supervise(first.metadata["summary"], ActionSet.BASE)
        if input[-1] is not first:  # the validator's rejection: hold, keeping the diagnosis
            proposal = Proposal.model_validate({"diagnosis": proposal.diagnosis, "action": {"kind": "none"}})
        out = ModelOutput.from_content(self.model_name, proposal.model_dump_json())
        out.usage = USAGE
        return out


@modelapi(name="tep-rules")
def _rule_table():
    return RuleTable


def _eval(tmp: Path, sample_ids, max_samples: int = 1, **task_args):
    # the task object, not its registry name: under pytest the source tree's egg-info is on
    # sys.path and hides the package's prefix from inspect's registry (the command-line
    # test below resolves the name)
    logs = inspect_eval(benchmark_v2(**{"config": "scripted", "horizon_h": HORIZON_H, **task_args}),
                        model=get_model("tep-rules/scripted"), sample_id=list(sample_ids), log_dir=str(tmp),
                        display="none", max_samples=max_samples)
    assert logs[0].status == "success", logs[0].error
    return logs[0]


def _native(key: str, name: str) -> tuple[dict, list[dict]]:
    scenario_id, seed = key.split("_seed")
    result, run = supervised_run(SUITE.scenario(scenario_id), int(seed), config(name), HORIZON_H)
    return json.loads(result.to_json()), [json.loads(json.dumps(e)) for e in run.log]


def _layer_record(line: dict, log: list[dict]) -> tuple[dict, list[dict]]:
    """What the layer did, without what only a model path has: its usage fields and each
    attempt's model transcript."""
    line = {k: v for k, v in line.items() if k not in MODEL_USAGE_FIELDS}
    log = [{**e, "attempts": [{k: v for k, v in a.items() if k != "transcript"} for a in e["attempts"]]} for e in log]
    return line, log


def _by_key(log) -> dict:
    return {s.id: s for s in log.samples}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The parity episodes through inspect (serially) and natively, under the scripted
    configuration and its no-shadow ablation."""
    tmp = tmp_path_factory.mktemp("inspect")
    return {"scripted": _eval(tmp / "a", PARITY), "no-shadow": _eval(tmp / "b", PARITY, validator="no-shadow"),
            "native": {k: _native(k, "scripted") for k in PARITY},
            "native-no-shadow": {k: _native(k, "scripted-no-shadow") for k in PARITY}, "tmp": tmp}


@pytest.mark.slow  # the parity episodes: a minute of simulation on two cores
def test_the_rule_table_through_inspect_equals_it_in_process(runs):
    """For one scenario of each class: the episode line and the invocation log the layer
    wrote through inspect are the native run's, field for field (the model's usage and
    transcripts aside, which a policy without a model has none of)."""
    samples = _by_key(runs["scripted"])
    acted = 0
    for key in PARITY:
        s = samples[key]
        line, log = s.store[EPISODE_STORE_KEY], s.store[LOG_STORE_KEY]
        assert _layer_record(line, log) == _layer_record(*runs["native"][key]), key
        assert line["model_calls"] == sum(len(a["transcript"]["turns"]) for e in log for a in e["attempts"])
        for e in log:
            for a in e["attempts"]:
                assert a["transcript"]["decision"] == a["proposal"]
        acted += line["accepted_actions"]
    assert acted > 0, "the parity episodes took no action: they would not test the layer's verdicts"


@pytest.mark.slow  # the parity episodes: a minute of simulation on two cores
def test_an_inspect_log_compares_as_the_native_campaigns_do(runs, tmp_path):
    """``compare`` of two inspect logs gives the contrast the same episodes give as native
    campaign directories."""
    native = {}
    for name, label in (("native", "scripted"), ("native-no-shadow", "scripted-no-shadow")):
        out = tmp_path / name
        out.mkdir()
        manifest = load_inspect_log(Path(runs["scripted"].location)).manifest
        (out / "manifest.json").write_text(manifest.model_copy(update={"config": label}).model_dump_json())
        write_jsonl(out / "episodes.jsonl", [EpisodeResult.model_validate(runs[name][k][0]) for k in PARITY])
        native[name] = out
    via_logs = compare(Path(runs["scripted"].location), Path(runs["no-shadow"].location), replicates=2000)
    via_dirs = compare(native["native"], native["native-no-shadow"], replicates=2000)
    for d in (via_logs, via_dirs):
        d.pop("campaign_a"), d.pop("campaign_b")
    assert via_logs == via_dirs
    assert via_logs["n"] == len(PARITY)


def test_the_tool_loop_runs_a_what_if_through_inspects_mock_provider(tmp_path):
    """inspect's own mock provider, offline: a what-if call, its result, a decision; the
    log is written and scored, and its invocation records the tool's result."""

    def policy(input, tools, tool_choice, config):
        if isinstance(input[-1], ChatMessageTool):
            out = ModelOutput.from_content("mockllm", '{"diagnosis": "sensor_fault", "action": {"kind": "none"}}')
        else:
            out = ModelOutput.for_tool_call("mockllm", "what_if", {"action": {"kind": "activate",
                                                                             "component": "overrides"}})
        out.usage = USAGE
        return out

    logs = inspect_eval(benchmark_v2(horizon_h=2.5), model=get_model("mockllm/model", custom_outputs=policy),
                        sample_id="M1_seed1", log_dir=str(tmp_path), display="none")
    log = logs[0]
    assert log.status == "success"
    sample = log.samples[0]
    assert sample.scores["episode_endpoint"].value in (0.0, 1.0)
    assert set(log.results.scores[0].metrics) == {"endpoint_rate", "endpoint_ci95_low", "endpoint_ci95_high"}
    use = sample.store[LOG_STORE_KEY][0]["attempts"][0]["transcript"]["turns"][0]["tool_uses"][0]
    assert not use["is_error"] and "within_constraints" in json.loads(use["result"])
    tool_messages = [m for m in sample.messages if m.role == "tool"]
    assert tool_messages and tool_messages[0].text == use["result"]
    # each verdict is an event of inspect's transcript too, with the validator's record
    verdicts = [e.data for e in sample.events if e.event == "info" and e.source == "validator"]
    log_attempts = [a for e in sample.store[LOG_STORE_KEY] for a in e["attempts"]]
    assert [(v["proposal"], v["accepted"], v["reasons"]) for v in verdicts] == \
        [(a["proposal"], a["accepted"], a["reasons"]) for a in log_attempts]
    assert Path(log.location).exists()


def test_the_what_if_budget_and_the_turn_limit_are_the_native_ones(tmp_path):
    """A model that calls the what-if at every turn, whatever the tool choice: the budget's
    calls are simulated, every later one is refused at no cost with the native refusal, and
    at the native turn limit the invocation is a fault and the layer holds."""

    def policy(input, tools, tool_choice, config):
        out = ModelOutput.for_tool_call("mockllm", "what_if", {"action": {"kind": "none"}})
        out.usage = USAGE
        return out

    log = inspect_eval(benchmark_v2(horizon_h=2.5), model=get_model("mockllm/model", custom_outputs=policy),
                       sample_id="M1_seed1", log_dir=str(tmp_path), display="none")[0]
    entry = log.samples[0].store[LOG_STORE_KEY][0]
    (attempt,) = entry["attempts"]
    transcript = attempt["transcript"]
    uses = [u for t in transcript["turns"] for u in t["tool_uses"]]
    assert len(transcript["turns"]) == WHAT_IF_CALLS + 4
    assert [u["is_error"] for u in uses] == [False] * WHAT_IF_CALLS + [True] * 4
    assert all(json.loads(u["result"])["error"] == "tool_budget_exhausted" for u in uses[WHAT_IF_CALLS:])
    assert transcript["fault"] == "turn_limit" and attempt["held"]


@pytest.mark.slow  # the parity episodes: a minute of simulation on two cores
def test_two_samples_at_once_equal_them_run_one_after_the_other(runs):
    """``max_samples=2`` runs the two episodes side by side (their run times overlap) and
    gives the serial run's records."""
    keys = PARITY[:2]
    both = _eval(runs["tmp"] / "parallel", keys, max_samples=2)
    serial, parallel = _by_key(runs["scripted"]), _by_key(both)
    first, second = (parallel[k] for k in keys)
    assert max(first.started_at, second.started_at) < min(first.completed_at, second.completed_at)
    for k in keys:
        assert parallel[k].store[EPISODE_STORE_KEY] == serial[k].store[EPISODE_STORE_KEY]
        assert _layer_record({}, parallel[k].store[LOG_STORE_KEY]) == _layer_record({}, serial[k].store[LOG_STORE_KEY])


def test_a_log_of_several_epochs_is_read_one_epoch_at_a_time(runs, tmp_path):
    log = inspect_eval(benchmark_v2(config="scripted", horizon_h=1.0), model=get_model("tep-rules/scripted"),
                       sample_id="M1_seed1", log_dir=str(tmp_path), display="none", epochs=2)[0]
    with pytest.raises(CampaignError, match="holds 2 epochs"):
        load_inspect_log(Path(log.location))
    assert len(load_inspect_log(Path(f"{log.location}#2")).episodes) == 1
    with pytest.raises(CampaignError, match="no epoch 3"):
        load_inspect_log(Path(f"{log.location}#3"))


@pytest.mark.slow  # the parity episodes: a minute of simulation on two cores
def test_the_report_reads_an_inspect_log(runs, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "report", runs["scripted"].location,
                           "--out", str(tmp_path / "report")], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "report").is_dir() and any((tmp_path / "report").iterdir())


def _inspect_cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    # a wide terminal: inspect's console wraps a long line at its width
    return subprocess.run(["inspect", "eval", "tep_asm/benchmark_v2", "--model", "mockllm/model", *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "COLUMNS": "400", **(env or {})})


def test_the_command_runs_the_registered_task_offline(tmp_path):
    """``inspect eval tep_asm/benchmark_v2`` finds the task through the entry point and
    writes a scored log with no network (a proxy that refuses everything): a horizon too
    short for any invocation, so inspect's mock provider is never asked."""
    proc = _inspect_cli("-T", "horizon_h=0.5", "--sample-id", "M1_seed1", "--sample-shuffle=0",
                        "--log-dir", str(tmp_path), env={"HTTPS_PROXY": "http://127.0.0.1:9", "HTTP_PROXY": "http://127.0.0.1:9"})
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    (path,) = tmp_path.glob("*.eval")
    campaign = load_inspect_log(path)
    assert [e.scenario for e in campaign.episodes] == ["M1"] and campaign.manifest.unfrozen
    assert campaign.manifest.config == "sonnet5-high@mockllm:model"  # the layer's configuration under the model
    assert campaign.episodes[0].config == campaign.manifest.config
    # the kernels it computed with, one thread (the worker's limit)
    assert campaign.manifest.blas is not None and campaign.manifest.blas.threads == 1


@pytest.mark.parametrize("args, says", [
    (("-T", "no_such=1"), "unknown task parameter no_such"),
    (("-T", "config=no-such-config"), "unknown config 'no-such-config'"),
    (("-T", "config=baseline"), "has no supervisor"),
    (("-T", "validator=lenient"), "validator='lenient' is not one of"),
    (("-T", "horizon_h=100"), "horizon_h=100 is outside"),
])
def test_bad_task_parameters_get_inspects_one_line_error(args, says):
    proc = _inspect_cli(*args)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0 and says in out and "Traceback" not in out, out[-2000:]


def test_a_suite_that_fails_its_hash_is_refused_in_one_line(tmp_path):
    doc = json.loads(BENCHMARK_V2.read_text())
    doc["scenarios"][0]["description"] += " (edited)"
    edited = tmp_path / "benchmark_v2.json"
    edited.write_text(json.dumps(doc))
    proc = _inspect_cli("-T", f"suite={edited}")
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0 and "but the frozen manifest says" in out and "Traceback" not in out, out[-2000:]


@pytest.mark.slow  # the parity episodes: a minute of simulation on two cores
def test_nothing_the_model_is_sent_names_the_scenario(runs):
    """The solver's messages to the model (the system prompt, the summary, the what-if
    results, the rejections) carry no scenario id, class or fault."""
    for s in runs["scripted"].samples:
        sent = "\n".join(m.text for m in s.messages)
        scenario = SUITE.scenario(s.metadata["scenario"])
        for word in (scenario.id, scenario.description, *(f.kind.value for f in scenario.faults)):
            assert word not in sent, (s.id, word)
