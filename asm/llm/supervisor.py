"""The language-model supervisor: the tool loop of one invocation (paper, Methods:
"Prompt", "Forward simulation").

The model receives the two-part system prompt and the process-state summary; it may call
``what_if(action)`` (the episode's shadow simulator, at most ``max_tool_calls`` times per
invocation), then answers with one diagnosis and one action as JSON. Forced tool choice
does not combine with extended thinking on Anthropic, so the decision is the parsed final
message, with one re-prompt when it holds none. On a validator rejection the episode
calls again with the reasons; the conversation continues for the one revision. A
provider failure after the SDK's retries is a fault: the layer holds and records it. A
replay miss is not a fault: it stops the campaign.
"""

from __future__ import annotations

import html
import json
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

from pydantic import ValidationError

from asm.protocol import Reply, Request
from asm.interface import Reason, setpoint_outside_range, what_if_tool_schema
from asm.llm.adapters import Adapter, ProviderFault, ToolCall, Turn, Usage, adapter_for, sdk_transport
from asm.llm.cache import CacheMode, CachingTransport, ResponseStore
from asm.llm.configs import ModelConfig, Price, prices
from asm.prompt import SystemPrompt, system_prompt
from asm.transcript import ModelTurn, ToolUse, Transcript
from estimation.whatif import Outcome
from tep_casadi.regulatory.actions import Action, ActionSet, action_adapter

REPROMPT = ("Your last message held no decision. Answer now with exactly one JSON object of the form "
            '{"diagnosis": "<tag>", "action": {...}} and nothing else.')
TOOL_BUDGET_NOTE = "what-if budget for this invocation is spent; answer with your decision JSON now"


def extract_decision(text: str) -> str | None:
    """The last JSON object in ``text`` that has a diagnosis or an action (models wrap
    their answer in prose, code fences, or, imitating a server's escaped template, HTML
    entities); None when there is none."""
    found = _last_object(text)
    if found is None and "&" in text:
        found = _last_object(html.unescape(text))
    return found


def _last_object(text: str) -> str | None:
    decoder = json.JSONDecoder()
    found = None
    i = text.find("{")
    while i != -1:
        try:
            obj, end = decoder.raw_decode(text, i)
        except json.JSONDecodeError:
            i = text.find("{", i + 1)
            continue
        if isinstance(obj, dict) and ("diagnosis" in obj or "action" in obj):
            found = text[i:end]
        i = text.find("{", end)
    return found


def summary_message(request: Request) -> str:
    """An invocation's first user message: the summary's text at its time."""
    return f"Process-state summary at t = {request.time_h:.2f} h:\n{request.summary.text}"


def rejection_message(request: Request) -> str:
    """A revision's user message: the validator's reasons, and the one revision allowed."""
    return ("The validator rejected your proposal: "
            + json.dumps([r.as_dict() for r in request.rejected], separators=(",", ":"))
            + ". You may revise once: answer with one JSON object.")


def no_decision_reason(truncated: bool, stop_reason: str) -> str:
    """Why a final message held no decision, as the transcript's note and the fault say it."""
    return ("truncated at the output-token limit" if truncated
            else "refused by the model (stop reason refusal)" if stop_reason == "refusal"
            else "no decision JSON in the final message")


def turn_cost_usd(usage: Usage, price: Price | None) -> float:
    """Cost from the price table: uncached input, cache reads and writes, output (thinking included)."""
    if price is None:
        return 0.0
    return (usage.input_tokens * price.input + usage.cache_read_tokens * price.cache_read
            + usage.cache_write_tokens * price.cache_write + usage.output_tokens * price.output) / 1e6


def action_schema(action_set: ActionSet = ActionSet.BASE) -> dict:
    """The what-if tool's input schema: the interface's action union wrapped as the object's ``action``."""
    return what_if_tool_schema(action_set)


@dataclass(frozen=True)
class CheckedCall:
    """A model's tool call judged before anything runs: the action to simulate, or the
    tool result that refuses it; whether it spends the invocation's budget; the note the
    transcript keeps."""

    action: Action | None
    refusal: ToolUse | None
    counts: bool
    note: str | None = None


def check_what_if(name: str, arguments: str, used: int, budget: int, action_set: ActionSet) -> CheckedCall:
    """The what-if tool's rules, shared by every path a model's call arrives on: an unknown
    tool and an action outside the interface spend a call; a spent budget and a set-point
    outside its validated range are refused at no cost (the shadow would refuse them)."""
    if name != "what_if":
        return CheckedCall(None, ToolUse(name, arguments, json.dumps({"error": "unknown_tool", "detail":
                           f"no tool {name!r}; the only tool is what_if"}), True), True, f"unknown tool {name!r}")
    if used >= budget:
        return CheckedCall(None, ToolUse(name, arguments, json.dumps({"error": "tool_budget_exhausted",
                                                                      "detail": TOOL_BUDGET_NOTE}), True),
                           False, "tool budget exhausted")
    try:
        args = json.loads(arguments) if arguments.strip() else {}
        if isinstance(args, dict) and isinstance(args.get("action"), dict):
            args = args["action"]  # the tool's schema wraps the action as `action` (providers want an object)
        action = action_adapter(action_set).validate_python(args)
    except (ValueError, ValidationError) as exc:
        detail = exc.errors()[0]["msg"] if isinstance(exc, ValidationError) else str(exc)
        return CheckedCall(None, ToolUse(name, arguments, json.dumps({"error": "not_in_interface",
                                                                      "detail": str(detail)[:200]}), True), True)
    outside = setpoint_outside_range(action)
    if outside is not None:  # the shadow refuses it outright: answered as the MCP tool answers, at no cost
        return CheckedCall(None, ToolUse(name, arguments, json.dumps({"error": "out_of_range", "detail": outside}),
                                         True), False, "what-if outside the validated range")
    return CheckedCall(action, None, True)


def what_if_use(name: str, arguments: str, outcome: Outcome) -> ToolUse:
    """The tool result of a simulated call: the outcome's JSON, keys sorted."""
    return ToolUse(name, arguments, json.dumps(outcome.as_dict(), sort_keys=True), False)


@dataclass
class _Conversation:
    """One invocation's conversation, carried from the proposal to its revision."""

    messages: list[dict]
    tool_calls_used: int = 0


@dataclass
class LLMSupervisor:
    """One per episode (it names the episode in a replay miss)."""

    config: ModelConfig
    cache_dir: str | None
    mode: CacheMode
    replicate: int = 0
    episode: str = ""
    api_key: str | None = None  # None: from the environment (replay needs none)
    prompt: SystemPrompt = field(default_factory=system_prompt)
    action_set: ActionSet = ActionSet.BASE  # the interface's kinds: the what-if tool's schema and arguments
    adapter: Adapter = field(init=False)
    transport: CachingTransport = field(init=False)

    def __post_init__(self) -> None:
        store = None if self.cache_dir is None else ResponseStore(Path(self.cache_dir))
        self.transport = CachingTransport(store, self.mode, self.config.provider.value, self.replicate, self.episode,
                                          urlsplit(self.config.url).path.rstrip("/"),
                                          inner=sdk_transport(self.config.provider.openai_compatible))
        config = self.config
        if self.mode is CacheMode.REPLAY:  # no network, no key, no retries
            config = config.model_copy(update={"max_retries": 0})
        self.adapter = adapter_for(config, self.prompt.text, action_schema(self.action_set), self.transport,
                                   api_key="replay-no-key" if self.mode is CacheMode.REPLAY else self.api_key)
        self._price = prices().per_million_tokens.get(config.model)

    def propose(self, request: Request) -> Reply:
        notes: list[str] = []
        turns: list[ModelTurn] = []
        if request.previous is not None and isinstance(request.previous.state, _Conversation):
            conv = request.previous.state
            conv.messages.append(self.adapter.user(rejection_message(request)))
            sent_from = len(conv.messages) - 1
        else:
            conv = _Conversation(self.adapter.start(summary_message(request)))
            sent_from = 0
        reprompted = False
        max_turns = self.config.max_tool_calls + 4
        decision, fault = None, None
        for _ in range(max_turns):
            allow = conv.tool_calls_used < self.config.max_tool_calls
            sent = tuple(m for m in conv.messages[sent_from:] if m.get("role") != "system")
            try:
                turn = self.adapter.complete(conv.messages, allow_tools=allow)
            except ProviderFault as exc:
                fault = Reason(exc.code, "provider", exc.detail)
                break
            except (ValueError, TypeError, KeyError, AttributeError) as exc:  # a body the SDK took but we cannot read
                fault = Reason("provider_response_invalid", "provider", f"{type(exc).__name__}: {str(exc)[:200]}")
                break
            if turn.assistant_message is not None:
                conv.messages.append(turn.assistant_message)
            uses = self._tools(turn, conv, request, notes)
            turns.append(self._record(turn, sent, uses))
            sent_from = len(conv.messages)
            if turn.tool_calls:
                conv.messages.extend(self.adapter.tool_results([(c, u.result, u.is_error)
                                                                for c, u in zip(turn.tool_calls, uses)]))
                continue
            decision = extract_decision(turn.text)
            if decision is not None:
                break
            why = no_decision_reason(turn.truncated, turn.stop_reason)
            if reprompted:
                fault = Reason("no_decision", "response", f"{why}, after one re-prompt")
                break
            notes.append(f"re-prompt: {why}")
            reprompted = True
            conv.messages.append(self.adapter.user(REPROMPT))
        else:
            fault = Reason("turn_limit", "response", f"no decision within {max_turns} turns")
        transcript = Transcript(self.config.name, self.config.model, self.prompt.part_a_sha256 + ":"
                                + self.prompt.part_b_sha256, tuple(turns), decision,
                                None if fault is None else fault.code, tuple(notes))
        return Reply(decision or "", fault, transcript, conv)

    def _tools(self, turn: Turn, conv: _Conversation, request: Request, notes: list[str]) -> tuple[ToolUse, ...]:
        """Run the what-if for each call, within the invocation's budget; errors go back as tool results."""
        return tuple(self._tool(call, conv, request, notes) for call in turn.tool_calls)

    def _tool(self, call: ToolCall, conv: _Conversation, request: Request, notes: list[str]) -> ToolUse:
        checked = check_what_if(call.name, call.arguments, conv.tool_calls_used, self.config.max_tool_calls,
                                self.action_set)
        if checked.note is not None:
            notes.append(checked.note)
        conv.tool_calls_used += checked.counts
        if checked.refusal is not None:
            return checked.refusal
        return what_if_use(call.name, call.arguments, request.what_if(checked.action))

    def _record(self, turn: Turn, sent: tuple[dict, ...], uses: tuple[ToolUse, ...]) -> ModelTurn:
        u = turn.usage
        return ModelTurn(turn.request_key, sent, turn.cached, turn.latency_s, turn.stop_reason, turn.text,
                         turn.thinking, uses, u.input_tokens, u.output_tokens, u.cache_read_tokens,
                         u.cache_write_tokens, u.reasoning_tokens, turn_cost_usd(u, self._price),
                         u.provider_cost_usd)
