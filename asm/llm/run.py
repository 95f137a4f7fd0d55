"""A model configuration's episode, and the checks a campaign makes before its first one."""

from __future__ import annotations

from pathlib import Path

from asm.episode import run_supervised_episode
from asm.llm.cache import CacheMode
from asm.llm.configs import KeyMissing, configuration
from asm.llm.supervisor import LLMSupervisor
from asm.prompt import PromptError, system_prompt
from scenarios.campaign import CampaignError, ModelOptions, episode_key
from scenarios.episode import EpisodeResult
from scenarios.model import Scenario


def _mode(text: str) -> CacheMode:
    try:
        return CacheMode(text)
    except ValueError:
        raise CampaignError(f"--mode {text!r} is not one of {', '.join(m.value for m in CacheMode)}") from None


def preflight(name: str, opts: ModelOptions) -> dict:
    """Refuse, before anything runs: a missing key (unless replaying), a cache directory
    that is missing for record or replay, a Part A changed since its freeze. Returns the
    configuration as recorded in the manifest."""
    config = configuration(name)
    mode = _mode(opts.mode)
    if mode is not CacheMode.OFF and not opts.cache_dir:
        raise CampaignError(f"configuration {name} in mode {mode.value} needs --cache DIR")
    if mode is CacheMode.REPLAY and not Path(opts.cache_dir).is_dir():
        raise CampaignError(f"--cache {opts.cache_dir} does not exist: nothing to replay")
    if opts.replicate < 0:
        raise CampaignError(f"--replicate must be >= 0, not {opts.replicate}")
    if mode is not CacheMode.REPLAY:
        try:
            config.api_key()
        except KeyMissing as exc:
            raise CampaignError(str(exc)) from None
    try:
        system_prompt()
    except PromptError as exc:
        raise CampaignError(str(exc)) from None
    return config.model_dump(mode="json")


def run_model_episode(scenario: Scenario, seed: int, name: str, horizon_h: float, cache_dir: str | None,
                      mode: str, replicate: int = 0, trajectory_path: Path | None = None,
                      log_path: Path | None = None) -> EpisodeResult:
    config = configuration(name)
    supervisor = LLMSupervisor(config, cache_dir, _mode(mode), replicate, episode_key(scenario.id, seed))
    return run_supervised_episode(scenario, seed, config, horizon_h, supervisor=supervisor,
                                  trajectory_path=trajectory_path, log_path=log_path)
