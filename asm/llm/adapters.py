"""Provider adapters over the official SDKs: one normalized turn from each wire format.

Anthropic (``anthropic``): the system prompt as one block marked for prompt caching,
adaptive thinking with an effort level, the what-if tool; the assistant's content
(thinking blocks with their signatures, tool-use blocks) is carried back verbatim on the
next turn, as tool use with thinking requires. OpenAI-compatible (``openai``): OpenRouter
with its reasoning effort, provider pinning without fallbacks and usage with cost; the
assistant message's ``reasoning_details`` carried back across tool turns; the same adapter
talks to any local OpenAI-compatible server. Both go through the response cache's
transport; retries are the SDKs' own.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Protocol

import anthropic
import httpx2 as httpx
import openai

from asm.llm.cache import CacheMiss, CachingTransport
from asm.llm.configs import ModelConfig, Provider

WHAT_IF_DESCRIPTION = ("Simulate the nominal closed loop forward from the current estimated state under one "
                       "candidate action (the same action JSON as in your answer) and report whether the plant "
                       "stays within constraints, the time to trip and why, the smallest margin to each hard "
                       "limit, and the product grade at the end of the horizon.")


@dataclass(frozen=True)
class ToolCall:
    id: str
    name: str
    arguments: str  # the model's JSON text, parsed by the tool loop


@dataclass(frozen=True)
class Usage:
    input_tokens: int = 0
    output_tokens: int = 0
    cache_read_tokens: int = 0
    cache_write_tokens: int = 0
    reasoning_tokens: int = 0
    provider_cost_usd: float | None = None  # where the provider reports it


@dataclass(frozen=True)
class Turn:
    """One model response, normalized."""

    text: str
    thinking: tuple[str, ...]  # thinking summaries where the provider gives them
    tool_calls: tuple[ToolCall, ...]
    stop_reason: str
    truncated: bool  # cut by the output-token limit
    usage: Usage
    assistant_message: dict  # the provider-native message to append to the conversation
    request_key: str
    cached: bool
    latency_s: float


class ProviderFault(Exception):
    """The provider could not give a turn after the SDK's retries; ``code`` is stable."""

    def __init__(self, code: str, detail: str) -> None:
        super().__init__(f"{code}: {detail}")
        self.code, self.detail = code, detail


class Adapter(Protocol):
    def start(self, user_text: str) -> list[dict]: ...

    def complete(self, messages: list[dict], allow_tools: bool) -> Turn: ...

    def tool_results(self, results: list[tuple[ToolCall, str, bool]]) -> list[dict]: ...

    def user(self, text: str) -> dict: ...


def _http_client(transport: CachingTransport, timeout_s: float) -> httpx.Client:
    return httpx.Client(transport=transport, timeout=timeout_s)


def _fault(exc: Exception, transport: CachingTransport) -> Exception:
    """Map an SDK error to a stable code; a replay miss is never a fault, it stops the run."""
    if transport.miss is not None:
        return transport.miss
    for timeout in (anthropic.APITimeoutError, openai.APITimeoutError):
        if isinstance(exc, timeout):
            return ProviderFault("provider_timeout", str(exc)[:200])
    for rate in (anthropic.RateLimitError, openai.RateLimitError):
        if isinstance(exc, rate):
            return ProviderFault("provider_rate_limited", str(exc)[:200])
    for status in (anthropic.APIStatusError, openai.APIStatusError):
        if isinstance(exc, status):
            return ProviderFault(f"provider_http_{exc.status_code}", str(exc)[:200])
    for conn in (anthropic.APIConnectionError, openai.APIConnectionError):
        if isinstance(exc, conn):
            return ProviderFault("provider_connection", str(exc)[:200])
    return ProviderFault("provider_response_invalid", f"{type(exc).__name__}: {str(exc)[:200]}")


def _call(request, transport: CachingTransport):
    """The SDK call; its errors, and a body it cannot parse, become faults."""
    try:
        return request()
    except (anthropic.APIError, openai.APIError, CacheMiss) as exc:
        raise _fault(exc, transport) from None
    except (ValueError, TypeError, KeyError, AttributeError) as exc:  # a 2xx body that is not the wire format
        raise ProviderFault("provider_response_invalid", f"{type(exc).__name__}: {str(exc)[:200]}") from None


@dataclass
class AnthropicAdapter:
    config: ModelConfig
    system: str
    action_schema: dict
    transport: CachingTransport
    api_key: str | None = None  # None: from the environment
    client: anthropic.Anthropic = field(init=False)

    def __post_init__(self) -> None:
        self.client = anthropic.Anthropic(api_key=self.api_key or self.config.api_key(), base_url=self.config.url,
                                          max_retries=self.config.max_retries, timeout=self.config.timeout_s,
                                          http_client=_http_client(self.transport, self.config.timeout_s))

    def start(self, user_text: str) -> list[dict]:
        return [self.user(user_text)]

    def user(self, text: str) -> dict:
        return {"role": "user", "content": text}

    def complete(self, messages: list[dict], allow_tools: bool) -> Turn:
        kwargs: dict = {
            "model": self.config.model, "max_tokens": self.config.max_tokens, "messages": messages,
            "system": [{"type": "text", "text": self.system, "cache_control": {"type": "ephemeral"}}],
            "tools": [{"name": "what_if", "description": WHAT_IF_DESCRIPTION, "input_schema": self.action_schema}],
            "tool_choice": {"type": "auto" if allow_tools else "none"},
        }
        if self.config.effort is not None:
            kwargs["thinking"] = {"type": "adaptive", "display": "summarized"}
            kwargs["output_config"] = {"effort": self.config.effort.value}
        elif self.config.temperature is not None:
            kwargs["temperature"] = self.config.temperature
        resp = _call(lambda: self.client.messages.create(**kwargs), self.transport)
        content, text, thinking, calls = [], [], [], []
        for block in resp.content:
            kind = block.type
            if kind == "text":
                content.append({"type": "text", "text": block.text})
                text.append(block.text)
            elif kind == "thinking":
                content.append({"type": "thinking", "thinking": block.thinking, "signature": block.signature})
                thinking.append(block.thinking)
            elif kind == "redacted_thinking":
                content.append({"type": "redacted_thinking", "data": block.data})
            elif kind == "tool_use":
                content.append({"type": "tool_use", "id": block.id, "name": block.name, "input": block.input})
                calls.append(ToolCall(block.id, block.name, json.dumps(block.input, sort_keys=True)))
        u = resp.usage
        usage = Usage(input_tokens=u.input_tokens or 0, output_tokens=u.output_tokens or 0,
                      cache_read_tokens=getattr(u, "cache_read_input_tokens", None) or 0,
                      cache_write_tokens=getattr(u, "cache_creation_input_tokens", None) or 0)
        ex = self.transport.last
        return Turn("".join(text), tuple(thinking), tuple(calls), str(resp.stop_reason),
                    resp.stop_reason == "max_tokens", usage, {"role": "assistant", "content": content},
                    ex.key if ex else "", bool(ex and ex.cached), ex.latency_s if ex else 0.0)

    def tool_results(self, results: list[tuple[ToolCall, str, bool]]) -> list[dict]:
        return [{"role": "user", "content": [{"type": "tool_result", "tool_use_id": call.id, "content": out,
                                              "is_error": err} for call, out, err in results]}]


@dataclass
class OpenAICompatibleAdapter:
    config: ModelConfig
    system: str
    action_schema: dict
    transport: CachingTransport
    api_key: str | None = None  # None: from the environment
    client: openai.OpenAI = field(init=False)

    def __post_init__(self) -> None:
        self.client = openai.OpenAI(api_key=self.api_key or self.config.api_key(), base_url=self.config.url,
                                    max_retries=self.config.max_retries, timeout=self.config.timeout_s,
                                    http_client=_http_client(self.transport, self.config.timeout_s))

    def start(self, user_text: str) -> list[dict]:
        return [{"role": "system", "content": self.system}, self.user(user_text)]

    def user(self, text: str) -> dict:
        return {"role": "user", "content": text}

    def complete(self, messages: list[dict], allow_tools: bool) -> Turn:
        kwargs: dict = {
            "model": self.config.model, "messages": messages, "max_tokens": self.config.max_tokens,
            "tools": [{"type": "function", "function": {"name": "what_if", "description": WHAT_IF_DESCRIPTION,
                                                        "parameters": self.action_schema}}],
            "tool_choice": "auto" if allow_tools else "none",
        }
        if self.config.temperature is not None:
            kwargs["temperature"] = self.config.temperature
        if self.config.seed is not None:
            kwargs["seed"] = self.config.seed
        extra: dict = {}
        if self.config.provider is Provider.OPENROUTER:
            if self.config.effort is not None:
                extra["reasoning"] = {"effort": self.config.effort.value}
            if self.config.provider_order:
                extra["provider"] = {"order": list(self.config.provider_order), "allow_fallbacks": False}
            extra["usage"] = {"include": True}
        resp = _call(lambda: self.client.chat.completions.create(**kwargs, extra_body=extra or None), self.transport)
        if not getattr(resp, "choices", None):
            raise ProviderFault("provider_response_invalid", "the response has no choices")
        choice = resp.choices[0]
        msg = choice.message
        extras = msg.model_extra or {}
        calls = tuple(ToolCall(c.id, c.function.name, c.function.arguments or "") for c in (msg.tool_calls or ())
                      if getattr(c, "function", None) is not None)
        assistant: dict = {"role": "assistant", "content": msg.content or ""}
        if calls:
            assistant["tool_calls"] = [{"id": c.id, "type": "function",
                                        "function": {"name": c.name, "arguments": c.arguments}} for c in calls]
        details = extras.get("reasoning_details")
        if details:
            assistant["reasoning_details"] = details
        thinking = []
        if extras.get("reasoning"):
            thinking.append(str(extras["reasoning"]))
        for d in details or ():
            if isinstance(d, dict) and d.get("type") == "reasoning.summary" and d.get("summary"):
                thinking.append(str(d["summary"]))
        u = resp.usage
        usage = Usage()
        if u is not None:
            cost = (u.model_extra or {}).get("cost")
            details_out = getattr(u, "completion_tokens_details", None)
            details_in = getattr(u, "prompt_tokens_details", None)
            cached = (getattr(details_in, "cached_tokens", None) or 0) if details_in else 0
            # prompt_tokens counts the cached ones; Usage.input_tokens is the uncached rest, as Anthropic's
            usage = Usage(input_tokens=(u.prompt_tokens or 0) - cached, output_tokens=u.completion_tokens or 0,
                          cache_read_tokens=cached,
                          reasoning_tokens=(getattr(details_out, "reasoning_tokens", None) or 0) if details_out else 0,
                          provider_cost_usd=float(cost) if isinstance(cost, (int, float)) else None)
        ex = self.transport.last
        reason = str(choice.finish_reason)
        return Turn(msg.content or "", tuple(thinking), calls, reason, reason == "length", usage, assistant,
                    ex.key if ex else "", bool(ex and ex.cached), ex.latency_s if ex else 0.0)

    def tool_results(self, results: list[tuple[ToolCall, str, bool]]) -> list[dict]:
        return [{"role": "tool", "tool_call_id": call.id, "content": out} for call, out, _ in results]


def adapter_for(config: ModelConfig, system: str, action_schema: dict, transport: CachingTransport,
                api_key: str | None = None) -> Adapter:
    cls = OpenAICompatibleAdapter if config.provider.openai_compatible else AnthropicAdapter
    return cls(config, system, action_schema, transport, api_key)
