"""A supervisor as an MCP client: the official ``mcp`` SDK's client drives one episode
served by ``tep-asm mcp`` over stdio (docs/plugging-in.md).

The policy is the one of ``my_supervisor.py``, written against the tools instead of the
Python protocol: on an active alarm it switches on a standing protection, but only if
``what_if`` shows it does no worse than holding; otherwise it holds. Run it:

    python docs/examples/mcp_client.py [SCENARIO] [SEED] [HORIZON_H]

It prints the episode's outcome; the server writes its episodes.jsonl line, log and
supervisor record to a temporary directory, whose path it prints.
"""

import asyncio
import json
import os
import sys
import tempfile
from typing import Awaitable, Callable

from mcp import Client
from mcp.client.stdio import StdioServerParameters
from mcp.types import Implementation

WhatIf = Callable[[dict | None], Awaitable[dict]]


async def protect_on_alarm(document: dict, rejected: list, what_if: WhatIf) -> dict:
    """One decision from the summary document: the proposal as JSON data."""
    on = set(document.get("controller", {}).get("protections_on", []))
    hold = {"diagnosis": "unknown" if document["active_alarms"] else "none", "action": {"kind": "none"}}
    if not document["active_alarms"] or rejected:
        return hold
    missing = [c for c in ("overrides", "trims") if c not in on]
    if not missing:
        return hold
    action = {"kind": "activate", "component": missing[0]}
    if_held, if_acted = await what_if(None), await what_if(action)
    worse = if_held["outcome"]["within_constraints"] and not if_acted["outcome"]["within_constraints"]
    return hold if worse else {"diagnosis": "unknown", "action": action}


async def call(client: Client, tool: str, **arguments) -> dict:
    result = await client.call_tool(tool, arguments)
    if result.is_error:
        raise RuntimeError(result.content[0].text)
    return json.loads(result.content[0].text)


async def drive(server: StdioServerParameters, policy=protect_on_alarm) -> dict:
    """Run the episode to its end under ``policy``; returns the final status()."""
    async with Client(server, client_info=Implementation(name="protect-on-alarm", version="1.0")) as client:
        while not (status := await call(client, "status"))["finished"]:
            summary = await call(client, "summary")
            proposal = await policy(summary["document"], summary["rejected"],
                                    lambda action: call(client, "what_if", action=action))
            await call(client, "propose", action=proposal["action"], diagnosis=proposal["diagnosis"])
        return status


# OpenBLAS picks its kernels from these (OPENBLAS_CORETYPE names a processor family; the
# thread counts), and each family's kernels round differently. The SDK's default environment
# leaves them out, so they are passed on: the served episode then computes, digit for digit,
# what this process would.
NUMERICS = ("OPENBLAS_", "OMP_", "MKL_")


def server_for(scenario: str, seed: int, horizon_h: float, out: str, config: str = "scripted-oracle"
               ) -> StdioServerParameters:
    return StdioServerParameters(command=sys.executable, args=[
        "-m", "scenarios.cli", "mcp", "--scenario", scenario, "--seed", str(seed), "--config", config,
        "--horizon-h", str(horizon_h), "--out", out],
        env={k: v for k, v in os.environ.items() if k.startswith(NUMERICS)})


if __name__ == "__main__":
    scenario, seed, horizon_h = (sys.argv[1:] + ["S1", "1", "12"][len(sys.argv) - 1:])[:3]
    out = tempfile.mkdtemp(prefix="tep-asm-mcp-")
    status = asyncio.run(drive(server_for(scenario, int(seed), float(horizon_h), out + "/episode")))
    print(f"{scenario}: tripped {status['tripped']}, {status['invocation']} invocations, "
          f"{status['accepted_actions']} actions accepted; episode written to {out}/episode")
