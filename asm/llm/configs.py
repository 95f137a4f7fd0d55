"""Model configurations and the price table, as typed data (``asm/data/models.json``,
``asm/data/prices.json``).

A configuration fixes everything a campaign needs to call a model: the provider, the
model identifier, the reasoning effort, the token and tool-call bounds, the retry policy,
and which validator and shadow start the episode uses. Keys come only from the
environment, named by the provider; a missing key is an error before any episode runs.
"""

from __future__ import annotations

import os
from enum import Enum
from functools import lru_cache
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from asm.interface import WHAT_IF_CALLS
from asm.protocol import ShadowStart
from asm.validator import ValidatorMode

DATA = Path(__file__).resolve().parent.parent / "data"
MODELS = DATA / "models.json"
PRICES = DATA / "prices.json"


class Provider(str, Enum):
    ANTHROPIC = "anthropic"
    OPENROUTER = "openrouter"
    LOCAL = "local"  # any OpenAI-compatible server on loopback (llama-cpp-python's, by default)

    @property
    def key_env(self) -> str | None:
        return {Provider.ANTHROPIC: "ANTHROPIC_API_KEY", Provider.OPENROUTER: "OPENROUTER_API_KEY"}.get(self)

    @property
    def default_base_url(self) -> str:
        return {Provider.ANTHROPIC: "https://api.anthropic.com", Provider.OPENROUTER: "https://openrouter.ai/api/v1",
                Provider.LOCAL: "http://127.0.0.1:8089/v1"}[self]

    @property
    def openai_compatible(self) -> bool:
        return self is not Provider.ANTHROPIC


class Effort(str, Enum):
    LOW = "low"
    MEDIUM = "medium"
    HIGH = "high"


class KeyMissing(Exception):
    """The provider's key is not in the environment."""


class ModelConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    name: str
    provider: Provider
    model: str
    effort: Effort | None
    max_tokens: int = Field(gt=0)
    temperature: float | None = None
    seed: int | None = None
    validator: ValidatorMode
    shadow_start: ShadowStart
    provider_order: tuple[str, ...] = ()  # OpenRouter provider pinning (no fallbacks)
    max_tool_calls: int = Field(default=WHAT_IF_CALLS, ge=0)  # what-if calls per invocation
    timeout_s: float = Field(default=600.0, gt=0)
    max_retries: int = Field(default=4, ge=0)  # the SDK's own retries on 408/409/429/5xx and resets
    base_url: str | None = None  # None: the provider's default
    operating_target: bool = True  # the summary reports operating-target deviations (off: the Table 2 ablation)
    # send the model's reasoning back as `reasoning_content` on its tool-call turns (DeepSeek's
    # thinking mode requires it: https://api-docs.deepseek.com/guides/thinking_mode)
    carry_reasoning_content: bool = False

    @property
    def url(self) -> str:
        """The base URL: ``$TEP_ASM_<PROVIDER>_BASE_URL`` (a proxy, a moved local server, a
        test double), else the configuration's, else the provider's. The cache key holds the
        endpoint path, not the host, so a moved server replays the same."""
        return (os.environ.get(f"TEP_ASM_{self.provider.name}_BASE_URL") or self.base_url
                or self.provider.default_base_url)

    def api_key(self) -> str:
        """The key from the environment (a local server needs none)."""
        env = self.provider.key_env
        if env is None:
            return "local-no-key"
        key = os.environ.get(env, "")
        if not key.strip():
            raise KeyMissing(f"configuration {self.name} needs {env} in the environment "
                             f"(provider {self.provider.value}); it is not set")
        return key


class _ModelFile(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    source: str
    configurations: tuple[ModelConfig, ...]


class Price(BaseModel):
    """US$ per million tokens, with where and when the figures were read: a price without
    its source cannot be checked before a costed campaign."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    input: float = Field(ge=0)
    output: float = Field(ge=0)
    cache_read: float = Field(ge=0)
    cache_write: float = Field(ge=0)
    source: str = Field(min_length=1)  # the page the figures were read from
    read_on: str = Field(pattern=r"^\d{4}-\d{2}-\d{2}$")  # the date it was read
    note: str = ""  # what could not be confirmed there


class PriceTable(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    source: str
    currency: str
    per_million_tokens: dict[str, Price]


@lru_cache(maxsize=1)
def configurations() -> dict[str, ModelConfig]:
    file = _ModelFile.model_validate_json(MODELS.read_text())
    return {c.name: c for c in file.configurations}


def configuration(name: str) -> ModelConfig:
    known = configurations()
    if name not in known:
        raise KeyError(f"unknown model configuration {name!r} (one of {', '.join(known)})")
    return known[name]


@lru_cache(maxsize=1)
def prices() -> PriceTable:
    return PriceTable.model_validate_json(PRICES.read_text())
