"""The configuration table: every configuration a campaign can run, as typed data.

A configuration is the regulatory layer underneath (baseline or reference), who
supervises it (nobody, the scripted rule table, or a language model), the validator's
mode and where its shadow starts. The configurations that need no model are
defined here; the model configurations come from ``asm/data/models.json``. Every site
that dispatches on a configuration - the campaign, the episode, the report, the
validator study, the command line - reads this table, never the name.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from functools import lru_cache

from asm.llm.cache import CacheMode
from asm.llm.configs import ModelConfig
from asm.llm.configs import configurations as model_configurations
from asm.protocol import ShadowStart
from asm.validator import ValidatorMode
from tep_casadi.regulatory.controller import BASELINE, REFERENCE, Configuration

from scenarios.model import CampaignError


class Regulatory(str, Enum):
    """Ricker's decentralized control without (baseline) or with (reference) the
    composition trims and overrides switched on from the start."""

    BASELINE = "baseline"
    REFERENCE = "reference"

    @property
    def configuration(self) -> Configuration:
        return REFERENCE if self is Regulatory.REFERENCE else BASELINE


class Supervision(str, Enum):
    NONE = "none"  # the regulatory layer alone
    SCRIPTED = "scripted"  # the rule table (asm.scripted)
    MODEL = "model"  # a language model (asm.llm), configured in asm/data/models.json
    SEARCH = "search"  # every admissible action rolled out in the shadow (asm.search)


@dataclass(frozen=True)
class Config:
    """One row of the table. ``validator`` and ``shadow_start`` are set exactly when
    someone supervises; ``model`` exactly for a model configuration."""

    name: str
    regulatory: Regulatory
    supervision: Supervision
    validator: ValidatorMode | None = None
    shadow_start: ShadowStart | None = None
    model: ModelConfig | None = None
    operating_target: bool = True  # the summary reports operating-target deviations (off: Table 2's ablation)
    bias_tags: tuple[str, ...] = ()  # transmitters the EKF gives a bias state (estimation.ekf; EKF starts only)

    def __post_init__(self) -> None:
        supervised = self.supervision is not Supervision.NONE
        if supervised != (self.validator is not None) or supervised != (self.shadow_start is not None):
            raise ValueError(f"configuration {self.name}: validator and shadow start go with a supervisor")
        if self.bias_tags and self.shadow_start is not ShadowStart.EKF:
            raise ValueError(f"configuration {self.name}: bias states belong to the EKF start")
        if (self.supervision is Supervision.MODEL) != (self.model is not None):
            raise ValueError(f"configuration {self.name}: a model goes with model supervision")

    @property
    def label(self) -> str:
        """The name in episodes.jsonl, manifests and reports."""
        return self.name

    @property
    def supervised(self) -> bool:
        return self.supervision is not Supervision.NONE


@dataclass(frozen=True)
class ModelOptions:
    """How a model configuration's campaign reaches its model: the response cache
    directory, the mode (record, replay, off) and the replicate index of the cache key."""

    cache_dir: str | None = None
    mode: str = "record"
    replicate: int = 0

    def cache_mode(self) -> CacheMode:
        try:
            return CacheMode(self.mode)
        except ValueError:
            raise CampaignError(f"--mode {self.mode!r} is not one of {', '.join(m.value for m in CacheMode)}") from None


def _scripted(name: str, validator: ValidatorMode, start: ShadowStart) -> Config:
    return Config(name, Regulatory.BASELINE, Supervision.SCRIPTED, validator, start)


BIAS_TAGS = ("reactor_pressure",)
BASELINE_CONFIG = Config("baseline", Regulatory.BASELINE, Supervision.NONE)
REFERENCE_CONFIG = Config("reference", Regulatory.REFERENCE, Supervision.NONE)
# the scripted supervisor over the baseline: the full validator with its shadow from the
# EKF estimate, the two validator ablations, and the same three with every shadow started
# from the true state (the oracle: what estimation error costs)
BUILT_IN: tuple[Config, ...] = (
    BASELINE_CONFIG,
    REFERENCE_CONFIG,
    _scripted("scripted", ValidatorMode.FULL, ShadowStart.EKF),
    _scripted("scripted-no-shadow", ValidatorMode.NO_SHADOW, ShadowStart.EKF),
    _scripted("scripted-no-validator", ValidatorMode.NO_VALIDATOR, ShadowStart.EKF),
    _scripted("scripted-oracle", ValidatorMode.FULL, ShadowStart.ORACLE),
    _scripted("scripted-oracle-no-shadow", ValidatorMode.NO_SHADOW, ShadowStart.ORACLE),
    _scripted("scripted-oracle-no-validator", ValidatorMode.NO_VALIDATOR, ShadowStart.ORACLE),
    # the top of the baseline ladder: the search supervisor over the baseline, its shadow
    # (and the validator's) from the EKF estimate or from the true state
    Config("search", Regulatory.BASELINE, Supervision.SEARCH, ValidatorMode.FULL, ShadowStart.EKF),
    Config("search-oracle", Regulatory.BASELINE, Supervision.SEARCH, ValidatorMode.FULL, ShadowStart.ORACLE),
    # the same two EKF-backed supervisors with a bias state on the reactor-pressure
    # transmitter, the one instrumented tag whose bias was measured observable
    # (docs/estimation.md, "Sensor-bias states"): estimation that sees faults
    Config("scripted-bias", Regulatory.BASELINE, Supervision.SCRIPTED, ValidatorMode.FULL, ShadowStart.EKF,
           bias_tags=BIAS_TAGS),
    Config("search-bias", Regulatory.BASELINE, Supervision.SEARCH, ValidatorMode.FULL, ShadowStart.EKF,
           bias_tags=BIAS_TAGS),
    # the same two with the estimate that doubts every instrument (estimation.fdi): every
    # continuous transmitter and every valve tested at every scan, the isolated faults taken
    # out of the filter and held by the shadow, the summary's instrument_health field
    _scripted("scripted-fdi", ValidatorMode.FULL, ShadowStart.FDI),
    Config("search-fdi", Regulatory.BASELINE, Supervision.SEARCH, ValidatorMode.FULL, ShadowStart.FDI),
    # the trajectory-level validator (docs/asm.md, "Trajectory-level verification") under
    # both non-language supervisors, and the search supervisor's two validator ablations
    _scripted("scripted-trajectory", ValidatorMode.TRAJECTORY, ShadowStart.EKF),
    Config("search-trajectory", Regulatory.BASELINE, Supervision.SEARCH, ValidatorMode.TRAJECTORY, ShadowStart.EKF),
    Config("search-no-shadow", Regulatory.BASELINE, Supervision.SEARCH, ValidatorMode.NO_SHADOW, ShadowStart.EKF),
    Config("search-no-validator", Regulatory.BASELINE, Supervision.SEARCH, ValidatorMode.NO_VALIDATOR,
           ShadowStart.EKF),
)


def model_config(m: ModelConfig) -> Config:
    """A model configuration's row: always over the baseline."""
    return Config(m.name, Regulatory.BASELINE, Supervision.MODEL, m.validator, m.shadow_start, m, m.operating_target)


@lru_cache(maxsize=1)
def configurations() -> dict[str, Config]:
    """Every configuration by name: the built-in ones, then the model ones."""
    table = {c.name: c for c in BUILT_IN}
    for m in model_configurations().values():
        if m.name in table:
            raise ValueError(f"model configuration {m.name} shadows a built-in configuration")
        table[m.name] = model_config(m)
    return table


def config(name: str) -> Config:
    """The configuration called ``name``, or a CampaignError listing them all."""
    table = configurations()
    if name not in table:
        raise CampaignError(f"unknown config {name!r} (one of {', '.join(table)})")
    return table[name]
