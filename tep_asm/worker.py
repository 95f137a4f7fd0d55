"""One supervised episode in a process of its own, driven over a pipe by the inspect solver.

Why a process and not a thread: two episodes stepped in threads of one process corrupt
each other's estimates (measured: the summaries' ``projection_if_held`` and
``measured_vs_nominal`` differ from a serial run while the plant's own record does not).
The estimator's compiled functions evaluate on buffers that are one per process
(``estimation.ekf``'s cached ``BufferedFunction`` instances), so one process is one
episode. That is what a campaign's workers are, with one BLAS thread each, so an episode
here is the native one bit for bit.

The protocol is the ``EpisodeSession`` itself, remoted: the worker sends each request (the
summary, the time, the rejection reasons, whether it is a revision); the solver asks
what-ifs of it and answers with the supervisor's reply; at the end the worker sends the
episode's line, its invocation log and its decimated trajectory.
"""

from __future__ import annotations

import asyncio
import json
import multiprocessing
import traceback
from dataclasses import dataclass

from asm.interface import Reason
from asm.protocol import Reply, Request
from asm.summary import Summary
from asm.transcript import Transcript
from estimation.whatif import Outcome
from scenarios.configs import Config
from scenarios.episode import EpisodeSession
from scenarios.inspect_log import trajectory_record
from scenarios.model import Scenario
from tep_casadi.regulatory.actions import Action


@dataclass(frozen=True)
class RequestView:
    """What the supervisor is asked, as it crosses the pipe (the what-if stays behind)."""

    summary: Summary
    time_h: float
    rejected: tuple[Reason, ...]
    revision: bool


@dataclass(frozen=True)
class Finished:
    """The ended episode: its ``episodes.jsonl`` line, its invocation log, its trajectory."""

    line: dict
    log: list[dict]
    trajectory: dict


class WorkerFailed(RuntimeError):
    """The episode's process raised; the message carries its traceback."""


def _view(session: EpisodeSession) -> RequestView | None:
    req = session.request
    if req is None:
        return None
    return RequestView(req.summary, req.time_h, tuple(req.rejected), req.previous is not None)


def serve(conn, scenario_json: str, seed: int, config: Config, horizon_h: float) -> None:
    """The worker's loop: run the session, answering the solver's messages."""
    from threadpoolctl import threadpool_limits

    try:
        with threadpool_limits(limits=1):
            session = EpisodeSession(Scenario.model_validate_json(scenario_json), seed, config, horizon_h)
            conn.send(("request", _view(session)))
            while session.request is not None:
                kind, payload = conn.recv()
                if kind == "what_if":
                    conn.send(("outcome", session.request.what_if(payload)))
                elif kind == "answer":
                    verdict = session.answer(payload)
                    conn.send(("verdict", ({k: v for k, v in verdict.items() if k != "transcript"}, _view(session))))
                else:
                    raise ValueError(f"unknown message {kind!r}")
            result, run = session.finish()
            conn.send(("done", Finished(json.loads(result.to_json()), [json.loads(json.dumps(e)) for e in run.log],
                                        trajectory_record(run.record))))
    except BaseException:  # everything goes back to the solver, which fails the sample with it
        conn.send(("error", traceback.format_exc()))
    finally:
        conn.close()


class EpisodeWorker:
    """The solver's end of the pipe; every call runs in a thread, off inspect's event loop."""

    def __init__(self, scenario: Scenario, seed: int, config: Config, horizon_h: float) -> None:
        ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no state of the parent's threads
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=serve, args=(child, scenario.model_dump_json(by_alias=True), seed, config,
                                                     horizon_h), daemon=True)
        self._proc.start()
        child.close()

    def _receive(self, expected: str):
        try:
            kind, payload = self._conn.recv()
        except EOFError:
            raise WorkerFailed(f"the episode's process ended without a word (exit code {self._proc.exitcode})") from None
        if kind == "error":
            raise WorkerFailed(payload)
        if kind != expected:
            raise WorkerFailed(f"the episode's process answered {kind!r}, not {expected!r}")
        return payload

    def _what_if(self, action: Action | None) -> Outcome:
        self._conn.send(("what_if", action))
        return self._receive("outcome")

    def request(self, view: RequestView, previous: Reply | None) -> Request:
        """The request a supervisor answers: its what-if asks the worker's shadow."""
        return Request(view.summary, view.time_h, self._what_if, view.rejected,
                       previous if view.revision else None)

    async def first(self) -> RequestView | None:
        return await asyncio.to_thread(self._receive, "request")

    async def answer(self, reply: Reply) -> tuple[dict, RequestView | None]:
        """Give the layer the reply (its conversation stays here): the validator's record of
        it (proposal, accepted, reasons, held) and the next request, or None at the end."""
        sent = Reply(reply.text, reply.fault, reply.transcript if isinstance(reply.transcript, Transcript) else None)

        def exchange():
            self._conn.send(("answer", sent))
            return self._receive("verdict")

        return await asyncio.to_thread(exchange)

    async def finish(self) -> Finished:
        return await asyncio.to_thread(self._receive, "done")

    def close(self) -> None:
        self._conn.close()
        self._proc.join(timeout=10)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()
