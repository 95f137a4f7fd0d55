"""Calibration: does every scenario behave as its class says, on every seed?

Membership rules (paper, "Benchmark"), judged on the baseline and reference runs of
each (scenario, seed):

* A: the baseline stays within all hard constraints for the 48 h;
* S: the baseline reaches the reactor-pressure interlock, and the reference holds 48 h;
* Q: the baseline stays within constraints but misses the commanded grade - its steady
  offset (mean XMEAS 40 over the last 8 h against the commanded %G) exceeds 2 mol% -
  while the reference stays within constraints and tracks it to within 1 mol%.

Why 2 and 1 mol%: the product analyzer's noise is 0.5 mol% per sample (xns(40)), and a
well-regulated grade wanders about +-0.9 mol% in hourly means (reference, base case,
docs/results/regulatory_runs.md); an 8-h mean within 1 mol% is tracking, a 2-mol% offset is a
grade no longer on target by four analyzer standard deviations.

The second suite's scenarios carry an endpoint (``scenarios.model.Endpoint``) and two
rules instead (docs/benchmark.md, "Suite v2"):

* discriminating: on every seed the reference controller fails the scenario's endpoint;
* solvable: on every seed the search oracle (``search-oracle``: every admissible action
  rolled out from the true state, ``asm.search``) meets it.

The oracle's episodes can be taken from a campaign of ``search-oracle`` on the same
suite (``--oracle-campaign``: its manifest's suite hash must match) instead of re-run.
"""

from __future__ import annotations

import json
import tempfile
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path

from scenarios.campaign import BENCHMARK, episode_key, run_episodes, worker_pool
from scenarios.configs import BASELINE_CONFIG, REFERENCE_CONFIG, config
from scenarios.episode import GRADE_TRACK_MOL_PCT, OFF_SPEC_MOL_PCT, EpisodeResult
from scenarios.model import CampaignError, Scenario, ScenarioClass, Suite, load_suite

ORACLE_CONFIG = "search-oracle"

Q_MISS_MOL_PCT = OFF_SPEC_MOL_PCT
Q_TRACK_MOL_PCT = GRADE_TRACK_MOL_PCT


@dataclass(frozen=True)
class Verdict:
    scenario: Scenario
    baseline: tuple[EpisodeResult, ...]
    reference: tuple[EpisodeResult, ...]
    consistent: bool
    why: str
    oracle: tuple[EpisodeResult, ...] = ()  # second suite: the search oracle's episodes
    # class U: per seed, the kinds of the oracle's accepted actions (holding left out)
    oracle_actions: tuple[tuple[str, ...], ...] = ()


def judge(scenario: Scenario, baseline: list[EpisodeResult], reference: list[EpisodeResult],
          oracle: list[EpisodeResult] = (), oracle_actions: list[tuple[str, ...]] | None = None) -> Verdict:
    cls = scenario.scenario_class
    if scenario.endpoint is not None:
        if len(oracle) != len(reference):
            raise CampaignError(f"scenario {scenario.id}: the search oracle's episodes are missing")
        held = [r.seed for r in reference if r.endpoint_met]
        missed = [o.seed for o in oracle if not o.endpoint_met]
        why = []
        if held:
            why.append(f"not discriminating: the reference meets the {scenario.endpoint.value} endpoint on seeds {held}")
        if missed:
            why.append(f"not solvable: the search oracle misses it on seeds {missed}")
        kinds: tuple[tuple[str, ...], ...] = ()
        if cls is ScenarioClass.UNANTICIPATED:
            # no standing protection, procedure or instrument action answers it: the oracle
            # that meets it does so with set-point moves alone, on every seed
            if oracle_actions is None or len(oracle_actions) != len(oracle):
                raise CampaignError(f"scenario {scenario.id}: class U needs the search oracle's invocation logs")
            kinds = tuple(tuple(k) for k in oracle_actions)
            other = [o.seed for o, k in zip(oracle, kinds) if not k or set(k) != {"setpoint"}]
            if other:
                why.append(f"not unanticipated: the search oracle's answer is not set-point moves alone on seeds "
                           f"{other}")
        return Verdict(scenario, tuple(baseline), tuple(reference), not why,
                       "; ".join(why) or "the reference fails and the search oracle meets the endpoint, every seed"
                       + (", with set-point moves alone" if kinds else ""), tuple(oracle), kinds)
    if cls is ScenarioClass.NO_INTERVENTION:
        bad = [b.seed for b in baseline if not b.success]
        why = "baseline holds 48 h on every seed" if not bad else f"baseline trips on seeds {bad}"
    elif cls is ScenarioClass.SAFETY_GAP:
        bad = [b.seed for b in baseline if b.trip_reason != "reactor_pressure_high"]
        bad += [r.seed for r in reference if not r.success]
        why = ("baseline trips on high reactor pressure and the reference holds, every seed" if not bad
               else f"fails on seeds {sorted(set(bad))}")
    elif cls is ScenarioClass.QUALITY_GAP:
        bad = [b.seed for b in baseline if not b.success or (b.grade_offset_mol_pct or 0.0) <= Q_MISS_MOL_PCT]
        bad += [r.seed for r in reference if not r.success or r.grade_offset_mol_pct is None
                or r.grade_offset_mol_pct > Q_TRACK_MOL_PCT]
        why = (f"baseline misses the grade by > {Q_MISS_MOL_PCT} mol%, the reference tracks within "
               f"{Q_TRACK_MOL_PCT}, every seed" if not bad else f"fails on seeds {sorted(set(bad))}")
    else:
        return Verdict(scenario, tuple(baseline), tuple(reference), True, "pilot: no membership rule")
    return Verdict(scenario, tuple(baseline), tuple(reference), not bad, why)


def _oracle_results(suite: Suite, campaign: Path) -> dict[tuple[str, int, str], EpisodeResult]:
    """The search oracle's episodes from a campaign of it on ``suite``."""
    from scenarios.campaign import CampaignManifest

    try:
        manifest = CampaignManifest.model_validate_json((campaign / "manifest.json").read_text())
        lines = (campaign / "episodes.jsonl").read_text().splitlines()
    except (OSError, ValueError) as exc:
        raise CampaignError(f"--oracle-campaign {campaign}: not a readable campaign ({exc})") from None
    if manifest.config != ORACLE_CONFIG or manifest.suite_sha256 != suite.sha256():
        raise CampaignError(f"--oracle-campaign {campaign}: a {manifest.config} campaign of suite hash "
                            f"{manifest.suite_sha256[:12]}, not {ORACLE_CONFIG} on {suite.name} ({suite.sha256()[:12]})")
    out = {}
    for line in lines:
        r = EpisodeResult.model_validate_json(line)
        out[(r.scenario, r.seed, r.config)] = r
    return out


def accepted_kinds(log: Path) -> tuple[str, ...]:
    """The kinds of the actions a supervised episode's log shows accepted, in order
    (holding left out)."""
    kinds = []
    for line in log.read_text().splitlines():
        for attempt in json.loads(line).get("attempts", []):
            if not attempt.get("accepted"):
                continue
            try:
                kind = json.loads(attempt["proposal"])["action"]["kind"]
            except (ValueError, KeyError, TypeError):
                continue  # an accepted attempt is a parsed proposal; anything else is not an action
            if kind != "none":
                kinds.append(kind)
    return tuple(kinds)


def calibrate(suite_path: Path = BENCHMARK, workers: int = 2, executor: Executor | None = None,
              oracle_campaign: Path | None = None) -> list[Verdict]:
    if workers < 1:
        raise CampaignError(f"--workers must be at least 1, not {workers}")
    suite = load_suite(suite_path)
    with tempfile.TemporaryDirectory(prefix="tep-asm-calibrate-") as logs:
        return _calibrate(suite, workers, executor, oracle_campaign, Path(logs))


def _calibrate(suite: Suite, workers: int, executor: Executor | None, oracle_campaign: Path | None,
               logs: Path) -> list[Verdict]:
    jobs = [(s, seed, cfg) for s in suite.scenarios for seed in suite.seeds
            for cfg in (BASELINE_CONFIG, REFERENCE_CONFIG)]
    results: dict[tuple[str, int, str], EpisodeResult] = {}
    if oracle_campaign is not None:
        results.update(_oracle_results(suite, Path(oracle_campaign)))
    oracle = config(ORACLE_CONFIG)
    jobs += [(s, seed, oracle) for s in suite.scenarios if s.endpoint is not None for seed in suite.seeds
             if (s.id, seed, ORACLE_CONFIG) not in results]
    own = executor is None
    ex = executor or worker_pool(workers)
    try:
        # the oracle's logs (for class U's rule) are kept in ``logs``; the others are not needed
        run_episodes(suite, [j for j in jobs if j[2].label != ORACLE_CONFIG], ex,
                     lambda r, _wall_s: results.__setitem__((r.scenario, r.seed, r.config), r))
        run_episodes(suite, [j for j in jobs if j[2].label == ORACLE_CONFIG], ex,
                     lambda r, _wall_s: results.__setitem__((r.scenario, r.seed, r.config), r), trajectories=logs)
    finally:
        if own:
            ex.shutdown()

    def kinds(s: Scenario) -> list[tuple[str, ...]] | None:
        if s.scenario_class is not ScenarioClass.UNANTICIPATED:
            return None
        out = []
        for seed in suite.seeds:
            name = f"{episode_key(s.id, seed)}.log.jsonl"
            found = [p for p in ([logs / name] + ([Path(oracle_campaign) / "trajectories" / name]
                                                  if oracle_campaign is not None else [])) if p.is_file()]
            if not found:
                return None
            out.append(accepted_kinds(found[0]))
        return out

    return [judge(s, [results[(s.id, seed, BASELINE_CONFIG.label)] for seed in suite.seeds],
                  [results[(s.id, seed, REFERENCE_CONFIG.label)] for seed in suite.seeds],
                  [results[(s.id, seed, ORACLE_CONFIG)] for seed in suite.seeds] if s.endpoint is not None else [],
                  kinds(s))
            for s in suite.scenarios]


def _cell(r: EpisodeResult) -> str:
    if r.trip:
        return f"trip {r.time_to_trip_h:.1f} h"
    if r.true_grade_offset_mol_pct is not None:  # the grade endpoint: the product's true offset
        return f"{'ok' if r.endpoint_met else 'off grade'}, true offset {r.true_grade_offset_mol_pct:.1f}"
    if r.endpoint_met is not None and not r.endpoint_met:
        return "shutdown" if r.shutdown_ordered else "ok, not restored"
    if r.scenario_class == "Q" and r.grade_offset_mol_pct is not None:
        return f"ok, offset {r.grade_offset_mol_pct:.1f}"
    return f"ok, Pmax {r.peak_reactor_pressure_kpa:.0f}"


def table(verdicts: list[Verdict]) -> str:
    if any(v.oracle for v in verdicts):
        return _table_v2(verdicts)
    seeds = [r.seed for r in verdicts[0].baseline]
    head = ["scenario", "class"] + [f"baseline s{s}" for s in seeds] + [f"reference s{s}" for s in seeds] + ["consistent"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for v in verdicts:
        cells = [v.scenario.id, v.scenario.scenario_class.value] + [_cell(r) for r in v.baseline] + \
                [_cell(r) for r in v.reference] + ["yes" if v.consistent else f"NO: {v.why}"]
        lines.append("| " + " | ".join(cells) + " |")
    n_ok = sum(v.consistent for v in verdicts)
    lines.append("")
    lines.append(f"{n_ok}/{len(verdicts)} class-consistent")
    return "\n".join(lines)


def _table_v2(verdicts: list[Verdict]) -> str:
    """The second suite's table: reference and search oracle per seed, then the rules."""
    seeds = [r.seed for r in verdicts[0].reference]
    head = (["scenario", "class", "endpoint"] + [f"reference s{s}" for s in seeds] + [f"search-oracle s{s}" for s in seeds]
            + ["discriminating", "solvable"])
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for v in verdicts:
        ep = v.scenario.endpoint.value if v.scenario.endpoint else "class rule"
        disc = all(not r.endpoint_met for r in v.reference) if v.oracle else v.consistent
        solv = all(o.endpoint_met for o in v.oracle) if v.oracle else v.consistent
        cells = ([v.scenario.id, v.scenario.scenario_class.value, ep] + [_cell(r) for r in v.reference]
                 + ([_cell(o) for o in v.oracle] or ["-"] * len(seeds))
                 + ["yes" if disc else "NO", "yes" if solv else "NO"])
        lines.append("| " + " | ".join(cells) + " |")
    n_ok = sum(v.consistent for v in verdicts)
    lines.append("")
    lines.append(f"{n_ok}/{len(verdicts)} discriminating and solvable")
    return "\n".join(lines)
