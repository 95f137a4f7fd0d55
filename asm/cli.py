"""The ASM layer's commands: the prompt (``describe``, ``prompt-freeze``), the model
configurations (``models``), the local and stand-in model servers, and the layer's own
timings (``asm-bench``, ``llm-bench``). ``scenarios.cli`` composes them into ``tep-asm``."""

from __future__ import annotations

import argparse
import json

from tep_casadi import cli as plant_cli


def _cmd_asm_bench(args: argparse.Namespace) -> int:
    from asm.bench import run_asm_benchmark

    report = run_asm_benchmark(repeats=args.repeats).as_dict()
    print(json.dumps(report, indent=None if args.json else 2))
    return 0


def _cmd_describe(args: argparse.Namespace) -> int:
    """Part B of the prompt, generated from the plant configuration."""
    from asm.prompt import describe_json, part_b_document, part_b_text

    health = args.instrument_health
    print(describe_json(instrument_health=health) if args.json else part_b_text(part_b_document(instrument_health=health)),
          end="" if not args.json else "\n")
    return 0


def _cmd_prompt_freeze(args: argparse.Namespace) -> int:
    from asm.prompt import freeze_part_a

    record = freeze_part_a()
    print(f"prompt Part A frozen: sha256 {record.part_a_sha256} ({record.frozen_utc})")
    return 0


def _cmd_models(args: argparse.Namespace) -> int:
    from asm.llm.configs import configurations

    if args.prices:  # the price table with its sources (asm/data/prices.json)
        from asm.llm.configs import prices

        table = prices().model_dump(mode="json")
        if args.json:
            print(json.dumps(table))
        for model, p in ({} if args.json else table["per_million_tokens"]).items():
            print(f"{model:<28} in {p['input']:g} out {p['output']:g} cache read {p['cache_read']:g} "
                  f"write {p['cache_write']:g} {table['currency']}/MTok; read {p['read_on']} from {p['source']}"
                  + (f"; note: {p['note']}" if p["note"] else ""))
        return 0
    rows = [c.model_dump(mode="json") for c in configurations().values()]
    if args.json:
        print(json.dumps(rows))
    else:
        for c in rows:
            print(f"{c['name']:<28} {c['provider']:<11} {c['model']:<28} effort {c['effort']}, validator {c['validator']}")
    return 0


def _serve(banner: str) -> int:
    """Say where, then wait until interrupted (the server runs in its context)."""
    import time

    print(f"{banner}; Ctrl-C stops it", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        return 0


def _cmd_local_server(args: argparse.Namespace) -> int:
    """Serve the local model until interrupted (the `local` configuration talks to it)."""
    from asm.llm.local import LocalModelMissing, local_server

    try:
        with local_server(args.port) as url:
            return _serve(f"local model serving on {url}")
    except LocalModelMissing as exc:
        raise plant_cli.BadInput(str(exc)) from None
    except RuntimeError as exc:  # the port already answers
        raise plant_cli.BadInput(f"argument --port: {exc}") from None


def _cmd_stub_provider(args: argparse.Namespace) -> int:
    """Serve the rule-following stand-in provider until interrupted."""
    from asm.llm.stub import stub_provider

    server = stub_provider(args.port)
    try:
        url = server.__enter__()  # binds the port: a port in use is one line, not a traceback
    except OSError as exc:
        raise plant_cli.BadInput(f"argument --port: cannot listen on 127.0.0.1:{args.port} ({exc.strerror})") from None
    try:
        return _serve(f"stand-in provider (OpenAI wire format) on {url}; point TEP_ASM_OPENROUTER_BASE_URL at it")
    finally:
        server.__exit__(None, None, None)


def _cmd_llm_bench(args: argparse.Namespace) -> int:
    from asm.llm.bench import run_llm_benchmark

    print(json.dumps(run_llm_benchmark(repeats=args.repeats), indent=None if args.json else 2))
    return 0


def _cmd_cache_verify(args: argparse.Namespace) -> int:
    """Check every entry of a response cache (exit 1 when one is damaged and left)."""
    from pathlib import Path

    from asm.llm.cache import NotACache, ResponseStore

    root = Path(args.dir)
    if not root.is_dir():
        raise plant_cli.BadInput(f"argument DIR: {root} is not a directory")
    try:
        result = ResponseStore(root).verify(repair=args.repair)
    except NotACache as exc:
        raise plant_cli.BadInput(f"argument DIR: {exc}") from None
    for key, what in result.damaged:
        print(f"damaged {key}: {what}{' (removed)' if result.repaired else ''}")
    for path in result.leftovers:
        print(f"leftover {path}{' (removed)' if result.repaired else ''}")
    verb = "removed" if result.repaired else "found"
    print(f"{result.whole} entries whole, {len(result.damaged)} damaged and {len(result.leftovers)} leftover "
          f"temporaries {verb} in {root}")
    return 1 if (result.damaged or result.leftovers) and not result.repaired else 0


def _port(text: str) -> int:
    """A TCP port to listen on, 1..65535 (argparse turns the ValueError into one line)."""
    port = int(text)
    if not 1 <= port <= 65535:
        raise ValueError(text)
    return port


def register(sub) -> None:
    """Add this layer's commands to a ``tep-asm`` sub-command table."""
    bench = sub.add_parser("asm-bench", help="time the process-state summary and one full validation")
    bench.add_argument("--repeats", type=int, default=15)
    bench.add_argument("--json", action="store_true")
    bench.set_defaults(func=_cmd_asm_bench)
    desc = sub.add_parser("describe", help="print Part B of the prompt (the process description)")
    desc.add_argument("--json", action="store_true")
    desc.add_argument("--instrument-health", action="store_true",
                      help="Part B as the fdi configurations see it (the summary's instrument_health field described)")
    desc.set_defaults(func=_cmd_describe)
    freeze = sub.add_parser("prompt-freeze", help="record Part A's hash after a reviewed change")
    freeze.set_defaults(func=_cmd_prompt_freeze)
    models = sub.add_parser("models", help="list the model configurations")
    models.add_argument("--json", action="store_true")
    models.add_argument("--prices", action="store_true", help="the price table, each entry with its source and date")
    models.set_defaults(func=_cmd_models)
    local = sub.add_parser("local-server", help="serve the local model (SmolLM2-135M) on loopback")
    local.add_argument("--port", type=_port, default=8089, help="1..65535")
    local.set_defaults(func=_cmd_local_server)
    stub = sub.add_parser("stub-provider", help="serve a rule-following stand-in provider (no model) on loopback")
    stub.add_argument("--port", type=_port, default=8090, help="1..65535")
    stub.set_defaults(func=_cmd_stub_provider)
    cache = sub.add_parser("cache", help="the model response cache")
    cache_kinds = cache.add_subparsers(dest="cache_command", required=True)
    verify = cache_kinds.add_parser("verify", help="check every entry's digest; list damaged entries")
    verify.add_argument("dir", metavar="DIR", help="response cache directory (--cache of a model campaign)")
    verify.add_argument("--repair", action="store_true", help="remove damaged entries and leftover temporaries")
    verify.set_defaults(func=_cmd_cache_verify)
    llm_bench = sub.add_parser("llm-bench", help="time the model layer per invocation, provider excluded")
    llm_bench.add_argument("--repeats", type=int, default=20)
    llm_bench.add_argument("--json", action="store_true")
    llm_bench.set_defaults(func=_cmd_llm_bench)
