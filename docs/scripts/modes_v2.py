"""The validator's modes on the second suite: episodes in constraint and endpoint met per
mode, for the scripted and the search supervisor, with ``tep-asm compare``'s contrasts of
each mode against the full validator (``python docs/scripts/modes_v2.py runs/v2``).

compare()'s primary endpoint on this suite is the endpoint met; the in-constraint contrast
is computed here the same way (exact McNemar on the discordant episodes).
"""

from __future__ import annotations

import sys
from pathlib import Path

from scenarios.campaign import load_campaign
from scenarios.compare import compare
from scenarios.stats import mcnemar_exact

SUPERVISORS = ("scripted", "search")
MODES = ("", "-trajectory", "-no-shadow", "-no-validator")  # "": the full validator


def _lines(root: Path, name: str) -> dict[str, object]:
    return {f"{e.scenario}_seed{e.seed}": e for e in load_campaign(root / name)[1]}


def main(root: Path) -> None:
    print("| configuration | in constraint | endpoint met | trips | accepted / rejected actions |")
    print("| --- | --- | --- | --- | --- |")
    present = []
    for sup in SUPERVISORS:
        for mode in MODES:
            name = sup + mode
            if not (root / name / "episodes.jsonl").exists():
                print(f"| {name} | not run | | | |")
                continue
            present.append(name)
            es = list(_lines(root, name).values())
            print(f"| {name} | {sum(e.success for e in es)}/{len(es)} | {sum(bool(e.endpoint_met) for e in es)}/{len(es)}"
                  f" | {sum(e.trip for e in es)} | {sum(e.accepted_actions for e in es)} / "
                  f"{sum(e.rejected_actions for e in es)} |")
    print()
    print("| A | B | in constraint: A only / B only, p | endpoint met: A only / B only, p (compare) |")
    print("| --- | --- | --- | --- |")
    for sup in SUPERVISORS:
        for mode in MODES[1:]:
            a, b = sup + mode, sup
            if a not in present or b not in present:
                continue
            la, lb = _lines(root, a), _lines(root, b)
            only_a = sum(la[k].success and not lb[k].success for k in la)
            only_b = sum(lb[k].success and not la[k].success for k in la)
            r = compare(root / a, root / b)
            print(f"| {a} | {b} | {only_a} / {only_b}, {mcnemar_exact(only_a, only_b):.3g} | "
                  f"{r['b']} / {r['c']}, {r['mcnemar_p']:.3g} |")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
