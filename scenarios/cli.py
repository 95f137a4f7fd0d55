"""``tep-asm`` with the benchmark commands: calibrate, campaign, compare.

The plant commands (simulate, bench) come from ``tep_casadi.cli``; this layer adds the
benchmark's. Bad input gets one line and exit code 2, nothing written or overwritten.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from tep_casadi import cli as plant_cli

from scenarios.campaign import BENCHMARK, CampaignError, ModelOptions, resolve_config, run_campaign
from scenarios.episode import Config


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from scenarios.calibrate import calibrate, table

    t0 = time.perf_counter()
    verdicts = calibrate(Path(args.suite), workers=args.workers)
    wall = time.perf_counter() - t0
    if args.json:
        print(json.dumps({"consistent": sum(v.consistent for v in verdicts), "scenarios": len(verdicts),
                          "wall_s": round(wall, 2),
                          "verdicts": [{"scenario": v.scenario.id, "class": v.scenario.scenario_class.value,
                                        "consistent": v.consistent, "why": v.why,
                                        "baseline": [r.model_dump(by_alias=True) for r in v.baseline],
                                        "reference": [r.model_dump(by_alias=True) for r in v.reference]} for v in verdicts]}))
    else:
        print(table(verdicts))
        print(f"{len(verdicts) * 2 * len(verdicts[0].baseline)} episodes in {wall:.1f} s with {args.workers} workers")
    return 0 if all(v.consistent for v in verdicts) else 1


def _cmd_campaign(args: argparse.Namespace) -> int:
    config = resolve_config(args.config)
    model = ModelOptions(cache_dir=args.cache, mode=args.mode, replicate=args.replicate)
    if isinstance(config, Config) and (args.cache is not None or args.replicate):
        raise plant_cli.BadInput(f"--cache and --replicate apply to model configurations, not {config.value}")
    summary = run_campaign(config, Path(args.out), Path(args.suite), workers=args.workers, resume=args.resume,
                           unfrozen=args.unfrozen, model=None if isinstance(config, Config) else model)
    print(json.dumps(summary) if args.json else (Path(args.out) / "table.md").read_text())
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from scenarios.compare import compare

    result = compare(Path(args.dir_a), Path(args.dir_b), replicates=args.replicates)
    print(json.dumps(result, indent=None if args.json else 2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = plant_cli.build_parser()
    sub = plant_cli.subcommands(parser)
    cal = sub.add_parser("calibrate", help="run every (scenario, seed) under baseline and reference; check classes")
    cal.add_argument("--suite", default=str(BENCHMARK), help="suite JSON (default: the frozen benchmark)")
    cal.add_argument("--workers", type=int, default=2)
    cal.add_argument("--json", action="store_true")
    cal.set_defaults(func=_cmd_calibrate)
    camp = sub.add_parser("campaign", help="run a configuration on every (scenario, seed); resumable")
    camp.add_argument("--config", required=True, help="one of: " + ", ".join(c.value for c in Config)
                      + ", or a model configuration (tep-asm models)")
    camp.add_argument("--cache", default=None, help="response cache directory (model configurations)")
    camp.add_argument("--mode", default="record", choices=("record", "replay", "off"),
                      help="record: cached or live, live responses stored; replay: cache only, no network; off")
    camp.add_argument("--replicate", type=int, default=0, help="replicate index in the cache key (never sent)")
    camp.add_argument("--out", required=True, help="campaign directory")
    camp.add_argument("--workers", type=int, default=2)
    camp.add_argument("--resume", action="store_true", help="continue a campaign in --out")
    camp.add_argument("--suite", default=str(BENCHMARK))
    camp.add_argument("--unfrozen", action="store_true", help="run a suite that differs from the frozen manifest")
    camp.add_argument("--json", action="store_true")
    camp.set_defaults(func=_cmd_campaign)
    cmp_ = sub.add_parser("compare", help="paired statistics of two campaigns")
    cmp_.add_argument("dir_a")
    cmp_.add_argument("dir_b")
    cmp_.add_argument("--replicates", type=int, default=10_000, help="cluster-bootstrap replicates")
    cmp_.add_argument("--json", action="store_true")
    cmp_.set_defaults(func=_cmd_compare)
    return parser


def main(argv: list[str] | None = None) -> int:
    return plant_cli.main(argv, build_parser(), bad_input=(CampaignError,))


if __name__ == "__main__":
    raise SystemExit(main())
