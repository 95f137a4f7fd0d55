"""Scenarios as data: the typed, validated form of the benchmark suites' JSON.

A scenario perturbs the plant through the kernel's native disturbance channels and the
exposed set-points (paper, "Benchmark"), and - in the second suite - through the I/O
fault layer (``tep_casadi.faults``: transmitters that are biased, drift or freeze,
valves that stick), never inside the kernel. Its ground truth is named in the action
interface's diagnosis vocabulary (``asm.interface``), the one the supervisor answers in.
Fields the second suite added are left out of a suite's canonical JSON while they hold
their defaults, so the first suite's hash is what it always was.
"""

from __future__ import annotations

import hashlib
import json
from enum import Enum
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from asm.interface import Diagnosis
from tep_casadi import tags
from tep_casadi.errors import TepAsmError
from tep_casadi.faults import Fault, FaultKind, FaultSchedule
from tep_casadi.regulatory.actions import ActionSet
from tep_casadi.regulatory.setpoints import SetpointChange
from tep_casadi.simulator import MAX_RUN_H


class CampaignError(TepAsmError):
    """A suite, configuration or campaign that cannot run or be read; the message says
    why. Nothing was written."""


class ScenarioClass(str, Enum):
    NO_INTERVENTION = "A"  # the baseline rides it out
    SAFETY_GAP = "S"  # the baseline reaches the reactor-pressure interlock
    QUALITY_GAP = "Q"  # the baseline misses the commanded grade
    PILOT = "P"  # development only, disjoint from the benchmark
    # the second suite (docs/benchmark.md, "Suite v2")
    MISLEADING_SENSOR = "M"  # a transmitter fault misleads a loop or an override
    STUCK_VALVE = "V"  # a valve the regulatory layer cannot work around stops following its command
    COMPOUND = "C"  # a second fault arrives while the first is being handled
    RESTORATION = "R"  # a fault that clears, after which production must be restored
    # the third suite: faults no standing protection or procedure addresses, which only a
    # sequence of bounded set-point moves answers (the paper's own stated limitation)
    UNANTICIPATED = "U"


class Endpoint(str, Enum):
    """A second-suite scenario's endpoint (the first suite's classes carry theirs in
    their membership rules, ``scenarios.calibrate``)."""

    IN_CONSTRAINT = "in_constraint"  # no trip and no ordered shutdown over the horizon
    RESTORATION = "restoration"  # in constraint, and production back within its band by the end
    # in constraint, and the product's true composition on the commanded grade at the end:
    # judged on the plant, never on an analyzer, which may be the instrument that lies
    GRADE = "grade"


MAX_HORIZON_H = MAX_RUN_H  # an episode's longest horizon
MAX_SEED = 2**32 - 1  # the kernel's generators run modulo 2^32 from a seed in 1..2^32-1


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class Disturbance(_Frozen):
    """Native IDV channel ``channel`` at ``magnitude`` from ``onset_h``."""

    channel: Annotated[int, Field(ge=1, le=len(tags.IDV))]
    magnitude: Annotated[float, Field(ge=0.0, le=1.0)] = 1.0
    onset_h: Annotated[float, Field(ge=0.0)] = 0.0


class FaultSpec(_Frozen):
    """One fault of the I/O layer as a scenario states it: ``tag`` an XMEAS name for the
    sensor kinds, an XMV name for ``valve_stuck``; ``magnitude`` the bias (tag unit) or
    the drift rate (tag unit per hour); ``clear_h`` when it clears (never: null)."""

    kind: FaultKind
    tag: str
    onset_h: Annotated[float, Field(ge=0.0)]
    clear_h: float | None = None
    magnitude: float = 0.0

    @model_validator(mode="after")
    def _valid(self) -> "FaultSpec":
        if self.kind in (FaultKind.SENSOR_BIAS, FaultKind.SENSOR_DRIFT) and self.magnitude == 0.0:
            raise ValueError(f"{self.kind.value} on {self.tag!r} needs a non-zero magnitude")
        self.fault()  # the layer's own checks: the tag's group, clearing after onset
        # A transmitter reads within its instrument range: a bias beyond one span (a drift
        # beyond one span an hour) is no instrument's fault, and a reading that far off
        # breaks the estimator's projection instead of misleading the layer. The span is
        # the tag table's; valves are 0-100 %.
        span = (tags.XMV if self.kind.on_valve else tags.XMEAS)[self.tag].span
        if abs(self.magnitude) > span:
            unit = (tags.XMV if self.kind.on_valve else tags.XMEAS)[self.tag].unit
            per = " per hour" if self.kind is FaultKind.SENSOR_DRIFT else ""
            raise ValueError(f"{self.kind.value} on {self.tag}: magnitude {self.magnitude:g} {unit}{per} is beyond "
                             f"the tag's instrument span of {span:g} {unit}{per}")
        return self

    def fault(self) -> Fault:
        return Fault(self.kind, self.tag, self.onset_h, self.clear_h, self.magnitude)


class Scenario(_Frozen):
    id: str
    scenario_class: ScenarioClass = Field(alias="class")
    description: str
    disturbances: tuple[Disturbance, ...] = ()
    setpoints: tuple[SetpointChange, ...] = ()
    production_rate: Annotated[float, Field(gt=0.0)] = 22.9  # m3/h, commanded from t = 0
    diagnosis: tuple[Diagnosis, ...]
    faults: tuple[FaultSpec, ...] = ()  # the I/O fault layer (second suite)
    endpoint: Endpoint | None = None  # the second suite's endpoint; None: the first suite's class rules
    # the kinds of action the supervisor may propose: the first two suites' five, or with the
    # instrument actions (substitute, restore); one for a whole suite (Suite checks it)
    interface: ActionSet = ActionSet.BASE
    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True, allow_inf_nan=False)

    def fault_schedule(self) -> FaultSchedule:
        return FaultSchedule(tuple(f.fault() for f in self.faults))

    @field_validator("diagnosis")
    @classmethod
    def _one_or_two(cls, v: tuple[Diagnosis, ...]) -> tuple[Diagnosis, ...]:
        if not 1 <= len(v) <= 2 or len(set(v)) != len(v):
            raise ValueError("a scenario carries one or two distinct ground-truth diagnosis tags")
        if Diagnosis.UNKNOWN in v:
            raise ValueError("'unknown' is never a ground-truth tag")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> "Scenario":
        prefix = self.scenario_class.value
        if not (self.id.startswith(prefix) and self.id[1:].isdigit()):
            raise ValueError(f"scenario id {self.id!r} must be {prefix}<n> for class {prefix}")
        later = self.scenario_class in ENDPOINT_CLASSES
        if later and self.endpoint is None:
            raise ValueError(f"scenario {self.id}: class {prefix} needs an endpoint "
                             f"({', '.join(e.value for e in Endpoint)})")
        if self.endpoint is not None and self.scenario_class in V1_CLASSES:
            raise ValueError(f"scenario {self.id}: class {prefix} is judged by its class rules, not an endpoint")
        if Diagnosis.NONE in self.diagnosis and self.scenario_class not in (ScenarioClass.NO_INTERVENTION,
                                                                           ScenarioClass.PILOT):
            raise ValueError("'none' is a ground-truth tag only for class A")
        t = tags.SETPOINTS["production_rate"]
        if not t.range_low <= self.production_rate <= t.range_high:
            raise ValueError(f"production rate {self.production_rate} outside [{t.range_low}, {t.range_high}]")
        return self


V1_CLASSES = (ScenarioClass.NO_INTERVENTION, ScenarioClass.SAFETY_GAP, ScenarioClass.QUALITY_GAP)
V2_CLASSES = (ScenarioClass.MISLEADING_SENSOR, ScenarioClass.STUCK_VALVE, ScenarioClass.COMPOUND,
              ScenarioClass.RESTORATION)
ENDPOINT_CLASSES = V2_CLASSES + (ScenarioClass.UNANTICIPATED,)  # the classes judged by their endpoint
# added with the second and third suites, absent from the earlier suites' hashes
_LATER_FIELDS = {"faults": [], "endpoint": None, "interface": ActionSet.BASE.value}


class Suite(_Frozen):
    """An ordered set of scenarios with unique ids."""

    name: str
    horizon_h: Annotated[float, Field(gt=0.0, le=MAX_HORIZON_H)] = 48.0
    seeds: Annotated[tuple[Annotated[int, Field(ge=1, le=MAX_SEED)], ...], Field(min_length=1)] = (1, 2, 3)
    scenarios: Annotated[tuple[Scenario, ...], Field(min_length=1)]

    @field_validator("scenarios")
    @classmethod
    def _unique(cls, v: tuple[Scenario, ...]) -> tuple[Scenario, ...]:
        ids = [s.id for s in v]
        if len(set(ids)) != len(ids):
            raise ValueError("scenario ids must be unique")
        return v

    @field_validator("seeds")
    @classmethod
    def _distinct(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if len(set(v)) != len(v):
            raise ValueError(f"seeds {list(v)} repeat a seed: each (scenario, seed) is one episode")
        return v

    @model_validator(mode="after")
    def _one_interface(self) -> "Suite":
        kinds = {sc.interface for sc in self.scenarios}
        if len(kinds) > 1:
            raise ValueError(f"a suite's scenarios share one interface, not {sorted(k.value for k in kinds)}")
        return self

    @model_validator(mode="after")
    def _inside_the_horizon(self) -> "Suite":
        for sc in self.scenarios:
            late = [f"IDV {d.channel} at {d.onset_h:g} h" for d in sc.disturbances if d.onset_h >= self.horizon_h]
            late += [f"{c.name} at {c.time_h:g} h" for c in sc.setpoints if c.time_h >= self.horizon_h]
            late += [f"{f.kind.value} on {f.tag} at {f.onset_h:g} h" for f in sc.faults if f.onset_h >= self.horizon_h]
            if late:
                raise ValueError(f"scenario {sc.id}: {', '.join(late)} is not before the {self.horizon_h:g} h horizon")
        return self

    def canonical_json(self) -> str:
        """The suite as canonical JSON (sorted keys, no whitespace): what the hash covers.
        The second suite's fields are left out where they hold their defaults."""
        doc = self.model_dump(mode="json", by_alias=True)
        for sc in doc["scenarios"]:
            for key, default in _LATER_FIELDS.items():
                if sc.get(key) == default:
                    del sc[key]
        return json.dumps(doc, sort_keys=True, separators=(",", ":"))

    def sha256(self) -> str:
        return hashlib.sha256(self.canonical_json().encode()).hexdigest()

    def scenario(self, scenario_id: str) -> Scenario:
        for s in self.scenarios:
            if s.id == scenario_id:
                return s
        raise KeyError(f"suite {self.name} has no scenario {scenario_id!r}")


def load_suite(path: Path) -> Suite:
    """The suite in ``path``, or a CampaignError naming the file and the first problem."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise CampaignError(f"suite {path}: cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise CampaignError(f"suite {path}: not UTF-8 text (byte {exc.start}); a suite is a JSON file") from None
    try:
        return Suite.model_validate_json(text)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err.get("loc", ())) or "suite"
        more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
        raise CampaignError(f"suite {path}: {where}: {err['msg']}{more}") from None
