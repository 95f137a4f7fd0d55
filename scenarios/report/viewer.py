"""A static episode viewer: one HTML page over one or more campaigns of a suite.

The page is for reading what a supervisor saw and did, episode by episode, next to what
the plant did: each episode's figure, its I/O faults where the scenario has any (kind,
tag, onset, clearing: the figure draws the faulted signal measured and true), its
endpoints, and its invocation timeline (the summary it was given, every attempt with the
validator's verdict and reasons, and the model's transcript where there is one). It is a
single file with relative links to the figures beside it, no script, fonts or styles from
elsewhere, so that it opens from file:// on a machine with no network and can be archived
with the campaign. Every piece of campaign text (model output included) is escaped: a
transcript cannot inject markup.
"""

from __future__ import annotations

import json
from html import escape
from pathlib import Path
from urllib.parse import quote

from scenarios.report.draw import FigureJob, draw_figures
from scenarios.report.faults import caption as fault_caption
from scenarios.report.faults import fault_panels, signal
from scenarios.report.figures import action_label
from scenarios.report.load import Attempt, Campaign, EpisodeRun, Invocation
from scenarios.model import CampaignError
from tep_casadi.faults import FaultKind
from tep_casadi.files import atomic_write

OVERLAY_DIR = "overlay"

CSS = """
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",sans-serif;margin:0 auto;max-width:1100px;
padding:0 1rem 4rem;color:#222}
h1{font-size:1.5rem}h2{border-bottom:2px solid #ccd;padding-bottom:.2rem;margin-top:2.5rem}h3{margin:.2rem 0 .6rem}
nav ul{padding-left:1.2rem}nav a{margin-right:.5rem}
section.episode{border:1px solid #dde;border-radius:6px;padding:.8rem 1rem;margin:1.2rem 0;background:#fcfcfe}
img.figure{max-width:100%;height:auto;border:1px solid #eee;background:#fff}
figure{margin:.5rem 0}figcaption{font-size:.85rem;color:#555}
table{border-collapse:collapse;margin:.4rem 0;font-size:.9rem}
td,th{border:1px solid #dde;padding:.15rem .5rem;text-align:left;vertical-align:top}
th{background:#f0f0f6}
pre{white-space:pre-wrap;word-break:break-word;background:#f5f5f8;padding:.4rem;margin:.3rem 0;font-size:.82rem}
.badge{display:inline-block;border-radius:4px;padding:0 .4rem;font-size:.8rem;font-weight:600;color:#fff}
.ok,.accepted{background:#2a7d3a}.trip,.rejected{background:#b3261e}.held,.fail{background:#a86b00}
ol.timeline>li{margin:.6rem 0}.attempt{border-left:3px solid #ccd;padding-left:.6rem;margin:.4rem 0}
details>summary{cursor:pointer;color:#335}.turn{border-top:1px dashed #ccd;margin-top:.4rem}
"""


def _e(value: object) -> str:
    return escape(str(value), quote=True)


def _href(path: Path, out_dir: Path) -> str:
    return quote(path.relative_to(out_dir).as_posix())


def _pre(text: str) -> str:
    return f"<pre>{_e(text)}</pre>"


def _pretty(text: str) -> str:
    """JSON text indented for reading; anything else as it came."""
    try:
        return json.dumps(json.loads(text), indent=2, ensure_ascii=False)
    except (ValueError, TypeError):
        return text


def _kv_table(rows: list[tuple[str, object]]) -> str:
    body = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in rows)
    return f'<table class="kv">{body}</table>'


def _section_id(run: EpisodeRun) -> str:
    return f"episode-{run.result.config}-{run.key}"


def _figure_html(png: Path, out_dir: Path, alt: str, caption: str) -> str:
    svg = png.with_suffix(".svg")
    return (f'<figure><img class="figure" src="{_href(png, out_dir)}" alt="{_e(alt)}">'
            f'<figcaption>{_e(caption)} <a href="{_href(svg, out_dir)}">SVG</a></figcaption></figure>')


def _episode_alt(run: EpisodeRun) -> str:
    r = run.result
    fate = f"trips ({r.trip_reason}) at {r.time_to_trip_h:.2f} h" if r.trip else f"runs {r.hours_simulated:g} h"
    faulted = "".join(f", then {signal(p.tag, p.on_valve).description} "
                      f"({'its command' if p.on_valve else 'measured and true'}) with the fault's onset and clearing"
                      for p in fault_panels(run.faults))
    return (f"{r.config}, {r.scenario} seed {r.seed}: reactor pressure, stripper and separator levels, reactor feed A, "
            f"A feed and product G{faulted} against time; {len(run.accepted_actions())} accepted actions numbered; "
            f"the episode {fate}")


def _faults(run: EpisodeRun) -> str:
    """The scenario's I/O faults, one row each (empty without faults)."""
    if not run.faults:
        return ""
    rows = []
    for f in run.faults:
        s = signal(f.tag, f.kind.on_valve)
        magnitude = ("--" if f.kind in (FaultKind.SENSOR_FREEZE, FaultKind.VALVE_STUCK)
                     else f"{f.magnitude:g} {s.unit}" + ("/h" if f.kind is FaultKind.SENSOR_DRIFT else ""))
        clear = "never" if f.clear_h is None else f"{f.clear_h:g}"
        rows.append(f"<tr><td>{_e(f.kind.value)}</td><td><code>{_e(f.tag)}</code> ({_e(s.description)})</td>"
                    f"<td>{f.onset_h:g}</td><td>{_e(clear)}</td><td>{_e(magnitude)}</td></tr>")
    head = "<tr><th>kind</th><th>tag</th><th>onset [h]</th><th>cleared [h]</th><th>magnitude</th></tr>"
    return f'<h4>Faults</h4><table class="faults">{head}{"".join(rows)}</table>'


def _endpoints(run: EpisodeRun) -> str:
    r = run.result
    rows: list[tuple[str, object]] = [
        ("success", r.success),
        ("trip", f"{r.trip_reason} at {r.time_to_trip_h:.3f} h" if r.trip else "no"),
        ("shutdown ordered", r.shutdown_ordered),
        ("hours simulated", f"{r.hours_simulated:g}"),
        ("peak reactor pressure [kPa gauge]", f"{r.peak_reactor_pressure_kpa:.1f}"),
        ("invocations", r.invocations),
        ("accepted / rejected actions", f"{r.accepted_actions} / {r.rejected_actions}"),
        ("supervisor faults (held)", r.supervisor_faults),
        ("final diagnosis", "--" if r.final_diagnosis is None
         else f"{r.final_diagnosis} (correct: {r.final_diagnosis_correct}; any invocation: {r.any_diagnosis_correct})"),
        ("off-spec product [kmol]", f"{r.off_spec_product_kmol:.2f}"),
        ("operating cost [US$]", f"{r.operating_cost_usd:.0f}"),
    ]
    if r.model_calls is not None:
        rows += [("model calls", r.model_calls),
                 ("model tokens in / out", f"{r.model_input_tokens} / {r.model_output_tokens}"),
                 ("model cost [US$] (price table / provider)", f"{r.model_cost_usd} / {r.provider_cost_usd}")]
    return _kv_table(rows)


def _reasons(attempt: Attempt) -> str:
    if not attempt.reasons:
        return ""
    rows = "".join(f"<tr><td>{_e(r.get('code', ''))}</td><td>{_e(r.get('field', ''))}</td>"
                   f"<td>{_e(r.get('detail', ''))}</td></tr>" for r in attempt.reasons)
    return f"<table><tr><th>code</th><th>field</th><th>detail</th></tr>{rows}</table>"


def _turn(n: int, turn: dict) -> str:
    parts = [f'<div class="turn"><b>turn {n}</b> ']
    parts.append(_e(f"stop {turn.get('stop_reason')}; tokens in {turn.get('input_tokens')} out "
                    f"{turn.get('output_tokens')} (cache read {turn.get('cache_read_tokens')}, write "
                    f"{turn.get('cache_write_tokens')}, reasoning {turn.get('reasoning_tokens')}); cost US$ "
                    f"{turn.get('cost_usd')} (provider {turn.get('provider_cost_usd')}); latency "
                    f"{turn.get('latency_s')} s; cached {turn.get('cached')}"))
    for thought in turn.get("thinking") or ():
        parts.append(f"<div>thinking summary:</div>{_pre(thought)}")
    if turn.get("text"):
        parts.append(f"<div>text:</div>{_pre(turn['text'])}")
    for use in turn.get("tool_uses") or ():
        error = " (error)" if use.get("is_error") else ""
        parts.append(f"<div>tool use <code>{_e(use.get('name'))}</code>{_e(error)}: arguments</div>"
                     f"{_pre(_pretty(use.get('arguments', '')))}"
                     f"<div>result</div>{_pre(_pretty(use.get('result', '')))}")
    parts.append("</div>")
    return "".join(parts)


def _transcript(t: dict) -> str:
    head = (f"transcript: {t.get('configuration')} ({t.get('model')}), {len(t.get('turns') or ())} turns, "
            f"US$ {t.get('cost_usd')}, {t.get('latency_s')} s")
    meta = _kv_table([("decision", t.get("decision")), ("fault", t.get("fault")),
                      ("notes", "; ".join(t.get("notes") or ()) or "--"),
                      ("system prompt sha256", t.get("system_sha256"))])
    turns = "".join(_turn(i, turn) for i, turn in enumerate(t.get("turns") or (), 1))
    return f"<details><summary>{_e(head)}</summary>{meta}{turns}</details>"


def _attempt(n: int, attempt: Attempt) -> str:
    verdict = "held" if attempt.held else "accepted" if attempt.accepted else "rejected"
    transcript = _transcript(attempt.transcript) if attempt.transcript else ""
    p = attempt.proposal
    reading = "" if p is None else f": {action_label(p)} (diagnosis {p.diagnosis.value})"
    return (f'<div class="attempt">attempt {n} <span class="badge {verdict}">{verdict}</span>{_e(reading)}'
            f"{_pre(attempt.proposal_text)}{_reasons(attempt)}{transcript}</div>")


def _invocation(inv: Invocation) -> str:
    summary = json.dumps(inv.summary, indent=2, ensure_ascii=False, sort_keys=False)
    attempts = "".join(_attempt(i, a) for i, a in enumerate(inv.attempts, 1))
    return (f"<li><b>t = {inv.time_h:.2f} h</b>, trigger <code>{_e(inv.trigger)}</code>"
            f"<details><summary>process-state summary ({inv.summary_tokens} tokens)</summary>{_pre(summary)}</details>"
            f"{attempts}</li>")


def _episode_section(run: EpisodeRun, png: Path, out_dir: Path) -> str:
    r = run.result
    if r.trip:
        state, text = "trip", f"trip {r.trip_reason}"
    else:
        state, text = ("ok", "success") if r.success else ("fail", "not in constraint")
    badge = f'<span class="badge {state}">{_e(text)}</span>'
    timeline = ("<ol class=\"timeline\">" + "".join(_invocation(i) for i in run.invocations) + "</ol>"
                if run.invocations else "<p>No supervisor invocations.</p>")
    caption = " ".join(t for t in (f"{r.config}, {r.scenario} seed {r.seed}.", fault_caption(run.faults)) if t)
    figure = _figure_html(png, out_dir, _episode_alt(run), caption)
    return (f'<section class="episode" id="{_e(_section_id(run))}"><h3>{_e(r.config)}: {_e(r.scenario)} seed {r.seed} '
            f"{badge}</h3>{figure}{_faults(run)}<h4>Endpoints</h4>{_endpoints(run)}<h4>Invocations</h4>{timeline}"
            "</section>")


def _groups(campaigns: list[Campaign]) -> dict[str, list[int]]:
    """Scenario -> its seeds, in the suite's order as the campaigns list them."""
    out: dict[str, list[int]] = {}
    for c in campaigns:
        for run in c.episodes:
            seeds = out.setdefault(run.result.scenario, [])
            if run.result.seed not in seeds:
                seeds.append(run.result.seed)
    return out


def _check_configs(campaigns: list[Campaign]) -> None:
    """A configuration names a figure folder: it must not escape it or collide with the overlays."""
    for c in campaigns:
        if not c.config or c.config == OVERLAY_DIR or "/" in c.config or "\\" in c.config or c.config.startswith("."):
            raise CampaignError(f"configuration name {c.config!r} of {c.path} cannot name a figure folder")


def write_viewer(campaigns: list[Campaign], out_dir: Path, tables_html: str = "",
                 figure_dir_name: str = "figures") -> Path:
    """Draw every episode (and, over several campaigns, every scenario and seed overlaid) and
    write ``out_dir/index.html`` linking them; returns the page's path. ``tables_html`` is
    the caller's own markup (the rendered tables) and goes in as it is."""
    page, jobs = viewer_page(campaigns, out_dir, tables_html, figure_dir_name)
    draw_figures(jobs, out_dir)
    index = Path(out_dir) / "index.html"
    atomic_write(index, page)
    return index


def viewer_page(campaigns: list[Campaign], out_dir: Path, tables_html: str = "",
                figure_dir_name: str = "figures") -> tuple[str, list[FigureJob]]:
    """The page's HTML and the figures it links (to draw with ``draw_figures`` into
    ``out_dir``): the page needs only the figures' names, so that they can be drawn in
    parallel or served from the cache."""
    if not campaigns:
        raise CampaignError("no campaign to view")
    _check_configs(campaigns)
    out_dir = Path(out_dir)
    fig_dir = out_dir / figure_dir_name
    fig_dir.mkdir(parents=True, exist_ok=True)
    suite = campaigns[0].manifest.suite
    title = f"tep-asm episode viewer: {suite}"
    toc, body, jobs = [], [], []

    def figure(kind: str, runs: list[EpisodeRun], stem: Path, heading: str | None) -> Path:
        jobs.append(FigureJob(kind, tuple(runs), heading, stem.relative_to(out_dir).as_posix()))
        return stem.with_name(f"{stem.name}.png")

    for scenario, seeds in _groups(campaigns).items():
        runs_by_seed = {seed: [r for c in campaigns if (r := c.episode(scenario, seed)) is not None] for seed in seeds}
        links = " ".join(f'<a href="#{_e(quote(_section_id(r)))}">{_e(r.result.config)} seed {r.result.seed}</a>'
                         for seed in seeds for r in runs_by_seed[seed])
        toc.append(f'<li><a href="#scenario-{_e(quote(scenario))}"><b>{_e(scenario)}</b></a>: {links}</li>')
        body.append(f'<section class="scenario" id="scenario-{_e(scenario)}"><h2>{_e(scenario)} '
                    f"(class {_e(runs_by_seed[seeds[0]][0].result.scenario_class)})</h2>")
        for seed in seeds:
            runs = runs_by_seed[seed]
            if len(campaigns) > 1:
                configs = ", ".join(r.result.config for r in runs)
                png = figure("overlay", runs, fig_dir / OVERLAY_DIR / f"{runs[0].key}",
                             f"{scenario} seed {seed}: {configs}")
                alt = (f"{scenario} seed {seed} under {configs} overlaid: reactor pressure, reactor feed A and A feed "
                       "against time, limits dashed, accepted actions numbered, trips crossed")
                body.append(_figure_html(png, out_dir, alt, f"{scenario} seed {seed}, every configuration."))
            for run in runs:
                png = figure("episode", [run], fig_dir / run.result.config / run.key, None)
                body.append(_episode_section(run, png, out_dir))
        body.append("</section>")
    sources = "".join(f"<li>{_e(c.config)}: {_e(c.path)} ({_e(c.manifest.created_utc)}, commit "
                      f"{_e((c.manifest.git_commit or '--')[:12])}, {len(c.episodes)} episodes)</li>"
                      for c in campaigns)
    page = (f'<!doctype html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width, initial-scale=1"><title>{_e(title)}</title>'
            f"<style>{CSS}</style></head><body><header><h1>{_e(title)}</h1><ul>{sources}</ul></header>"
            f'<section id="tables">{tables_html}</section>'
            f'<nav id="contents"><h2>Episodes</h2><ul>{"".join(toc)}</ul></nav>'
            f"<main>{''.join(body)}</main></body></html>\n")
    return page, jobs
