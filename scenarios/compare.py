"""Paired comparison of two campaigns on the same frozen suite (``tep-asm compare``)."""

from __future__ import annotations

import math
from pathlib import Path

from scenarios.inspect_log import load_campaign_or_log
from scenarios.configs import REFERENCE_CONFIG
from scenarios.model import CampaignError
from scenarios.episode import EpisodeResult, met
from scenarios.stats import PairedTable, cluster_bootstrap, mcnemar_exact, newcombe_paired

CONTINUOUS = ("operating_cost_usd", "mean_operating_cost_usd_per_h", "peak_reactor_pressure_kpa",
              "off_spec_product_kmol", "hours_simulated")


def _binary(pairs: list[tuple[EpisodeResult, EpisodeResult]]) -> dict:
    t = PairedTable.from_pairs([met(a) for a, _ in pairs], [met(b) for _, b in pairs])
    delta, lo, hi = newcombe_paired(t) if t.n else (float("nan"),) * 3
    return {"n": t.n, "a": t.a, "b": t.b, "c": t.c, "d": t.d, "delta": round(delta, 4),
            "ci95": [round(lo, 4), round(hi, 4)], "mcnemar_p": mcnemar_exact(t.b, t.c),
            "in_constraint_a": t.a + t.b, "in_constraint_b": t.a + t.c}


def compare(dir_a: Path, dir_b: Path, replicates: int = 10_000) -> dict:
    if replicates < 1:
        raise CampaignError(f"--replicates must be at least 1, not {replicates}")
    if Path(dir_a).resolve() == Path(dir_b).resolve():
        raise CampaignError(f"{dir_a} is compared with itself: name two campaigns")
    man_a, eps_a = load_campaign_or_log(dir_a)  # a campaign directory or an inspect log
    man_b, eps_b = load_campaign_or_log(dir_b)
    if man_a.suite_sha256 != man_b.suite_sha256:
        raise CampaignError(f"campaigns are on different suites: {dir_a} has {man_a.suite_sha256}, "
                            f"{dir_b} has {man_b.suite_sha256}")
    index_b = {(e.scenario, e.seed): e for e in eps_b}
    pairs = [(a, index_b[(a.scenario, a.seed)]) for a in eps_a if (a.scenario, a.seed) in index_b]
    if not pairs:
        raise CampaignError("the campaigns share no (scenario, seed) episode")
    out = {"campaign_a": {"dir": str(dir_a), "config": man_a.config},
           "campaign_b": {"dir": str(dir_b), "config": man_b.config},
           "suite_sha256": man_a.suite_sha256, "unfrozen": man_a.unfrozen or man_b.unfrozen,
           **_binary(pairs), "by_class": {}, "continuous": {}}
    for cls in sorted({a.scenario_class for a, _ in pairs}):
        out["by_class"][cls] = _binary([p for p in pairs if p[0].scenario_class == cls])
    later = ("lost_production_m3",) if any(a.lost_production_m3 is not None for a, _ in pairs) else ()
    for field in CONTINUOUS + later:
        diffs: dict[str, list[float]] = {}
        for a, b in pairs:
            va, vb = getattr(a, field), getattr(b, field)
            if va is not None and vb is not None:
                diffs.setdefault(a.scenario, []).append(va - vb)
        est, lo, hi = cluster_bootstrap(diffs, replicates=replicates)
        out["continuous"][field] = {"mean_difference": _round(est), "ci95": [_round(lo), _round(hi)]}
    margin = man_a.class_a_non_inferiority_margin or man_b.class_a_non_inferiority_margin
    reference = REFERENCE_CONFIG.label  # the paper's class-A non-inferiority is judged against it
    for this, other, label in ((man_a, man_b, "a"), (man_b, man_a, "b")):
        if other.config == reference and this.config != reference and "A" in out["by_class"]:
            cls_a = out["by_class"]["A"]
            lower = cls_a["ci95"][0] if label == "a" else -cls_a["ci95"][1]
            out["class_a_non_inferiority"] = {
                "config": this.config, "against": reference, "margin": margin,
                "lower_bound": lower, "non_inferior": None if margin is None else bool(lower > -margin),
            }
    return out


def _round(v: float) -> float | None:
    return None if not math.isfinite(v) else round(v, 4)
