"""``tep-asm whatif``: predict an action from the estimate, and check it on the true plant.

Runs a scenario's plant under the baseline to ``--at`` with the EKF filtering alongside,
then rolls the nominal closed loop forward from the estimate (disturbances held at their
inferred values) under the action and under holding, and finally applies the action to
the true plant (from a snapshot) to show what actually happens.
"""

from __future__ import annotations

import argparse
import json
import math

from pydantic import ValidationError

from scenarios import cli as bench_cli
from scenarios.campaign import BENCHMARK
from scenarios.episode import Config, changes_for, simulator_for
from scenarios.model import load_suite
from tep_casadi import cli as plant_cli
from tep_casadi.disturbances import STEP_H
from tep_casadi.regulatory.actions import parse_action
from tep_casadi.regulatory.closed_loop import STEPS_PER_SCAN

from estimation.ekf import PlantEKF, filter_record
from estimation.whatif import DEFAULT_HORIZON_H, predict, roll_out, state_from_estimate


def _scenario(scenario_id: str):
    for path in (BENCHMARK, BENCHMARK.with_name("pilot.json")):
        suite = load_suite(path)
        if scenario_id in {s.id for s in suite.scenarios}:
            return suite, suite.scenario(scenario_id)
    raise plant_cli.BadInput(f"argument --scenario: unknown scenario {scenario_id!r}")


def run_whatif(args: argparse.Namespace) -> dict:
    suite, scenario = _scenario(args.scenario)
    try:
        action = parse_action(args.action)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "action"
        raise plant_cli.BadInput(f"argument --action: not an action of the interface ({where}: {first['msg']})") from None
    seed = int(plant_cli.parse_seed(args.seed))
    if not (math.isfinite(args.at) and 0 < args.at < suite.horizon_h):
        raise plant_cli.BadInput(f"argument --at: {args.at:g} h must be inside the scenario's 0-{suite.horizon_h:g} h horizon")
    plant_cli.steps_of(args.horizon_h, "--horizon-h")
    scans = int(round(args.at / (STEPS_PER_SCAN * STEP_H)))
    loop = simulator_for(scenario, seed, Config.BASELINE, args.at + args.horizon_h)
    rec = loop.run(scans, changes_for(scenario))
    if loop.state.trip_step is not None:
        raise plant_cli.BadInput(f"argument --at: the plant tripped ({loop.state.trip.reason}) at "
                                 f"{loop.state.time_h:.3f} h, before {args.at:g} h")
    est = filter_record(PlantEKF(), rec.steps, rec.y, rec.xmv, loop.plant.gas_due, loop.plant.product_due)[-1]
    start = state_from_estimate(est, loop.state.step, loop.state.y, rec.xmv[-1])
    w = est.disturbance_vector()
    predicted = predict(start, loop.controller, loop.setpoints, action, args.horizon_h, w)
    hold = predict(start, loop.controller, loop.setpoints, None, args.horizon_h, w)
    actual = roll_out(loop, action, args.horizon_h)
    return {"scenario": scenario.id, "seed": seed, "at_h": round(scans * STEPS_PER_SCAN * STEP_H, 6),
            "horizon_h": args.horizon_h, "action": json.loads(args.action),
            "inferred_disturbances": {k: round(v, 6) for k, v in est.disturbances.items()},
            "predicted": predicted.as_dict(), "hold": hold.as_dict(), "actual": actual.as_dict()}


def _cmd_whatif(args: argparse.Namespace) -> int:
    result = run_whatif(args)
    print(json.dumps(result, indent=None if args.json else 2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = bench_cli.build_parser()
    sub = plant_cli.subcommands(parser)
    wi = sub.add_parser("whatif", help="predict an action from the estimate; compare with the true plant")
    wi.add_argument("--scenario", required=True)
    wi.add_argument("--seed", default="1")
    wi.add_argument("--at", type=float, required=True, help="hours into the scenario")
    wi.add_argument("--action", required=True, help='action JSON, e.g. {"kind": "activate", "component": "trims"}')
    wi.add_argument("--horizon-h", type=float, default=DEFAULT_HORIZON_H)
    wi.add_argument("--json", action="store_true")
    wi.set_defaults(func=_cmd_whatif)
    return parser


def main(argv: list[str] | None = None) -> int:
    return plant_cli.main(argv, build_parser(), bad_input=(bench_cli.CampaignError,))


if __name__ == "__main__":
    raise SystemExit(main())
