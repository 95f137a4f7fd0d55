"""The report tables against the campaigns they report: the headline and the confusion
recounted here from each campaign's ``episodes.jsonl`` and the suite (not through the
code that wrote summary.json), contrasts = ``tep-asm compare``, renderings that parse
back, Table 2's trims count."""

from __future__ import annotations

import csv
import html
import io
import json
import shutil
from dataclasses import dataclass, fields, replace

import pytest
from report_support import CONFIGS, cli, tiny_campaigns

from scenarios.campaign import SUITE_COPY
from scenarios.model import CampaignError, Suite
from scenarios.report import tables
from scenarios.report.load import load, load_all
from scenarios.report.render import to_csv, to_html, to_markdown
from scenarios.report.tables import (
    build_tables,
    campaign_suite,
    confusion,
    contrasts,
    headline,
    target_deviation,
    trims_activated,
    write_tables,
)

HEADLINE_KEYS = ("n", "in_constraint_fraction", "trips", "orderly_shutdowns", "diagnosis_accuracy_any_invocation",
                 "diagnosis_accuracy_final", "actions_per_episode", "rejected_per_episode", "model_cost_usd_per_episode")


@pytest.fixture(scope="module")
def dirs(tmp_path_factory):
    return tiny_campaigns(tmp_path_factory)


@pytest.fixture(scope="module")
def campaigns(dirs):
    return load_all([dirs[c] for c in CONFIGS])


def _episodes(dirs, config: str) -> list[dict]:
    return [json.loads(line) for line in (dirs[config] / "episodes.jsonl").read_text().splitlines()]


def _recount(eps: list[dict]) -> dict:
    """The headline's numbers from the episode lines alone (the paper's definitions:
    in constraint = no trip and no ordered shutdown; diagnosis accuracy over class S)."""
    n = len(eps)
    scored = [e for e in eps if e["any_diagnosis_correct"] is not None]
    s_rows = [e for e in scored if e["class"] == "S"]
    frac = lambda rows, key: round(sum(bool(r[key]) for r in rows) / len(rows), 4) if rows else None  # noqa: E731
    per = lambda key: round(sum(e[key] for e in scored) / len(scored), 3) if scored else None  # noqa: E731
    costs = [e["model_cost_usd"] for e in eps if e["model_cost_usd"] is not None]
    return {"n": n, "in_constraint_fraction": round(sum(not e["trip"] and not e["shutdown_ordered"] for e in eps) / n, 4),
            "trips": sum(e["trip"] for e in eps), "orderly_shutdowns": sum(e["shutdown_ordered"] for e in eps),
            "diagnosis_accuracy_any_invocation": frac(s_rows, "any_diagnosis_correct"),
            "diagnosis_accuracy_final": frac(s_rows, "final_diagnosis_correct"),
            "actions_per_episode": per("accepted_actions"), "rejected_per_episode": per("rejected_actions"),
            "model_cost_usd_per_episode": round(sum(costs) / len(costs), 6) if costs else None}


def test_headline_recounted_from_episodes_jsonl(campaigns, dirs):
    rows = headline(campaigns)
    assert [r.config for r in rows] == list(CONFIGS)
    for row in rows:
        expected = _recount(_episodes(dirs, row.config))
        assert {key: getattr(row, key) for key in HEADLINE_KEYS} == expected, row.config
    base, ref, scripted = rows
    assert base.diagnosis_accuracy_any_invocation is None and base.model_cost_usd_per_episode is None
    assert scripted.actions_per_episode is not None and scripted.model_cost_usd_per_episode is None
    assert base.trips == 1 and ref.trips == 0  # S1 trips the baseline within 6 h, not the reference


def test_contrasts_equal_the_compare_command(campaigns, dirs):
    rows = contrasts(campaigns, replicates=200)
    assert [(r.config, r.against) for r in rows] == [("reference", "baseline"), ("scripted", "baseline"),
                                                     ("scripted", "reference")]
    printed = json.loads(cli("compare", str(dirs["reference"]), str(dirs["baseline"]), "--json", "--replicates", "200"))
    ref = rows[0]
    assert (ref.n, ref.b, ref.c, ref.delta) == (printed["n"], printed["b"], printed["c"], printed["delta"])
    assert [ref.ci95_low, ref.ci95_high] == printed["ci95"] and ref.mcnemar_p == printed["mcnemar_p"]
    assert ref.b == 1 and ref.c == 0  # S1: the reference holds, the baseline trips


def test_suite_is_identified_by_hash(campaigns):
    for c in campaigns:
        suite = campaign_suite(c)
        assert suite is not None and suite.sha256() == c.manifest.suite_sha256
        assert [s.id for s in suite.scenarios] == ["A1", "S1", "Q1"]  # the benchmark's order


def test_suite_without_its_copy_is_rebuilt_from_the_committed_one_and_a_wrong_copy_is_refused(dirs, tmp_path):
    """A campaign from before ``suite.json`` is matched to the committed benchmark by hash;
    a copy that does not hash to the manifest's suite is an error, never used."""
    old = tmp_path / "old"
    shutil.copytree(dirs["baseline"], old)
    own = Suite.model_validate_json((old / SUITE_COPY).read_text())
    (old / SUITE_COPY).unlink()
    rebuilt = load(old).suite
    assert rebuilt is not None and rebuilt.canonical_json() == own.canonical_json()
    (old / SUITE_COPY).write_text(own.model_copy(update={"horizon_h": own.horizon_h + 1.0}).canonical_json())
    with pytest.raises(CampaignError, match="hashes to"):
        load(old)


def test_target_deviation_counts_the_references_trims(campaigns):
    rows = {(r.scenario, r.config): r for r in target_deviation(campaigns)}
    assert set(rows) == {(s, c) for s in ("Q1", "All") for c in CONFIGS}
    assert rows[("Q1", "reference")].trims_activated == 1 == rows[("Q1", "reference")].episodes
    assert rows[("Q1", "baseline")].trims_activated == 0
    for c in campaigns:
        q1 = c.episode("Q1", 1).result
        assert rows[("Q1", c.config)].mean_grade_offset_mol_pct == q1.grade_offset_mol_pct
        assert rows[("All", c.config)].trims_activated == rows[("Q1", c.config)].trims_activated
    assert "54 -> 40" in rows[("Q1", "baseline")].description


def test_an_accepted_activation_counts_only_once_it_took_effect(campaigns):
    scripted = {c.config: c for c in campaigns}["scripted"]
    s1 = scripted.episode("S1", 1)
    when = [t for t, p in s1.accepted_actions() if p.action.kind == "activate" and p.action.component == "trims"]
    assert when, "the scripted rules activate the trims in S1"
    assert trims_activated(s1, from_start=False)
    ended_first = replace(s1, result=s1.result.model_copy(update={"hours_simulated": when[0]}))
    assert not trims_activated(ended_first, from_start=False)


def test_confusion_recounted_with_and_without_the_suite(campaigns, dirs):
    """Final diagnosis against each scenario's first ground-truth tag, counted from the
    episode lines and the identified suite; without the suite, summary.json's matrix."""
    from scenarios.campaign import BENCHMARK

    truth = {s["id"]: s["diagnosis"][0] for s in json.loads(BENCHMARK.read_text())["scenarios"]}
    expected: dict[tuple[str, str], int] = {}
    for e in _episodes(dirs, "scripted"):
        key = (truth[e["scenario"]], e["final_diagnosis"])
        expected[key] = expected.get(key, 0) + 1
    flat = {(r.truth, r.diagnosis): r.count for r in confusion(campaigns)}
    assert flat == expected and sum(flat.values()) == len(_episodes(dirs, "scripted"))
    assert {r.config for r in confusion(campaigns)} == {"scripted"}  # supervised configurations only
    unknown = [replace(c, suite=None) for c in campaigns]  # no suite identified: summary.json's matrix
    assert {(r.truth, r.diagnosis): r.count for r in confusion(unknown)} == flat


def _parsed(text: str) -> list[dict]:
    return list(csv.DictReader(io.StringIO(text)))


def test_written_tables_have_one_line_per_row_and_parse_back(campaigns, tmp_path):
    built = build_tables(campaigns, replicates=200)
    paths = write_tables(campaigns, tmp_path, replicates=200)
    assert set(paths) == {f"{n}.{e}" for n in tables.TITLES for e in ("md", "csv")}
    for name in tables.TITLES:
        rows = list(getattr(built, name))
        assert rows
        names = [f.name for f in fields(rows[0])]
        back = _parsed(paths[f"{name}.csv"].read_text())
        assert len(back) == len(rows) and list(back[0]) == names
        for row, line in zip(rows, back):
            for key in names:
                v = getattr(row, key)
                assert line[key] == ("" if v is None else str(v)), (name, key)  # full precision
        md = paths[f"{name}.md"].read_text().splitlines()
        table_lines = [ln for ln in md if ln.startswith("|")]
        n_lines = len({r.scenario for r in rows}) if name == "target_deviation" else len(rows)  # Table 2 is pivoted
        assert len(table_lines) == 2 + n_lines
        generic = [ln for ln in to_markdown(rows, name).splitlines() if ln.startswith("|")]
        assert len(generic) == 2 + len(rows)
    headline_md = paths["headline.md"].read_text()
    assert "| baseline | 3 | 0.667 | 1 | 0 | -- |" in headline_md  # 3 decimals, None as "--"


def test_renderers_escape_and_mark_missing_values():
    @dataclass(frozen=True)
    class Row:
        name: str
        value: float | None
        keys: tuple[str, ...]

    rows = [Row("<b>a|b</b>", 1 / 3, ("x", "y")), Row("&", None, ())]
    page = to_html(rows, "t<i>")
    assert "<b>" not in page and "&lt;b&gt;" in page and "t&lt;i&gt;" in page and "&amp;" in page
    md = to_markdown(rows, "t").splitlines()
    assert md[-2] == "| <b>a\\|b</b> | 0.333 | x;y |" and md[-1] == "| & | -- |  |"
    back = _parsed(to_csv(rows))
    assert float(back[0]["value"]) == 1 / 3 and back[1]["value"] == "" and back[0]["keys"] == "x;y"
    assert to_csv([]) == "" and "(no rows)" in to_markdown([], "t")


def test_tables_html_holds_all_four(campaigns):
    text = tables.tables_html(build_tables(campaigns, replicates=200))
    assert text.count("<table>") == 4
    assert all(f"<h3>{html.escape(title)}</h3>" in text for title in tables.TITLES.values())
