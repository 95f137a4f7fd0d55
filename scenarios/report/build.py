"""``tep-asm report``: the paper's tables and figures and the episode viewer from campaigns.

Everything is written into a staging folder beside the destination and moved into place
at the end, so an interrupted or refused report leaves nothing half-written; a previous
report (recognized by its ``report.json``) is replaced whole, anything else is refused.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from scenarios.report.draw import DrawStats, FigureJob, draw_figures, figure_cache_dir
from scenarios.report.load import Campaign, EpisodeRun, load_all
from scenarios.report.tables import build_tables, tables_html, write_built
from scenarios.report.viewer import viewer_page
from scenarios.configs import configurations
from scenarios.model import CampaignError
from tep_casadi.files import atomic_write

MARKER = "report.json"
FIGURE4_DEFAULT = ("S4", 1)  # the paper's Figure 4 episode, when no pair of configurations differs


@dataclass(frozen=True)
class Report:
    path: Path
    index: Path
    tables: tuple[Path, ...]
    comparison: tuple[Path, ...]
    figures: DrawStats  # how many figures were drawn and how many came from the cache


def _comparison_pair(campaigns: list[Campaign]) -> tuple[EpisodeRun, EpisodeRun] | None:
    """Figure 4: two configurations (the first two supervised ones, else the first two) on
    the first episode where their outcomes differ, else on S4 seed 1."""
    table = configurations()
    supervised = [c for c in campaigns if c.config not in table or table[c.config].supervised]
    pair = supervised[:2] if len(supervised) >= 2 else campaigns[:2]
    if len(pair) < 2:
        return None
    a, b = pair
    common = [(r, b.episode(r.result.scenario, r.result.seed)) for r in a.episodes]
    common = [(x, y) for x, y in common if y is not None and x.trajectory is not None and y.trajectory is not None]
    if not common:
        return None
    differing = [(x, y) for x, y in common if x.result.success != y.result.success]
    if differing:
        return differing[0]
    default = [(x, y) for x, y in common if (x.result.scenario, x.result.seed) == FIGURE4_DEFAULT]
    return (default or common)[0]


def _stage(out: Path) -> Path:
    if out.exists() and not out.is_dir():
        raise CampaignError(f"--out {out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not (out / MARKER).exists():
        raise CampaignError(f"--out {out} is not empty and holds no earlier report; choose another directory")
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir()
    return stage


def _swap(stage: Path, out: Path) -> None:
    old = out.parent / f".{out.name}.old-{os.getpid()}"
    if out.exists():
        out.rename(old)
    stage.rename(out)
    shutil.rmtree(old, ignore_errors=True)


def build_report(dirs: list[Path], out: Path, replicates: int = 2000, workers: int = 2,
                 cache: Path | None | bool = True) -> Report:
    """The report of ``dirs`` into ``out``. Figures are drawn on ``workers`` processes;
    ``cache`` is the figure cache's folder (True: the user's, ``draw.figure_cache_dir``;
    None or False: draw every figure and keep none)."""
    if workers < 1:
        raise CampaignError(f"--workers must be at least 1, not {workers}")
    campaigns = load_all([Path(d) for d in dirs])  # refuses empty, foreign, mixed suites
    out = Path(out)
    cache_root = figure_cache_dir() if cache is True else (Path(cache) if cache else None)
    stage = _stage(out)
    try:
        built = build_tables(campaigns, replicates)  # once: the contrasts re-read every campaign
        tables = write_built(built, stage / "tables")
        page, jobs = viewer_page(campaigns, stage, tables_html(built))
        comparison: list[Path] = []
        pair = _comparison_pair(campaigns)
        if pair is not None:
            a, b = pair
            name = f"comparison_{a.result.config}_vs_{b.result.config}_{a.key}"
            jobs.append(FigureJob("comparison", (a, b), f"{a.result.scenario} seed {a.result.seed}: "
                                  f"{a.result.config} (a) and {b.result.config} (b)", f"figures/{name}"))
            comparison = [stage / "figures" / f"{name}.{fmt}" for fmt in ("png", "svg")]
        stats = draw_figures(jobs, stage, workers=workers, cache=cache_root)
        index = stage / "index.html"
        atomic_write(index, page)
        atomic_write(stage / MARKER, json.dumps({
            "campaigns": [{"path": str(c.path), "config": c.config, "suite": c.manifest.suite,
                           "suite_sha256": c.manifest.suite_sha256, "episodes": len(c.episodes)} for c in campaigns],
            "replicates": replicates}, indent=1))
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    _swap(stage, out)
    rebase = lambda p: out / p.relative_to(stage)  # noqa: E731
    return Report(out, rebase(index), tuple(rebase(p) for p in tables.values()), tuple(rebase(p) for p in comparison),
                  stats)
