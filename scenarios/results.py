"""A campaign's statistics (``summary.json``) and the paper's Table 1 row, typed.

One ``CampaignSummary`` per campaign, computed from its episodes alone, so a report or a
test can recompute it from ``episodes.jsonl`` and get the same object.
"""

from __future__ import annotations

import json

from pydantic import BaseModel, ConfigDict

from scenarios.episode import EpisodeResult, met
from scenarios.model import ScenarioClass, Suite


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", protected_namespaces=())


class ClassCounts(_Frozen):
    n: int
    in_constraint: int
    in_constraint_fraction: float | None
    trips: int


class CampaignSummary(_Frozen):
    """In-constraint fractions, trips and secondary endpoints; for supervised
    configurations the diagnosis scoring and action counts; for model configurations
    usage and cost per episode."""

    suite: str
    suite_sha256: str
    unfrozen: bool
    config: str
    n: int
    expected: int
    in_constraint: int
    in_constraint_fraction: float | None
    trips: int
    orderly_shutdowns: int
    trip_reasons: dict[str, int]
    mean_time_to_trip_h: float | None
    by_class: dict[str, ClassCounts]
    mean_grade_offset_class_q_mol_pct: float | None
    mean_operating_cost_usd_per_h: float
    # supervised configurations (paper, "Diagnosis and its scoring"); None otherwise
    diagnosis_accuracy_any_invocation: float | None
    diagnosis_accuracy_final: float | None
    diagnosis_correct_class_s: str | None = None  # "k/n" over the class-S episodes
    diagnosis_confusion: dict[str, dict[str, int]] | None
    actions_per_episode: float | None
    rejected_per_episode: float | None
    # model configurations; None otherwise
    model_cost_usd_per_episode: float | None
    model_cost_usd_campaign: float | None
    provider_cost_usd_campaign: float | None
    model_calls_per_episode: float | None
    model_input_tokens_per_episode: float | None
    model_output_tokens_per_episode: float | None
    supervisor_faults: int
    # second-suite campaigns (scenarios with an endpoint); None otherwise and then not written
    endpoint_met: int | None = None
    endpoint_met_fraction: float | None = None
    restored: str | None = None  # "k/n" over the restoration scenarios' episodes
    lost_production_m3_per_episode: float | None = None
    diagnosis_accuracy_any_all: float | None = None  # any invocation correct, over every scored episode

    def to_json(self) -> str:
        """summary.json: the "k/n" count only where there is scoring, the second suite's
        fields only for its campaigns."""
        skip = {"diagnosis_correct_class_s"} if self.diagnosis_correct_class_s is None else set()
        skip |= {k for k in LATER_SUMMARY_FIELDS if getattr(self, k) is None}
        return json.dumps(self.model_dump(mode="json", exclude=skip), indent=2)


LATER_SUMMARY_FIELDS = ("endpoint_met", "endpoint_met_fraction", "restored", "lost_production_m3_per_episode",
                        "diagnosis_accuracy_any_all")


def _fraction(rows: list[EpisodeResult]) -> float | None:
    return None if not rows else round(sum(r.success for r in rows) / len(rows), 4)


def summarize(suite: Suite | None, episodes: list[EpisodeResult], suite_name: str, suite_sha256: str,
              unfrozen: bool, config: str) -> CampaignSummary:
    """The summary of ``episodes`` (a campaign of ``config`` on ``suite``). Without the
    suite (a report of a campaign whose suite is not at hand) the expected count is 0 and
    the confusion's truth is "unknown"."""
    by_class = {}
    present = {e.scenario_class for e in episodes}
    for cls in ScenarioClass:  # the first suite's three always, any other class where it has episodes
        if cls.value not in present and cls not in (ScenarioClass.NO_INTERVENTION, ScenarioClass.SAFETY_GAP,
                                                    ScenarioClass.QUALITY_GAP):
            continue
        rows = [e for e in episodes if e.scenario_class == cls.value]
        by_class[cls.value] = ClassCounts(n=len(rows), in_constraint=sum(r.success for r in rows),
                                          in_constraint_fraction=_fraction(rows), trips=sum(r.trip for r in rows))
    trips = [e for e in episodes if e.trip]
    offsets = [e.grade_offset_mol_pct for e in episodes if e.scenario_class == "Q" and e.grade_offset_mol_pct is not None]
    return CampaignSummary(
        suite=suite_name, suite_sha256=suite_sha256, unfrozen=unfrozen, config=config, n=len(episodes),
        expected=0 if suite is None else len(suite.scenarios) * len(suite.seeds), in_constraint=sum(e.success for e in episodes),
        in_constraint_fraction=_fraction(episodes), trips=len(trips),
        orderly_shutdowns=sum(e.shutdown_ordered for e in episodes),
        trip_reasons={r: sum(e.trip_reason == r for e in trips) for r in sorted({e.trip_reason for e in trips})},
        mean_time_to_trip_h=None if not trips else round(sum(e.time_to_trip_h for e in trips) / len(trips), 3),
        by_class=by_class,
        mean_grade_offset_class_q_mol_pct=None if not offsets else round(sum(offsets) / len(offsets), 3),
        mean_operating_cost_usd_per_h=round(sum(e.mean_operating_cost_usd_per_h for e in episodes)
                                            / max(1, len(episodes)), 3),
        **_scoring(suite, episodes), **_model_costs(episodes), **_endpoints(episodes),
    )


def _endpoints(episodes: list[EpisodeResult]) -> dict:
    """The second suite's endpoint counts (nothing for a campaign without endpoints)."""
    rows = [e for e in episodes if e.endpoint_met is not None]
    if not rows:
        return {}
    restoring = [e for e in rows if e.scenario_class == ScenarioClass.RESTORATION.value]
    scored = [e for e in rows if e.any_diagnosis_correct is not None]
    return {"endpoint_met": sum(e.endpoint_met for e in rows),
            "endpoint_met_fraction": round(sum(e.endpoint_met for e in rows) / len(rows), 4),
            "restored": f"{sum(e.endpoint_met for e in restoring)}/{len(restoring)}" if restoring else None,
            "lost_production_m3_per_episode": round(sum(e.lost_production_m3 for e in rows) / len(rows), 3),
            "diagnosis_accuracy_any_all": (round(sum(e.any_diagnosis_correct for e in scored) / len(scored), 4)
                                           if scored else None)}


def _model_costs(episodes: list[EpisodeResult]) -> dict:
    """Model cost and usage per episode (None for configurations without a model)."""
    rows = [e for e in episodes if e.model_cost_usd is not None]
    mean = lambda key: None if not rows else round(sum(getattr(e, key) or 0 for e in rows) / len(rows), 6)  # noqa: E731
    provider = [e.provider_cost_usd for e in rows if e.provider_cost_usd is not None]
    return {"model_cost_usd_per_episode": mean("model_cost_usd"),
            "model_cost_usd_campaign": None if not rows else round(sum(e.model_cost_usd for e in rows), 4),
            "provider_cost_usd_campaign": round(sum(provider), 4) if provider else None,
            "model_calls_per_episode": mean("model_calls"),
            "model_input_tokens_per_episode": mean("model_input_tokens"),
            "model_output_tokens_per_episode": mean("model_output_tokens"),
            "supervisor_faults": sum(e.supervisor_faults for e in episodes)}


def _scoring(suite: Suite | None, episodes: list[EpisodeResult]) -> dict:
    """Diagnosis accuracy over the class-S episodes (the paper's "2/15"), a confusion
    matrix of final diagnoses (first ground-truth tag -> diagnosis), action counts."""
    scored = [e for e in episodes if e.any_diagnosis_correct is not None]
    if not scored:
        return {"diagnosis_accuracy_any_invocation": None, "diagnosis_accuracy_final": None,
                "diagnosis_confusion": None, "actions_per_episode": None, "rejected_per_episode": None}
    s_rows = [e for e in scored if e.scenario_class == ScenarioClass.SAFETY_GAP.value]
    truth = {} if suite is None else {sc.id: sc.diagnosis[0].value for sc in suite.scenarios}
    confusion: dict[str, dict[str, int]] = {}
    for e in scored:
        row = confusion.setdefault(truth.get(e.scenario, "unknown"), {})
        row[e.final_diagnosis] = row.get(e.final_diagnosis, 0) + 1
    acc = lambda rows, key: None if not rows else round(sum(getattr(r, key) for r in rows) / len(rows), 4)  # noqa: E731
    return {
        "diagnosis_accuracy_any_invocation": acc(s_rows, "any_diagnosis_correct"),
        "diagnosis_accuracy_final": acc(s_rows, "final_diagnosis_correct"),
        "diagnosis_correct_class_s": f"{sum(e.any_diagnosis_correct for e in s_rows)}/{len(s_rows)}",
        "diagnosis_confusion": {k: dict(sorted(v.items())) for k, v in sorted(confusion.items())},
        "actions_per_episode": round(sum(e.accepted_actions for e in scored) / len(scored), 3),
        "rejected_per_episode": round(sum(e.rejected_actions for e in scored) / len(scored), 3),
    }


def ladder_markdown(summaries: list[CampaignSummary]) -> str:
    """The second suite's ladder: one row per configuration."""
    lines = ["| Configuration | Endpoint met | In constraint | Trips | Restored (R) | Lost production (m3/episode) "
             "| Diagnosis acc. (any inv., all) | Actions/episode |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    dash = lambda v, f="{:.3f}": "--" if v is None else f.format(v)  # noqa: E731
    for s in summaries:
        lines.append(f"| {s.config} | {s.endpoint_met}/{s.n} ({dash(s.endpoint_met_fraction)}) | "
                     f"{s.in_constraint}/{s.n} | {s.trips} | {s.restored or '--'} | "
                     f"{dash(s.lost_production_m3_per_episode, '{:.1f}')} | {dash(s.diagnosis_accuracy_any_all)} | "
                     f"{dash(s.actions_per_episode, '{:.2f}')} |")
    return "\n".join(lines) + "\n"


def table_row_markdown(summaries: list[CampaignSummary]) -> str:
    """The paper's Table 1 layout: one row per configuration."""
    names = {"baseline": "Baseline", "reference": "Reference controller"}
    lines = ["| Configuration | In-constraint | Trips | Diagnosis acc. (any inv.) | Actions/episode | Cost (US$) |",
             "| --- | --- | --- | --- | --- | --- |"]
    dash = lambda v, f="{:.3f}": "--" if v is None else f.format(v)  # noqa: E731
    for s in summaries:
        lines.append(f"| {names.get(s.config, s.config)} | {s.in_constraint_fraction:.3f} | {s.trips} | "
                     f"{dash(s.diagnosis_accuracy_any_invocation)} | {dash(s.actions_per_episode, '{:.2f}')} | "
                     f"{dash(s.model_cost_usd_per_episode, '{:.2f}')} |")
    return "\n".join(lines) + "\n"


class TagOutcome(_Frozen):
    """One faulted tag's row of a suite's outcome table: the scenarios that fault it and,
    per configuration, its episodes that met their endpoint out of those run."""

    tag: str
    scenarios: tuple[str, ...]
    met: dict[str, tuple[int, int]]  # configuration -> (met, episodes)


PROCESS_ONLY = "(process disturbances only)"  # the row of scenarios with no I/O fault


def outcome_by_tag(suite: Suite, campaigns: dict[str, list[EpisodeResult]]) -> list[TagOutcome]:
    """Where each configuration fails, by faulted tag: a scenario that faults two tags
    counts in both rows, so a rung that handles one transmitter well and another badly
    shows it. Rows follow the first appearance of each tag in the suite."""
    tags_of = {s.id: tuple(dict.fromkeys(f.tag for f in s.faults)) or (PROCESS_ONLY,) for s in suite.scenarios}
    order = list(dict.fromkeys(t for s in suite.scenarios for t in tags_of[s.id]))
    rows = []
    for tag in order:
        ids = tuple(s.id for s in suite.scenarios if tag in tags_of[s.id])
        counts = {}
        for name, episodes in campaigns.items():
            mine = [e for e in episodes if e.scenario in ids]
            counts[name] = (sum(met(e) for e in mine), len(mine))
        rows.append(TagOutcome(tag=tag, scenarios=ids, met=counts))
    return rows


def outcome_by_tag_markdown(rows: list[TagOutcome]) -> str:
    names = list(rows[0].met) if rows else []
    lines = ["| faulted tag | scenarios | " + " | ".join(names) + " |", "| --- | --- |" + " --- |" * len(names)]
    for r in rows:
        lines.append(f"| {r.tag} | {', '.join(r.scenarios)} | "
                     + " | ".join(f"{m}/{n}" if n else "--" for m, n in (r.met[c] for c in names)) + " |")
    return "\n".join(lines) + "\n"
