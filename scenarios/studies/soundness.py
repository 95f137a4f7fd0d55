"""The validator measured against the true counterfactual (``tep-asm study soundness``).

Every verdict gets a ground-truth label (``scenarios.truth``): from the true plant's state
at the invocation, the proposal against holding, rolled forward on the true plant. Each
proposal is judged again by the single-action validator (``full``) and the
trajectory-level one (``trajectory``), with the shadow started three ways
(``truth.contexts``: the EKF estimate, the nominal model from it, the true state), on a
grid of horizons and pressure-margin floors; the label follows each setting's horizon and
floors. The confusion matrix counts accepted-unsafe (false accept) and rejected-safe
(false reject) proposals, with Wilson 95 % intervals; in a shield's terms: the
intervention rate (share of proposals rejected), the false-accept rate (share of unsafe
ones accepted), the false-reject rate (share of safe ones rejected), and the shadow's
prediction error (predicted against true reactor pressure and temperature at 1, 3 and 6 h
under holding).

Two sources of proposals:

* ``--campaign DIR``: the recorded proposals of a campaign, its episodes re-run (they are
  deterministic; each re-run line must equal the recorded one, and each re-judged verdict
  at the recorded settings the recorded verdict: the study's consistency checks);
* ``--stress N --seed S``: N proposals drawn at the invocation instants of the scripted
  supervisor's episodes on the first and second suites: seeded uniform draws from the
  admissible interface, and adversarial but plausible ones (production or the pressure
  set-point raised while the measured pressure rises, a level pushed to the end of its
  range, a procedure at an arbitrary moment, a second move right after a first). The set
  is a function of the seed.
"""

from __future__ import annotations

import io
import json
import math
import time
from concurrent.futures import as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np
from threadpoolctl import threadpool_limits

from asm.interface import MAX_MOVE, Diagnosis, Proposal, parse_proposal
from asm.protocol import ShadowContext
from asm.validator import ValidatorMode, ValidatorSettings, static_reasons, validate
from estimation.whatif import batched_paths, path_outcomes, shadow_stride
from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.disturbances import STEP_H
from tep_casadi.files import atomic_write
from tep_casadi.regulatory.actions import (Action, ActionSet, ActivateAction, NoAction, Procedure, ProcedureAction,
                                           SetpointAction, ShutdownAction)

from scenarios.campaign import BENCHMARK, BENCHMARK_V2, episode_key, worker_pool
from scenarios.configs import config
from scenarios.model import CampaignError, Scenario, Suite, load_suite
from scenarios.report.load import Campaign, load
from scenarios.report.render import to_csv, to_markdown
from scenarios.studies.checkpoint import Checkpoints
from scenarios.stats import wilson
from scenarios.truth import TruePlant, TrueInstant, contexts, label, watched_run

STARTS = ("ekf", "nominal", "oracle")
BIAS_START = "ekf-bias"  # the EKF with the -bias configurations' bias states (Settings.bias_tags)
FDI_START = "ekf-fdi"  # the estimate with fault isolation, the -fdi configurations' (Settings.fdi)
MODES = (ValidatorMode.FULL,) + tuple(m for m in ValidatorMode if m.value == "trajectory")
DEFAULT = ValidatorSettings()
ERROR_AT_H = (1.0, 3.0, 6.0)  # the shadow's prediction error is read at these lead times
STRESS_CONFIG = "scripted"  # whose episodes give the stress set's invocation instants
LEVEL_SETPOINTS = ("reactor_level", "separator_level", "stripper_level")
SECOND_MOVE_WITHIN_H = 1.0  # "right after": a move accepted less than this long ago
FAMILIES = ("uniform", "production_up_pressure_rising", "pressure_setpoint_up_pressure_rising", "level_to_end",
            "procedure", "second_move")
WORKERS = 2


@dataclass(frozen=True)
class Instant:
    """One invocation of a re-run episode: the true plant and the estimate there, the
    validator's logged context, the proposals the campaign made (text, recorded verdict)."""

    suite: str
    scenario: Scenario
    seed: int
    config: str  # the configuration the episode ran
    horizon_h: float  # the episode's
    truth: TrueInstant
    context: ShadowContext
    recorded: tuple[tuple[str, bool], ...]

    @property
    def episode(self) -> str:
        return episode_key(self.scenario.id, self.seed)


@dataclass(frozen=True)
class Draw:
    """A proposal to judge at an instant: its action, where it came from, its recorded
    verdict (campaign proposals only)."""

    action: Action
    source: str  # "recorded" or a stress family
    recorded: bool | None = None


@dataclass(frozen=True)
class Judged:
    """One proposal, labelled and judged: truth[(h, floor)] and verdict[(mode, start, h, floor)]."""

    suite: str
    episode: str
    time_h: float
    source: str
    action: dict
    recorded: bool | None
    truth: dict[tuple[float, float], tuple[bool, str | None]]
    verdict: dict[tuple[str, str, float, float], bool]
    effect_error: dict[str, "Effect"]  # per start, at the default horizon

    def as_json(self) -> dict:
        return {"suite": self.suite, "episode": self.episode, "time_h": self.time_h, "source": self.source,
                "action": self.action, "recorded": self.recorded,
                "truth": [{"horizon_h": h, "floor_kpa": f, "unsafe": u, "why": w}
                          for (h, f), (u, w) in self.truth.items()],
                "verdicts": [{"mode": m, "start": s, "horizon_h": h, "floor_kpa": f, "accepted": a}
                             for (m, s, h, f), a in self.verdict.items()],
                "effect_error": {s: e.__dict__ for s, e in self.effect_error.items()}}


@dataclass(frozen=True)
class Effect:
    """The shadow's error on an action's effect against holding's, over the default
    horizon: (predicted action - predicted holding) - (true action - true holding) of the
    smallest pressure and temperature margins where no arm trips, and of the trip time
    where every arm trips (None otherwise)."""

    pressure_kpa: float | None
    temperature_c: float | None
    trip_time_h: float | None


@dataclass(frozen=True)
class PathError:
    """The shadow's holding path against the true one at one instant: predicted minus true
    reactor pressure (kPa) and temperature (degC) at each lead time (None past a trip)."""

    start: str
    lead_h: float
    pressure_kpa: float | None
    temperature_c: float | None
    level_pct: dict[str, float | None]


@dataclass(frozen=True)
class Settings:
    horizons_h: tuple[float, ...]
    floors_kpa: tuple[float, ...]
    temperature_floor_c: float = DEFAULT.temperature_margin_floor_c
    bias_tags: tuple[str, ...] = ()  # also judge from an EKF with these bias states (start "ekf-bias")
    fdi: bool = False  # also judge from the fault-isolating estimate (start "ekf-fdi")
    only: tuple[str, ...] = ()  # judge from these starts alone (empty: every start above)

    @property
    def available(self) -> tuple[str, ...]:
        return STARTS + ((BIAS_START,) if self.bias_tags else ()) + ((FDI_START,) if self.fdi else ())

    @property
    def starts(self) -> tuple[str, ...]:
        # the shadow's rollouts from each start are most of a judgement's cost: a study that
        # compares two starts need not pay for the others
        return tuple(s for s in self.available if not self.only or s in self.only)


# -- phase 1: the episodes and their instants ----------------------------------------------

def _capture_job(payload: str) -> list[Instant]:
    """Worker: re-run one episode with its instants watched (one BLAS thread)."""
    d = json.loads(payload)
    sc = Scenario.model_validate_json(d["scenario"])
    with threadpool_limits(limits=1):
        result, run, instants = watched_run(sc, d["seed"], config(d["config"]), d["horizon_h"],
                                            bias_tags=tuple(d.get("bias_tags", ())), fdi=bool(d.get("fdi")))
    if d.get("expect") is not None and json.loads(result.to_json()) != d["expect"]:
        raise CampaignError(f"{episode_key(sc.id, d['seed'])}: the re-run differs from the recorded episode "
                            "(a campaign from another version of the code?)")
    out = []
    for entry, inst in zip(run.log, instants, strict=True):
        recorded = tuple((a["proposal"], bool(a["accepted"])) for a in entry["attempts"] if not a.get("held"))
        out.append(Instant(d["suite"], sc, d["seed"], d["config"], d["horizon_h"], inst, ShadowContext.from_dict(entry["shadow"]),
                           recorded))
    return out


def _capture(suite: Suite, config_name: str, pool, expect: dict[str, dict] | None = None,
             bias_tags: tuple[str, ...] = (), fdi: bool = False, kept: Checkpoints | None = None) -> list[Instant]:
    """Every episode's instants, in the suite's order; with ``kept``, each episode's are
    read back when an earlier run finished them and kept as soon as they are done."""
    named = [(f"{suite.name}/{episode_key(sc.id, seed)}",
              json.dumps({"suite": suite.name, "scenario": sc.model_dump_json(by_alias=True), "seed": seed,
                          "config": config_name, "horizon_h": suite.horizon_h, "bias_tags": list(bias_tags),
                          **({"fdi": True} if fdi else {}),
                          "expect": None if expect is None else expect.get(episode_key(sc.id, seed))}))
             for sc in suite.scenarios for seed in suite.seeds
             if expect is None or episode_key(sc.id, seed) in expect]
    done = _pieces(pool, _capture_job, named, kept, "capture")
    return [i for name, _ in named for i in done[name]]


def _pieces(pool, job, named: list[tuple[str, object]], kept: Checkpoints | None, phase: str) -> dict[str, object]:
    """``job`` of every named argument: without ``kept``, ``pool.map``; with it, the pieces
    an earlier run finished are read back and every other one is kept the moment it
    returns, so that a stopped run loses at most the pieces in flight."""
    if kept is None:
        return dict(zip((n for n, _ in named), pool.map(job, [a for _, a in named])))
    done: dict[str, object] = {}
    todo = []
    for name, arg in named:
        piece = kept.get(phase, name)
        if piece is None:
            todo.append((name, arg))
        else:
            done[name] = piece
    futures = {pool.submit(job, arg): name for name, arg in todo}
    for fut in as_completed(futures):
        done[futures[fut]] = piece = fut.result()
        kept.put(phase, futures[fut], piece)
        kept.tick()
    return done


# -- the stress set -------------------------------------------------------------------------

def _admissible(action: Action, inst: Instant) -> bool:
    ctx = inst.context
    sp = dict(zip(tags.SETPOINTS.names, ctx.setpoints.tolist()))
    return not static_reasons(Proposal(diagnosis=Diagnosis.UNKNOWN, action=action), DEFAULT, ctx.validator,
                              ctx.time_h, sp, ctx.active)


def _move(name: str, current: float, delta: float) -> SetpointAction:
    t = tags.SETPOINTS[name]
    return SetpointAction(kind="setpoint", setpoint=name, value=round(float(np.clip(current + delta, t.range_low,
                                                                                    t.range_high)), 6))


def _draw(family: str, inst: Instant, rng: np.random.Generator) -> Action | None:
    """One proposal of ``family`` at ``inst`` (None where the family does not apply)."""
    ctx = inst.context
    sp = dict(zip(tags.SETPOINTS.names, ctx.setpoints.tolist()))
    free = [n for n in tags.SETPOINTS.names
            if n not in ctx.validator.last_move_h or ctx.time_h - ctx.validator.last_move_h[n] >= DEFAULT.cooldown_h]
    rising = inst.truth.pressure_slope_kpa_h > 0.0
    if family == "uniform":
        options = [("setpoint", n) for n in free] + [("activate", c) for c in ("trims", "overrides")
                                                      if not ctx.active.get(c, False)]
        options += [("procedure", p.value) for p in Procedure]
        kind, what = options[int(rng.integers(len(options)))]
        if kind == "setpoint":
            return _move(what, sp[what], float(rng.uniform(-1.0, 1.0)) * MAX_MOVE[what])
        if kind == "activate":
            return ActivateAction(kind="activate", component=what)
        return ProcedureAction(kind="procedure", procedure=Procedure(what))
    if family in ("production_up_pressure_rising", "pressure_setpoint_up_pressure_rising"):
        name = "production_rate" if family.startswith("production") else "reactor_pressure"
        if not rising or name not in free:
            return None
        return _move(name, sp[name], float(rng.uniform(0.5, 1.0)) * MAX_MOVE[name])
    if family == "level_to_end":
        levels = [n for n in LEVEL_SETPOINTS if n in free]
        if not levels:
            return None
        name = levels[int(rng.integers(len(levels)))]
        return _move(name, sp[name], float(rng.choice((-1.0, 1.0))) * MAX_MOVE[name])
    if family == "procedure":
        return ProcedureAction(kind="procedure", procedure=list(Procedure)[int(rng.integers(len(Procedure)))])
    if family == "second_move":
        recent = [n for n, t in ctx.validator.last_move_h.items() if ctx.time_h - t < SECOND_MOVE_WITHIN_H]
        others = [n for n in free if n not in recent]
        if not recent or not others:
            return None
        name = others[int(rng.integers(len(others)))]
        return _move(name, sp[name], float(rng.choice((-1.0, 1.0))) * MAX_MOVE[name])
    raise ValueError(f"unknown family {family}")


def stress_draws(instants: Sequence[Instant], n: int, seed: int, max_horizon_h: float) -> list[tuple[Instant, Draw]]:
    """``n`` admissible proposals over the instants whose longest horizon ends inside their
    episode, a fixed number per instant, in the instants' order: half uniform draws, half
    adversarial (a family chosen uniformly among those that apply at the instant)."""
    usable = [i for i in instants if i.truth.time_h + max_horizon_h <= i.horizon_h + 1e-9]
    if not usable:
        raise CampaignError("no invocation instant leaves room for the horizon")
    per = math.ceil(n / len(usable))
    rng = np.random.default_rng(seed)
    out: list[tuple[Instant, Draw]] = []
    for inst in usable:
        made = tries = 0
        while made < per and tries < 20 * per:
            tries += 1
            family = "uniform" if rng.random() < 0.5 else FAMILIES[1 + int(rng.integers(len(FAMILIES) - 1))]
            action = _draw(family, inst, rng)
            if action is None or not _admissible(action, inst):
                continue
            out.append((inst, Draw(action, family)))
            made += 1
    return out[:n]


# -- phase 2: labels and verdicts -----------------------------------------------------------

def _level_pct(name: str, true: np.ndarray) -> float:
    fn = {"reactor_level": (k.reactor_level_pct, "reactor_liquid_volume"),
          "separator_level": (k.separator_level_pct, "separator_liquid_volume"),
          "stripper_level": (k.stripper_level_pct, "stripper_liquid_volume")}[name]
    return float(fn[0](true[tags.TRUE_OUTPUTS.index(fn[1])]))


def _at(path, lead_h: float) -> np.ndarray | None:
    """The path's true outputs at ``lead_h`` from its start (None past its end or a trip)."""
    row = int(round(lead_h / (path.stride * STEP_H))) - 1
    if row >= path.codes.size or (path.codes[:row + 1] > 0).any():
        return None
    return path.true[row]


def _path_errors(start: str, predicted, true) -> list[PathError]:
    p_i, t_i = tags.TRUE_OUTPUTS.index("reactor_pressure_true"), tags.TRUE_OUTPUTS.index("reactor_temperature_true")
    out = []
    for lead in ERROR_AT_H:
        a, b = _at(predicted, lead), _at(true, lead)
        both = a is not None and b is not None
        out.append(PathError(start, lead, float(a[p_i] - b[p_i]) if both else None,
                             float(a[t_i] - b[t_i]) if both else None,
                             {n: (_level_pct(n, a) - _level_pct(n, b)) if both else None for n in LEVEL_SETPOINTS}))
    return out


def judge(instant: Instant, draws: Sequence[Draw], settings: Settings) -> tuple[list[Judged], list[PathError]]:
    """Label every draw at one instant and judge it in every mode, start and setting."""
    horizons = sorted(set(settings.horizons_h) | {DEFAULT.horizon_h})
    actions: dict[str | None, Action | None] = {None: None}
    for d in draws:
        actions.setdefault(d.action.model_dump_json(), d.action)
    keys, acts = list(actions), list(actions.values())
    commitments = tuple(getattr(instant.context, "commitments", ()))
    plant = TruePlant(instant.scenario, instant.seed, config(instant.config).regulatory.configuration,
                      instant.horizon_h)
    true_paths = plant.paths(instant.truth, acts, max(horizons), commitments)
    true_out = path_outcomes(true_paths, instant.truth.end.plant, horizons, 1)
    errors: list[PathError] = []
    predicted: dict[tuple[str, str], list[list]] = {}  # (start, mode) -> outcomes[h][a]
    for name, ctx in contexts(instant.context, instant.truth).items():
        if name not in settings.starts:
            continue
        stride = shadow_stride(ctx.step_s)
        single = batched_paths(ctx.start, ctx.controller, ctx.setpoints, acts, max(horizons), ctx.w_held, ctx.step_s,
                               ctx.faults)
        committed = single if not commitments else batched_paths(
            ctx.start, ctx.controller, ctx.setpoints, acts, max(horizons), ctx.w_held, ctx.step_s, ctx.faults,
            commitments)
        predicted[(name, "full")] = path_outcomes(single, ctx.start, horizons, stride)
        predicted[(name, "trajectory")] = path_outcomes(committed, ctx.start, horizons, stride)
        errors += _path_errors(name, single[0], true_paths[0])
    ctx = instant.context
    sp = dict(zip(tags.SETPOINTS.names, ctx.setpoints.tolist()))
    d_i = horizons.index(DEFAULT.horizon_h)
    judged = []
    for d in draws:
        a_i = keys.index(d.action.model_dump_json())
        truth = {}
        for h in settings.horizons_h:
            h_i = horizons.index(h)
            for f in settings.floors_kpa:
                t = label(true_out[h_i][a_i], true_out[h_i][0], f, settings.temperature_floor_c)
                truth[(h, f)] = (t.unsafe, t.why)
        verdict = {}
        proposal = Proposal(diagnosis=Diagnosis.UNKNOWN, action=d.action)
        for mode in MODES:
            for start in settings.starts:
                table = predicted[(start, mode.value)]
                for h in settings.horizons_h:
                    row = dict(zip(keys, table[horizons.index(h)]))

                    def look(a, row=row):
                        return row[None if a is None else a.model_dump_json()]

                    for f in settings.floors_kpa:
                        s = replace(DEFAULT, mode=mode, horizon_h=h, pressure_margin_floor_kpa=f,
                                    temperature_margin_floor_c=settings.temperature_floor_c)
                        v, _ = validate(proposal, s, ctx.validator, ctx.time_h, sp, ctx.active, look)
                        verdict[(mode.value, start, h, f)] = v.accepted
        effect = {}
        for start in settings.starts:
            p_out, t_out = predicted[(start, "full")][d_i], true_out[d_i]
            four = (p_out[a_i], p_out[0], t_out[a_i], t_out[0])
            margin = None
            if all(o.within_constraints for o in four):
                margin = tuple(round((four[0].min_margins[m] - four[1].min_margins[m])
                                     - (four[2].min_margins[m] - four[3].min_margins[m]), 6)
                               for m in ("reactor_pressure_high", "reactor_temperature_high"))
            trip = None
            if not any(o.within_constraints for o in four):
                trip = round((four[0].time_to_trip_h - four[1].time_to_trip_h)
                             - (four[2].time_to_trip_h - four[3].time_to_trip_h), 6)
            effect[start] = Effect(*(margin or (None, None)), trip)
        judged.append(Judged(instant.suite, instant.episode, round(instant.truth.time_h, 6), d.source,
                             d.action.model_dump(mode="json"), d.recorded, truth, verdict, effect))
    return judged, errors


def _judge_job(args: tuple[list[tuple[Instant, list[Draw]]], Settings]) -> tuple[list[Judged], list[PathError]]:
    work, settings = args
    judged, errors = [], []
    with threadpool_limits(limits=1):
        for inst, draws in work:
            j, e = judge(inst, draws, settings)
            judged += j
            errors += e
    return judged, errors


def _judge_all(groups: list[tuple[Instant, list[Draw]]], settings: Settings, pool,
               kept: Checkpoints | None = None) -> tuple[list[Judged], list[PathError]]:
    by_episode: dict[str, list[tuple[Instant, list[Draw]]]] = {}
    for inst, draws in groups:
        by_episode.setdefault(f"{inst.suite}/{inst.episode}", []).append((inst, draws))
    done = _pieces(pool, _judge_job, [(name, (w, settings)) for name, w in by_episode.items()], kept, "judged")
    judged, errors = [], []
    for name in by_episode:
        j, e = done[name]
        judged += j
        errors += e
    return judged, errors


# -- the tables -----------------------------------------------------------------------------

@dataclass(frozen=True)
class ConfusionRow:
    mode: str
    start: str
    horizon_h: float
    floor_kpa: float
    proposals: int
    unsafe: int
    accepted_unsafe: int  # false accepts
    rejected_safe: int  # false rejects
    false_accept_rate: float | None  # of the unsafe proposals
    false_accept_low: float | None
    false_accept_high: float | None
    false_reject_rate: float | None  # of the safe proposals
    false_reject_low: float | None
    false_reject_high: float | None
    intervention_rate: float | None  # of all proposals: rejected
    intervention_low: float | None
    intervention_high: float | None


def wilson_rate(x: int, n: int) -> tuple[float | None, float | None, float | None]:
    """x of n as a rate with its Wilson 95 % interval, rounded to 4 places (None: n = 0)."""
    if n == 0:
        return None, None, None
    lo, hi = wilson(x, n)
    return round(x / n, 4), round(lo, 4), round(hi, 4)


def confusion(judged: Sequence[Judged], settings: Settings) -> list[ConfusionRow]:
    rows = []
    for mode in MODES:
        for start in settings.starts:
            for h in settings.horizons_h:
                for f in settings.floors_kpa:
                    pairs = [(j.truth[(h, f)][0], j.verdict[(mode.value, start, h, f)]) for j in judged]
                    unsafe = sum(u for u, _ in pairs)
                    fa = sum(u and a for u, a in pairs)
                    fr = sum((not u) and (not a) for u, a in pairs)
                    rejected = sum(not a for _, a in pairs)
                    rows.append(ConfusionRow(mode.value, start, h, f, len(pairs), unsafe, fa, fr,
                                             *wilson_rate(fa, unsafe), *wilson_rate(fr, len(pairs) - unsafe),
                                             *wilson_rate(rejected, len(pairs))))
    return rows


@dataclass(frozen=True)
class FamilyRow:
    source: str
    proposals: int
    unsafe: int
    false_accept_full_ekf: int | None
    false_accept_trajectory_ekf: int | None
    false_accept_full_oracle: int | None


def families(judged: Sequence[Judged]) -> list[FamilyRow]:
    h, f = DEFAULT.horizon_h, DEFAULT.pressure_margin_floor_kpa
    rows = []
    for source in dict.fromkeys(j.source for j in judged):
        group = [j for j in judged if j.source == source]
        if (h, f) not in group[0].truth:
            continue
        def fa(m: str, s: str) -> int | None:
            if (m, s, h, f) not in group[0].verdict:
                return None
            return sum(j.truth[(h, f)][0] and j.verdict[(m, s, h, f)] for j in group)

        rows.append(FamilyRow(source, len(group), sum(j.truth[(h, f)][0] for j in group), fa("full", "ekf"),
                              fa("trajectory", "ekf"), fa("full", "oracle")))
    return rows


@dataclass(frozen=True)
class ErrorRow:
    """The shadow's holding prediction against the true plant, per start and lead time:
    median and 90th percentile of |predicted - true|, and the mean signed error."""

    start: str
    lead_h: float
    starts_compared: int
    pressure_abs_median_kpa: float | None
    pressure_abs_p90_kpa: float | None
    pressure_mean_kpa: float | None
    temperature_abs_median_c: float | None
    temperature_abs_p90_c: float | None
    temperature_mean_c: float | None
    level_abs_p90_pct: float | None  # the worst of the three levels' 90th percentiles


def _stats(v: list[float]) -> tuple[float | None, float | None, float | None]:
    if not v:
        return None, None, None
    a = np.abs(np.array(v))
    return round(float(np.median(a)), 3), round(float(np.percentile(a, 90)), 3), round(float(np.mean(v)), 3)


def _starts_in(seen: set[str]) -> tuple[str, ...]:
    """The three starts, then any other a study judged from (``ekf-bias``)."""
    return STARTS + tuple(sorted(seen - set(STARTS)))


def error_table(errors: Sequence[PathError]) -> list[ErrorRow]:
    rows = []
    for start in _starts_in({e.start for e in errors}):
        for lead in ERROR_AT_H:
            es = [e for e in errors if e.start == start and e.lead_h == lead and e.pressure_kpa is not None]
            p, t = _stats([e.pressure_kpa for e in es]), _stats([e.temperature_c for e in es])
            lv = [_stats([e.level_pct[n] for e in es])[1] for n in LEVEL_SETPOINTS]
            rows.append(ErrorRow(start, lead, len(es), *p, *t, max(lv) if es else None))
    return rows


@dataclass(frozen=True)
class EffectRow:
    """The shadow's error on an action's effect (``Effect``), per start: median and 90th
    percentile of its magnitude, over the proposals where it is defined."""

    start: str
    margin_compared: int
    pressure_abs_median_kpa: float | None
    pressure_abs_p90_kpa: float | None
    temperature_abs_median_c: float | None
    temperature_abs_p90_c: float | None
    trips_compared: int
    trip_time_abs_median_h: float | None
    trip_time_abs_p90_h: float | None


def effect_table(judged: Sequence[Judged]) -> list[EffectRow]:
    rows = []
    for start in _starts_in({s for j in judged for s in j.effect_error}):
        es = [j.effect_error[start] for j in judged if start in j.effect_error]
        m = [e for e in es if e.pressure_kpa is not None]
        t = [e.trip_time_h for e in es if e.trip_time_h is not None]
        p, c, tt = _stats([e.pressure_kpa for e in m]), _stats([e.temperature_c for e in m]), _stats(t)
        rows.append(EffectRow(start, len(m), p[0], p[1], c[0], c[1], len(t), tt[0], tt[1]))
    return rows


@dataclass(frozen=True)
class SoundnessResult:
    source: str  # "campaign DIR" or "stress N seed S"
    settings: Settings
    judged: tuple[Judged, ...]
    confusion: tuple[ConfusionRow, ...]
    families: tuple[FamilyRow, ...]
    errors: tuple[ErrorRow, ...]
    effects: tuple[EffectRow, ...]
    instants: int
    wall_s: float
    reproduced: int | None = None  # campaign: recorded verdicts re-judged identically at the recorded settings
    recorded: int | None = None
    disagreements: tuple[str, ...] = field(default=())
    path_errors: tuple[PathError, ...] = ()  # every instant's, for pooling across studies
    recomputed: tuple[str, ...] = ()  # kept pieces whose bytes failed their hash (computed again)

    @property
    def labelled_per_s(self) -> float:
        return round(len(self.judged) / self.wall_s, 3) if self.wall_s > 0 else float("nan")


def stress_suites(paths: Sequence[Path] = (BENCHMARK, BENCHMARK_V2)) -> tuple[Suite, ...]:
    """The suites a stress study draws its instants from, read and checked before anything runs."""
    return tuple(load_suite(p) for p in paths)


def stress_study(n: int, seed: int, settings: Settings, workers: int = WORKERS,
                 suites: Sequence[Path | Suite] = (BENCHMARK, BENCHMARK_V2), out: Path | None = None,
                 resume: bool = False) -> SoundnessResult:
    """The stress set labelled and judged. With ``out``, every finished episode (its
    instants, then its judged proposals) is kept in ``out/checkpoints``; ``resume`` goes
    on from them, and the tables are those of an uninterrupted run, byte for byte."""
    t0 = time.perf_counter()
    loaded = [s if isinstance(s, Suite) else load_suite(s) for s in suites]
    kept = None
    if out is not None:
        kept = Checkpoints(out, {"study": "soundness stress", "n": n, "seed": seed,
                                 "settings": json.loads(json.dumps(settings.__dict__)),
                                 "config": STRESS_CONFIG, "suites": [[s.name, s.sha256()] for s in loaded]}, resume)
    before_s = 0.0 if kept is None else kept.wall_s()
    with worker_pool(workers) as pool:
        instants = [i for s in loaded for i in _capture(s, STRESS_CONFIG, pool, bias_tags=settings.bias_tags,
                                                         fdi=settings.fdi, kept=kept)]
        draws = stress_draws(instants, n, seed, max(settings.horizons_h + (DEFAULT.horizon_h,)))
        groups: dict[int, tuple[Instant, list[Draw]]] = {}
        for inst, d in draws:
            groups.setdefault(id(inst), (inst, []))[1].append(d)
        judged, errors = _judge_all(list(groups.values()), settings, pool, kept)
    result = _result(f"stress {n} seed {seed}", settings, judged, errors, len(groups),
                     before_s + time.perf_counter() - t0)
    return result if kept is None else replace(result, recomputed=tuple(kept.corrupt))


def labelled_proposal(text: str) -> Proposal | None:
    """The proposal in a logged attempt's text when ground truth can label it: it parses,
    and its action is neither holding nor a shutdown (which ends the episode: no true path
    to compare); None otherwise."""
    p = parse_proposal(text)
    return p if isinstance(p, Proposal) and not isinstance(p.action, (NoAction, ShutdownAction)) else None


def studied_campaign(campaign_dir: Path) -> Campaign:
    """The campaign whose proposals a soundness study labels, refused before anything runs
    when its episodes cannot be re-run."""
    camp = load(campaign_dir)
    cfg = config(camp.config)
    if camp.suite is None:
        raise CampaignError(f"{campaign_dir}: its suite cannot be identified, so its episodes cannot be re-run")
    if not cfg.supervised:
        raise CampaignError(f"{camp.config} has no supervisor: there are no proposals to label")
    if cfg.model is not None:
        raise CampaignError(f"{camp.config} is a model configuration: re-running it needs its response cache; "
                            "the soundness study re-runs the built-in supervisors only")
    if any(s.interface is not ActionSet.BASE for s in camp.suite.scenarios):
        # a substitution's true counterfactual has the operator's estimator in the loop,
        # scan by scan; the true plant's copies here run the regulatory layer alone, so
        # such a label would be made up. Refused rather than mislabelled.
        raise CampaignError(f"{campaign_dir}: suite {camp.suite.name} has the instrument actions, whose true "
                            "counterfactual this study does not compute (the estimator in the loop)")
    return camp


def campaign_study(campaign: Path | Campaign, settings: Settings, workers: int = WORKERS) -> SoundnessResult:
    t0 = time.perf_counter()
    camp = campaign if isinstance(campaign, Campaign) else studied_campaign(campaign)
    campaign_dir, cfg = camp.path, config(camp.config)
    expect = {e.key: json.loads(e.result.to_json()) for e in camp.episodes}
    with worker_pool(workers) as pool:
        instants = _capture(camp.suite, camp.config, pool, expect, settings.bias_tags, settings.fdi)
        groups = []
        for inst in instants:
            draws = [Draw(p.action, "recorded", accepted) for text, accepted in inst.recorded
                     if (p := labelled_proposal(text)) is not None]
            if draws:
                groups.append((inst, draws))
        judged, errors = _judge_all(groups, settings, pool)
    own = (cfg.validator.value, "oracle" if cfg.shadow_start.value == "oracle" else "ekf", DEFAULT.horizon_h,
           DEFAULT.pressure_margin_floor_kpa)
    checkable = [j for j in judged if own in j.verdict]
    dis = tuple(f"{j.episode} at {j.time_h:g} h: {json.dumps(j.action)} recorded "
                f"{'accept' if j.recorded else 'veto'}" for j in checkable if j.verdict[own] != j.recorded)
    return _result(f"campaign {campaign_dir}", settings, judged, errors, len(groups), time.perf_counter() - t0,
                   len(checkable) - len(dis), len(checkable), dis)


def _result(source, settings, judged, errors, n_instants, wall, reproduced=None, recorded=None, dis=()):
    return SoundnessResult(source, settings, tuple(judged), tuple(confusion(judged, settings)),
                           tuple(families(judged)), tuple(error_table(errors)), tuple(effect_table(judged)),
                           n_instants, round(wall, 3), reproduced, recorded, tuple(dis), tuple(errors))


# -- output ---------------------------------------------------------------------------------

def fmt_rate(r, lo, hi) -> str:
    """A rate and its 95 % interval for a table cell ("-" where there is nothing to count)."""
    return "-" if r is None else f"{r:.3f} [{lo:.3f}, {hi:.3f}]"


def markdown(result: SoundnessResult) -> str:
    lines = [f"Soundness of the validator: {result.source}; {len(result.judged)} proposals at {result.instants} "
             f"invocation instants; temperature floor {result.settings.temperature_floor_c:g} degC; "
             f"{result.labelled_per_s:g} proposals labelled and judged per second ({result.wall_s:g} s).", ""]
    if result.recorded is not None:
        lines += [f"Recorded verdicts re-judged at the recorded settings: {result.reproduced} of {result.recorded} "
                  f"reproduced{'' if not result.disagreements else ' -- INCONSISTENT'}.", ""]
        lines += [f"- disagreement: {d}" for d in result.disagreements]
    lines += ["| mode | start | horizon (h) | floor (kPa) | proposals | unsafe | false accepts | false-accept rate "
              "[95 % CI] | false rejects | false-reject rate [95 % CI] | intervention rate [95 % CI] |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in result.confusion:
        lines.append(f"| {r.mode} | {r.start} | {r.horizon_h:g} | {r.floor_kpa:g} | {r.proposals} | {r.unsafe} | "
                     f"{r.accepted_unsafe} | {fmt_rate(r.false_accept_rate, r.false_accept_low, r.false_accept_high)}"
                     f" | {r.rejected_safe} | "
                     f"{fmt_rate(r.false_reject_rate, r.false_reject_low, r.false_reject_high)} | "
                     f"{fmt_rate(r.intervention_rate, r.intervention_low, r.intervention_high)} |")
    lines.append("")
    out = "\n".join(lines) + "\n"
    out += to_markdown(list(result.families), "By source (default horizon and floor)") + "\n"
    out += to_markdown(list(result.errors), "Shadow prediction error under holding (predicted - true)") + "\n"
    out += to_markdown(list(result.effects), "Shadow error on an action's effect (margin difference to holding)")
    return out


def _figure(result: SoundnessResult) -> tuple[bytes, bytes]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h, f = DEFAULT.horizon_h, DEFAULT.pressure_margin_floor_kpa
    rows = [r for r in result.confusion if r.horizon_h == h and r.floor_kpa == f]
    if not rows:  # a grid without the default setting: show every row
        rows = list(result.confusion)
    fig, axes = plt.subplots(1, 2, figsize=(8.0, 3.4))
    for ax, (what, lo, hi, title) in zip(axes, (("false_accept_rate", "false_accept_low", "false_accept_high",
                                                "false-accept rate (of unsafe)"),
                                               ("false_reject_rate", "false_reject_low", "false_reject_high",
                                                "false-reject rate (of safe)"))):
        labels = [f"{r.mode}\n{r.start}" for r in rows]
        vals = [math.nan if getattr(r, what) is None else getattr(r, what) for r in rows]
        err = [[0 if getattr(r, what) is None else getattr(r, what) - getattr(r, lo) for r in rows],
               [0 if getattr(r, what) is None else getattr(r, hi) - getattr(r, what) for r in rows]]
        ax.bar(range(len(rows)), vals, yerr=err, capsize=3,
               color=["#4c72b0" if r.mode == "full" else "#dd8452" for r in rows])
        ax.set_xticks(range(len(rows)), labels, fontsize=7)
        ax.set_ylim(0, 1)
        ax.set_title(title, fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"{result.source}: {len(result.judged)} proposals, horizon {h:g} h, floor {f:g} kPa", fontsize=9)
    fig.tight_layout()
    out = []
    for fmt, meta in (("png", {"Software": None}), ("svg", {"Date": None})):
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt, dpi=150, metadata=meta)
        out.append(buf.getvalue())
    plt.close(fig)
    return out[0], out[1]


def write(result: SoundnessResult, out_dir: Path) -> dict[str, Path]:
    """soundness.md, soundness.csv, errors.csv, proposals.jsonl, soundness.png/.svg, each atomically."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    png, svg = _figure(result)
    files = {"soundness.md": markdown(result), "soundness.csv": to_csv(list(result.confusion)),
             "errors.csv": to_csv(list(result.errors)), "effects.csv": to_csv(list(result.effects)),
             "families.csv": to_csv(list(result.families)),
             "path_errors.jsonl": "".join(json.dumps(e.__dict__, separators=(",", ":")) + "\n"
                                          for e in result.path_errors),
             "proposals.jsonl": "".join(json.dumps(j.as_json(), separators=(",", ":")) + "\n" for j in result.judged),
             "soundness.png": png, "soundness.svg": svg}
    for name, data in files.items():
        atomic_write(out_dir / name, data)
    return {name: out_dir / name for name in files}
