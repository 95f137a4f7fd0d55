"""Strict loopback stand-ins for the three wire formats the adapters speak.

The lenient ``fake_provider.FakeProvider`` accepts any body. These check every request
body against the provider's documented rules and the installed SDK's own typed request
parameters, and answer a broken rule with the provider's documented 400 body, so an
adapter test fails the way a paid campaign's first call would. Each rule cites its
source in a comment. They are stateful: what they issued (thinking blocks and signatures,
tool calls, reasoning details) must come back intact on the next turn.

A ``model`` callable decides what the stand-in answers to a valid body: it returns the
provider-native response (an Anthropic Message dict, a chat.completion dict). The
Anthropic stand-in streams it as server-sent events when the request asks for a stream.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable
from functools import lru_cache
from typing import Any

from pydantic import TypeAdapter, ValidationError

from fake_provider import FakeProvider, Reply, Seen, sse_events

__all__ = ["StrictAnthropic", "StrictOpenRouter", "StrictLlamaCpp"]

Model = Callable[[dict], dict]

# Sources cited below, by short name:
SONNET5 = "https://platform.claude.com/docs/en/about-claude/models/whats-new-sonnet-5"
THINKING = "https://docs.anthropic.com/en/docs/build-with-claude/extended-thinking#extended-thinking-with-tool-use"
ANTHROPIC_ERRORS = "https://docs.anthropic.com/en/api/errors"
OR_REASONING = "https://openrouter.ai/docs/use-cases/reasoning-tokens#preserving-reasoning-blocks"
OR_ERRORS = "https://openrouter.ai/docs/api-reference/errors"
OR_ROUTING = "https://openrouter.ai/docs/features/provider-routing"
DEEPSEEK_THINKING = "https://api-docs.deepseek.com/guides/thinking_mode"


def _consume(value: Any) -> Any:
    """pydantic validates ``Iterable`` fields lazily; walking them makes their errors surface."""
    if isinstance(value, dict):
        return {k: _consume(v) for k, v in value.items()}
    if isinstance(value, (str, bytes)):
        return value
    if isinstance(value, (list, tuple)) or hasattr(value, "__next__"):
        return [_consume(v) for v in value]
    return value


def _typed_error(adapter: TypeAdapter, body: dict) -> str | None:
    """The first error of the SDK's typed request params, as 'loc: msg' (None when valid)."""
    try:
        _consume(adapter.validate_python(body))
    except ValidationError as exc:
        errs = exc.errors()
        # a union reports every member's complaint: the deepest location is the informative one
        err = max(errs, key=lambda e: len(e.get("loc", ())))
        loc = ".".join(str(p) for p in err.get("loc", ()) if not str(p)[:1].isupper())
        return f"{loc}: {err.get('msg', 'invalid')}"
    return None


# --- Anthropic Messages API -----------------------------------------------------------------

@lru_cache(maxsize=1)
def _anthropic_types():
    from anthropic.types import message_create_params as p

    # SDK anthropic/types/message_create_params.py: the request fields the API accepts, typed
    fields = set(p.MessageCreateParamsBase.__annotations__) | {"stream"}
    return fields, TypeAdapter(p.MessageCreateParamsNonStreaming), TypeAdapter(p.MessageCreateParamsStreaming)


MAX_OUTPUT = {"claude-sonnet-5": 128_000}  # SONNET5: "128k max output tokens"


def _nonstreaming_too_long(body: dict) -> bool:
    """The SDK's own long-request rule (anthropic/_base_client.py
    ``_calculate_nonstreaming_timeout``, with ``_constants.MODEL_NONSTREAMING_TOKENS``):
    the SDK refuses such a non-streaming call itself unless a custom timeout hides it."""
    import anthropic
    from anthropic._constants import MODEL_NONSTREAMING_TOKENS

    client = anthropic.Anthropic(api_key="strict-check")
    try:
        client._calculate_nonstreaming_timeout(int(body["max_tokens"]),
                                               MODEL_NONSTREAMING_TOKENS.get(body["model"]))
    except ValueError:
        return True
    return False


def _blocks(content) -> list[dict]:
    return [{"type": "text", "text": content}] if isinstance(content, str) else list(content)


_KEPT = ("thinking", "redacted_thinking", "tool_use")  # blocks that must come back verbatim


def _essential(block: dict) -> dict:
    """The fields of an issued block that the API checks on the way back."""
    keys = {"thinking": ("type", "thinking", "signature"), "redacted_thinking": ("type", "data"),
            "tool_use": ("type", "id", "name", "input")}[block["type"]]
    return {k: block.get(k) for k in keys}


class StrictAnthropic(FakeProvider):
    """The Messages API (``POST /v1/messages``) as documented, with its 400 bodies."""

    def __init__(self, model: Model):
        super().__init__(responder=self._respond)
        self.model = model
        self.issued: list[list[dict]] = []  # the content of every message this stand-in returned
        self.violations: list[str] = []

    def violation(self, body: dict) -> str | None:
        fields, nonstream, stream = _anthropic_types()
        extra = sorted(set(body) - fields)
        if extra:
            # SDK 2.21 MessageCreateParams has no temperature/top_p/top_k; SONNET5: setting them to
            # non-default values returns 400; the API refuses unknown fields
            return f"{extra[0]}: Extra inputs are not permitted"
        typed = _typed_error(stream if body.get("stream") else nonstream, body)
        if typed:
            return typed  # SDK MessageCreateParamsNonStreaming / MessageCreateParamsStreaming
        model, thinking = body["model"], body.get("thinking")
        if body["max_tokens"] > MAX_OUTPUT.get(model, 10**9):
            return (f"max_tokens: {body['max_tokens']} > {MAX_OUTPUT[model]}, which is the maximum allowed "
                    f"number of output tokens for {model}")  # SONNET5
        if model == "claude-sonnet-5" and thinking and thinking.get("type") == "enabled":
            return "thinking.type: 'enabled' is not supported for this model; use 'adaptive'"  # SONNET5
        for i, tool in enumerate(body.get("tools") or ()):
            schema = tool.get("input_schema") or {}
            if any(k in schema for k in ("oneOf", "allOf", "anyOf")):
                # anthropics/claude-code#27337 (the API's message); SDK tool_param.InputSchemaTyped
                return (f"tools.{i}.custom.input_schema: input_schema does not support oneOf, allOf, or anyOf "
                        "at the top level")
            if schema.get("type") != "object":
                return f"tools.{i}.custom.input_schema.type: Input should be 'object'"  # SDK InputSchemaTyped
        if not body.get("stream") and _nonstreaming_too_long(body):
            return ("Streaming is required for operations that may take longer than 10 minutes "
                    f"(max_tokens {body['max_tokens']})")  # SDK _calculate_nonstreaming_timeout
        thinks = not (thinking and thinking.get("type") == "disabled")  # SONNET5: adaptive thinking by default
        choice = (body.get("tool_choice") or {}).get("type")
        if thinks and choice in ("any", "tool"):
            return "Thinking may not be enabled when tool_choice forces tool use."  # THINKING: auto or none only
        return self._conversation_violation(body["messages"], bool(body.get("tools")), thinks)

    def _conversation_violation(self, messages: list[dict], has_tools: bool, thinks: bool) -> str | None:
        last = len(messages) - 1
        for i, msg in enumerate(messages):
            blocks = _blocks(msg["content"])
            if not blocks or (isinstance(msg["content"], str) and not msg["content"]):
                if not (i == last and msg["role"] == "assistant"):
                    # anthropics/claude-code#6774 (the API's message)
                    return (f"messages.{i}: all messages must have non-empty content except for the optional "
                            "final assistant message")
            kinds = {b.get("type") for b in blocks}
            if kinds & {"tool_use", "tool_result"} and not has_tools:
                # anthropics/anthropic-sdk-python#494 (the API's message)
                return "Requests which include `tool_use` or `tool_result` blocks must define tools."
            if msg["role"] == "assistant":
                wrong = self._integrity(i, blocks, thinks, final_in_loop=i == last - 1)
                if wrong:
                    return wrong
                uses = [b["id"] for b in blocks if b.get("type") == "tool_use"]
                if uses:
                    nxt = _blocks(messages[i + 1]["content"]) if i < last else []
                    head = [b.get("tool_use_id") for b in nxt[:len(uses)] if b.get("type") == "tool_result"]
                    if i == last or sorted(head) != sorted(uses):
                        missing = ", ".join(u for u in uses if u not in head)
                        # anthropics/claude-code#3512 and anthropic-sdk-typescript#653 (the API's messages)
                        return (f"messages.{i + 1}: `tool_use` ids were found without `tool_result` blocks "
                                f"immediately after: {missing}. Each `tool_use` block must have a corresponding "
                                "`tool_result` block in the next message.")
        return None

    def _integrity(self, i: int, blocks: list[dict], thinks: bool, final_in_loop: bool) -> str | None:
        """Thinking blocks with their signatures, and tool-use blocks, come back exactly as
        issued and in their original order (SDK thinking_block_param.ThinkingBlockParam:
        "Thinking blocks must be passed back unmodified and in their original order; a
        modified block results in a 400 invalid_request_error"; THINKING)."""
        kept = [_essential(b) for b in blocks if b.get("type") in _KEPT]
        if not kept:
            return None
        ids = {b["id"] for b in kept if b["type"] == "tool_use"}
        sigs = {b.get("signature") for b in kept if b["type"] == "thinking"}
        for issued in self.issued:
            mine = [_essential(b) for b in issued if b["type"] in _KEPT]
            if ids & {b["id"] for b in mine if b["type"] == "tool_use"} or \
                    sigs & {b.get("signature") for b in mine if b["type"] == "thinking"}:
                if kept != mine:
                    if thinks and final_in_loop and mine and mine[0]["type"] != kept[0]["type"]:
                        # THINKING (the API's message when a tool-use turn lost its thinking block)
                        return (f"messages.{i}.content.0.type: Expected `thinking` or `redacted_thinking`, but "
                                f"found `{kept[0]['type']}`. When `thinking` is enabled, a final `assistant` "
                                "message must start with a thinking block")
                    return f"messages.{i}.content: thinking or tool_use blocks were modified, dropped or reordered"
                return None
        if any(b["type"] == "thinking" for b in kept):
            return f"messages.{i}.content.0: Invalid `signature` in `thinking` block"  # never issued here
        return None

    def _respond(self, seen: Seen) -> Reply:
        body = seen.json()
        wrong = self.violation(body)
        if wrong:
            self.violations.append(wrong)
            # ANTHROPIC_ERRORS: {"type": "error", "error": {"type": "invalid_request_error", "message": ...}}
            return Reply(400, {"type": "error", "error": {"type": "invalid_request_error", "message": wrong},
                               "request_id": "req_strict"})
        message = self.model(body)
        self.issued.append(copy.deepcopy(message["content"]))
        if body.get("stream"):
            return Reply(200, sse_events(message), (("content-type", "text/event-stream"),))
        return Reply(200, message)


# --- OpenAI-compatible, as OpenRouter serves it ---------------------------------------------

# OpenRouter's own request fields beside the OpenAI ones (https://openrouter.ai/docs/api-reference/overview)
OPENROUTER_FIELDS = {"reasoning", "provider", "usage", "transforms", "models", "route", "plugins"}
REASONING_EFFORTS = {"xhigh", "high", "medium", "low", "minimal", "none"}  # OR_REASONING
# tool_choice values documented per model. DeepSeek: none/auto/required (its chat-completion
# reference, ChatCompletionToolChoice, https://api-docs.deepseek.com/api/create-chat-completion).
# GLM on z-ai: only the default "auto" is documented.
TOOL_CHOICES = {"z-ai/glm-5.2": {"auto"}, "deepseek/deepseek-v4-flash": {"none", "auto", "required"}}


@lru_cache(maxsize=1)
def _openai_types():
    from openai.types.chat import completion_create_params as p

    # SDK openai/types/chat/completion_create_params.py
    return set(p.CompletionCreateParamsBase.__annotations__) | {"stream"}, TypeAdapter(
        p.CompletionCreateParamsNonStreaming)


class StrictOpenRouter(FakeProvider):
    """``POST /chat/completions`` as OpenRouter serves GLM-5.2 and DeepSeek V4 Flash."""

    def __init__(self, model: Model):
        super().__init__(responder=self._respond)
        self.model = model
        self.issued: dict[str, dict] = {}  # tool-call id -> the assistant message that made it
        self.violations: list[str] = []

    def violation(self, body: dict) -> tuple[str, str | None] | None:
        """(message, provider raw error) of the first broken rule, or None."""
        fields, typed = _openai_types()
        extra = sorted(set(body) - fields - OPENROUTER_FIELDS)
        if extra:
            return f"Unrecognized request argument supplied: {extra[0]}", None
        wrong = _typed_error(typed, body)  # SDK CompletionCreateParamsNonStreaming
        if wrong:
            return wrong, None
        effort = (body.get("reasoning") or {}).get("effort")
        if effort is not None and effort not in REASONING_EFFORTS:
            return f"reasoning.effort: invalid value {effort!r}", None  # OR_REASONING
        provider = body.get("provider")
        if provider is not None and (not isinstance(provider.get("order", []), list)
                                     or not isinstance(provider.get("allow_fallbacks", True), bool)):
            return "provider: order must be a list and allow_fallbacks a boolean", None  # OR_ROUTING
        tools, choice = body.get("tools") or [], body.get("tool_choice")
        for i, tool in enumerate(tools):
            params = tool["function"].get("parameters") or {}
            if params.get("type") != "object":
                # SDK shared_params.FunctionDefinition.parameters: "described as a JSON Schema object";
                # DeepSeek is reported to refuse other top-level schemas
                return (f"Invalid schema for function '{tool['function']['name']}': schema must be a JSON Schema "
                        f"of 'type: \"object\"', got 'type: \"{params.get('type')}\"'."), None
        if choice is not None and not tools:
            # SDK completion_create_params.tool_choice: "`none` is the default when no tools are present"
            return "Invalid value for 'tool_choice': 'tool_choice' is only allowed when 'tools' are specified.", None
        allowed = TOOL_CHOICES.get(body["model"])
        if choice is not None and allowed is not None and (not isinstance(choice, str) or choice not in allowed):
            return f"tool_choice {choice!r} is not supported by this model's provider", None
        return self._history_violation(body)

    def _history_violation(self, body: dict) -> tuple[str, str | None] | None:
        messages = body["messages"]
        for i, msg in enumerate(messages):
            if msg["role"] != "assistant" or not msg.get("tool_calls"):
                continue
            ids = [c["id"] for c in msg["tool_calls"]]
            answered = [m.get("tool_call_id") for m in messages[i + 1:i + 1 + len(ids)] if m["role"] == "tool"]
            if sorted(answered) != sorted(ids):
                # SDK chat_completion_tool_message_param: tool_call_id "Tool call that this message is responding to"
                return (f"messages.{i}: an assistant message with 'tool_calls' must be followed by tool messages "
                        "responding to each 'tool_call_id'"), None
            issued = self.issued.get(ids[0])
            if issued is None:
                continue
            if issued.get("reasoning_details") and msg.get("reasoning_details") != issued["reasoning_details"]:
                # OR_REASONING: "preserve the complete reasoning_details when passing messages back"
                return f"messages.{i}.reasoning_details: must be passed back unmodified", None
            if body["model"].startswith("deepseek/") and issued.get("reasoning"):
                # DEEPSEEK_THINKING: an assistant turn with tool calls must carry its reasoning_content back;
                # through OpenRouter: UKGovernmentBEIS/inspect_ai#4079, danny-avila/LibreChat#13366 (body)
                if msg.get("reasoning_content") != issued["reasoning"]:
                    raw = {"error": {"message": "The `reasoning_content` in the thinking mode must be passed back "
                                                "to the API.", "type": "invalid_request_error", "param": None,
                                     "code": "invalid_request_error"}}
                    return "Provider returned error", json.dumps(raw)
        return None

    def _respond(self, seen: Seen) -> Reply:
        body = seen.json()
        wrong = self.violation(body)
        if wrong:
            message, raw = wrong
            self.violations.append(raw or message)
            error: dict = {"code": 400, "message": message}  # OR_ERRORS: {"error": {"code", "message", "metadata"?}}
            if raw is not None:
                error["metadata"] = {"provider_name": "DeepSeek", "raw": raw, "is_byok": False}
            return Reply(400, {"error": error})
        completion = self.model(body)
        msg = completion["choices"][0]["message"]
        for call in msg.get("tool_calls") or ():
            self.issued[call["id"]] = copy.deepcopy(msg)
        return Reply(200, completion)


# --- llama-cpp-python's OpenAI-compatible server ----------------------------------------------

class StrictLlamaCpp(FakeProvider):
    """llama-cpp-python's ``/v1/chat/completions``: the body is checked with the server's own
    request model (``llama_cpp/server/types.py`` ``CreateChatCompletionRequest``), whose
    failures FastAPI answers with 422 ``{"detail": [...]}``
    (https://fastapi.tiangolo.com/tutorial/handling-errors/). ``render`` (the prompt the
    server would format) is recorded per request for the tests to read."""

    def __init__(self, model: Model, render: Callable[[dict], str] | None = None):
        super().__init__(responder=self._respond)
        self.model, self.render = model, render
        self.prompts: list[str] = []
        self.violations: list[str] = []

    def _respond(self, seen: Seen) -> Reply:
        from llama_cpp.server.types import CreateChatCompletionRequest

        body = seen.json()
        try:
            CreateChatCompletionRequest.model_validate(body)
        except ValidationError as exc:
            self.violations.append(str(exc.errors()[0]))
            return Reply(422, {"detail": json.loads(exc.json())})
        if self.render is not None:
            self.prompts.append(self.render(body))
        return Reply(200, self.model(body))
