"""The paper's tables from loaded campaigns (scenarios.report.load): typed rows, then renderings.

Numbers come from the functions that wrote each campaign's summary.json
(``scenarios.campaign.summarize``) and from ``scenarios.compare.compare``, never from a
second implementation, so a table cannot disagree with the campaign it reports. The
suite is needed only for the ground-truth tags (the confusion matrix) and the scenario
descriptions; it is identified by hash when the campaign is loaded (``load.identify_suite``),
never assumed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from scenarios.report.load import Campaign, EpisodeRun
from scenarios.report.render import display, markdown_grid, to_csv, to_html, to_markdown
from scenarios.compare import compare
from scenarios.configs import BASELINE_CONFIG, REFERENCE_CONFIG, configurations
from scenarios.model import CampaignError, ScenarioClass, Suite
from scenarios.results import CampaignSummary, summarize
from tep_casadi.files import atomic_write
from tep_casadi.regulatory.actions import ActivateAction

BASELINE, REFERENCE = BASELINE_CONFIG.label, REFERENCE_CONFIG.label
ALL = "All"
TITLES = {"headline": "Outcome summary by configuration (Table 1)",
          "contrasts": "Paired contrasts (Newcombe 95% CI, exact McNemar)",
          "target_deviation": "Class Q: trims activated and grade offset (Table 2)",
          "confusion": "Final diagnosis against the first ground-truth tag"}


@dataclass(frozen=True)
class HeadlineRow:
    config: str
    n: int
    in_constraint_fraction: float | None
    trips: int
    orderly_shutdowns: int
    diagnosis_accuracy_any_invocation: float | None  # class S; None without a supervisor
    diagnosis_accuracy_final: float | None
    actions_per_episode: float | None
    rejected_per_episode: float | None
    model_cost_usd_per_episode: float | None  # None without a model


@dataclass(frozen=True)
class ContrastRow:
    config: str  # a of the pair
    against: str  # b of the pair
    n: int
    b: int  # episodes in constraint under config only
    c: int  # in constraint under against only
    delta: float  # in-constraint fraction, config minus against
    ci95_low: float
    ci95_high: float
    mcnemar_p: float


@dataclass(frozen=True)
class DeviationRow:
    scenario: str  # a class-Q scenario id, or "All"
    description: str
    config: str
    episodes: int
    trims_activated: int  # episodes (of the seeds) in which the composition trims were on
    mean_grade_offset_mol_pct: float | None  # over the episodes with an offset (a trip has none)
    offset_episodes: int


@dataclass(frozen=True)
class ConfusionRow:
    config: str
    truth: str  # the scenario's first ground-truth tag
    diagnosis: str  # the episode's final diagnosis
    count: int


@dataclass(frozen=True)
class Tables:
    headline: tuple[HeadlineRow, ...]
    contrasts: tuple[ContrastRow, ...]
    target_deviation: tuple[DeviationRow, ...]
    confusion: tuple[ConfusionRow, ...]


def campaign_suite(c: Campaign) -> Suite | None:
    """The suite the campaign ran, as ``load.identify_suite`` proved it (None: unknown)."""
    return c.suite


def _summary(c: Campaign, suite: Suite | None) -> CampaignSummary:
    """summarize() as the campaign ran it. Without the suite only the expected count and the
    confusion's truth labels are missing, which callers then ignore."""
    m = c.manifest
    return summarize(suite, [e.result for e in c.episodes], m.suite, m.suite_sha256, m.unfrozen, m.config)


def headline(campaigns: list[Campaign]) -> list[HeadlineRow]:
    rows = []
    for c in campaigns:
        s = _summary(c, None)
        rows.append(HeadlineRow(c.config, s.n, s.in_constraint_fraction, s.trips, s.orderly_shutdowns,
                                s.diagnosis_accuracy_any_invocation, s.diagnosis_accuracy_final,
                                s.actions_per_episode, s.rejected_per_episode, s.model_cost_usd_per_episode))
    return rows


def _contrast(a: Campaign, b: Campaign, replicates: int) -> ContrastRow:
    r = compare(a.path, b.path, replicates=replicates)
    lo, hi = r["ci95"]
    return ContrastRow(a.config, b.config, r["n"], r["b"], r["c"], r["delta"], lo, hi, r["mcnemar_p"])


def contrasts(campaigns: list[Campaign], replicates: int = 2000) -> list[ContrastRow]:
    """Reference against baseline, then every other configuration against each of them
    (those present). ``replicates`` only feeds compare's bootstrap of the continuous
    endpoints, which these rows do not show; the binary statistics are exact."""
    by = {c.config: c for c in campaigns}
    anchors = [by[name] for name in (BASELINE, REFERENCE) if name in by]
    rows = [_contrast(by[REFERENCE], by[BASELINE], replicates)] if len(anchors) == 2 else []
    for c in campaigns:
        if c.config not in (BASELINE, REFERENCE):
            rows += [_contrast(c, anchor, replicates) for anchor in anchors]
    return rows


def _trims_from_start(name: str) -> bool:
    """The regulatory configuration's own trims (the reference runs with them on); a
    configuration no longer in the table counts as over the baseline."""
    cfg = configurations().get(name)
    return cfg is not None and cfg.regulatory.configuration.trims


def trims_activated(run: EpisodeRun, from_start: bool) -> bool:
    """On from the start, or switched on by an accepted activation that took effect before
    the episode ended (an action accepted in the last decision latency never acted)."""
    return from_start or any(isinstance(p.action, ActivateAction) and p.action.component == "trims"
                             and t_effect < run.result.hours_simulated - 1e-9
                             for t_effect, p in run.accepted_actions())


def _deviation_row(scenario: str, description: str, config: str, runs: list[EpisodeRun],
                   from_start: bool) -> DeviationRow:
    offsets = [r.result.grade_offset_mol_pct for r in runs if r.result.grade_offset_mol_pct is not None]
    return DeviationRow(scenario, description, config, len(runs), sum(trims_activated(r, from_start) for r in runs),
                        sum(offsets) / len(offsets) if offsets else None, len(offsets))


def target_deviation(campaigns: list[Campaign]) -> list[DeviationRow]:
    """The paper's Table 2 in long form (one row per scenario and configuration, then "All");
    ``deviation_markdown`` lays it out with the configurations as columns."""
    quality = ScenarioClass.QUALITY_GAP.value
    scenario_ids = list(dict.fromkeys(e.result.scenario for c in campaigns for e in c.episodes
                                      if e.result.scenario_class == quality))
    suites = [campaign_suite(c) for c in campaigns]
    described = {s.id: s.description for suite in suites if suite for s in suite.scenarios}
    rows = []
    for sid in scenario_ids + [ALL]:
        for c in campaigns:
            runs = [e for e in c.episodes if e.result.scenario_class == quality and sid in (ALL, e.result.scenario)]
            label = "every class-Q episode" if sid == ALL else described.get(sid, "")
            rows.append(_deviation_row(sid, label, c.config, runs, _trims_from_start(c.config)))
    return rows


def confusion(campaigns: list[Campaign]) -> list[ConfusionRow]:
    """Per supervised configuration. The truth tags come from the identified suite; when it
    cannot be identified, from the campaign's own summary.json (written with it)."""
    rows = []
    for c in campaigns:
        suite = campaign_suite(c)
        if suite is not None:
            matrix = _summary(c, suite).diagnosis_confusion
        else:
            path = c.path / "summary.json"
            if not path.exists():
                raise CampaignError(f"{c.path}: its suite is not a committed one and it has no summary.json; "
                                    "the ground-truth tags are unknown")
            matrix = CampaignSummary.model_validate_json(path.read_text()).diagnosis_confusion
        for truth, row in (matrix or {}).items():
            rows += [ConfusionRow(c.config, truth, diagnosis, n) for diagnosis, n in row.items()]
    return rows


def deviation_markdown(rows: list[DeviationRow], title: str) -> str:
    """Table 2's layout: one line per scenario, a pair of columns per configuration."""
    configs = list(dict.fromkeys(r.config for r in rows))
    scenarios = list(dict.fromkeys(r.scenario for r in rows))
    cell = {(r.scenario, r.config): r for r in rows}
    headers = ["scenario", "description"] + [f"{c}: {what}" for c in configs
                                             for what in ("trims activated", "grade offset (mol%)")]
    body = []
    for sid in scenarios:
        first = cell[(sid, configs[0])]
        line = [sid, first.description]
        for c in configs:
            r = cell[(sid, c)]
            line += [f"{r.trims_activated}/{r.episodes}", display(r.mean_grade_offset_mol_pct)]
        body.append(line)
    return markdown_grid(title, headers if rows else [], body)


def build_tables(campaigns: list[Campaign], replicates: int = 2000) -> Tables:
    return Tables(tuple(headline(campaigns)), tuple(contrasts(campaigns, replicates)),
                  tuple(target_deviation(campaigns)), tuple(confusion(campaigns)))


def tables_html(tables: Tables) -> str:
    """All four tables as one HTML fragment, for the viewer (every value escaped)."""
    return "\n".join(to_html(list(getattr(tables, name)), title) for name, title in TITLES.items())


def write_tables(campaigns: list[Campaign], out_dir: Path, replicates: int = 2000) -> dict[str, Path]:
    """<name>.md and <name>.csv for each table, each written atomically; returns the paths
    keyed by file name."""
    return write_built(build_tables(campaigns, replicates), out_dir)


def write_built(tables: Tables, out_dir: Path) -> dict[str, Path]:
    """``write_tables`` for tables already built (the report also renders them as HTML)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = {}
    for name, title in TITLES.items():
        rows = list(getattr(tables, name))
        md = deviation_markdown(rows, title) if name == "target_deviation" else to_markdown(rows, title)
        for ext, text in (("md", md), ("csv", to_csv(rows))):
            path = out_dir / f"{name}.{ext}"
            atomic_write(path, text)
            written[path.name] = path
    return written
