"""The third suite's ladder: its table, the paired contrasts between neighbouring rungs,
and the outcome by faulted tag.

Run after the campaigns (docs/benchmark.md, "Suite v3"):

    python docs/scripts/ladder_v3.py runs/v3

It reads each configuration's summary.json and episodes.jsonl and calls ``tep-asm
compare``'s function on each neighbouring pair (the contrast and provenance tables are
the second suite's script's); nothing is recomputed from trajectories.
The last table names, for each row, the commit its campaign ran at and the sha256 of its
episodes.jsonl.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ladder_v2 import contrasts, provenance  # beside this script: run as a script, its directory is on the path

from scenarios.episode import EpisodeResult
from scenarios.model import load_suite
from scenarios.results import CampaignSummary, ladder_markdown, outcome_by_tag, outcome_by_tag_markdown

LADDER = ("baseline", "reference", "scripted", "scripted-fdi", "search", "search-fdi", "search-oracle")
PAIRS = (("reference", "baseline"), ("scripted", "reference"), ("scripted-fdi", "scripted"),
         ("search", "scripted"), ("search-fdi", "search"), ("search-fdi", "scripted-fdi"),
         ("search-oracle", "search-fdi"))


def main(root: Path) -> None:
    present = [c for c in LADDER if (root / c / "summary.json").exists()]
    summaries = [CampaignSummary.model_validate_json((root / c / "summary.json").read_text()) for c in present]
    print(ladder_markdown(summaries))
    contrasts(root, PAIRS, present)
    if present:
        suite = load_suite(root / present[0] / "suite.json")
        episodes = {c: [EpisodeResult.model_validate_json(line) for line in
                        (root / c / "episodes.jsonl").read_text().splitlines()] for c in present}
        print(outcome_by_tag_markdown(outcome_by_tag(suite, episodes)))
    provenance(root, present)


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/v3"))
