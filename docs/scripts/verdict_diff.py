"""List two campaigns of one configuration verdict by verdict (``python docs/scripts/verdict_diff.py BEFORE AFTER``).

For a change of the validator's defaults: every proposal both campaigns made at the same
invocation is paired, and each verdict that changed is printed with both predictions (the
shadow under the action and under holding, re-run from the logged start of the AFTER
campaign) and both reasons. Where an episode's course departs (an invocation only one of
them has, or a different proposal), the listing says so and stops pairing that episode.
Ends with each campaign's in-constraint count and the episodes whose line changed.
"""

from __future__ import annotations

import sys
from pathlib import Path

from asm.protocol import ShadowContext
from asm.validator import ValidatorSettings
from scenarios.report.load import load


def _prediction(ctx: ShadowContext, action, horizon_h: float) -> str:
    o = ctx.predictor(horizon_h)(action)
    trip = "no trip" if o.within_constraints else f"trip {o.trip_reason} at {o.time_to_trip_h:.2f} h"
    return (f"{trip}; pressure margin {o.min_margins['reactor_pressure_high']:.2f} kPa, "
            f"temperature margin {o.min_margins['reactor_temperature_high']:.3f} degC")


def main(before_dir: str, after_dir: str) -> int:
    before, after = load(Path(before_dir)), load(Path(after_dir))
    horizon = ValidatorSettings().horizon_h
    lines = [f"# Verdicts: {before_dir} against {after_dir} ({before.config})", ""]
    paired = changed = 0
    for b in before.episodes:
        a = after.episode(b.result.scenario, b.result.seed)
        if a is None:
            lines.append(f"- {b.key}: not in {after_dir}")
            continue
        for ib, ia in zip(b.invocations, a.invocations):
            if abs(ib.time_h - ia.time_h) > 1e-9:
                lines.append(f"- {b.key}: the course departs at {min(ib.time_h, ia.time_h):g} h (invocations differ)")
                break
            departed = False
            for xb, xa in zip(ib.attempts, ia.attempts):
                if xb.proposal_text != xa.proposal_text:
                    lines.append(f"- {b.key} at {ib.time_h:g} h: the proposals differ (the course departed)")
                    departed = True
                    break
                paired += 1
                if xb.accepted != xa.accepted:
                    changed += 1
                    ctx = ShadowContext.from_dict(ia.shadow)
                    p = xa.proposal
                    lines += [f"- **{b.key} at {ib.time_h:g} h**: `{xa.proposal_text}`",
                              f"  - before: {'accepted' if xb.accepted else 'rejected'} "
                              f"{[r['code'] + ': ' + r['detail'] for r in xb.reasons]}",
                              f"  - after: {'accepted' if xa.accepted else 'rejected'} "
                              f"{[r['code'] + ': ' + r['detail'] for r in xa.reasons]}",
                              f"  - predicted under the action: {_prediction(ctx, p.action, horizon)}",
                              f"  - predicted holding: {_prediction(ctx, None, horizon)}"]
            if departed or len(ib.attempts) != len(ia.attempts):
                break
    ok_b = sum(e.result.success for e in before.episodes)
    ok_a = sum(e.result.success for e in after.episodes)
    lines_changed = [e.key for e in before.episodes
                     if (a := after.episode(e.result.scenario, e.result.seed)) is not None
                     and a.result.to_json() != e.result.to_json()]
    lines += ["", f"{paired} verdicts paired, {changed} changed.",
              f"In constraint: before {ok_b}/{len(before.episodes)}, after {ok_a}/{len(after.episodes)}.",
              f"Episode lines changed: {len(lines_changed)} ({', '.join(lines_changed) or 'none'})."]
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 3:
        print("usage: verdict_diff.py BEFORE_CAMPAIGN AFTER_CAMPAIGN", file=sys.stderr)
        raise SystemExit(2)
    raise SystemExit(main(sys.argv[1], sys.argv[2]))
