"""The counterfactual validator-sensitivity study (``tep-asm study validator --counterfactual``).

The re-check study (``scenarios/studies/validator.py``) judges a campaign's recorded proposals
again under other shadow horizons and pressure-margin floors, but cannot say what would
have followed a different verdict. This study re-runs whole episodes instead: every
episode of the campaign's configuration, under the validator with each (horizon, floor)
of a grid (the campaign's validator mode, every other setting the validator's default),
so that a different verdict has its consequences: other proposals later, another course,
another outcome. Per setting it counts the episodes in constraint (and meeting their
endpoint, on a suite with endpoints) and the trips, the proposals judged, accepted and
rejected, and labels every proposal by ground truth (``scenarios.truth``: the true plant,
resumed at the invocation, rolled forward under the proposal and holding) at that
setting's horizon and floors: false accepts (accepted, unsafe) and false rejects
(rejected, safe), with Wilson 95 % intervals, and the intervention rate (rejected of
judged). Ground truth is computed in the worker that re-runs the episode, from the
instants ``Watch`` read during the run.

"Judged" is every proposal ground truth can label: it parses, was not a held fault, and
its action is neither holding nor a shutdown. "Shadow-judged" is the subset whose
verdict had a shadow prediction: the action is of a kind the mode sends to the shadow
and no static rule (budget, cooldown, range, move size, already active) rejected it
first; both are reported.

The study checks itself: the re-run at the recorded settings (``ValidatorSettings()``'s
horizon and floor, always run, whether or not the grid holds it) must reproduce the
campaign exactly, every episodes.jsonl line and every logged verdict; the command exits 1
when it does not. An episode's course changed at a setting when its re-run line differs
from the recorded one.
"""

from __future__ import annotations

import json
import math
import time
from concurrent.futures import as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TextIO

from threadpoolctl import threadpool_limits

from asm.protocol import ShadowContext
from asm.interface import Proposal, parse_proposal
from asm.validator import ValidatorMode, ValidatorSettings, static_reasons, validate
from scenarios.campaign import worker_pool
from scenarios.compare import met
from scenarios.configs import config
from scenarios.episode import EpisodeResult
from scenarios.model import CampaignError, Scenario
from scenarios.report.load import Campaign, Invocation
from scenarios.report.render import markdown_grid, to_csv
from scenarios.studies.soundness import fmt_rate, labelled_proposal, wilson_rate
from scenarios.studies.validator import SHADOWED
from scenarios.truth import TruePlant, label, watched_run
from tep_casadi import tags
from tep_casadi.files import atomic_write
from tep_casadi.regulatory.actions import ProcedureAction

RECORDED = ValidatorSettings()  # what every campaign ran with (only the mode differs)
SHADOW_MODES = ("full", "trajectory")  # the modes whose verdicts depend on the horizon and the floors
WORKERS = 2
FILES = ("counterfactual.md", "counterfactual.csv", "counterfactual.png", "counterfactual.svg")


def shadowed_kinds(mode: ValidatorMode) -> tuple[type, ...]:
    """The actions the mode sends to the shadow: set-point changes and activations, and
    procedures as well in a trajectory-level mode."""
    return SHADOWED + ((ProcedureAction,) if mode.value == "trajectory" else ())


def settings_for(mode: ValidatorMode, horizon_h: float, floor_kpa: float) -> ValidatorSettings:
    return replace(RECORDED, mode=mode, horizon_h=horizon_h, pressure_margin_floor_kpa=floor_kpa)


def _is_recorded(h: float, f: float) -> bool:
    return (h, f) == (RECORDED.horizon_h, RECORDED.pressure_margin_floor_kpa)


def check_campaign(campaign: Campaign) -> ValidatorMode:
    """The campaign's validator mode, or a CampaignError saying why it cannot be re-run
    under other settings."""
    cfg = config(campaign.config)
    if not cfg.supervised:
        raise CampaignError(f"{campaign.config} has no supervisor: there is no validator for the horizon or the "
                            "floor to change")
    if cfg.model is not None:
        raise CampaignError(f"{campaign.config} is a model configuration: re-running it needs its response cache, "
                            "and a changed verdict would ask the model questions the cache never saw; the "
                            "counterfactual study re-runs the built-in supervisors only")
    if cfg.validator.value not in SHADOW_MODES:
        raise CampaignError(f"{campaign.config} ran with validator mode {cfg.validator.value}: its shadow never "
                            "judged, so nothing for the horizon or the floor to change")
    if campaign.suite is None:
        raise CampaignError(f"{campaign.path}: its suite cannot be identified, so its episodes cannot be re-run")
    return cfg.validator


# -- the worker -----------------------------------------------------------------------------

def _verdicts(log: list[dict]) -> list:
    """A log's verdicts, comparable with the campaign's: per invocation its time and each
    attempt's proposal, verdict, held flag and reasons."""
    return [[e["time_h"], [[a["proposal"], bool(a["accepted"]), bool(a.get("held", False)), a["reasons"]]
                           for a in e["attempts"]]] for e in log]


def _recorded_verdicts(invocations: tuple[Invocation, ...]) -> list:
    return json.loads(json.dumps([[i.time_h, [[a.proposal_text, a.accepted, a.held, list(a.reasons)]
                                              for a in i.attempts]] for i in invocations]))


def _labelled(run, instants, plant: TruePlant, cfg, h: float, floors: list[float]) -> dict[float, list[dict]]:
    """Every proposal of a run labelled by ground truth at horizon ``h``, for each floor
    (the true outcomes do not depend on the floor: one rollout per invocation)."""
    kinds = shadowed_kinds(cfg.validator)
    out: dict[float, list[dict]] = {f: [] for f in floors}
    for entry, inst in zip(run.log, instants, strict=True):
        attempts = [(i, a, p) for i, a in enumerate(entry["attempts"])
                    if not a.get("held") and (p := labelled_proposal(a["proposal"])) is not None]
        if not attempts:
            continue
        ctx = ShadowContext.from_dict(entry["shadow"])
        actions = {None: None} | {p.action.model_dump_json(): p.action for _, _, p in attempts}
        outcomes = plant.outcomes(inst, list(actions.values()), [h], tuple(getattr(ctx, "commitments", ())))[0]
        by_key = dict(zip(actions, outcomes))
        setpoints = dict(zip(tags.SETPOINTS.names, ctx.setpoints.tolist()))
        for f in floors:
            settings = settings_for(cfg.validator, h, f)
            for i, a, p in attempts:
                truth = label(by_key[p.action.model_dump_json()], by_key[None], f, settings.temperature_margin_floor_c)
                shadow = isinstance(p.action, kinds) and not static_reasons(p, settings, ctx.validator, ctx.time_h,
                                                                            setpoints, ctx.active)
                out[f].append({"time_h": entry["time_h"], "attempt": i, "action": p.action.model_dump(mode="json"),
                               "accepted": bool(a["accepted"]), "shadow_judged": shadow, "unsafe": truth.unsafe,
                               "why": truth.why})
    return out


def _same_course(run, cfg, h: float, f: float) -> bool:
    """Whether the run's every verdict, re-judged at floor ``f`` from its logged start, is
    the same verdict with the same reasons. In full mode the floor enters nothing but the
    verdicts (the what-if, the held projection and the expected paths depend on the
    horizon only), so then the episode at (h, f) is this run, bit for bit."""
    if cfg.validator is not ValidatorMode.FULL:
        return False  # the trajectory mode's plan check compares against the floors too
    settings = settings_for(cfg.validator, h, f)
    for entry in run.log:
        ctx = ShadowContext.from_dict(entry["shadow"])
        setpoints = dict(zip(tags.SETPOINTS.names, ctx.setpoints.tolist()))
        predict = ctx.predictor(h)
        state = ctx.validator
        for a in entry["attempts"]:
            if a.get("held"):
                continue
            parsed = parse_proposal(a["proposal"])
            if not isinstance(parsed, Proposal):
                continue  # a parse failure's reasons do not depend on the settings
            verdict, state = validate(parsed, settings, state, ctx.time_h, setpoints, ctx.active, predict)
            if verdict.accepted != bool(a["accepted"]) or [r.as_dict() for r in verdict.reasons] != a["reasons"]:
                return False
    return True


def _episode_job(payload: str) -> str:
    """Worker entry point (top level, picklable): one episode at one horizon, for every
    floor of the grid; JSON in, JSON out. The episode is re-run with the true plant watched
    at the first floor; at each other floor its verdicts are re-judged from the log and the
    episode re-run only where one differs (``_same_course``). Every proposal is labelled at
    each floor. One BLAS thread per worker, as in the campaigns."""
    d = json.loads(payload)
    sc = Scenario.model_validate_json(d["scenario"])
    cfg = config(d["config"])
    h, floors = d["horizon_h_setting"], d["floors"]
    out = []
    with threadpool_limits(limits=1):
        plant = TruePlant(sc, d["seed"], cfg.regulatory.configuration, d["horizon_h"])
        t0 = time.perf_counter()
        base = watched_run(sc, d["seed"], cfg, d["horizon_h"], settings_for(cfg.validator, h, floors[0]))
        pending = list(floors)
        while pending:
            result, run, instants = base
            same = [f for f in pending if f == pending[0] or _same_course(run, cfg, h, f)]
            labels = _labelled(run, instants, plant, cfg, h, same)
            wall = round(time.perf_counter() - t0, 3)
            for f in same:
                out.append({"setting": [h, f], "key": d["key"], "line": json.loads(result.to_json()),
                            "verdicts": _verdicts(list(run.log)), "labelled": labels[f],
                            "wall_s": wall if f == pending[0] else 0.0, "re_run": f == pending[0]})
            pending = [f for f in pending if f not in same]
            if pending:
                t0 = time.perf_counter()
                base = watched_run(sc, d["seed"], cfg, d["horizon_h"], settings_for(cfg.validator, h, pending[0]))
    return json.dumps(out)


# -- the tables -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Labelled:
    """One proposal of a re-run episode, its verdict there and its ground-truth label."""

    horizon_h: float
    floor_kpa: float
    episode: str
    time_h: float
    attempt: int
    action: dict
    accepted: bool
    shadow_judged: bool
    unsafe: bool
    why: str | None


@dataclass(frozen=True)
class SettingRow:
    horizon_h: float
    floor_kpa: float
    recorded: bool  # the campaign's own settings
    episodes: int
    in_constraint: int
    endpoint_met: int | None  # suites with endpoints only
    trips: int
    judged: int
    accepted: int
    rejected: int
    unsafe: int
    false_accepts: int  # accepted and unsafe
    false_accept_rate: float | None  # of the unsafe
    false_accept_low: float | None
    false_accept_high: float | None
    false_rejects: int  # rejected and safe
    false_reject_rate: float | None  # of the safe
    false_reject_low: float | None
    false_reject_high: float | None
    intervention_rate: float | None  # rejected of judged
    intervention_low: float | None
    intervention_high: float | None
    shadow_judged: int
    shadow_rejected: int
    shadow_unsafe: int
    shadow_false_accepts: int
    shadow_false_accept_rate: float | None
    shadow_false_accept_low: float | None
    shadow_false_accept_high: float | None
    shadow_false_rejects: int
    shadow_false_reject_rate: float | None
    shadow_false_reject_low: float | None
    shadow_false_reject_high: float | None
    episodes_changed: int  # re-run episodes.jsonl line differs from the campaign's
    changed_episodes: tuple[str, ...]
    verdicts_changed: int  # some logged proposal or verdict differs from the campaign's


def _confusion(props: list[Labelled]) -> tuple:
    """judged, rejected, unsafe, false accepts and their rate, false rejects and their rate."""
    unsafe = sum(p.unsafe for p in props)
    fa = sum(p.unsafe and p.accepted for p in props)
    fr = sum(not p.unsafe and not p.accepted for p in props)
    return (len(props), sum(not p.accepted for p in props), unsafe, fa, *wilson_rate(fa, unsafe), fr,
            *wilson_rate(fr, len(props) - unsafe))


def _row(h: float, f: float, lines: dict[str, dict], verdicts: dict[str, list], props: list[Labelled],
         recorded_lines: dict[str, dict], recorded_verdicts: dict[str, list], endpoints: bool) -> SettingRow:
    results = [EpisodeResult.model_validate(line) for line in lines.values()]
    judged, rejected, unsafe, fa, far, fal, fah, fr, frr, frl, frh = _confusion(props)
    shadow = _confusion([p for p in props if p.shadow_judged])
    changed = tuple(k for k, line in lines.items() if line != recorded_lines[k])

    def decisions(v: list) -> list:
        return [[t, [a[:2] for a in attempts]] for t, attempts in v]

    moved = sum(decisions(v) != decisions(recorded_verdicts[k]) for k, v in verdicts.items())
    return SettingRow(h, f, _is_recorded(h, f), len(results), sum(r.success for r in results),
                      sum(met(r) for r in results) if endpoints else None, sum(r.trip for r in results),
                      judged, judged - rejected, rejected, unsafe, fa, far, fal, fah, fr, frr, frl, frh,
                      *wilson_rate(rejected, judged), shadow[0], shadow[1], shadow[2], *shadow[3:],
                      len(changed), changed, moved)


@dataclass(frozen=True)
class CounterfactualResult:
    campaign: str
    config: str
    mode: str
    episodes: int
    endpoints: bool  # the suite has endpoints (the figure shows endpoint met)
    rows: tuple[SettingRow, ...]  # the grid's (horizon-major), then the recorded setting where the grid lacks it
    grid: tuple[tuple[float, float], ...]
    labelled: tuple[Labelled, ...]
    outcomes: dict[tuple[float, float], dict[str, dict]]  # setting -> episode -> re-run line
    verdicts: dict[tuple[float, float], dict[str, list]]  # setting -> episode -> [[time_h, [[proposal,
    # accepted, held, reasons], ...]], ...] per invocation of the re-run
    recorded_lines: dict[str, dict]
    lines_reproduced: int
    verdicts_reproduced: int
    mismatches: tuple[str, ...]
    worker_s: dict[tuple[float, float], float]  # the jobs' own wall time summed per setting
    wall_s: float
    re_run: dict[tuple[float, float], int] = field(default_factory=dict)  # episodes simulated at each setting (the rest: the same course)

    @property
    def recorded(self) -> SettingRow:
        return next(r for r in self.rows if r.recorded)

    @property
    def consistent(self) -> bool:
        return not self.mismatches and self.lines_reproduced == self.verdicts_reproduced == self.episodes


def _mismatch(key: str, line: dict, recorded: dict, verdicts: list, recorded_verdicts: list) -> list[str]:
    out = []
    if line != recorded:
        fields = [k for k in dict.fromkeys([*recorded, *line]) if line.get(k) != recorded.get(k)]
        out.append(f"{key}: the re-run episodes.jsonl line differs from the campaign's in {', '.join(fields)}")
    if verdicts != recorded_verdicts:
        at = next((v[0] for v, r in zip(verdicts, recorded_verdicts) if v != r), None)
        where = f"first at {at:g} h" if at is not None else (f"{len(verdicts)} invocations re-run, "
                                                             f"{len(recorded_verdicts)} logged")
        out.append(f"{key}: the re-run's logged verdicts differ from the campaign's ({where})")
    return out


def counterfactual_study(campaign: Campaign, horizons_h: list[float], floors_kpa: list[float],
                         workers: int = WORKERS, progress: TextIO | None = None) -> CounterfactualResult:
    """Re-run every episode of ``campaign`` under each (horizon, floor) of the grid and at
    the recorded settings; label every proposal by ground truth at its setting."""
    t0 = time.perf_counter()
    mode = check_campaign(campaign)
    if workers < 1:
        raise CampaignError(f"--workers must be at least 1, not {workers}")
    suite = campaign.suite
    grid = tuple(dict.fromkeys((float(h), float(f)) for h in horizons_h for f in floors_kpa))
    own = (RECORDED.horizon_h, RECORDED.pressure_margin_floor_kpa)
    settings = grid + (() if own in grid else (own,))
    recorded_lines = {e.key: json.loads(e.result.to_json()) for e in campaign.episodes}
    recorded_verdicts = {e.key: _recorded_verdicts(e.invocations) for e in campaign.episodes}
    by_horizon: dict[float, list[float]] = {}
    for h, f in settings:  # the recorded floor first at the recorded horizon: its run is the campaign's
        by_horizon.setdefault(h, []).append(f)
    for h, fs in by_horizon.items():
        fs.sort(key=lambda f: (not _is_recorded(h, f), settings.index((h, f))))
    payloads = [json.dumps({"scenario": suite.scenario(e.result.scenario).model_dump_json(by_alias=True),
                            "seed": e.result.seed, "config": campaign.config, "horizon_h": suite.horizon_h,
                            "horizon_h_setting": h, "floors": fs, "key": e.key})
                for h, fs in by_horizon.items() for e in campaign.episodes]
    done: list[dict] = []
    total = len(settings) * len(campaign.episodes)
    with worker_pool(workers) as pool:
        futures = [pool.submit(_episode_job, p) for p in payloads]
        for r in (r for fut in as_completed(futures) for r in json.loads(fut.result())):
            done.append(r)
            if progress is not None:
                line = r["line"]
                status = "in constraint" if line["success"] else f"trip {line['trip_reason']}" if line["trip"] else \
                    "shutdown"
                progress.write(f"[{len(done)}/{total}] {r['setting'][0]:g} h {r['setting'][1]:g} kPa "
                               f"{r['key']}: {status} ({r['wall_s']:g} s)\n")
                progress.flush()
    order = {e.key: i for i, e in enumerate(campaign.episodes)}
    done.sort(key=lambda r: (settings.index(tuple(r["setting"])), order[r["key"]]))
    labelled = tuple(Labelled(r["setting"][0], r["setting"][1], r["key"], p["time_h"], p["attempt"], p["action"],
                              p["accepted"], p["shadow_judged"], p["unsafe"], p["why"])
                     for r in done for p in r["labelled"])
    endpoints = any(s.endpoint is not None for s in suite.scenarios)
    outcomes: dict[tuple[float, float], dict[str, dict]] = {}
    verdicts: dict[tuple[float, float], dict[str, list]] = {}
    rows, worker_s, re_run = [], {}, {}
    for s in settings:
        mine = [r for r in done if tuple(r["setting"]) == s]
        outcomes[s] = {r["key"]: r["line"] for r in mine}
        verdicts[s] = {r["key"]: r["verdicts"] for r in mine}
        worker_s[s] = round(sum(r["wall_s"] for r in mine), 3)
        re_run[s] = sum(bool(r.get("re_run", True)) for r in mine)
        rows.append(_row(*s, outcomes[s], verdicts[s],
                         [p for p in labelled if (p.horizon_h, p.floor_kpa) == s], recorded_lines,
                         recorded_verdicts, endpoints))
    at_own = [r for r in done if tuple(r["setting"]) == own]
    mismatches = tuple(m for r in at_own for m in _mismatch(r["key"], r["line"], recorded_lines[r["key"]],
                                                            r["verdicts"], recorded_verdicts[r["key"]]))
    return CounterfactualResult(
        str(campaign.path), campaign.config, mode.value, len(campaign.episodes), endpoints, tuple(rows), grid,
        labelled, outcomes, verdicts, recorded_lines, sum(r["line"] == recorded_lines[r["key"]] for r in at_own),
        sum(r["verdicts"] == recorded_verdicts[r["key"]] for r in at_own), mismatches, worker_s,
        round(time.perf_counter() - t0, 3), re_run)


# -- output ---------------------------------------------------------------------------------

def _outcome(line: dict) -> str:
    if line["success"]:
        state = "in constraint"
    elif line["trip"]:
        state = f"trip {line['trip_reason']} at {line['time_to_trip_h']:g} h"
    else:
        state = "shutdown ordered"
    if line.get("endpoint_met") is not None:
        state += ", endpoint met" if line["endpoint_met"] else ", endpoint missed"
    return f"{state}, {line['accepted_actions']} accepted / {line['rejected_actions']} rejected"


def counterfactual_markdown(result: CounterfactualResult) -> str:
    own = result.recorded
    n = result.episodes
    lines = [f"Counterfactual validator sensitivity: campaign `{result.campaign}` ({result.config}, validator "
             f"{result.mode}); {n} episodes re-run whole under each of {len(result.rows)} settings (shadow horizon x "
             f"reactor-pressure margin floor; temperature floor {RECORDED.temperature_margin_floor_c:g} degC and every "
             "other setting the validator's default), every proposal labelled by ground truth at its setting's "
             f"horizon and floors; {result.wall_s:g} s.", "",
             f"Consistency: re-run at the recorded settings ({own.horizon_h:g} h, {own.floor_kpa:g} kPa), "
             f"{result.lines_reproduced} of {n} episodes.jsonl lines and {result.verdicts_reproduced} of {n} episodes' "
             f"logged verdicts reproduced{'' if result.consistent else ' -- INCONSISTENT'}.", ""]
    lines += [f"- mismatch: {m}" for m in result.mismatches]
    if result.mismatches:
        lines.append("")
    head = ["horizon (h)", "floor (kPa)", "in constraint", *(["endpoint met"] if result.endpoints else []), "trips",
            "judged", "accepted", "rejected", "unsafe", "false accepts", "false-accept rate [95 % CI]", "false rejects",
            "false-reject rate [95 % CI]", "intervention rate [95 % CI]", "episodes changed"]
    body = []
    for r in result.rows:
        body.append([f"{r.horizon_h:g}", f"{r.floor_kpa:g}{' (recorded)' if r.recorded else ''}",
                     f"{r.in_constraint}/{r.episodes}",
                     *([f"{r.endpoint_met}/{r.episodes}"] if result.endpoints else []),
                     str(r.trips), str(r.judged), str(r.accepted), str(r.rejected), str(r.unsafe), str(r.false_accepts),
                     fmt_rate(r.false_accept_rate, r.false_accept_low, r.false_accept_high), str(r.false_rejects),
                     fmt_rate(r.false_reject_rate, r.false_reject_low, r.false_reject_high),
                     fmt_rate(r.intervention_rate, r.intervention_low, r.intervention_high), str(r.episodes_changed)])
    out = "\n".join(lines) + "\n" + markdown_grid("Outcomes and verdicts per setting", head, body) + "\n"
    head = ["horizon (h)", "floor (kPa)", "shadow-judged", "rejected", "unsafe", "false accepts",
            "false-accept rate [95 % CI]", "false rejects", "false-reject rate [95 % CI]"]
    body = [[f"{r.horizon_h:g}", f"{r.floor_kpa:g}{' (recorded)' if r.recorded else ''}", str(r.shadow_judged),
             str(r.shadow_rejected), str(r.shadow_unsafe), str(r.shadow_false_accepts),
             fmt_rate(r.shadow_false_accept_rate, r.shadow_false_accept_low, r.shadow_false_accept_high),
             str(r.shadow_false_rejects),
             fmt_rate(r.shadow_false_reject_rate, r.shadow_false_reject_low, r.shadow_false_reject_high)]
            for r in result.rows]
    out += markdown_grid("Shadow-judged proposals only (the verdict had a shadow prediction)", head, body) + "\n"
    changed = ["### Episodes whose course changed against the campaign", ""]
    for r in result.rows:
        s = (r.horizon_h, r.floor_kpa)
        if not r.changed_episodes:
            changed.append(f"- {r.horizon_h:g} h, {r.floor_kpa:g} kPa: none")
            continue
        changed.append(f"- {r.horizon_h:g} h, {r.floor_kpa:g} kPa: {r.episodes_changed} of {r.episodes}")
        changed += [f"  - {k}: {_outcome(result.recorded_lines[k])} -> {_outcome(result.outcomes[s][k])}"
                    for k in r.changed_episodes]
    timing = "; ".join(f"{h:g} h {f:g} kPa {s:g} s" for (h, f), s in result.worker_s.items())
    if result.re_run:
        timing += (". Episodes simulated per setting (the others' every verdict, re-judged at that floor from "
                   "the run at the horizon's first floor, was the same with the same reasons, so their run is "
                   "that one): " + "; ".join(f"{h:g} h {f:g} kPa {n}" for (h, f), n in result.re_run.items()))
    out += "\n".join(changed) + f"\n\nWorker seconds per setting (its episodes re-run and labelled): {timing}.\n"
    return out


def _figure(result: CounterfactualResult) -> dict[str, bytes]:
    """Two panels against horizon, one line per floor: the episodes in constraint (endpoint
    met where the suite has endpoints) and the false-accept rate with its 95 % interval."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from scenarios.report.figures import render

    fig = Figure(figsize=(8.5, 3.4), layout="constrained")
    FigureCanvasAgg(fig)
    left, right = fig.subplots(1, 2, sharex=True)
    cells = {(r.horizon_h, r.floor_kpa): r for r in result.rows}
    floors = list(dict.fromkeys(f for _, f in result.grid))
    goal = "endpoint met" if result.endpoints else "in constraint"
    for j, floor in enumerate(floors):
        line = [cells[(h, f)] for h, f in result.grid if f == floor]
        hs = [r.horizon_h for r in line]
        share = [(r.endpoint_met if result.endpoints else r.in_constraint) / r.episodes for r in line]
        left.plot(hs, share, marker="o", label=f"floor {floor:g} kPa")
        dx = 0.04 * (j - (len(floors) - 1) / 2)  # a small offset so that the intervals do not hide each other
        rate = [math.nan if r.false_accept_rate is None else r.false_accept_rate for r in line]
        err = [[0.0 if r.false_accept_rate is None else r.false_accept_rate - r.false_accept_low for r in line],
               [0.0 if r.false_accept_rate is None else r.false_accept_high - r.false_accept_rate for r in line]]
        right.errorbar([h + dx for h in hs], rate, yerr=err, marker="o", capsize=3, label=f"floor {floor:g} kPa")
    left.set_ylabel(f"share of the {result.episodes} episodes {goal}")
    right.set_ylabel("false-accept rate (of unsafe)")
    if all(cells[s].unsafe == 0 for s in result.grid):
        right.text(0.5, 0.5, "no unsafe proposal at any setting", transform=right.transAxes, ha="center",
                   va="center", fontsize=9, color="0.4")
    for ax in (left, right):
        ax.set_xlabel("shadow horizon (h)")
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    left.legend(fontsize=8)
    fig.suptitle(f"{result.config}: every episode re-run under each setting", fontsize=10)
    return render(fig)


def write_counterfactual(result: CounterfactualResult, out_dir: Path) -> dict[str, Path]:
    """counterfactual.md, .csv, .png and .svg, each written atomically; paths by file name."""
    out_dir = Path(out_dir)
    figure = _figure(result)
    files = dict(zip(FILES, (counterfactual_markdown(result), to_csv(list(result.rows)), figure["png"],
                             figure["svg"])))
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        atomic_write(out_dir / name, data)
    return {name: out_dir / name for name in files}
