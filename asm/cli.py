"""``tep-asm`` with the ASM layer's commands beside the lower layers' ones."""

from __future__ import annotations

import argparse
import json

from estimation import cli as estimation_cli
from scenarios import cli as scenarios_cli
from tep_casadi import cli as plant_cli


def _cmd_asm_bench(args: argparse.Namespace) -> int:
    from asm.bench import run_asm_benchmark

    report = run_asm_benchmark(repeats=args.repeats).as_dict()
    print(json.dumps(report, indent=None if args.json else 2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = estimation_cli.build_parser()
    sub = plant_cli.subcommands(parser)
    bench = sub.add_parser("asm-bench", help="time the process-state summary and one full validation")
    bench.add_argument("--repeats", type=int, default=15)
    bench.add_argument("--json", action="store_true")
    bench.set_defaults(func=_cmd_asm_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    return plant_cli.main(argv, build_parser(), bad_input=(scenarios_cli.CampaignError,))


if __name__ == "__main__":
    raise SystemExit(main())
