"""The supervisory task as a Model Context Protocol server (the official ``mcp`` SDK).

``tep-asm mcp --scenario ID --seed S --config C`` serves one supervised episode over
stdio. The client is the supervisor: at each invocation it may read ``summary()`` (the
process-state summary a language model gets), ``describe()`` (the prompt's Part B: the
plant, its tags, set-points and loops), ask ``what_if(action)`` (the episode's shadow, at
most ``WHAT_IF_CALLS`` times per invocation, as a model's tool budget), and answers with
``propose(action, diagnosis)``: the bounded interface and the validator judge it with the
same reasons and one revision as for a built-in supervisor, and the episode then runs on
to the next invocation. ``status()`` says where the episode stands.

The episode is ``scenarios.episode.EpisodeSession``, the loop a built-in supervisor runs,
so the log, the scoring and the ``episodes.jsonl`` line are the same as for the same
policy in process; the configuration's own supervisor is replaced by the client, which is
recorded (its MCP client name and version) in ``supervisor.json`` beside the line.

Nothing a tool returns names the scenario, its class, its fault or its ground truth. The
episode's files are written (atomically) only when it has ended; a client that leaves
earlier leaves nothing behind.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

from mcp.server.mcpserver import Context, MCPServer
from mcp.server.mcpserver.exceptions import ToolError
from pydantic import BaseModel, ConfigDict, ValidationError, WithJsonSchema

from asm.interface import ACTION_BUDGET, Diagnosis, WHAT_IF_CALLS, setpoint_outside_range
from asm.prompt import part_a_for, part_b_document, part_b_text
from asm.protocol import Reply, ShadowStart
from tep_casadi.files import DirectoryLock, Locked, atomic_write
from tep_casadi.regulatory.actions import ActionSet, action_adapter

from scenarios.campaign import package_version
from scenarios.campaign import make_out
from scenarios.configs import Config
from scenarios.episode import EpisodeResult, EpisodeSession, invocation_log
from scenarios.model import CampaignError, Scenario

EPISODE_LINE = "episodes.jsonl"
EPISODE_LOG = "episode.log.jsonl"
SUPERVISOR_RECORD = "supervisor.json"


def _inlined(schema: dict) -> dict:
    """The action union's JSON Schema with its ``$defs`` references resolved in place (a
    tool parameter's schema sits below the root, where ``#/$defs`` would not resolve)."""
    defs = schema.pop("$defs", {})

    def walk(node: Any) -> Any:
        if isinstance(node, dict):
            ref = node.get("$ref")
            if isinstance(ref, str) and ref.startswith("#/$defs/"):
                return walk(dict(defs[ref.removeprefix("#/$defs/")]))
            # an OpenAPI discriminator's mapping names $defs too; ``kind``'s const says it all
            return {k: walk(v) for k, v in node.items() if k != "discriminator"}
        if isinstance(node, list):
            return [walk(v) for v in node]
        return node

    return walk(schema)


def action_schema(action_set: ActionSet = ActionSet.BASE) -> dict:
    """The JSON Schema of one interface's actions, as a tool parameter's."""
    return _inlined(action_adapter(action_set).json_schema())


def _action_argument(action_set: ActionSet):
    # the parameter's type is any JSON value: the interface itself parses it, so a malformed
    # action gets the interface's reasons (as a model's would), never the SDK's type error
    return Annotated[Any, WithJsonSchema(action_schema(action_set))]


DiagnosisArgument = Annotated[Any, WithJsonSchema({"type": "string", "enum": [d.value for d in Diagnosis]})]


class ClientRecord(BaseModel):
    """The supervisor of an MCP episode: the client as it named itself."""

    model_config = ConfigDict(frozen=True)
    kind: str = "mcp-client"
    name: str | None = None
    version: str | None = None


class ReasonOut(BaseModel):
    code: str
    field: str
    detail: str


class SummaryOut(BaseModel):
    """``summary()``: the summary as the model gets it (text) and as data (document)."""

    time_h: float
    revision: bool  # this is the one revision after a rejection
    rejected: list[ReasonOut]  # the reasons the first proposal was rejected (revision only)
    text: str
    document: dict[str, Any]


class WhatIfOut(BaseModel):
    """``what_if(action)``: the shadow's outcome over the validator's horizon, or why not."""

    outcome: dict[str, Any] | None = None
    error: str | None = None
    detail: str | None = None
    what_if_left: int


class ProposeOut(BaseModel):
    """``propose(action, diagnosis)``: the verdict, and what the episode does next."""

    accepted: bool
    reasons: list[ReasonOut]
    revision_allowed: bool  # rejected, and the one revision is still to come
    finished: bool
    next_time_h: float | None  # the next invocation (or the revision's) time; None when finished


class StatusOut(BaseModel):
    """``status()``: where the episode stands (nothing of its scenario)."""

    finished: bool
    time_h: float
    invocation: int  # invocations so far, this one included
    attempt: int  # 1: the proposal, 2: its revision; 0 when finished
    what_if_left: int
    accepted_actions: int
    action_budget_left: int
    supervisor: ClientRecord
    tripped: bool | None = None  # at the end only
    shutdown_ordered: bool | None = None
    hours_simulated: float | None = None


class EpisodeEnded(Exception):
    """A tool that needs an invocation was called after the episode ended."""


class SupervisoryTask:
    """One episode behind the tools, transport-free: the MCP server's tools call these
    methods under one lock (the SDK runs synchronous tools on worker threads)."""

    def __init__(self, scenario: Scenario, seed: int, config: Config, horizon_h: float,
                 out: Path | None = None) -> None:
        self._session = EpisodeSession(scenario, seed, config, horizon_h)
        self._out = out
        self._configuration = config.regulatory.configuration
        self._instrument_health = config.shadow_start is ShadowStart.FDI
        self.action_set = scenario.interface  # the suite's interface: its actions, schema and prompt sections
        self._actions = action_adapter(self.action_set)
        self._lock = threading.Lock()
        self.client = ClientRecord()
        self._invocation = 1 if self._session.request is not None else 0
        self._attempt = 1
        self._what_if_used = 0
        self._accepted = 0
        self.result: EpisodeResult | None = None
        if self._session.request is None:  # refused before anything is written: there is nothing to serve
            t = self._session.finish()[0].hours_simulated
            raise CampaignError(f"argument --horizon-h: {horizon_h:g} h: the episode ends at {t:g} h, before the "
                                "supervisor's first call (an alarm, or the periodic check every "
                                f"{self._session.policy.periodic_h:g} h); nothing to supervise")

    # --- tools -------------------------------------------------------------------------
    def summary(self) -> SummaryOut:
        with self._lock:
            req = self._request()
            return SummaryOut(time_h=req.time_h, revision=req.previous is not None,
                              rejected=[ReasonOut(**r.as_dict()) for r in req.rejected], text=req.summary.text,
                              document=json.loads(req.summary.json()))

    def describe(self) -> str:
        return part_b_text(part_b_document(self._configuration, instrument_health=self._instrument_health,
                                           action_set=self.action_set))

    def what_if(self, action: Any) -> WhatIfOut:
        with self._lock:
            req = self._request()
            if self._what_if_used >= WHAT_IF_CALLS:
                return WhatIfOut(error="tool_budget_exhausted", detail=f"{WHAT_IF_CALLS} what-if calls per invocation "
                                 "are spent; propose now", what_if_left=0)
            try:
                parsed = None if action is None else self._actions.validate_python(action)
            except ValidationError as exc:
                self._what_if_used += 1  # counted as a model's tool call is, a malformed one included
                err = exc.errors()[0]
                where = ".".join(str(p) for p in err.get("loc", ())) or "action"
                return WhatIfOut(error="not_in_interface", detail=f"{where}: {err.get('msg', 'invalid')}"[:200],
                                 what_if_left=WHAT_IF_CALLS - self._what_if_used)
            outside = setpoint_outside_range(parsed)
            if outside is not None:  # the validator's static check, before any shadow runs: no call spent
                return WhatIfOut(error="out_of_range", detail=outside, what_if_left=WHAT_IF_CALLS - self._what_if_used)
            self._what_if_used += 1
            return WhatIfOut(outcome=json.loads(json.dumps(req.what_if(parsed).as_dict())),
                             what_if_left=WHAT_IF_CALLS - self._what_if_used)

    def propose(self, action: Any, diagnosis: Any) -> ProposeOut:
        with self._lock:
            self._request()
            text = json.dumps({"diagnosis": diagnosis, "action": action})
            record = self._session.answer(Reply(text))
            nxt = self._session.request
            revision = nxt is not None and nxt.previous is not None
            if record["accepted"] and json.loads(text).get("action", {}).get("kind") != "none":
                self._accepted += 1
            if revision:
                self._attempt = 2
            elif nxt is not None:
                self._invocation += 1
                self._attempt, self._what_if_used = 1, 0
            else:
                self._finish()
            return ProposeOut(accepted=record["accepted"], reasons=[ReasonOut(**r) for r in record["reasons"]],
                              revision_allowed=revision, finished=nxt is None,
                              next_time_h=None if nxt is None else nxt.time_h)

    def status(self) -> StatusOut:
        with self._lock:
            req = self._session.request
            done = req is None
            r = self.result
            return StatusOut(
                finished=done, time_h=r.hours_simulated if done else req.time_h, invocation=self._invocation,
                attempt=0 if done else self._attempt, what_if_left=0 if done else WHAT_IF_CALLS - self._what_if_used,
                accepted_actions=self._accepted, action_budget_left=ACTION_BUDGET - self._accepted,
                supervisor=self.client, tripped=r.trip if done else None,
                shutdown_ordered=r.shutdown_ordered if done else None, hours_simulated=r.hours_simulated if done else None)

    # --- the episode -------------------------------------------------------------------
    def _request(self):
        req = self._session.request
        if req is None:
            raise EpisodeEnded("the episode has ended: call status() for its outcome")
        return req

    def _finish(self) -> None:
        """Score the ended episode and write its line, log and supervisor record."""
        result, run = self._session.finish()
        self.result = result
        if self._out is not None:
            make_out(self._out)  # made and locked at the start already (``claimed``); again for a task built alone
            atomic_write(self._out / EPISODE_LOG, invocation_log(run))
            atomic_write(self._out / SUPERVISOR_RECORD, self.client.model_dump_json(indent=1))
            atomic_write(self._out / EPISODE_LINE, result.to_json() + "\n")  # last: its presence means done


def check_out(out: Path | None) -> None:
    """Refuse an output directory that already holds an episode (before anything runs)."""
    if out is None:
        return
    if out.exists() and not out.is_dir():
        raise CampaignError(f"--out {out} exists and is not a directory")
    if out.is_dir() and any(p.name != DirectoryLock.NAME for p in out.iterdir()):
        raise CampaignError(f"--out {out} is not empty; choose a new directory")


class Claim:
    """An output directory held for one server's whole life: made, locked (the campaign's
    ``DirectoryLock``: a second server, or a campaign, on it is refused naming the
    holder) and found empty. ``release`` gives it up, removing the directory again if
    this server made it and wrote nothing into it."""

    def __init__(self, out: Path) -> None:
        check_out(out)
        self.out = out
        self.created = not out.exists()
        make_out(out)
        self._lock = DirectoryLock(out, "mcp server")
        try:
            self._lock.__enter__()
        except Locked:
            self._remove_if_empty()
            raise
        try:
            check_out(out)  # again under the lock: nothing but the lock in it, and no other writer now
        except CampaignError:
            self.release()
            raise

    def _remove_if_empty(self) -> None:
        if self.created:
            try:
                self.out.rmdir()  # only if empty
            except OSError:
                pass

    def release(self) -> None:
        self._lock.__exit__(None, None, None)
        self._remove_if_empty()


@contextmanager
def claimed(out: Path | None):
    """``Claim`` of ``out`` for the body (nothing without an --out)."""
    claim = None if out is None else Claim(out)
    try:
        yield claim
    finally:
        if claim is not None:
            claim.release()


def _end_on_signals(claim: Claim | None) -> None:
    """End the server at once on SIGINT or SIGTERM, with one line. The stdio transport
    reads stdin on a worker thread that no exception reaches: a KeyboardInterrupt left
    the process waiting, not answering, until its client closed stdin. The episode's
    files are written whole or not at all (the episodes.jsonl line last), so exiting
    here loses nothing finished; the lock is released first."""

    def handler(signum: int, frame) -> None:
        if claim is not None:
            claim.release()
        name = signal.Signals(signum).name
        done = "" if claim is None or not (claim.out / EPISODE_LINE).exists() else "; its episode was written"
        sys.stderr.write(f"tep-asm mcp: interrupted ({name}), the server stopped{done}\n")
        sys.stderr.flush()
        os._exit(128 + signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)


def build_server(task: SupervisoryTask) -> MCPServer:
    """The MCP server of ``task``: five tools, Part A of the prompt as its instructions."""
    server = MCPServer("tep-asm", instructions=part_a_for(task.action_set), version=package_version())
    ActionArgument = _action_argument(task.action_set)

    def _record_client(ctx: Context) -> None:
        try:
            info = ctx.session.client_params.client_info if ctx.session.client_params else None
        except AttributeError:
            info = None
        if info is not None and task.client.name is None:
            task.client = ClientRecord(name=info.name, version=info.version)

    def _call(fn, *args) -> str:
        try:
            return fn(*args).model_dump_json()
        except EpisodeEnded as exc:
            raise ToolError(str(exc)) from None

    @server.tool(description="The process-state summary at this invocation (the text a language model gets, "
                             "and the same content as data); on a revision, the reasons the proposal was rejected.")
    def summary(ctx: Context) -> str:
        _record_client(ctx)
        return _call(task.summary)

    @server.tool(description="The plant: measurements with units and interlocks, set-points with ranges and "
                             "per-move limits, loops, components, procedures, validator rules (the prompt's Part B).")
    def describe(ctx: Context) -> str:
        _record_client(ctx)
        return task.describe()

    def what_if(action, ctx: Context) -> str:
        _record_client(ctx)
        return _call(task.what_if, action)

    def propose(action, diagnosis: DiagnosisArgument, ctx: Context) -> str:
        _record_client(ctx)
        return _call(task.propose, action, diagnosis)

    # the action parameter's schema is the task's interface's, known only here: set as the
    # annotation object itself (a module-level name would fix one interface for every task)
    what_if.__annotations__["action"] = propose.__annotations__["action"] = ActionArgument
    server.tool(description=f"What if: the shadow simulator's outcome of applying the action now, against "
                            f"holding, over the validator's horizon. At most {WHAT_IF_CALLS} calls per "
                            "invocation.")(what_if)
    server.tool(description="Propose one action with one diagnosis. The interface and the validator judge it; "
                            "a rejected proposal may be revised once. The episode then runs to the next "
                            "invocation.")(propose)

    @server.tool(description="Where the episode stands: time, invocation, attempt, what-if calls and actions "
                             "left; at the end, whether the plant tripped.")
    def status(ctx: Context) -> str:
        _record_client(ctx)
        return task.status().model_dump_json()

    return server


def serve(scenario: Scenario, seed: int, config: Config, horizon_h: float, out: Path | None) -> SupervisoryTask:
    """Serve one episode over stdio until the client leaves. ``out`` is made, locked and
    found empty, and the episode run to its first supervisor call, before the server
    starts: a refusal is one line, the protocol's stdout untouched."""
    with claimed(out) as claim:
        task = SupervisoryTask(scenario, seed, config, horizon_h, out)
        _end_on_signals(claim)
        build_server(task).run("stdio")
        return task
