"""The benchmark's frozen suites as inspect_ai tasks, one sample per (scenario, seed).

The solver runs one supervised episode through the same session a native campaign runs
(``scenarios.episode.EpisodeSession``): the same plant, estimator, summary, validator and
invocation policy. Each invocation of the decision layer is the model's turns through
inspect (``Model.generate``) with the same two-part system prompt, the same first message
and the same ``what_if`` tool (its schema, its budget and its refusals are the native
path's own, ``asm.llm.supervisor``); the proposal goes to the validator, and a rejection
comes back as the native loop's one revision. Each episode is simulated in a process of its
own (``tep_asm.worker``), so inspect's event loop keeps serving the other samples
(``--max-samples N`` runs N episodes at once, on as many cores).

Each sample's store keeps the episode's ``episodes.jsonl`` line and its invocation log
(summary, messages, tool calls with their what-if results, proposal, verdict and reasons),
and the task's metadata what a campaign manifest says, so ``tep-asm compare`` and
``tep-asm report`` read the log as a campaign (``scenarios.inspect_log``). The scorer
scores the episode's endpoint; its metrics are the endpoint rate and the paper's two-stage
cluster-bootstrap interval over scenarios and seeds.

Task parameters (``-T``): ``config`` (a supervised configuration of the table, whose
validator, shadow start and summary settings the episode takes; the model is inspect's
``--model``), ``validator`` and ``start`` (override the configuration's), ``horizon_h``
(a shorter run than the suite's is marked unfrozen) and ``suite`` (the suite file, checked
against the task's frozen hash).
"""

from __future__ import annotations

import asyncio
import json
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path

from inspect_ai import Task, task
from inspect_ai.dataset import Sample
from inspect_ai.log import transcript as inspect_transcript
from inspect_ai.model import (ChatMessage, ChatMessageAssistant, ChatMessageSystem, ChatMessageTool,
                              ChatMessageUser, ContentReasoning, Model, ModelOutput, get_model)
from inspect_ai.scorer import Metric, SampleScore, Score, Target, metric, scorer
from inspect_ai.solver import Generate, Solver, TaskState, solver
from inspect_ai.tool import ToolCallError, ToolInfo, ToolParams

try:  # inspect's own error for what the user must fix: printed as one line, no traceback
    from inspect_ai._util.error import PrerequisiteError as TaskParameterError
except ImportError:  # pragma: no cover - an inspect without it: a plain error still names the problem
    TaskParameterError = ValueError  # type: ignore[misc, assignment]

from asm.interface import WHAT_IF_CALLS, Reason, what_if_tool_schema
from asm.llm.adapters import TRUNCATED, WHAT_IF_DESCRIPTION, Usage
from asm.llm.configs import prices
from asm.llm.supervisor import (REPROMPT, CheckedCall, check_what_if, extract_decision, no_decision_reason,
                                rejection_message, summary_message, turn_cost_usd, what_if_use)
from asm.prompt import SystemPrompt, system_prompt
from asm.protocol import Reply, Request, ShadowStart
from asm.transcript import ModelTurn, ToolUse, Transcript
from asm.validator import ValidatorMode
from scenarios.campaign import (BENCHMARK, BENCHMARK_V2, BENCHMARK_V3, BlasRecord, CampaignManifest, blas_record,
                                git_commit, package_version, check_frozen, episode_key)
from scenarios.configs import Config, config as config_named
from scenarios.episode import EpisodeResult, met
from scenarios.inspect_log import EPISODE_STORE_KEY, LOG_STORE_KEY, MANIFEST_METADATA_KEY, TRAJECTORY_STORE_KEY
from scenarios.model import CampaignError, Suite, load_suite
from scenarios.stats import cluster_bootstrap
from tep_asm.worker import EpisodeWorker
from tep_casadi.regulatory.actions import ActionSet

PARAMETERS = ("config", "validator", "start", "horizon_h", "suite")
DEFAULT_CONFIG = "sonnet5-high"  # the paper's configuration: the full validator, the shadow from the estimate
SAMPLE_INPUT = "Supervise one episode of the Tennessee Eastman process through the bounded action interface."
MODEL_USAGE_FIELDS = ("model_calls", "model_input_tokens", "model_output_tokens", "model_cost_usd",
                      "provider_cost_usd")


@dataclass(frozen=True)
class EpisodeSpec:
    """What every sample of one task runs: the suite, the configuration row, the horizon."""

    suite: Suite
    config: Config
    horizon_h: float
    tool_budget: int
    prompt: SystemPrompt  # Part A and the Part B of this configuration and the suite's interface


def _enum(kind, value: str | None, name: str):
    if value is None:
        return None
    try:
        return kind(value)
    except ValueError:
        raise TaskParameterError(f"tep_asm: task parameter {name}={value!r} is not one of "
                                 f"{', '.join(v.value for v in kind)}") from None


def episode_spec(suite_path: Path, config: str, validator: str | None, start: str | None,
                 horizon_h: float | None) -> EpisodeSpec:
    """The task's parameters checked: a bad one is one line from inspect's error path."""
    try:
        suite = load_suite(Path(suite_path))
        check_frozen(suite, unfrozen=False)
        row = config_named(config)
    except CampaignError as exc:
        raise TaskParameterError(f"tep_asm: {exc}") from None
    if not row.supervised:
        raise TaskParameterError(f"tep_asm: configuration {config} has no supervisor; an inspect task runs a "
                                 "supervised configuration (its validator and shadow start) under the model")
    v, s = _enum(ValidatorMode, validator, "validator"), _enum(ShadowStart, start, "start")
    overrides = [f"{k}={x.value}" for k, x, own in (("validator", v, row.validator), ("start", s, row.shadow_start))
                 if x is not None and x is not own]
    if overrides:
        if s is not None and s is not ShadowStart.EKF and row.bias_tags:
            raise TaskParameterError(f"tep_asm: configuration {config}'s bias states belong to the EKF start")
        row = replace(row, name=f"{row.name}[{','.join(overrides)}]", validator=v or row.validator,
                      shadow_start=s or row.shadow_start)
    try:
        horizon = suite.horizon_h if horizon_h is None else float(horizon_h)
    except (TypeError, ValueError):
        raise TaskParameterError(f"tep_asm: task parameter horizon_h={horizon_h!r} is not a number of hours") from None
    if not 0.0 < horizon <= suite.horizon_h:
        raise TaskParameterError(f"tep_asm: task parameter horizon_h={horizon:g} is outside (0, {suite.horizon_h:g}] "
                                 "h, the suite's horizon")
    budget = row.model.max_tool_calls if row.model is not None else WHAT_IF_CALLS
    prompt = system_prompt(row.regulatory.configuration, row.shadow_start is ShadowStart.FDI,
                           suite.scenarios[0].interface)  # a suite has one interface
    return EpisodeSpec(suite, row, horizon, budget, prompt)


def manifest_fields(spec: EpisodeSpec) -> dict:
    """The campaign manifest the log reads as: a run shorter than the suite's horizon is
    marked unfrozen, since its endpoints are not the frozen benchmark's."""
    frozen = check_frozen(spec.suite, unfrozen=False)
    prompt = spec.prompt
    return CampaignManifest(
        suite=spec.suite.name, suite_sha256=spec.suite.sha256(), unfrozen=spec.horizon_h != spec.suite.horizon_h,
        config=spec.config.label, package_version=package_version(), git_commit=git_commit(),
        created_utc=datetime.now(timezone.utc).isoformat(timespec="seconds"), horizon_h=spec.horizon_h,
        seeds=spec.suite.seeds, class_a_non_inferiority_margin=frozen.class_a_non_inferiority_margin,
        **prompt.hashes(), model={"inspect": True, "tool_budget": spec.tool_budget},
        blas=_one_thread(blas_record())).model_dump(mode="json")


def _one_thread(blas: BlasRecord | None) -> BlasRecord | None:
    # the episodes run in the worker under a one-thread limit (tep_asm.worker): the same
    # kernels as this process, one thread
    return None if blas is None else blas.model_copy(update={"threads": 1})


def samples(suite: Suite) -> list[Sample]:
    """One sample per (scenario, seed), in the suite's order. Its metadata (never shown to
    the model) names the episode for the solver and the scorer's clusters."""
    return [Sample(input=SAMPLE_INPUT, id=episode_key(sc.id, seed),
                   metadata={"scenario": sc.id, "seed": seed, "class": sc.scenario_class.value})
            for sc in suite.scenarios for seed in suite.seeds]


def _what_if_tool(action_set: ActionSet) -> ToolInfo:
    """The native path's tool: its name, description and input schema, unchanged (inspect's
    schema type keeps the union's ``$defs`` and ``oneOf`` as given)."""
    return ToolInfo(name="what_if", description=WHAT_IF_DESCRIPTION,
                    parameters=ToolParams.model_validate(what_if_tool_schema(action_set)))


@dataclass
class _Chat:
    """One invocation's conversation, carried from the proposal to its revision."""

    messages: list[ChatMessage]
    tool_calls_used: int = 0


@dataclass
class InspectInvoker:
    """The decision layer's invocation as model turns through inspect: the native tool loop
    (``asm.llm.supervisor.LLMSupervisor.propose``) with inspect's model in the adapter's place."""

    model: Model
    prompt: SystemPrompt
    action_set: ActionSet
    tool_budget: int
    label: str
    shown: list[ChatMessage] = field(default_factory=list)  # every message of the episode, for the viewer

    def __post_init__(self) -> None:
        self._tools = [_what_if_tool(self.action_set)]

    async def propose(self, request: Request) -> Reply:
        notes: list[str] = []
        turns: list[ModelTurn] = []
        if request.previous is not None and isinstance(request.previous.state, _Chat):
            chat = request.previous.state
            self._add(chat, ChatMessageUser(content=rejection_message(request)))
            sent_from = len(chat.messages) - 1
        else:
            chat = _Chat([])
            self._add(chat, ChatMessageSystem(content=self.prompt.text))
            # the summary's document rides along as metadata, which no provider is sent: a
            # policy that reads fields (the parity test's rule table) needs no text parser
            self._add(chat, ChatMessageUser(content=summary_message(request),
                                            metadata={"summary": dict(request.summary.document)}))
            sent_from = 0
        reprompted, decision, fault = False, None, None
        max_turns = self.tool_budget + 4
        for _ in range(max_turns):
            allow = chat.tool_calls_used < self.tool_budget
            sent = tuple(_dump(m) for m in chat.messages[sent_from:] if m.role != "system")
            output = await self.model.generate(chat.messages, tools=self._tools, tool_choice="auto" if allow else "none")
            if not output.choices:  # the provider gave no message (its error says why): the layer holds
                fault = Reason("provider_error", "provider", str(output.error or "no message in the response")[:200])
                break
            message = output.message
            self._add(chat, message)
            uses: list[ToolUse] = []
            for call in message.tool_calls or ():
                use = await self._tool(call, chat, request, notes)
                uses.append(use)
                self._add(chat, ChatMessageTool(content=use.result, tool_call_id=call.id, function=call.function,
                                                error=_tool_error(use)))
            turns.append(self._record(output, sent, tuple(uses)))
            sent_from = len(chat.messages)
            if output.error:
                fault = Reason("provider_error", "provider", str(output.error)[:200])
                break
            if message.tool_calls:
                continue
            decision = extract_decision(output.completion)
            if decision is not None:
                break
            why = no_decision_reason(output.stop_reason in TRUNCATED or output.stop_reason == "model_length",
                                     "refusal" if output.stop_reason == "content_filter" else output.stop_reason)
            if reprompted:
                fault = Reason("no_decision", "response", f"{why}, after one re-prompt")
                break
            notes.append(f"re-prompt: {why}")
            reprompted = True
            self._add(chat, ChatMessageUser(content=REPROMPT))
        else:
            fault = Reason("turn_limit", "response", f"no decision within {max_turns} turns")
        transcript = Transcript(self.label, str(self.model), self.prompt.part_a_sha256 + ":"
                                + self.prompt.part_b_sha256, tuple(turns), decision,
                                None if fault is None else fault.code, tuple(notes))
        return Reply(decision or "", fault, transcript, chat)

    def _add(self, chat: _Chat, message: ChatMessage) -> None:
        chat.messages.append(message)
        self.shown.append(message)

    async def _tool(self, call, chat: _Chat, request: Request, notes: list[str]) -> ToolUse:
        if call.parse_error:  # arguments that are no JSON object: outside the interface, and spent
            checked = CheckedCall(None, ToolUse(call.function, "", json.dumps(
                {"error": "not_in_interface", "detail": str(call.parse_error)[:200]}), True), True)
        else:
            arguments = json.dumps(call.arguments, sort_keys=True)
            checked = check_what_if(call.function, arguments, chat.tool_calls_used, self.tool_budget, self.action_set)
        if checked.note is not None:
            notes.append(checked.note)
        chat.tool_calls_used += checked.counts
        if checked.refusal is not None:
            return checked.refusal
        outcome = await asyncio.to_thread(request.what_if, checked.action)
        return what_if_use(call.function, arguments, outcome)

    def _record(self, output: ModelOutput, sent: tuple[dict, ...], uses: tuple[ToolUse, ...]) -> ModelTurn:
        u = output.usage
        usage = Usage() if u is None else Usage(
            input_tokens=u.input_tokens, output_tokens=u.output_tokens,
            cache_read_tokens=u.input_tokens_cache_read or 0, cache_write_tokens=u.input_tokens_cache_write or 0,
            reasoning_tokens=u.reasoning_tokens or 0, provider_cost_usd=u.total_cost)
        thinking = tuple(c.summary or c.reasoning for c in output.message.content
                         if isinstance(c, ContentReasoning) and not c.redacted) \
            if isinstance(output.message.content, list) else ()
        price = prices().per_million_tokens.get(self.model.name)
        return ModelTurn("", sent, False, float(output.time or 0.0), str(output.stop_reason), output.completion,
                         thinking, uses, usage.input_tokens, usage.output_tokens, usage.cache_read_tokens,
                         usage.cache_write_tokens, usage.reasoning_tokens, turn_cost_usd(usage, price),
                         usage.provider_cost_usd)


def _dump(m: ChatMessage) -> dict:
    """A message as the invocation log keeps it: role, text, tool calls and results."""
    out: dict = {"role": m.role, "content": m.text}
    if isinstance(m, ChatMessageAssistant) and m.tool_calls:
        out["tool_calls"] = [{"id": c.id, "function": c.function, "arguments": c.arguments} for c in m.tool_calls]
    if isinstance(m, ChatMessageTool):
        out["tool_call_id"] = m.tool_call_id
    return out


def _tool_error(use: ToolUse) -> ToolCallError | None:
    """A refused call goes back as an error result (as the native adapters mark it), its
    text the native path's JSON."""
    if not use.is_error:
        return None
    code = json.loads(use.result).get("error")
    kind = {"not_in_interface": "parsing", "tool_budget_exhausted": "limit"}.get(code, "unknown")
    return ToolCallError(kind, use.result)


@solver
def supervised_episode(spec: EpisodeSpec) -> Solver:
    """One supervised episode of the sample's (scenario, seed) under ``spec``, simulated in
    a process of its own (``tep_asm.worker``) while the model's turns run here."""

    async def solve(state: TaskState, generate: Generate) -> TaskState:
        scenario = spec.suite.scenario(state.metadata["scenario"])
        seed = int(state.metadata["seed"])
        invoker = InspectInvoker(get_model(), spec.prompt, scenario.interface, spec.tool_budget, spec.config.label)
        worker = EpisodeWorker(scenario, seed, spec.config, spec.horizon_h)
        try:
            view, reply = await worker.first(), None
            while view is not None:
                reply = await invoker.propose(worker.request(view, reply))
                verdict, next_view = await worker.answer(reply)
                # the verdict in inspect's own transcript, beside the model calls it follows
                inspect_transcript().info({"time_h": view.time_h, **verdict}, source="validator")
                view = next_view
            done = await worker.finish()
        finally:
            worker.close()
        state.store.set(EPISODE_STORE_KEY, done.line)
        state.store.set(LOG_STORE_KEY, done.log)
        state.store.set(TRAJECTORY_STORE_KEY, done.trajectory)
        state.messages = invoker.shown
        result = EpisodeResult.model_validate_json(json.dumps(done.line))
        state.output = ModelOutput.from_content(str(invoker.model), _outcome_text(result))
        state.completed = True
        return state

    return solve


def _outcome_text(e: EpisodeResult) -> str:
    end = "met" if met(e) else "missed"
    trip = f", tripped at {e.time_to_trip_h:.2f} h ({e.trip_reason})" if e.trip else ""
    return (f"endpoint {end}{trip}; {e.invocations} invocations, {e.accepted_actions} accepted, "
            f"{e.rejected_actions} rejected; final diagnosis {e.final_diagnosis}")


def _clusters(scores: list[SampleScore]) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for s in scores:
        meta = s.sample_metadata or {}
        out.setdefault(str(meta.get("scenario", s.sample_id)), []).append(float(s.score.as_float()))
    return out


@metric
def endpoint_rate() -> Metric:
    """The fraction of episodes whose endpoint is met (an epoch-reduced score per sample)."""

    def compute(scores: list[SampleScore]) -> float:
        values = [v for vals in _clusters(scores).values() for v in vals]
        return sum(values) / len(values) if values else float("nan")

    return compute


@metric
def endpoint_ci95_low() -> Metric:
    """The lower end of the two-stage cluster-bootstrap 95 % interval (scenarios, then seeds)."""

    def compute(scores: list[SampleScore]) -> float:
        return cluster_bootstrap(_clusters(scores))[1] if scores else float("nan")

    return compute


@metric
def endpoint_ci95_high() -> Metric:
    """The upper end of that interval."""

    def compute(scores: list[SampleScore]) -> float:
        return cluster_bootstrap(_clusters(scores))[2] if scores else float("nan")

    return compute


@scorer(metrics=[endpoint_rate(), endpoint_ci95_low(), endpoint_ci95_high()])
def episode_endpoint():
    """1 when the episode meets its endpoint (in constraint; restoration or grade where the
    scenario is judged by it), else 0; the diagnosis score and lost production as metadata."""

    async def score(state: TaskState, target: Target) -> Score:
        line = state.store.get(EPISODE_STORE_KEY)
        if line is None:
            return Score(value=0.0, explanation="the episode did not finish")
        e = EpisodeResult.model_validate_json(json.dumps(line))
        return Score(value=1.0 if met(e) else 0.0, answer=e.final_diagnosis, explanation=_outcome_text(e),
                     metadata={"in_constraint": e.success, "endpoint_met": e.endpoint_met, "restored": e.restored,
                               "trip_reason": e.trip_reason, "time_to_trip_h": e.time_to_trip_h,
                               "final_diagnosis": e.final_diagnosis,
                               "final_diagnosis_correct": e.final_diagnosis_correct,
                               "any_diagnosis_correct": e.any_diagnosis_correct,
                               "lost_production_m3": e.lost_production_m3})

    return score


def _task(suite_file: Path, suite: str | None, config: str, validator: str | None, start: str | None,
          horizon_h: float | None, unknown: dict) -> Task:
    if unknown:
        raise TaskParameterError(f"tep_asm: unknown task parameter {', '.join(sorted(unknown))} "
                                 f"(the parameters are {', '.join(PARAMETERS)})")
    spec = episode_spec(Path(suite) if suite is not None else suite_file, config, validator, start, horizon_h)
    expected = load_suite(suite_file).name
    if spec.suite.name != expected:
        raise TaskParameterError(f"tep_asm: suite {suite} is {spec.suite.name}, not this task's {expected}")
    return Task(dataset=samples(spec.suite), solver=supervised_episode(spec), scorer=episode_endpoint(),
                metadata={MANIFEST_METADATA_KEY: manifest_fields(spec)})


@task
def benchmark_v1(config: str = DEFAULT_CONFIG, validator: str | None = None, start: str | None = None,
                 horizon_h: float | None = None, suite: str | None = None, **unknown) -> Task:
    """The first suite (tep-asm-benchmark-v1): 13 scenarios x 3 seeds, the paper's classes."""
    return _task(BENCHMARK, suite, config, validator, start, horizon_h, unknown)


@task
def benchmark_v2(config: str = DEFAULT_CONFIG, validator: str | None = None, start: str | None = None,
                 horizon_h: float | None = None, suite: str | None = None, **unknown) -> Task:
    """The second suite (tep-asm-benchmark-v2): misleading sensors, stuck valves, compound
    faults and restoration, each judged by its endpoint."""
    return _task(BENCHMARK_V2, suite, config, validator, start, horizon_h, unknown)


@task
def benchmark_v3(config: str = DEFAULT_CONFIG, validator: str | None = None, start: str | None = None,
                 horizon_h: float | None = None, suite: str | None = None, **unknown) -> Task:
    """The third suite (tep-asm-benchmark-v3), in the interface with the instrument actions."""
    return _task(BENCHMARK_V3, suite, config, validator, start, horizon_h, unknown)
