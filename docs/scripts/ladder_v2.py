"""The second suite's ladder: its table and the paired contrasts between neighbours.

Run after the campaigns (docs/benchmark.md, "Suite v2"):

    python docs/scripts/ladder_v2.py runs/v2

It reads each configuration's summary.json and calls ``tep-asm compare``'s function on
each neighbouring pair; nothing is recomputed from trajectories. A third table names, for
each row, the commit its campaign ran at (its manifest's) and the sha256 of its
episodes.jsonl: a campaign re-run at that commit must give the same bytes.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

from scenarios.compare import compare
from scenarios.results import CampaignSummary, ladder_markdown

LADDER = ("baseline", "reference", "scripted", "scripted-oracle", "search", "search-oracle")
EXTRA = ("scripted-bias", "search-bias", "scripted-fdi", "search-fdi")
PAIRS = (("reference", "baseline"), ("scripted", "reference"), ("scripted-oracle", "scripted"),
         ("search", "scripted"), ("search-oracle", "search"), ("search-oracle", "scripted-oracle"),
         ("scripted-bias", "scripted"), ("search-bias", "search"), ("search-bias", "scripted-bias"),
         ("scripted-fdi", "scripted"), ("search-fdi", "search"), ("search-fdi", "scripted-fdi"),
         ("search-oracle", "search-fdi"), ("search-fdi", "search-bias"))


def contrasts(root: Path, pairs, present) -> None:
    """The paired contrast of each neighbouring pair whose campaigns are both present."""
    print("| A | B | n | A only | B only | delta (A - B) | 95 % CI | exact McNemar p | lost production A - B (m3/episode, 95 % CI) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for a, b in pairs:
        if a not in present or b not in present:
            continue
        r = compare(root / a, root / b)
        lp = r["continuous"].get("lost_production_m3", {})
        ci = lp.get("ci95", [None, None])
        lost = "--" if lp.get("mean_difference") is None else f"{lp['mean_difference']:+.1f} [{ci[0]:+.1f}, {ci[1]:+.1f}]"
        print(f"| {a} | {b} | {r['n']} | {r['b']} | {r['c']} | {r['delta']:+.3f} | [{r['ci95'][0]:+.3f}, "
              f"{r['ci95'][1]:+.3f}] | {r['mcnemar_p']:.3g} | {lost} |")
    print()


def provenance(root: Path, present) -> None:
    """Each campaign's commit and the sha256 of its episodes.jsonl."""
    print("| Configuration | campaign commit | episodes.jsonl sha256 |")
    print("| --- | --- | --- |")
    for c in present:
        commit = json.loads((root / c / "manifest.json").read_text()).get("git_commit") or "-"
        sha = hashlib.sha256((root / c / "episodes.jsonl").read_bytes()).hexdigest()
        print(f"| {c} | `{commit[:12]}` | `{sha[:16]}` |")


def main(root: Path) -> None:
    present = [c for c in LADDER + EXTRA if (root / c / "summary.json").exists()]
    summaries = [CampaignSummary.model_validate_json((root / c / "summary.json").read_text()) for c in present]
    print(ladder_markdown(summaries))
    contrasts(root, PAIRS, present)
    provenance(root, present)


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/v2"))
