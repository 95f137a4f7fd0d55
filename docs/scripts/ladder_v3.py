"""The third suite's ladder: its table, the paired contrasts between neighbouring rungs,
and the outcome by faulted tag.

Run after the campaigns (docs/benchmark.md, "Suite v3"):

    python docs/scripts/ladder_v3.py runs/v3

It reads each configuration's summary.json and episodes.jsonl and calls ``tep-asm
compare``'s function on each neighbouring pair; nothing is recomputed from trajectories.
The last table names, for each row, the commit its campaign ran at and the sha256 of its
episodes.jsonl.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

from scenarios.compare import compare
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
    print("| A | B | n | A only | B only | delta (A - B) | 95 % CI | exact McNemar p |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for a, b in PAIRS:
        if a in present and b in present:
            r = compare(root / a, root / b)
            print(f"| {a} | {b} | {r['n']} | {r['b']} | {r['c']} | {r['delta']:+.3f} | [{r['ci95'][0]:+.3f}, "
                  f"{r['ci95'][1]:+.3f}] | {r['mcnemar_p']:.3g} |")
    print()
    if present:
        suite = load_suite(root / present[0] / "suite.json")
        episodes = {c: [EpisodeResult.model_validate_json(line) for line in
                        (root / c / "episodes.jsonl").read_text().splitlines()] for c in present}
        print(outcome_by_tag_markdown(outcome_by_tag(suite, episodes)))
    print("| Configuration | campaign commit | episodes.jsonl sha256 |")
    print("| --- | --- | --- |")
    for c in present:
        commit = json.loads((root / c / "manifest.json").read_text()).get("git_commit") or "-"
        sha = hashlib.sha256((root / c / "episodes.jsonl").read_bytes()).hexdigest()
        print(f"| {c} | `{commit[:12]}` | `{sha[:16]}` |")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/v3"))
