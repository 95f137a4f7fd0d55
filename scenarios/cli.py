"""``tep-asm``: the face on top. It composes each layer's own commands - the plant's
(``tep_casadi.cli``), the ASM layer's (``asm.cli``) - with the benchmark's: calibrate,
campaign, compare, whatif, report, study, bench and quickstart. Nothing imports it.

Bad input gets one line and exit code 2, nothing written or overwritten.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

from pydantic import ValidationError

from asm import cli as asm_cli
from tep_casadi import cli as plant_cli
from tep_casadi.regulatory.closed_loop import SCAN_H
from tep_casadi.files import DirectoryLock, remove_stale_temporaries
from tep_casadi.simulator import MAX_RUN_H
from estimation.whatif import SHADOW_STEP_S

from scenarios.campaign import BENCHMARK, BENCHMARK_V2, BENCHMARK_V3, check_workers, make_out, run_campaign

MAX_WHATIF_H = 48.0  # the longest what-if or validator horizon: an episode
RECHECK_FLOORS = "25,50,100"  # study validator's floors, kPa
COUNTERFACTUAL_FLOORS = "25,50,75,100"  # study validator --counterfactual's
STUDY_WORKERS = 2
CAMPAIGN_WORKERS = 2  # campaign's process pool without --workers

from scenarios.configs import BASELINE_CONFIG, BIAS_TAGS, BUILT_IN, REFERENCE_CONFIG, ModelOptions, Supervision, config
from scenarios.episode import simulator_for
from scenarios.model import MAX_SEED, CampaignError, load_suite


def _fdi_settings(args: argparse.Namespace):
    """The FDI settings the flags give (estimation.fdi.FdiSettings), or one line naming
    the one out of range."""
    from estimation.fdi import FdiSettings

    split = lambda v: None if v is None else tuple(t for t in v.split(",") if t)  # noqa: E731
    kw = {k: v for k, v in (("false_alarm_per_scan", args.fdi_false_alarm), ("threshold", args.fdi_threshold),
                            ("isolation_odds", args.fdi_odds), ("tags", split(args.fdi_tags)),
                            ("valves", split(args.fdi_valves)), ("quiet_pace", args.fdi_quiet_pace)) if v is not None}
    try:
        return FdiSettings(**kw)
    except ValueError as exc:
        raise plant_cli.BadInput(str(exc)) from None


def _matrix_conditions(text: str | None) -> tuple[int, ...]:
    """The matrix's conditions from ``--matrix-idv`` (0 the base case, else an IDV channel
    on from 1 h), or one line naming the entry that is not one."""
    from scenarios.studies import isolation
    from tep_casadi import tags

    if text is None:
        return isolation.CONDITIONS
    out = []
    for part in text.split(","):
        try:
            idv = int(part)
        except ValueError:
            raise plant_cli.BadInput(f"argument --matrix-idv: {part!r} is not 0 or an IDV channel 1..{len(tags.IDV)}") from None
        if not 0 <= idv <= len(tags.IDV):
            raise plant_cli.BadInput(f"argument --matrix-idv: {idv} is not 0 or an IDV channel 1..{len(tags.IDV)}")
        if idv in out:
            raise plant_cli.BadInput(f"argument --matrix-idv: {idv} given twice")
        out.append(idv)
    return tuple(out)


def _cmd_detection(args: argparse.Namespace) -> int:
    from scenarios.studies.detection import study as detection_study
    from scenarios.studies import isolation

    settings = _fdi_settings(args)
    conditions = _matrix_conditions(args.matrix_idv)
    if args.matrix_idv is not None and not args.matrix:
        raise plant_cli.BadInput("argument --matrix-idv: only with --matrix")
    workers = STUDY_WORKERS if args.workers is None else args.workers
    if workers < 1:
        raise plant_cli.BadInput(f"argument --workers: must be at least 1, not {workers}")
    check_workers(workers)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise plant_cli.BadInput(f"argument --out: {out} exists and is not a directory")
    # the suite is read before --out is made: a suite refused leaves nothing behind
    suite = None if args.matrix or args.fault_free else load_suite(Path(args.suite))
    if suite is not None and not any(s.faults for s in suite.scenarios):
        raise plant_cli.BadInput(f"--suite {args.suite}: no scenario has an I/O fault to detect")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise plant_cli.BadInput(f"argument --out: cannot create {out}: {exc.strerror}") from None
    if suite is None:
        if args.matrix:
            rows = isolation.matrix(out, workers, settings=settings, conditions=conditions)
            print(Path(out, "isolation_matrix.md").read_text(), end="")
            print(f"{len(rows)} injected faults", file=sys.stderr)
        if args.fault_free:
            rows = isolation.fault_free(out, workers, settings=settings)
            print(Path(out, "fault_free.md").read_text(), end="")
            print(f"{len(rows)} fault-free runs", file=sys.stderr)
        return 0
    rows = detection_study(suite, out, settings=settings, workers=workers)
    print(Path(out, "detection.md").read_text(), end="")
    print(f"{len(rows)} episodes", file=sys.stderr)
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from scenarios.calibrate import calibrate, table

    check_workers(args.workers)
    t0 = time.perf_counter()
    verdicts = calibrate(Path(args.suite), workers=args.workers,
                         oracle_campaign=None if args.oracle_campaign is None else Path(args.oracle_campaign))
    wall = time.perf_counter() - t0
    if args.json:
        print(json.dumps({"consistent": sum(v.consistent for v in verdicts), "scenarios": len(verdicts),
                          "wall_s": round(wall, 2),
                          "verdicts": [{"scenario": v.scenario.id, "class": v.scenario.scenario_class.value,
                                        "consistent": v.consistent, "why": v.why,
                                        "baseline": [r.model_dump(by_alias=True) for r in v.baseline],
                                        "reference": [r.model_dump(by_alias=True) for r in v.reference],
                                        "search_oracle": [r.model_dump(by_alias=True) for r in v.oracle]}
                                       for v in verdicts]}))
    else:
        print(table(verdicts))
        n = sum(len(v.baseline) + len(v.reference) for v in verdicts)
        n_oracle = sum(len(v.oracle) for v in verdicts)
        read = f" ({n_oracle} search-oracle episodes read from {args.oracle_campaign})" if args.oracle_campaign else ""
        n += 0 if args.oracle_campaign else n_oracle
        print(f"{n} episodes in {wall:.1f} s with {args.workers} workers{read}")
    return 0 if all(v.consistent for v in verdicts) else 1


def _cmd_campaign(args: argparse.Namespace) -> int:
    cfg = config(args.config)
    is_model = cfg.supervision is Supervision.MODEL
    if not is_model and (args.cache is not None or args.replicate):
        raise plant_cli.BadInput(f"--cache and --replicate apply to model configurations, not {cfg.name}")
    if args.scheduler is not None and args.workers is not None:
        raise plant_cli.BadInput("argument --workers: not with --scheduler (the cluster's workers run the episodes)")
    model = ModelOptions(cache_dir=args.cache, mode=args.mode, replicate=args.replicate) if is_model else None
    workers = CAMPAIGN_WORKERS if args.workers is None else args.workers
    summary = run_campaign(cfg, Path(args.out), Path(args.suite), workers=workers, resume=args.resume,
                           unfrozen=args.unfrozen, model=model, scheduler=args.scheduler)
    print(summary.model_dump_json() if args.json else (Path(args.out) / "table.md").read_text())
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from scenarios.compare import compare

    result = compare(Path(args.dir_a), Path(args.dir_b), replicates=args.replicates)
    print(json.dumps(result, indent=None if args.json else 2))
    return 0


def _cmd_whatif(args: argparse.Namespace) -> int:
    """Predict an action from the estimate and check it on the true plant (docs/estimation.md):
    the scenario's plant under the baseline to ``--at`` with the EKF alongside, the
    shadow from the estimate under the action and under holding, then the true plant."""
    print(json.dumps(run_whatif(args), indent=None if args.json else 2))
    return 0


def _cmd_mcp(args: argparse.Namespace) -> int:
    """Serve one supervised episode over stdio to an MCP client (scenarios/mcp_server.py);
    everything is checked before the server starts, so a refusal is one line on stderr."""
    from scenarios.mcp_server import serve

    paths = [Path(args.suite)] if args.suite else [BENCHMARK, BENCHMARK_V2, BENCHMARK_V3]
    found = None
    for path in paths:
        try:
            suite = load_suite(path)
        except CampaignError as exc:
            raise plant_cli.BadInput(f"argument --suite: {exc}") from None
        if args.scenario in {s.id for s in suite.scenarios}:
            found = suite, suite.scenario(args.scenario)
            break
    if found is None:
        raise plant_cli.BadInput(f"argument --scenario: unknown scenario {args.scenario!r}")
    suite, scenario = found
    try:
        cfg = config(args.config)
    except CampaignError as exc:
        raise plant_cli.BadInput(f"argument --config: {exc}") from None
    if not cfg.supervised:
        raise plant_cli.BadInput(f"argument --config: {cfg.name} has no supervisor to replace; choose a supervised "
                                 "configuration (e.g. scripted, scripted-oracle)")
    horizon_h = suite.horizon_h if args.horizon_h is None else args.horizon_h
    if not 0 < horizon_h <= suite.horizon_h:
        raise plant_cli.BadInput(f"argument --horizon-h: {horizon_h:g} h must be in (0, {suite.horizon_h:g}]")
    if not 1 <= args.seed <= MAX_SEED:  # as a suite's seeds: the kernel's generators run modulo 2^32
        raise plant_cli.BadInput(f"argument --seed: {args.seed} must be in 1..{MAX_SEED}")
    # --out is made, locked and checked empty inside serve, before the server starts
    serve(scenario, args.seed, cfg, horizon_h, None if args.out is None else Path(args.out))
    return 0


def _whatif_scenario(scenario_id: str):
    for path in (BENCHMARK, BENCHMARK.with_name("pilot.json")):
        suite = load_suite(path)
        if scenario_id in {s.id for s in suite.scenarios}:
            return suite, suite.scenario(scenario_id)
    raise plant_cli.BadInput(f"argument --scenario: unknown scenario {scenario_id!r}")


def run_whatif(args: argparse.Namespace) -> dict:
    """The prediction under the action and under holding, and the true plant's answer."""
    from estimation.ekf import PlantEKF, filter_record
    from estimation.whatif import roll_out, roll_out_batch, shadow_stride, state_from_estimate
    from asm.interface import setpoint_outside_range
    from tep_casadi.disturbances import STEP_H
    from tep_casadi.regulatory.actions import parse_action
    from tep_casadi.regulatory.closed_loop import STEPS_PER_SCAN
    from tep_casadi.regulatory.controller import BASELINE

    suite, scenario = _whatif_scenario(args.scenario)
    try:
        action = parse_action(args.action)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "action"
        raise plant_cli.BadInput(f"argument --action: not an action of the interface ({where}: {first['msg']})") from None
    outside = setpoint_outside_range(action)
    if outside is not None:
        raise plant_cli.BadInput(f"argument --action: {outside}")
    seed = int(plant_cli.parse_seed(args.seed))
    if not (math.isfinite(args.at) and 0 < args.at < suite.horizon_h):
        raise plant_cli.BadInput(f"argument --at: {args.at:g} h must be inside the scenario's 0-{suite.horizon_h:g} h horizon")
    plant_cli.steps_of(args.horizon_h, "--horizon-h", max_hours=MAX_WHATIF_H)
    try:
        shadow_stride(args.shadow_step_s)
    except ValueError as exc:
        raise plant_cli.BadInput(f"argument --shadow-step-s: {exc}") from None
    scans = int(round(args.at / (STEPS_PER_SCAN * STEP_H)))
    loop = simulator_for(scenario, seed, BASELINE, args.at + args.horizon_h)
    rec = loop.run(scans, scenario.setpoints)
    if loop.state.trip_step is not None:
        raise plant_cli.BadInput(f"argument --at: the plant tripped ({loop.state.trip.reason}) at "
                                 f"{loop.state.time_h:.3f} h, before {args.at:g} h")
    est = filter_record(PlantEKF(), rec.steps, rec.y, rec.xmv, loop.plant.gas_due, loop.plant.product_due)[-1]
    start = state_from_estimate(est, loop.state.step, loop.state.y, rec.xmv[-1])
    w = est.disturbance_vector()
    predicted, hold = roll_out_batch(start, loop.controller, loop.setpoints, [action, None], args.horizon_h, w,
                                     args.shadow_step_s)
    actual = roll_out(loop, action, args.horizon_h)
    return {"scenario": scenario.id, "seed": seed, "at_h": round(scans * STEPS_PER_SCAN * STEP_H, 6),
            "horizon_h": args.horizon_h, "shadow_step_s": args.shadow_step_s, "action": json.loads(args.action),
            "inferred_disturbances": {k: round(v, 6) for k, v in est.disturbances.items()},
            "predicted": predicted.as_dict(), "hold": hold.as_dict(), "actual": actual.as_dict()}


def _cmd_report(args: argparse.Namespace) -> int:
    from scenarios.report.build import build_report

    if args.replicates < 1:
        raise plant_cli.BadInput(f"argument --replicates: {args.replicates} must be at least 1")
    if args.workers < 1:
        raise plant_cli.BadInput(f"argument --workers: {args.workers} must be at least 1")
    check_workers(args.workers)
    report = build_report([Path(d) for d in args.dirs], Path(args.out), replicates=args.replicates,
                          workers=args.workers, cache=not args.no_cache)
    f = report.figures
    print(f"figures: {f.drawn} drawn, {f.cached} from the cache" + (f" ({f.damaged} damaged entries redrawn)"
                                                                       if f.damaged else ""), file=sys.stderr)
    if f.unstored:
        print(f"figure cache not written ({f.unstored}); the report is whole", file=sys.stderr)
    print(f"report written to {report.path}: open {report.index}")
    print((report.path / "tables" / "headline.md").read_text(), end="")
    return 0


def _numbers(text: str, flag: str, positive: bool) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise plant_cli.BadInput(f"argument {flag}: {text!r} is not a comma-separated list of numbers") from None
    if not values or any(not math.isfinite(v) or (v <= 0 if positive else v < 0) for v in values):
        raise plant_cli.BadInput(f"argument {flag}: {text!r} needs finite numbers {'> 0' if positive else '>= 0'}")
    return values


def _cmd_study(args: argparse.Namespace) -> int:
    from scenarios.report.load import load
    from scenarios.studies.validator import study_markdown, validator_study, write_study

    if args.counterfactual:
        return _cmd_counterfactual(args)
    if args.workers is not None:
        raise plant_cli.BadInput("argument --workers: only with --counterfactual (the re-check runs on "
                                 f"{STUDY_WORKERS} processes)")
    horizons = _study_horizons(args.horizons)
    floors = _numbers(args.floors or RECHECK_FLOORS, "--floors", positive=False)
    _temperature_floor(args.temperature_floor)
    out = Path(args.out) if args.out else Path(args.campaign) / "validator_study"
    if out.exists() and not out.is_dir():
        raise plant_cli.BadInput(f"argument --out: {out} exists and is not a directory")
    campaign = load(Path(args.campaign))
    make_out(out)  # before the study runs: an --out that cannot be made loses nothing
    result = validator_study(campaign, horizons, floors, args.temperature_floor)
    write_study(result, out)
    print(study_markdown(result), end="")
    print(f"written to {out}")
    return 0 if result.consistent else 1


def _temperature_floor(floor: float | None) -> None:
    """A temperature margin floor is a finite number of degC, not below zero."""
    if floor is not None and not (math.isfinite(floor) and floor >= 0):
        raise plant_cli.BadInput(f"argument --temperature-floor: {floor:g} is not a floor >= 0 degC")


def _study_horizons(text: str) -> list[float]:
    horizons = _numbers(text, "--horizons", positive=True)
    short = [h for h in horizons if h < SCAN_H or h > MAX_WHATIF_H]
    if short:
        raise plant_cli.BadInput(f"argument --horizons: {short[0]:g} h is outside one 36-s scan ({SCAN_H:g} h) to "
                                 f"{MAX_WHATIF_H:g} h")
    return horizons


def _cmd_counterfactual(args: argparse.Namespace) -> int:
    from scenarios.studies.counterfactual import (check_campaign, counterfactual_markdown, counterfactual_study,
                                                 write_counterfactual)
    from scenarios.report.load import load

    horizons = _study_horizons(args.horizons)
    floors = _numbers(args.floors or COUNTERFACTUAL_FLOORS, "--floors", positive=False)
    if args.temperature_floor is not None:
        raise plant_cli.BadInput("argument --temperature-floor: not with --counterfactual (its re-runs keep the "
                                 "validator's default temperature floor)")
    workers = STUDY_WORKERS if args.workers is None else args.workers
    if workers < 1:
        raise plant_cli.BadInput(f"argument --workers: {workers} is not a positive count")
    check_workers(workers)
    out = Path(args.out) if args.out else Path(args.campaign) / "validator_counterfactual"
    if out.exists() and not out.is_dir():
        raise plant_cli.BadInput(f"argument --out: {out} exists and is not a directory")
    if not (Path(args.campaign) / "manifest.json").is_file():
        raise plant_cli.BadInput(f"argument --campaign: {args.campaign} is not a campaign directory "
                                 "(no manifest.json)")
    campaign = load(Path(args.campaign))
    check_campaign(campaign)  # refused before anything runs
    make_out(out)
    result = counterfactual_study(campaign, horizons, floors, workers, progress=sys.stderr)
    write_counterfactual(result, out)
    print(counterfactual_markdown(result), end="")
    print(f"written to {out}")
    return 0 if result.consistent else 1


def _cmd_soundness(args: argparse.Namespace) -> int:
    from scenarios.studies.soundness import (Settings, campaign_study, markdown, stress_study, stress_suites,
                                             studied_campaign, write)

    if (args.campaign is None) == (args.stress is None):
        raise plant_cli.BadInput("study soundness: give exactly one of --campaign DIR and --stress N")
    if args.resume and args.stress is None:
        raise plant_cli.BadInput("argument --resume: only a --stress study keeps pieces to resume from")
    if args.stress is not None and args.stress < 1:
        raise plant_cli.BadInput(f"argument --stress: {args.stress} is not a positive number of proposals")
    if args.workers < 1:
        raise plant_cli.BadInput(f"argument --workers: {args.workers} is not a positive count")
    check_workers(args.workers)
    horizons = _study_horizons(args.horizons)
    floors = _numbers(args.floors, "--floors", positive=False)
    _temperature_floor(args.temperature_floor)
    if args.out:
        out = Path(args.out)
    elif args.campaign is not None:
        out = Path(args.campaign) / "soundness"
    else:
        raise plant_cli.BadInput("study soundness --stress: give --out DIR")
    if out.exists() and not out.is_dir():
        raise plant_cli.BadInput(f"argument --out: {out} exists and is not a directory")
    settings = Settings(tuple(horizons), tuple(floors), *(() if args.temperature_floor is None
                                                          else (args.temperature_floor,)),
                        **({"bias_tags": BIAS_TAGS} if args.bias_start else {}), fdi=args.fdi_start)
    if args.starts is not None:
        only = tuple(x.strip() for x in args.starts.split(","))
        unknown = [x for x in only if x not in settings.available]
        if unknown or not all(only):
            raise plant_cli.BadInput(f"argument --starts: {', '.join(unknown) or repr(args.starts)} is not a start of "
                                     f"this study (one of: {', '.join(settings.available)})")
        settings = replace(settings, only=tuple(dict.fromkeys(only)))
    if args.campaign is not None:
        if not (Path(args.campaign) / "manifest.json").is_file():
            raise plant_cli.BadInput(f"argument --campaign: {args.campaign} is not a campaign directory "
                                     "(no manifest.json)")
        camp = studied_campaign(Path(args.campaign))  # refused before --out is made
        make_out(out)  # before the study runs: an --out that cannot be made loses nothing
        result = campaign_study(camp, settings, args.workers)
    else:
        suites = [Path(x) for x in args.suite] if args.suite else None
        for x in suites or ():
            if not x.is_file():
                raise plant_cli.BadInput(f"argument --suite: {x} is not a file")
        loaded = stress_suites(*(() if suites is None else (tuple(suites),)))  # read before --out is made
        make_out(out)
        with DirectoryLock(out, "soundness study") as lock:
            if lock.took_over:
                print(f"{out}: taking over the lock its last holder left ({lock.took_over})", file=sys.stderr)
            remove_stale_temporaries(*(p for p in [out, *out.glob("checkpoints/**/")] if p.is_dir()))
            result = stress_study(args.stress, args.seed, settings, args.workers, loaded, out, args.resume)
            write(result, out)
        if result.recomputed:
            print(f"{out}: computed again, their kept bytes failing their hash: {', '.join(result.recomputed)}",
                  file=sys.stderr)
        print(markdown(result), end="")
        print(f"written to {out}")
        return 0
    write(result, out)
    print(markdown(result), end="")
    print(f"written to {out}")
    return 1 if result.disagreements else 0


def _cmd_shadow_step(args: argparse.Namespace) -> int:
    from scenarios.report.load import load
    from scenarios.studies.shadow_step import shadow_starts, shadow_step_markdown, shadow_step_study, write_shadow_step

    if not (math.isfinite(args.horizon_h) and SCAN_H <= args.horizon_h <= MAX_WHATIF_H):
        raise plant_cli.BadInput(f"argument --horizon-h: {args.horizon_h:g} h is outside one 36-s scan "
                                 f"({SCAN_H:g} h) to {MAX_WHATIF_H:g} h")
    if args.limit is not None and args.limit < 1:
        raise plant_cli.BadInput(f"argument --limit: {args.limit} is not a positive number of starts")
    out = Path(args.out) if args.out else Path(args.campaign) / "shadow_step"
    if out.exists() and not out.is_dir():
        raise plant_cli.BadInput(f"argument --out: {out} exists and is not a directory")
    campaign = load(Path(args.campaign))
    shadow_starts(campaign)  # refused before --out is made
    make_out(out)  # before the study runs: an --out that cannot be made loses nothing
    study = shadow_step_study(campaign, horizon_h=args.horizon_h, limit=args.limit)
    write_shadow_step(study, out)
    print(shadow_step_markdown(study), end="")
    print(f"written to {out}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    """Each layer's timings from its own bench module and the benchmark's own, in one run
    (so ratios compare)."""
    from scenarios.bench import run_all

    if not (math.isfinite(args.hours) and 0 < args.hours <= MAX_RUN_H):
        raise plant_cli.BadInput(f"argument --hours: {args.hours:g} is not a run length in (0, {MAX_RUN_H:g}] h")
    if args.repeats < 1:
        raise plant_cli.BadInput(f"argument --repeats: {args.repeats} is not a positive count")
    dirs = [Path(d) for d in args.report or ()]
    for d in dirs:
        if not (d / "manifest.json").is_file():
            raise plant_cli.BadInput(f"argument --report: {d} is not a campaign directory (no manifest.json)")
    report = run_all(hours=args.hours, repeats=args.repeats, compile_fresh=args.compile, campaigns=dirs)
    if args.json:
        print(json.dumps(report))
    else:
        print(json.dumps({k: v for k, v in report.items() if k != "rows"}, indent=2))
        for row in report["rows"]:
            mark = {True: "meets", False: "MISSES", None: "-"}[row["meets"]]
            hps = "" if row["simulated_h_per_s"] is None else f"  ({row['simulated_h_per_s']:g} simulated h/s)"
            print(f"{row['what']}: {row['figure']} {row['unit']} (goal {row['goal']}: {mark}){hps}")
    return 0


def _cmd_quickstart(args: argparse.Namespace) -> int:
    """The benchmark's two configurations that need no model, compared and reported."""
    from scenarios.compare import compare
    from scenarios.report.build import build_report

    check_workers(args.workers)  # before the first campaign says it starts
    out = Path(args.out)
    dirs = [out / c.label for c in (BASELINE_CONFIG, REFERENCE_CONFIG)]
    for d in dirs:
        print(f"campaign {d.name}: {Path(args.suite).name} into {d}", file=sys.stderr)
        run_campaign(d.name, d, Path(args.suite), workers=args.workers, resume=True, unfrozen=args.unfrozen)
        print((d / "table.md").read_text(), end="")
    result = compare(dirs[1], dirs[0], replicates=10_000)
    print(f"reference vs baseline: {result['b']} episodes held only by the reference, {result['c']} only by the "
          f"baseline; difference {result['delta']:+.3f} (95% CI {result['ci95'][0]:+.3f} to {result['ci95'][1]:+.3f}), "
          f"exact McNemar p = {result['mcnemar_p']:.2g}")
    report = build_report(dirs, out / "report", workers=args.workers)
    print(f"report written to {report.path}: open {report.index}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = plant_cli.build_parser()
    sub = plant_cli.subcommands(parser)
    asm_cli.register(sub)
    bench = sub.add_parser("bench", help="time the plant, the closed loop and the estimator (and tep-studio beside them)")
    bench.add_argument("--hours", type=float, default=2.0, help="simulated time of the timed open-loop run, h")
    bench.add_argument("--json", action="store_true", help="one line of JSON, the table's rows included")
    bench.add_argument("--repeats", type=int, default=1, help="repeats of the 48-h episodes (best is kept)")
    bench.add_argument("--compile", action="store_true",
                       help="also compile the sensitivity Jacobians into an empty cache (minutes)")
    bench.add_argument("--report", nargs=2, metavar="CAMPAIGN", default=None,
                       help="also time `report` over two campaign directories, cold and warm")
    bench.set_defaults(func=_cmd_bench)
    quick = sub.add_parser("quickstart", help="run the baseline and reference campaigns, compare and report them")
    quick.add_argument("--out", default="runs", help="folder for the two campaigns and the report (default: runs)")
    quick.add_argument("--workers", type=int, default=2)
    quick.add_argument("--suite", default=str(BENCHMARK), help="suite JSON (default: the frozen benchmark)")
    quick.add_argument("--unfrozen", action="store_true", help="run a suite that differs from the frozen manifest")
    quick.set_defaults(func=_cmd_quickstart)
    cal = sub.add_parser("calibrate", help="run every (scenario, seed) under baseline and reference (and the search "
                                           "oracle for a second-suite scenario); check the membership rules")
    cal.add_argument("--suite", default=str(BENCHMARK), help="suite JSON (default: the frozen benchmark)")
    cal.add_argument("--oracle-campaign", default=None,
                     help="a search-oracle campaign of the same suite whose episodes stand for re-running it")
    cal.add_argument("--workers", type=int, default=2)
    cal.add_argument("--json", action="store_true")
    cal.set_defaults(func=_cmd_calibrate)
    camp = sub.add_parser("campaign", help="run a configuration on every (scenario, seed); resumable")
    camp.add_argument("--config", required=True, help="one of: " + ", ".join(c.name for c in BUILT_IN)
                      + ", or a model configuration (tep-asm models)")
    camp.add_argument("--cache", default=None, help="response cache directory (model configurations)")
    camp.add_argument("--mode", default="record", choices=("record", "replay", "off"),
                      help="record: cached or live, live responses stored; replay: cache only, no network; off")
    camp.add_argument("--replicate", type=int, default=0, help="replicate index in the cache key (never sent)")
    camp.add_argument("--out", required=True, help="campaign directory")
    camp.add_argument("--workers", type=int, default=None,
                      help=f"worker processes of the local pool (default: {CAMPAIGN_WORKERS}; not with --scheduler)")
    camp.add_argument("--scheduler", default=None, metavar="ADDRESS",
                      help="run on a dask cluster: a scheduler's address (tcp://HOST:8786), or local:N for a cluster "
                           "of N processes started for this campaign (the distributed extra)")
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
    wi = sub.add_parser("whatif", help="predict an action from the estimate; compare with the true plant")
    wi.add_argument("--scenario", required=True)
    wi.add_argument("--seed", default="1")
    wi.add_argument("--at", type=float, required=True, help="hours into the scenario")
    wi.add_argument("--action", required=True, help='action JSON, e.g. {"kind": "activate", "component": "trims"}')
    wi.add_argument("--horizon-h", type=float, default=6.0, help=f"rollout horizon, h (at most {MAX_WHATIF_H:g})")
    wi.add_argument("--shadow-step-s", type=float, default=SHADOW_STEP_S,
                    help=f"the shadow's RK4 step, s: 1.8, 3.6 or 7.2 (default {SHADOW_STEP_S:g}; the plant keeps 1.8)")
    wi.add_argument("--json", action="store_true")
    wi.set_defaults(func=_cmd_whatif)
    mcp = sub.add_parser("mcp", help="serve one supervised episode to an MCP client over stdio (the client "
                                     "is the supervisor)")
    mcp.add_argument("--scenario", required=True, help="a scenario id of the suite (default: v1, then v2, then v3)")
    mcp.add_argument("--seed", type=int, default=1, help="the episode's noise seed")
    mcp.add_argument("--config", default="scripted",
                     help="the supervised configuration whose regulatory layer, validator and shadow start the "
                          "episode uses; its supervisor is the client")
    mcp.add_argument("--suite", default=None, help="suite JSON (default: search v1, then v2)")
    mcp.add_argument("--horizon-h", type=float, default=None, help="episode length, h (default: the suite's)")
    mcp.add_argument("--out", default=None,
                     help="directory for the ended episode's episodes.jsonl line, log and supervisor record")
    mcp.set_defaults(func=_cmd_mcp)
    report = sub.add_parser("report", help="the paper's tables and figures and the episode viewer from campaigns")
    report.add_argument("dirs", nargs="+", help="campaign directories of one suite, or inspect logs (LOG.eval, LOG.eval#EPOCH)")
    report.add_argument("--out", required=True, help="report directory (a previous report there is replaced)")
    report.add_argument("--replicates", type=int, default=2000, help="cluster-bootstrap replicates per contrast")
    report.add_argument("--workers", type=int, default=2, help="processes drawing the figures (default: 2)")
    report.add_argument("--no-cache", action="store_true",
                        help="draw every figure, neither reading nor filling the figure cache")
    report.set_defaults(func=_cmd_report)
    study = sub.add_parser("study", help="studies over recorded campaigns")
    kinds = study.add_subparsers(dest="study", required=True)
    val = kinds.add_parser("validator", help="re-check every recorded proposal under other shadow horizons and "
                                             "floors (--counterfactual: re-run whole episodes under each)")
    val.add_argument("--campaign", required=True, help="a supervised campaign with the full validator")
    val.add_argument("--horizons", default="2,4,6,8",
                     help=f"shadow horizons, h (comma-separated; each from one scan, {SCAN_H:g}, to {MAX_WHATIF_H:g})")
    val.add_argument("--floors", default=None,
                     help=f"reactor-pressure margin floors, kPa (comma-separated; default {RECHECK_FLOORS}, "
                          f"with --counterfactual {COUNTERFACTUAL_FLOORS})")
    val.add_argument("--temperature-floor", type=float, default=None, help="temperature margin floor, degC")
    val.add_argument("--counterfactual", action="store_true",
                     help="re-run every episode under each setting, labelled by ground truth, instead of re-checking "
                          "the recorded proposals")
    val.add_argument("--workers", type=int, default=None,
                     help=f"with --counterfactual: worker processes (default: {STUDY_WORKERS})")
    val.add_argument("--out", default=None, help="output directory (default: CAMPAIGN/validator_study; "
                                                 "with --counterfactual CAMPAIGN/validator_counterfactual)")
    val.set_defaults(func=_cmd_study)
    det = kinds.add_parser("detection", help="fault detection measured: the residuals, the EKF bias state, the fault "
                                             "isolation and the PCA validity index per faulted scenario of a suite "
                                             "(reference regulatory layer, no supervisor), or --matrix, --fault-free")
    det.add_argument("--suite", default=str(BENCHMARK_V2), help="suite JSON (default: the second benchmark)")
    det.add_argument("--out", required=True, help="output directory (detection.json, detection.md)")
    det.add_argument("--matrix", action="store_true",
                     help="the isolation matrix instead: every continuous XMEAS biased, drifting (each sign) and "
                          "frozen, every XMV stuck, at the base case and under IDV 1 and IDV 4 (isolation_matrix.md)")
    det.add_argument("--matrix-idv", default=None, metavar="N,...",
                     help="with --matrix: the conditions, 0 for the base case or an IDV channel on from 1 h "
                          "(default 0,1,4)")
    det.add_argument("--fault-free", action="store_true",
                     help="false isolations instead: IDV 1-28 over 48 h and the first suite's episodes, no "
                          "instrument fault (fault_free.md)")
    det.add_argument("--workers", type=int, default=None, help=f"worker processes (default: {STUDY_WORKERS})")
    det.add_argument("--fdi-false-alarm", type=float, default=None, metavar="P",
                     help="the fault tests' false-alarm probability per scan (default 1e-3)")
    det.add_argument("--fdi-threshold", type=float, default=None, metavar="LLR",
                     help="their detection threshold itself, a log-likelihood ratio (instead of --fdi-false-alarm)")
    det.add_argument("--fdi-odds", type=float, default=None, help="the isolation odds (default 100)")
    det.add_argument("--fdi-tags", default=None, metavar="TAG,...",
                     help="the continuous XMEAS the tests doubt (default: all 22)")
    det.add_argument("--fdi-valves", default=None, metavar="XMV,...", help="the valves they doubt (default: all 12)")
    det.add_argument("--fdi-quiet-pace", type=float, default=None, metavar="F",
                     help="the estimated disturbances' walk while none is found moving, a fraction of the default "
                          "walk (default: FdiSettings.quiet_pace)")
    det.set_defaults(func=_cmd_detection)
    snd = kinds.add_parser("soundness", help="the validator against the true counterfactual: every proposal labelled "
                                             "by rolling the true plant under it and holding")
    snd.add_argument("--campaign", default=None, help="label a supervised campaign's recorded proposals")
    snd.add_argument("--stress", type=int, default=None, metavar="N",
                     help="draw N proposals at the scripted supervisor's invocation instants of both suites")
    snd.add_argument("--seed", type=int, default=1, help="the stress set's seed")
    snd.add_argument("--suite", action="append", default=None,
                     help="a suite whose instants the stress set draws at (repeatable; default: both benchmarks)")
    snd.add_argument("--horizons", default="6", help="validator horizons, h (comma-separated)")
    snd.add_argument("--floors", default="50", help="reactor-pressure margin floors, kPa (comma-separated)")
    snd.add_argument("--temperature-floor", type=float, default=None, help="temperature margin floor, degC")
    snd.add_argument("--bias-start", action="store_true",
                     help="also judge from an EKF with the -bias configurations' bias states (start ekf-bias)")
    snd.add_argument("--fdi-start", action="store_true",
                     help="also judge every proposal from the fault-isolating estimate (start ekf-fdi, the -fdi "
                          "configurations' shadow)")
    snd.add_argument("--starts", default=None, metavar="START,...",
                     help="judge from these shadow starts alone (default: every one: ekf, nominal, oracle, and "
                          "ekf-bias, ekf-fdi when asked for)")
    snd.add_argument("--workers", type=int, default=2, help="worker processes (default: 2)")
    snd.add_argument("--out", default=None, help="output directory (default: CAMPAIGN/soundness)")
    snd.add_argument("--resume", action="store_true",
                     help="--stress: go on from the episodes a stopped run of the same study finished "
                          "(OUT/checkpoints)")
    snd.set_defaults(func=_cmd_soundness)
    step = kinds.add_parser("shadow-step", help="the shadow's 6-h prediction error at a 3.6-s and 7.2-s RK4 step "
                                                "against 1.8 s, from every start a campaign logged")
    step.add_argument("--campaign", required=True, help="a supervised campaign with the shadow on")
    step.add_argument("--horizon-h", type=float, default=6.0, help="rollout horizon, h")
    step.add_argument("--limit", type=int, default=None, help="use only the first N logged starts")
    step.add_argument("--out", default=None, help="output directory (default: CAMPAIGN/shadow_step)")
    step.set_defaults(func=_cmd_shadow_step)
    return parser


def main(argv: list[str] | None = None) -> int:
    return plant_cli.main(argv, build_parser())


if __name__ == "__main__":
    raise SystemExit(main())
