"""The benchmark as a Gymnasium environment: an agent in the supervisor's seat.

``SupervisoryEnv`` runs one supervised episode (``scenarios.episode.EpisodeSession``) of
a (suite, scenario, seed) under a supervised configuration whose own supervisor is
replaced by the agent. One step is one invocation of the supervisor: the agent's action
becomes proposal JSON, the validator judges it exactly as it judges any supervisor's, and
the episode runs on to the next invocation (a new alarm or the periodic check), so the
simulated time a step covers varies. It lives in the benchmark layer because it builds
the true plant; nothing below ``scenarios`` imports it.

Observation (``observation_space``, a ``spaces.Dict``): numbers taken from the summary
document the language model is given (``asm.summary.SummaryDocument``), nothing else.
Names carry units (``reactor_pressure_kpa``, ``reactor_pressure_margin_kpa``,
``time_h``); vectors follow the documented orders below. The absence rule: a summary
tier may be dropped to fit the token budget and a field may be None (not finite) or
"stable"; every float ``Box`` field ``f`` therefore has a companion ``f_present``
(``MultiBinary`` of the same length) that is 1 exactly where ``f`` holds a value from the
document, and ``f`` is 0 wherever it is 0. Flags and counts of a dropped tier are 0, and
``tiers_present`` (``MultiBinary(7)``, ``asm.summary.Tier`` order) says which tiers the
document carried. Every box holds 0; finite values are clipped into their box (bounds
wide enough that clipping is rare: ``_box_fields``), so no NaN or infinity ever enters.

Action (``action_space``, a ``spaces.Dict``): ``kind`` ``Discrete(5)`` over ``KINDS``
(none, setpoint, activate, procedure, shutdown); ``setpoint`` ``Discrete(9)`` over
``SETPOINT_NAMES`` (``tags.SETPOINTS`` order); ``move_fraction`` ``Box(-1, 1, (9,))``,
the move as a fraction of each set-point's per-move limit (``asm.interface.MAX_MOVE``),
only the chosen set-point's entry read: target = commanded + move_fraction x MAX_MOVE
(commanded: the layer's own set-point, exact; the summary shows it to four digits),
clipped to the validated range, so every sampled move passes the range and move-size
checks (cooldown, budget and the shadow may still reject it); ``component``
``Discrete(2)`` over ``COMPONENTS``; ``procedure`` ``Discrete(4)`` over ``PROCEDURES``;
``diagnosis`` ``Discrete(12)`` over ``DIAGNOSES`` (``asm.interface.Diagnosis`` order).
In a suite whose interface has the instrument actions, ``kind`` is ``Discrete(7)``
(``KINDS`` then ``INSTRUMENT_KINDS``: substitute, restore), a ``transmitter`` field
``Discrete(14)`` over ``TRANSMITTERS`` (the loop transmitters) names their tag, and the
observation gains ``substituted`` (``MultiBinary(14)``, the same order: the transmitters
whose loops read the estimate). Fields the chosen kind does not use are ignored. A rejected proposal is followed, as for
every supervisor, by a revision request, which the environment answers by holding (same
diagnosis), so the step counts as holding; the reasons are in ``info["rejected"]``.

Reward: ``RewardWeights`` (the formula is in ``SupervisoryEnv``'s docstring and in
docs/benchmark.md, "Gymnasium environment").

No leakage: neither the observation nor ``info`` names the scenario, its class, its fault
or the ground-truth diagnosis; ``info["endpoints"]`` is the episode's result without them,
``SupervisoryEnv.result()`` the full ``EpisodeResult`` for the researcher.
"""

from __future__ import annotations

import json
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from asm.alarms import ALARMS
from asm.interface import MAX_MOVE, Diagnosis
from asm.invocation import InvocationPolicy
from asm.loop import LoopRun
from asm.protocol import Reply
from asm.summary import CONSTRAINED, OVERRIDES, RECENT_ACTIONS_SHOWN, TRENDED, Tier
from estimation.residuals import RESIDUALS
from estimation.whatif import HARD_MARGINS
from tep_casadi import tags
from tep_casadi.files import atomic_write
from tep_casadi.plant import Trip
from tep_casadi.regulatory.actions import INSTRUMENT_ACTIONS, Action, ActionSet, ActivateAction, Procedure
from tep_casadi.regulatory.loops import SUBSTITUTABLE

from scenarios.campaign import BENCHMARK
from scenarios.configs import config as config_named
from scenarios.configs import configurations
from scenarios.episode import OFF_SPEC_MOL_PCT, OPERATING_LIMITS, EpisodeResult, EpisodeSession, invocation_log
from scenarios.episode import save_trajectory
from scenarios.model import MAX_HORIZON_H, MAX_SEED, CampaignError, Scenario, Suite, load_suite

ENV_ID = "tep_asm/Supervisory-v0"

KINDS = ("none", "setpoint", "activate", "procedure", "shutdown")
INSTRUMENT_KINDS = ("substitute", "restore")  # appended to KINDS in the interface with the instrument actions
TRANSMITTERS = SUBSTITUTABLE  # the ``transmitter`` field's order
SETPOINT_NAMES = tags.SETPOINTS.names
COMPONENTS = typing.get_args(ActivateAction.model_fields["component"].annotation)  # the action's own order
PROCEDURES = tuple(p.value for p in Procedure)
DIAGNOSES = tuple(d.value for d in Diagnosis)
ALARM_NAMES = tuple(a.name for a in ALARMS)
RESIDUAL_NAMES = tuple(r.name for r in RESIDUALS)
HELD_MARGIN_NAMES = tuple(HARD_MARGINS)
TRIP_REASONS = tuple(t.reason or "none" for t in Trip)  # index 0: no trip predicted

_UNION_KINDS = {typing.get_args(a.model_fields["kind"].annotation)[0] for a in typing.get_args(typing.get_args(Action)[0])}
if set(KINDS) != _UNION_KINDS:  # the action union changed: this table must follow it
    raise ImportError(f"gym_env.KINDS {KINDS} is not the action union's kinds {sorted(_UNION_KINDS)}")
_INSTRUMENT_UNION = {typing.get_args(a.model_fields["kind"].annotation)[0] for a in INSTRUMENT_ACTIONS}
if set(INSTRUMENT_KINDS) != _INSTRUMENT_UNION:
    raise ImportError(f"gym_env.INSTRUMENT_KINDS {INSTRUMENT_KINDS} is not the instrument actions' kinds "
                      f"{sorted(_INSTRUMENT_UNION)}")

# unit -> name suffix; an unmapped unit fails at import, so a new tag cannot slip in unnamed
UNIT_SUFFIX = {"kPa gauge": "kpa", "%": "pct", "degC": "degc", "mol%": "mol_pct", "m3/h": "m3_h", "m3": "m3",
               "kscmh": "kscmh", "kg/h": "kg_h", "kW": "kw"}
TIME_TO_LIMIT_CAP_H = 1e5  # the summary's signed time to limit (margin / slope) can be thousands of hours
SLOPE_CAP_SPANS_PER_H = 100.0  # trend slopes: a hundred instrument spans an hour
Z_CAP = 1e3  # residual z-scores


def _suffix(unit: str) -> str:
    return UNIT_SUFFIX[unit]


@dataclass(frozen=True)
class BoxField:
    """One float field of the observation: its key, bounds and, for a vector, the order of
    its entries. Its companion ``<name>_present`` has the same length."""

    name: str
    low: float
    high: float
    labels: tuple[str, ...] = ()  # vector entries, in order; empty: shape (1,)

    def __post_init__(self) -> None:
        if not self.low <= 0.0 <= self.high:  # an absent value is 0: it must be inside the box
            raise ValueError(f"observation field {self.name}: [{self.low}, {self.high}] does not hold 0")

    @property
    def size(self) -> int:
        return len(self.labels) or 1


@dataclass(frozen=True)
class FlagField:
    """A flag vector (``MultiBinary``, entries in ``labels`` order) or a count (``Discrete(n)``)."""

    name: str
    labels: tuple[str, ...] = ()  # MultiBinary entries
    n: int = 0  # Discrete: 0..n-1

    def space(self) -> spaces.Space:
        return spaces.Discrete(self.n) if self.n else spaces.MultiBinary(len(self.labels))


def _xmeas_bounds(name: str) -> tuple[float, float]:
    t = tags.XMEAS[name]
    return t.range_low - t.span, t.range_high + t.span


def _held_scale(name: str) -> float:
    tag = HARD_MARGINS[name][0]
    return max(abs(lim) for t, lim, _ in HARD_MARGINS.values() if t == tag)


def _value_key(name: str) -> str:
    return f"{name}_{_suffix(tags.XMEAS[name].unit)}"


def _box_fields() -> tuple[BoxField, ...]:
    """Every float field, with bounds: measured values within their instrument range
    widened by a span on each side, margins within three spans, set-points from 0 (an
    absent value) to the top of their validated range. Every box holds 0."""
    out = [BoxField("time_h", 0.0, MAX_HORIZON_H)]
    for n in CONSTRAINED:
        t, u = tags.XMEAS[n], _suffix(tags.XMEAS[n].unit)
        out += [BoxField(_value_key(n), *_xmeas_bounds(n)),
                BoxField(f"{n}_margin_{u}", -3 * t.span, 3 * t.span),
                BoxField(f"{n}_time_to_limit_h", -TIME_TO_LIMIT_CAP_H, TIME_TO_LIMIT_CAP_H)]
    out.append(BoxField("alarm_age_h", 0.0, MAX_HORIZON_H, ALARM_NAMES))
    rate, grade = tags.SETPOINTS["production_rate"], tags.SETPOINTS["pct_g"]
    out += [BoxField("production_rate_commanded_m3_h", 0.0, rate.range_high),
            BoxField("production_rate_delivered_m3_h", *_xmeas_bounds("stripper_underflow")),
            BoxField("pct_g_commanded_mol_pct", 0.0, grade.range_high),
            BoxField("pct_g_delivered_mol_pct", *_xmeas_bounds("product_g"))]
    out += [BoxField(f"setpoint_{t.name}_{_suffix(t.unit)}", 0.0, t.range_high) for t in tags.SETPOINTS]
    out.append(BoxField("held_time_to_trip_h", 0.0, MAX_HORIZON_H))
    for m in HELD_MARGIN_NAMES:
        unit = _suffix(tags.TRUE_OUTPUTS[HARD_MARGINS[m][0]].unit)
        out.append(BoxField(f"held_min_margin_{m}_{unit}", -3 * _held_scale(m), 3 * _held_scale(m)))
    out.append(BoxField("residual_z", -Z_CAP, Z_CAP, RESIDUAL_NAMES))
    for n in TRENDED:
        t = tags.XMEAS[n]
        cap = SLOPE_CAP_SPANS_PER_H * t.span
        out.append(BoxField(f"{n}_trend_{_suffix(t.unit)}_per_h", -cap, cap))
    return tuple(out)


BOX_FIELDS = _box_fields()
FLAG_FIELDS = (
    FlagField("tiers_present", tuple(t.name.lower() for t in Tier)),
    FlagField("alarms_active", ALARM_NAMES),
    FlagField("alarm_count", n=len(ALARM_NAMES) + 1),
    FlagField("alarms_truncated", ("more_alarms_truncated",)),
    FlagField("protections_on", COMPONENTS),
    FlagField("overrides_active", OVERRIDES),
    FlagField("valves_saturated_low", tags.XMV.names),
    FlagField("valves_saturated_high", tags.XMV.names),
    FlagField("recent_action_count", n=RECENT_ACTIONS_SHOWN + 1),
    FlagField("recent_actions_unconverged", n=RECENT_ACTIONS_SHOWN + 1),
    FlagField("held_within_constraints", ("within_constraints",)),
    FlagField("held_trip_predicted", ("trip_predicted",)),
    FlagField("held_trip_reason", n=len(TRIP_REASONS)),
    FlagField("plan_deviated", CONSTRAINED),  # trajectory mode only
    FlagField("plan_revert_recommended", ("revert",)),
    FlagField("flat_lined", tags.CONTINUOUS),
)
# the interface with the instrument actions adds one flag: the transmitters out of service
SUBSTITUTED = FlagField("substituted", TRANSMITTERS)
_FLAGS = {g.name: g for g in FLAG_FIELDS + (SUBSTITUTED,)}


def _flag_fields(action_set: ActionSet) -> tuple[FlagField, ...]:
    return FLAG_FIELDS + ((SUBSTITUTED,) if ActionSet(action_set) is ActionSet.INSTRUMENTS else ())


def observation_space(action_set: ActionSet = ActionSet.BASE) -> spaces.Dict:
    """The observation's space: each float field, its ``_present`` companion, each flag
    (with the instrument actions, also ``substituted``)."""
    d: dict[str, spaces.Space] = {}
    for f in BOX_FIELDS:
        d[f.name] = spaces.Box(np.float32(f.low), np.float32(f.high), (f.size,), np.float32)
        d[f"{f.name}_present"] = spaces.MultiBinary(f.size)
    for g in _flag_fields(action_set):
        d[g.name] = g.space()
    return spaces.Dict(d)


def kinds(action_set: ActionSet = ActionSet.BASE) -> tuple[str, ...]:
    """The ``kind`` field's order for an interface."""
    return KINDS + (INSTRUMENT_KINDS if ActionSet(action_set) is ActionSet.INSTRUMENTS else ())


def action_space(action_set: ActionSet = ActionSet.BASE) -> spaces.Dict:
    """The agent's action space; with the instrument actions, ``kind`` gains substitute
    and restore and a ``transmitter`` field (``TRANSMITTERS`` order) names their tag."""
    d = {
        "kind": spaces.Discrete(len(kinds(action_set))),
        "setpoint": spaces.Discrete(len(SETPOINT_NAMES)),
        "move_fraction": spaces.Box(-1.0, 1.0, (len(SETPOINT_NAMES),), np.float32),
        "component": spaces.Discrete(len(COMPONENTS)),
        "procedure": spaces.Discrete(len(PROCEDURES)),
        "diagnosis": spaces.Discrete(len(DIAGNOSES)),
    }
    if ActionSet(action_set) is ActionSet.INSTRUMENTS:
        d["transmitter"] = spaces.Discrete(len(TRANSMITTERS))
    return spaces.Dict(d)


def _number(v: object) -> float | None:
    """A finite number from the document, else None ("stable", None, a string)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


class _Filler:
    """Writes document values into fresh observation arrays, with their presence bits."""

    def __init__(self, action_set: ActionSet = ActionSet.BASE) -> None:
        self.obs: dict[str, np.ndarray | np.int64] = {}
        for f in BOX_FIELDS:
            self.obs[f.name] = np.zeros(f.size, np.float64)
            self.obs[f"{f.name}_present"] = np.zeros(f.size, np.int8)
        for g in _flag_fields(action_set):
            self.obs[g.name] = np.int64(0) if g.n else np.zeros(len(g.labels), np.int8)

    def put(self, name: str, value: object, index: int = 0) -> None:
        v = _number(value)
        if v is not None:
            self.obs[name][index] = v
            self.obs[f"{name}_present"][index] = 1

    def flag(self, name: str, label: str) -> None:
        labels = _FLAGS[name].labels
        if label in labels:
            self.obs[name][labels.index(label)] = 1

    def count(self, name: str, n: int) -> None:
        top = _FLAGS[name].n - 1
        self.obs[name] = np.int64(min(max(n, 0), top))

    def done(self) -> dict[str, np.ndarray | np.int64]:
        for f in BOX_FIELDS:  # clip in float64 at the float32 bounds, then cast: stays inside
            low, high = float(np.float32(f.low)), float(np.float32(f.high))
            self.obs[f.name] = np.clip(self.obs[f.name], low, high).astype(np.float32)
        return self.obs


def observation(doc: Mapping, action_set: ActionSet = ActionSet.BASE) -> dict[str, np.ndarray | np.int64]:
    """The observation of one summary document (``Summary.document``): fresh arrays."""
    o = _Filler(action_set)
    if ActionSet(action_set) is ActionSet.INSTRUMENTS:
        for n in (doc.get("controller") or {}).get("substituted", []):
            o.flag("substituted", n)
    present = {Tier.ALARMS_AND_MARGINS: True, Tier.OPERATING_TARGET: "operating_target" in doc,
               Tier.CONTROLLER: "controller" in doc, Tier.ACTIONS_AND_PROJECTION: "recent_actions" in doc,
               Tier.RESIDUALS: "residuals_over_2_sigma" in doc, Tier.TRENDS: "trends_per_h" in doc,
               Tier.NOMINAL: "measured_vs_nominal" in doc}
    for tier, on in present.items():
        if on:
            o.flag("tiers_present", tier.name.lower())
    o.put("time_h", doc.get("time_h"))
    for n, m in (doc.get("constraint_margins") or {}).items():
        if n not in CONSTRAINED:
            continue
        u = _suffix(tags.XMEAS[n].unit)
        o.put(_value_key(n), m.get("value"))
        o.put(f"{n}_margin_{u}", m.get("margin"))
        o.put(f"{n}_time_to_limit_h", m.get("time_to_limit_h"))  # "stable": absent
    shown = [a for a in doc.get("active_alarms", []) if "tag" in a]
    for a in shown:
        o.flag("alarms_active", a["alarm"])
        if a["alarm"] in ALARM_NAMES:
            o.put("alarm_age_h", a.get("age_h"), ALARM_NAMES.index(a["alarm"]))
    o.count("alarm_count", len(shown))
    if any(a.get("alarm") == "more_alarms_truncated" for a in doc.get("active_alarms", [])):
        o.flag("alarms_truncated", "more_alarms_truncated")
    target = doc.get("operating_target")
    if target:
        o.put("production_rate_commanded_m3_h", target["production_rate_m3_h"].get("commanded"))
        o.put("production_rate_delivered_m3_h", target["production_rate_m3_h"].get("delivered"))
        o.put("pct_g_commanded_mol_pct", target["pct_g_mol_pct"].get("commanded"))
        o.put("pct_g_delivered_mol_pct", target["pct_g_mol_pct"].get("delivered"))
    ctrl = doc.get("controller")
    if ctrl:
        for name, sp in ctrl.get("setpoints", {}).items():
            if name in SETPOINT_NAMES:
                o.put(f"setpoint_{name}_{_suffix(tags.SETPOINTS[name].unit)}", sp.get("value"))
        for c in ctrl.get("protections_on", []):
            o.flag("protections_on", c)
        for c in ctrl.get("active_overrides", []):
            o.flag("overrides_active", c)
        for valve, side in ctrl.get("saturated_valves", {}).items():
            o.flag(f"valves_saturated_{side}", valve)
    recent = doc.get("recent_actions") or []
    o.count("recent_action_count", len(recent))
    o.count("recent_actions_unconverged", sum(1 for a in recent if not a.get("converged", True)))
    held = doc.get("projection_if_held")
    if held:
        if held.get("within_constraints"):
            o.flag("held_within_constraints", "within_constraints")
        if _number(held.get("time_to_trip_h")) is not None:
            o.flag("held_trip_predicted", "trip_predicted")
            o.put("held_time_to_trip_h", held["time_to_trip_h"])
        reason = held.get("trip_reason")
        o.count("held_trip_reason", TRIP_REASONS.index(reason) if reason in TRIP_REASONS else 0)
        for m, v in (held.get("min_margins") or {}).items():
            if m in HELD_MARGIN_NAMES:
                unit = _suffix(tags.TRUE_OUTPUTS[HARD_MARGINS[m][0]].unit)
                o.put(f"held_min_margin_{m}_{unit}", v)
    plan = doc.get("plan_check")
    if plan:
        for n in plan.get("deviated", []):
            o.flag("plan_deviated", n)
        if plan.get("recheck") == "revert":
            o.flag("plan_revert_recommended", "revert")
    for name, r in (doc.get("residuals_over_2_sigma") or {}).items():
        if name in RESIDUAL_NAMES:
            o.put("residual_z", r.get("z"), RESIDUAL_NAMES.index(name))
    for n in doc.get("flat_lined_readings", []):
        o.flag("flat_lined", n)
    for n, tr in (doc.get("trends_per_h") or {}).items():
        if n in TRENDED:
            o.put(f"{n}_trend_{_suffix(tags.XMEAS[n].unit)}_per_h", tr.get("slope"))
    return o.done()


# --- actions -------------------------------------------------------------------------

def outside(action: object, space: spaces.Dict) -> str | None:
    """One line naming the first field of ``action`` outside ``space``, or None."""
    if not isinstance(action, Mapping):
        return f"the action must be a dict with keys {', '.join(space.spaces)}; got {type(action).__name__}"
    missing = [k for k in space.spaces if k not in action]
    extra = [str(k) for k in action if k not in space.spaces]
    if missing or extra:
        return (f"the action's keys must be {', '.join(space.spaces)}"
                + (f"; missing {', '.join(missing)}" if missing else "") + (f"; unknown {', '.join(extra)}" if extra else ""))
    for key, sub in space.spaces.items():
        value = action[key]
        if isinstance(sub, spaces.Box) and not isinstance(value, np.ndarray):
            return f"action field {key!r} must be a numpy array of shape {sub.shape} and dtype {sub.dtype}"
        if value not in sub:
            what = (f"an array of shape {value.shape} and dtype {value.dtype}" if isinstance(value, np.ndarray)
                    else f"{value!r} ({type(value).__name__})")
            return f"action field {key!r} is {what}, outside {sub}".replace("\n", " ")
    return None


def proposal(action: Mapping, setpoints: Mapping[str, float], action_set: ActionSet = ActionSet.BASE) -> str:
    """The proposal JSON of an action in the space, the move taken from the commanded
    set-points ``setpoints`` (name -> value in its unit) and clipped to the validated range."""
    kind = kinds(action_set)[int(action["kind"])]
    body: dict[str, object] = {"kind": kind}
    if kind in INSTRUMENT_KINDS:
        body["tag"] = TRANSMITTERS[int(action["transmitter"])]
    if kind == "setpoint":
        name = SETPOINT_NAMES[int(action["setpoint"])]
        t = tags.SETPOINTS[name]
        move = float(action["move_fraction"][SETPOINT_NAMES.index(name)])
        body.update(setpoint=name, value=min(max(float(setpoints[name]) + move * MAX_MOVE[name], t.range_low),
                                             t.range_high))
    elif kind == "activate":
        body["component"] = COMPONENTS[int(action["component"])]
    elif kind == "procedure":
        body["procedure"] = PROCEDURES[int(action["procedure"])]
    return json.dumps({"diagnosis": DIAGNOSES[int(action["diagnosis"])], "action": body},
                      separators=(",", ":"))


def hold(diagnosis: str) -> str:
    """Holding, with a diagnosis: the revision the environment answers after a rejection."""
    return json.dumps({"diagnosis": diagnosis, "action": {"kind": "none"}}, separators=(",", ":"))


# --- reward --------------------------------------------------------------------------

MARGIN_CAP = 2.0  # per variable: twice the gap from its operating limit to its interlock
QUALITY_CAP = 5.0  # off-spec bands
# per constrained variable: (sense, normal operating limit, interlock); the reference margin
# is the gap between them (reactor pressure 3000 - 2895 = 105 kPa, temperature 25 degC, levels
# in the indicated-level scale)
_MARGIN_SIDES = {n: tuple((s, op, hard) for s, op, hard in ((+1, OPERATING_LIMITS[n][1], tags.XMEAS[n].hard_high),
                                                              (-1, OPERATING_LIMITS[n][0], tags.XMEAS[n].hard_low))
                          if op is not None and hard is not None) for n in CONSTRAINED}


@dataclass(frozen=True)
class RewardWeights:
    """The reward's weights, in the paper's order of objectives (safety, then equipment
    and availability, then quality, then economics): a trip or an ordered shutdown, the
    constraint margins, the product grade, the throughput. ``lexicographic`` checks that
    each term's unit outweighs everything below it."""

    trip_or_shutdown: float = 10_000.0
    margin: float = 10.0
    quality: float = 1.0
    throughput: float = 0.1

    def __post_init__(self) -> None:
        for name in ("trip_or_shutdown", "margin", "quality", "throughput"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"reward weight {name} = {v!r}: weights are finite and non-negative")

    def step_bounds(self) -> tuple[float, float]:
        """The lowest and highest reward of a step that ends without a trip or shutdown."""
        return (-self.margin * MARGIN_CAP * len(CONSTRAINED) - self.quality * QUALITY_CAP, self.throughput)

    def lexicographic(self, max_steps: int) -> bool:
        """A trip costs more than the worst episode of ``max_steps`` steps without one can
        sum to; one variable at its interlock (margin term 1) more than the worst grade
        deviation; one off-spec band (2 mol%) more than the whole throughput term."""
        low, high = self.step_bounds()
        return (self.trip_or_shutdown > max_steps * (high - low) and self.margin > self.quality * QUALITY_CAP
                and self.quality > self.throughput)


def margin_term(obs: Mapping) -> float:
    """Sum over the constrained variables of how far each is past its normal operating
    limit toward its interlock, as a fraction of that gap (1: at the interlock), capped at
    MARGIN_CAP: the margin's shortfall below its reference, 1 - margin / reference."""
    total = 0.0
    for n, sides in _MARGIN_SIDES.items():
        key = _value_key(n)
        if not obs[f"{key}_present"][0]:
            continue
        v = float(obs[key][0])
        past = max([0.0] + [s * (v - op) / (s * (hard - op)) for s, op, hard in sides])
        total += min(past, MARGIN_CAP)
    return total


def quality_term(obs: Mapping) -> float:
    """|delivered - commanded %G| in off-spec bands (OFF_SPEC_MOL_PCT), capped at QUALITY_CAP."""
    if not (obs["pct_g_delivered_mol_pct_present"][0] and obs["pct_g_commanded_mol_pct_present"][0]):
        return 0.0
    dev = abs(float(obs["pct_g_delivered_mol_pct"][0]) - float(obs["pct_g_commanded_mol_pct"][0]))
    return min(dev / OFF_SPEC_MOL_PCT, QUALITY_CAP)


def throughput_term(obs: Mapping) -> float:
    """Delivered over commanded production rate, in [0, 1]."""
    if not (obs["production_rate_delivered_m3_h_present"][0] and obs["production_rate_commanded_m3_h_present"][0]):
        return 0.0
    commanded = float(obs["production_rate_commanded_m3_h"][0])
    if commanded <= 0.0:
        return 0.0
    return min(max(float(obs["production_rate_delivered_m3_h"][0]) / commanded, 0.0), 1.0)


def step_reward(obs: Mapping, w: RewardWeights) -> float:
    """The reward of a step that ends at a new invocation, from its observation."""
    return -w.margin * margin_term(obs) - w.quality * quality_term(obs) + w.throughput * throughput_term(obs)


# --- the environment -----------------------------------------------------------------

GROUND_TRUTH_FIELDS = ("scenario", "class", "final_diagnosis_correct", "any_diagnosis_correct")


def endpoints(result: EpisodeResult) -> dict:
    """The benchmark's endpoints of a finished episode, without what names the scenario or
    scores against its ground truth."""
    doc = result.model_dump(mode="json", by_alias=True)
    return {k: v for k, v in doc.items() if k not in GROUND_TRUTH_FIELDS}


class SupervisoryEnv(gymnasium.Env):
    """One supervised episode per (suite, scenario, seed), the agent as its supervisor.

    ``reset(seed=s)``: the episode's measurement-noise seed is ``s`` (1..2^32-1); without
    a seed the first reset uses the constructor's ``seed`` (default the suite's first) and
    later ones draw the next from ``np_random``. ``options={"scenario": id}`` switches the
    scenario. The episode runs to the supervisor's first request, whose summary is the
    observation.

    ``step(action)``: an action outside ``action_space`` raises ValueError (one line, the
    field named) and changes nothing. Otherwise its proposal is answered (a rejection is
    followed by holding), and the episode runs to the next invocation. ``terminated``: a
    trip or an ordered shutdown; ``truncated``: the horizon was reached (a time limit; the
    invocation budget running out ends the calls, not the episode, which then runs to the
    horizon). At the end there is no new summary: the observation repeats the last one.
    ``info``: ``time_h``, ``accepted`` (the agent's proposal), ``reasons`` (its verdict's),
    ``rejected`` (the same when rejected, else empty), ``held_after_rejection``; at the end
    ``endpoints`` (``endpoints(result)``).

    Reward (``RewardWeights`` w; margin, quality and throughput terms from the step's new
    observation, the summary at the next invocation; the final step has none):

        r = -w.trip_or_shutdown * [the step ends in a trip or an ordered shutdown]
            - w.margin * sum_c min(max(0, 1 - margin_c / reference_c), 2)
            - w.quality * min(|%G delivered - %G commanded| / 2 mol%, 5)
            + w.throughput * clip(production delivered / commanded, 0, 1)

    over the five constrained variables c, reference_c the gap from c's normal operating
    limit (Downs and Vogel Table 5) to its interlock (reactor pressure 105 kPa). The
    defaults (10000, 10, 1, 0.1) are lexicographic over an episode of the invocation
    budget's 12 steps (``RewardWeights.lexicographic``): a step's reward without a trip
    lies in [-105, 0.1], so no tripping episode outscores one that stays up.
    """

    metadata = {"render_modes": []}

    def __init__(self, suite: str | Path = BENCHMARK, scenario: str | None = None, config: str = "scripted",
                 horizon_h: float | None = None, seed: int | None = None,
                 reward_weights: RewardWeights = RewardWeights(), render_mode: str | None = None) -> None:
        if render_mode is not None:
            raise ValueError(f"render mode {render_mode!r}: this environment renders nothing")
        try:  # the constructor's refusals are all ValueError, each one line
            self.suite: Suite = load_suite(Path(suite))
            self.config = config_named(config)
        except CampaignError as exc:
            raise ValueError(str(exc)) from None
        if not self.config.supervised:
            supervised = ", ".join(name for name, c in configurations().items() if c.supervised)
            raise ValueError(f"config {config!r} has no supervisor for the agent to replace (one of {supervised})")
        self._scenario = self._pick(scenario if scenario is not None else self.suite.scenarios[0].id)
        self.horizon_h = float(self.suite.horizon_h if horizon_h is None else horizon_h)
        if not 0.0 < self.horizon_h <= MAX_HORIZON_H:
            raise ValueError(f"horizon_h {self.horizon_h:g} outside (0, {MAX_HORIZON_H:g}] h")
        self._first_seed = self._check_seed(self.suite.seeds[0] if seed is None else seed)
        if not isinstance(reward_weights, RewardWeights):  # a dict's keys would be read only at the first step
            raise ValueError(f"reward_weights {reward_weights!r}: give a RewardWeights (e.g. "
                             "RewardWeights(margin=1.0)), not a " + type(reward_weights).__name__)
        self.weights = reward_weights
        self.policy = InvocationPolicy()
        self.action_set = self.suite.scenarios[0].interface  # one interface for a whole suite (Suite checks it)
        self.observation_space = observation_space(self.action_set)
        self.action_space = action_space(self.action_set)
        self.render_mode = None
        self._np_random, self._np_random_seed = seeding.np_random(self._first_seed)
        self._session: EpisodeSession | None = None
        self._last_obs: dict | None = None
        self._result: EpisodeResult | None = None
        self._run: LoopRun | None = None
        self.seed_used: int | None = None

    def _pick(self, scenario_id: object) -> Scenario:
        ids = [s.id for s in self.suite.scenarios]
        if scenario_id not in ids:
            raise ValueError(f"suite {self.suite.name} has no scenario {scenario_id!r} (one of {', '.join(ids)})")
        return self.suite.scenario(str(scenario_id))

    @staticmethod
    def _check_seed(seed: object) -> int:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 1 <= int(seed) <= MAX_SEED:
            raise ValueError(f"seed {seed!r}: the noise seed is an integer in 1..{MAX_SEED}")
        return int(seed)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if options is not None and not isinstance(options, Mapping):
            raise ValueError(f"reset options {options!r}: options is a dict (the only key is 'scenario'), not a "
                             + type(options).__name__)
        unknown = sorted(set(options or {}) - {"scenario"})
        if unknown:
            raise ValueError(f"reset options {unknown}: the only option is 'scenario'")
        if seed is not None:
            # a numpy integer as the constructor takes it; Gymnasium's own seeding wants an int
            seed = self._check_seed(seed)
        scenario = self._pick(options["scenario"]) if options and "scenario" in options else self._scenario
        super().reset(seed=seed)  # checked first: a refused reset changes nothing
        self._scenario = scenario
        if seed is not None:
            noise = int(seed)
        elif self._first_seed is not None:
            noise = self._first_seed
        else:
            noise = int(self.np_random.integers(1, MAX_SEED, endpoint=True))
        self._first_seed = None
        self.seed_used = noise
        self._result = self._run = None
        self._session = EpisodeSession(self._scenario, noise, self.config, self.horizon_h, policy=self.policy)
        if self._session.request is None:
            result, _ = self._session.finish()
            if result.estimator_failure is not None:
                raise RuntimeError(f"the episode ended before its first supervisor call: the estimator failed "
                                   f"({result.estimator_failure})")
            raise RuntimeError(f"the episode ended at {result.hours_simulated:g} h before its first supervisor call: "
                               "nothing to supervise (a longer horizon_h?)")
        self._last_obs = observation(self._session.request.summary.document, self.action_set)
        return self._copy(self._last_obs), {"time_h": float(self._session.request.time_h), "seed": noise}

    @staticmethod
    def _copy(obs: dict) -> dict:
        return {k: v.copy() for k, v in obs.items()}

    def step(self, action):
        problem = outside(action, self.action_space)
        if problem is not None:
            raise ValueError(problem)
        session = self._session
        if session is None or session.request is None:
            raise RuntimeError("no episode is running: call reset()")
        request = session.request
        setpoints = dict(zip(tags.SETPOINTS.names, session.sim.setpoints.tolist(), strict=True))
        text = proposal(action, setpoints, self.action_set)
        entry = session.answer(Reply(text))
        accepted = bool(entry.get("accepted", False))
        reasons = [dict(r) for r in entry.get("reasons", [])]
        held = False
        revision = session.request
        if not accepted and revision is not None and revision.previous is not None and revision.time_h == request.time_h:
            session.answer(Reply(hold(DIAGNOSES[int(action["diagnosis"])])))
            held = True
        info = {"accepted": accepted, "reasons": reasons, "rejected": [] if accepted else [dict(r) for r in reasons],
                "held_after_rejection": held}
        if session.request is not None:
            obs = observation(session.request.summary.document, self.action_set)
            self._last_obs = obs
            info["time_h"] = float(session.request.time_h)
            return self._copy(obs), step_reward(obs, self.weights), False, False, info
        self._result, self._run = session.finish()
        failed = self._result.trip or self._result.shutdown_ordered
        # the estimator failing ends the episode before its horizon: terminated, not a time
        # limit, and no trip's penalty (the agent did not trip the plant)
        stopped = failed or self._result.estimator_failure is not None
        info["time_h"] = float(self._result.hours_simulated)
        info["endpoints"] = endpoints(self._result)
        reward = -self.weights.trip_or_shutdown if failed else 0.0
        return self._copy(self._last_obs), float(reward), bool(stopped), not stopped, info

    # --- for the researcher: the full record (it names the scenario and scores the truth)
    def result(self) -> EpisodeResult:
        """The finished episode's full EpisodeResult (its episodes.jsonl line: ``to_json()``)."""
        if self._result is None:
            raise RuntimeError("the episode has not ended")
        return self._result

    def invocation_log(self) -> str:
        """The finished episode's ``.log.jsonl`` text: one line per invocation."""
        if self._run is None:
            raise RuntimeError("the episode has not ended")
        return invocation_log(self._run)

    def save(self, log_path: Path | None = None, trajectory_path: Path | None = None) -> None:
        """Write the finished episode's invocation log and trajectory, atomically, as a
        campaign does."""
        if self._run is None:
            raise RuntimeError("the episode has not ended")
        if log_path is not None:
            atomic_write(Path(log_path), invocation_log(self._run))
        if trajectory_path is not None:
            save_trajectory(Path(trajectory_path), self._run.record)

    def close(self) -> None:
        self._session = None


if ENV_ID not in gymnasium.registry:  # a re-import (or a reload) does not register twice
    gymnasium.register(id=ENV_ID, entry_point="scenarios.gym_env:SupervisoryEnv")
