"""A supervised episode: the closed loop with the ASM layer in it (paper, Methods).

Per 36-s scan: the alarms step on the measurement; the invocation policy decides; on an
invocation the summary is built from the measured window, the supervisor proposes, the
validator judges (one revision allowed) and an accepted action takes effect after the
decision latency. Simulated time only. Every invocation is logged with its summary,
proposal, verdict and reasons.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Callable, Protocol

import numpy as np

from asm import alarms as alarm_mod
from asm.interface import Proposal, Reason, parse_proposal
from asm.invocation import InvocationPolicy, InvocationState, decide, effective_at
from asm.scripted import supervise
from asm.summary import CONSTRAINED, TREND_WINDOW_H, RecentAction, Summary, SummaryInputs, build
from asm.transcript import Transcript
from asm.validator import ValidatorMode, ValidatorSettings, ValidatorState, validate
from estimation.ekf import Estimate, PlantEKF, filter_record
from estimation.residuals import GUARD_H, WINDOW_H, ResidualMonitor
from estimation.whatif import Outcome, predict, shadow_loop, state_from_estimate
from scenarios.episode import Config, EpisodeResult, endpoints, save_trajectory, simulator_for
from scenarios.model import Diagnosis, Scenario, SetpointStep
from tep_casadi import tags
from tep_casadi.disturbances import STEP_H
from tep_casadi.regulatory.actions import Action, ShutdownAction, apply, later_steps
from tep_casadi.regulatory.closed_loop import SCAN_H, STEPS_PER_SCAN, ScanRecord, SetpointChange
from tep_casadi.plant import Trip
from tep_casadi.simulator import PlantState



class ShadowStart(str, Enum):
    EKF = "ekf"  # from the EKF estimate, its inferred disturbances held (the default)
    ORACLE = "oracle"  # from the true plant state, its current disturbance signals held


@dataclass(frozen=True)
class Request:
    """One call of the supervisor: the summary, the what-if simulator (the shadow the
    validator uses, from the same start), and on a revision the rejection reasons and the
    supervisor's own previous reply (a language model continues its conversation)."""

    summary: Summary
    time_h: float
    what_if: Callable[[Action | None], Outcome]
    rejected: tuple[Reason, ...] = ()
    previous: "Reply | None" = None


@dataclass(frozen=True)
class Reply:
    """Proposal JSON text, or a fault (the layer holds and records it); the transcript of
    what the supervisor did; its opaque conversation state for a revision."""

    text: str
    fault: Reason | None = None
    transcript: Transcript | None = None
    state: object = None


class Supervisor(Protocol):
    """Anything that answers a request with a reply. The language model plugs in here."""

    def propose(self, request: Request) -> Reply: ...


class SupervisedConfig(Protocol):
    """What an episode needs of a configuration (``scenarios.episode.Config`` or an
    ``asm.llm.configs.ModelConfig``)."""

    @property
    def label(self) -> str: ...

    @property
    def validator_mode(self) -> str: ...

    @property
    def shadow_start(self) -> str: ...

    @property
    def operating_target(self) -> bool: ...  # the summary reports operating-target deviations (Table 2)


@dataclass(frozen=True)
class ScriptedSupervisor:
    """The rule table; on a revision it holds (its rules have no alternative)."""

    def propose(self, request: Request) -> Reply:
        proposal, _ = supervise(request.summary.document)
        if request.rejected:
            proposal = Proposal.model_validate({"diagnosis": proposal.diagnosis, "action": {"kind": "none"}})
        return Reply(proposal.model_dump_json())


@dataclass(frozen=True)
class _Snapshot:
    """What a shadow restarts from at one scan: the true plant state (its measurement and
    step are what the layer sees), the EKF estimate then, the commands in force, the
    controller and set-points."""

    state: PlantState
    estimate: Estimate | None
    xmv: np.ndarray
    controller: np.ndarray
    setpoints: np.ndarray

    def start(self, mode: ShadowStart) -> PlantState:
        """The state a shadow starts from, by ``mode``."""
        if mode is ShadowStart.EKF:
            return state_from_estimate(self.estimate, self.state.step, self.state.y, self.xmv)
        return self.state


@dataclass(frozen=True)
class _Taken:
    """An accepted action and the shadow's path for it (measurement at each scan end)."""

    time_h: float
    action: dict
    path_time_h: np.ndarray
    path_y: np.ndarray

    def recent(self, now_h: float, y_now: np.ndarray) -> RecentAction | None:
        if not self.path_time_h.size or now_h > self.path_time_h[-1] + 1e-9:
            return None
        i = int(np.argmin(np.abs(self.path_time_h - now_h)))
        pick = lambda v: {n: float(v[tags.XMEAS.index(n)]) for n in CONSTRAINED}  # noqa: E731
        return RecentAction(self.time_h, self.action, pick(self.path_y[i]), pick(y_now))


@dataclass(frozen=True)
class ShadowContext:
    """What the validator's shadow started from at one invocation, logged so that a
    proposal can be re-checked offline under other validator settings (the
    validator-sensitivity study): the start state, the controller, the set-points, the held
    disturbances, the validator's state, the active protections, the time."""

    start: PlantState
    controller: np.ndarray
    setpoints: np.ndarray
    w_held: np.ndarray | None
    validator: ValidatorState
    active: dict[str, bool]
    time_h: float

    def as_dict(self) -> dict:
        st = self.start
        return {"time_h": self.time_h, "step": st.step, "x": st.x.tolist(), "vcv": st.vcv.tolist(),
                "an_held": st.an_held.tolist(), "an_sample": st.an_sample.tolist(), "y": st.y.tolist(),
                "true": st.true.tolist(), "controller": self.controller.tolist(), "setpoints": self.setpoints.tolist(),
                "w_held": None if self.w_held is None else np.asarray(self.w_held).tolist(),
                "validator": {"last_move_h": dict(self.validator.last_move_h), "accepted": self.validator.accepted},
                "active": {k: bool(v) for k, v in self.active.items()}}

    @classmethod
    def from_dict(cls, d: dict) -> "ShadowContext":
        arr = lambda k: np.array(d[k], float)  # noqa: E731
        start = PlantState(step=int(d["step"]), x=arr("x"), vcv=arr("vcv"), an_held=arr("an_held"),
                           an_sample=arr("an_sample"), trip=Trip.NONE, trip_step=None, y=arr("y"), true=arr("true"))
        v = d["validator"]
        return cls(start, arr("controller"), arr("setpoints"), None if d["w_held"] is None else arr("w_held"),
                   ValidatorState(dict(v["last_move_h"]), int(v["accepted"])), dict(d["active"]), float(d["time_h"]))

    def predictor(self, horizon_h: float) -> Callable[[Action | None], Outcome]:
        """The shadow from this start over ``horizon_h``."""
        return lambda action: predict(self.start, self.controller, self.setpoints, action, horizon_h, self.w_held)


def _scan_ends(rec: ScanRecord) -> tuple[np.ndarray, np.ndarray]:
    ends = (rec.steps % STEPS_PER_SCAN) == 0
    return rec.steps[ends] * STEP_H, rec.y[ends]


def _action_path(start: PlantState, controller: np.ndarray, setpoints: np.ndarray, action: Action,
                 latency_h: float, horizon_h: float, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The shadow under ``action`` applied after the decision latency: what the layer expects."""
    loop = shadow_loop(start, controller, setpoints, horizon_h, w)
    first = loop.run(int(round(latency_h / SCAN_H)))
    current = dict(zip(tags.SETPOINTS.names, loop.setpoints.tolist()))
    later = tuple(SetpointChange(n, v, t) for t, n, v in later_steps(action, current, loop.state.time_h))
    if apply(action, loop):
        return np.empty(0), np.empty((0, len(tags.XMEAS)))
    rest = loop.run(int(round((horizon_h - latency_h) / SCAN_H)), later)
    return _scan_ends(ScanRecord.concat([first, rest]))


def _nominal(snap: _Snapshot, mode: ShadowStart, times_h: np.ndarray) -> np.ndarray | None:
    """The nominal model (no disturbance, no noise) from the window's start, at ``times_h``."""
    span = float(times_h[-1] - snap.state.time_h)
    rec = shadow_loop(snap.start(mode), snap.controller, snap.setpoints, span + SCAN_H, None).run(
        int(round(span / SCAN_H)))
    t, y = _scan_ends(rec)
    if t.size < times_h.size:  # the nominal model tripped inside the window
        return None
    return y[np.searchsorted(t, times_h - 1e-9)]


def _active(controller: np.ndarray) -> dict[str, bool]:
    return {"trims": controller[tags.CONTROLLER_STATES.index("trims_on")] > 0.5,
            "overrides": controller[tags.CONTROLLER_STATES.index("overrides_on")] > 0.5}


def _model_usage(transcripts: list[Transcript]) -> dict:
    """Per-episode model usage and cost (empty for a supervisor without a model)."""
    if not transcripts:
        return {}
    turns = [t for tr in transcripts for t in tr.turns]
    provider = [tr.provider_cost_usd for tr in transcripts if tr.provider_cost_usd is not None]
    return {"model_calls": len(turns), "model_input_tokens": sum(t.input_tokens + t.cache_read_tokens
                                                                 + t.cache_write_tokens for t in turns),
            "model_output_tokens": sum(t.output_tokens for t in turns),
            "model_cost_usd": round(sum(tr.cost_usd for tr in transcripts), 6),
            "provider_cost_usd": round(sum(provider), 6) if provider else None}


def run_supervised_episode(scenario: Scenario, seed: int, config: SupervisedConfig, horizon_h: float = 48.0,
                           supervisor: Supervisor | None = None, settings: ValidatorSettings | None = None,
                           policy: InvocationPolicy = InvocationPolicy(), log_path: Path | None = None,
                           trajectory_path: Path | None = None,
                           start: ShadowStart | None = None) -> EpisodeResult:
    """One episode under the baseline regulatory layer with the ASM layer on top; the EKF
    runs alongside at the scan rate when the shadow starts from its estimate."""
    start = start or ShadowStart(config.shadow_start)
    ekf = PlantEKF() if start is ShadowStart.EKF else None
    est = ekf.estimate() if ekf is not None else None
    xmv_now = np.array(tags.XMV.base_vector())
    t0 = time.perf_counter()
    supervisor = supervisor or ScriptedSupervisor()
    settings = settings or ValidatorSettings(mode=ValidatorMode(config.validator_mode))
    sim = simulator_for(scenario, seed, Config.BASELINE, horizon_h)
    changes = sorted(scenario.setpoints, key=lambda s: s.time_h)
    n_scans = int(round(horizon_h / SCAN_H))
    window = int(round(TREND_WINDOW_H / SCAN_H))
    parts: list[ScanRecord] = []
    times, ys, snaps = [], [], []
    monitor = ResidualMonitor()
    residual_steps = int(round((WINDOW_H + GUARD_H + 1.0) / SCAN_H))
    a_state, inv, v_state = alarm_mod.AlarmState(), InvocationState(), ValidatorState()
    pending: tuple[float, Action] | None = None
    taken: list[_Taken] = []
    log, diagnoses, accepted, rejected, shutdown, faults = [], [], 0, 0, False, 0
    transcripts: list[Transcript] = []
    for _ in range(n_scans):
        now = sim.state.time_h
        while changes and changes[0].time_h <= now + 1e-9:
            c = changes.pop(0)
            sim.set_setpoint(c.name, c.value)
        if pending is not None and now >= pending[0] - 1e-9:
            current = dict(zip(tags.SETPOINTS.names, sim.setpoints.tolist()))
            staged = [SetpointStep(name=n, value=v, time_h=t) for t, n, v in later_steps(pending[1], current, now)]
            shutdown = apply(pending[1], sim)
            pending = None
            if shutdown:
                break
            changes = sorted(changes + staged, key=lambda c: c.time_h)
        snaps.append(_Snapshot(sim.state, est, xmv_now, sim.controller.copy(), sim.setpoints.copy()))
        rec = sim.advance(1)
        parts.append(rec)
        if sim.state.trip_step is not None:
            break
        xmv_now = rec.xmv[-1].copy()
        if ekf is not None:
            est = filter_record(ekf, rec.steps, rec.y, rec.xmv, sim.plant.gas_due, sim.plant.product_due)[-1]
        now = sim.state.time_h
        y = rec.y[-1]
        times.append(now)
        ys.append(y)
        times, ys, snaps = times[-window:], ys[-window:], snaps[-window:]
        a_state, events = alarm_mod.step(a_state, now, y)
        trigger, inv = decide(policy, inv, now, bool(events.onsets))
        if trigger is None or pending is not None:
            continue
        diag = rec.diagnostics_at(len(rec.scan_steps) - 1)
        sp = dict(zip(tags.SETPOINTS.names, sim.setpoints.tolist()))
        active = _active(sim.controller)
        controller = sim.controller.copy()
        truth = _Snapshot(sim.state, est, xmv_now, controller, sim.setpoints).start(start)
        w_now = (est.disturbance_vector() if start is ShadowStart.EKF
                 else sim.plant.disturbances.signals(np.array([sim.state.step]))[0, 0])

        context = ShadowContext(truth, controller, sim.setpoints.copy(), w_now, v_state, active, now)
        rollout = context.predictor(settings.horizon_h)
        held = rollout(None)

        def shadow(action: Action | None) -> object:
            """The what-if; holding is the same rollout as the summary's projection."""
            return held if action is None else rollout(action)

        recent_parts = ScanRecord.concat(parts[-residual_steps:])
        flags = monitor.evaluate_record(recent_parts).latest()
        t_win = np.array(times)
        summ = build(SummaryInputs(
            time_h=t_win, xmeas=np.array(ys), alarms=a_state, setpoints=sp, saturated=diag.saturated,
            overrides={"pressure": diag.pressure_override_active, "recycle": diag.recycle_override_active,
                       "feed_saturation": diag.feed_saturation_active}, protections=active,
            residuals={f.name: (f.z, f.unit) for f in flags},
            recent_actions=tuple(r for r in (t.recent(now, y) for t in taken) if r is not None),
            held_projection=held, nominal=_nominal(snaps[0], start, t_win), operating_target=config.operating_target))
        reasons: tuple[Reason, ...] = ()
        entry = {"time_h": round(now, 6), "trigger": trigger.value, "summary": summ.document,
                 "summary_tokens": summ.tokens, "summary_dropped_tiers": list(summ.dropped_tiers),
                 "shadow": context.as_dict(),
                 "attempts": []}
        reply: Reply | None = None
        for attempt in range(2):  # the proposal and one revision
            reply = supervisor.propose(Request(summ, now, shadow, reasons, reply))
            record: dict = {"proposal": reply.text}
            if reply.fault is not None:  # the supervisor could not decide: hold, and say why
                faults += 1
                record.update(accepted=False, held=True, reasons=[reply.fault.as_dict()])
            else:
                parsed = parse_proposal(reply.text)
                if isinstance(parsed, tuple):
                    verdict_ok, reasons, proposal = False, parsed, None
                else:
                    proposal = parsed
                    verdict, v_state = validate(parsed, settings, v_state, now, sp, active, shadow)
                    verdict_ok, reasons = verdict.accepted, verdict.reasons
                record.update(accepted=verdict_ok, reasons=[r.as_dict() for r in reasons])
            if reply.transcript is not None:
                transcripts.append(reply.transcript)
                record["transcript"] = reply.transcript.as_dict()
            entry["attempts"].append(record)
            if reply.fault is not None:
                break
            if proposal is not None:
                diagnoses.append(proposal.diagnosis)
            if verdict_ok:
                if proposal.action.kind != "none":
                    accepted += 1
                    pending = (effective_at(policy, now), proposal.action)
                    if not isinstance(proposal.action, ShutdownAction):
                        path = _action_path(truth, controller, sim.setpoints, proposal.action, policy.latency_h,
                                            settings.horizon_h, w_now)
                        taken.append(_Taken(now, proposal.action.model_dump(mode="json"), *path))
                break
            rejected += 1
        log.append(entry)
    rec = ScanRecord.concat(parts)
    state = sim.state
    trip = state.trip_step is not None
    if trajectory_path is not None:
        save_trajectory(trajectory_path, rec)
    if log_path is not None:
        tmp = log_path.with_suffix(log_path.suffix + ".tmp")
        tmp.write_text("".join(json.dumps(e, separators=(",", ":")) + "\n" for e in log))
        tmp.replace(log_path)
    truth_tags = set(scenario.diagnosis)
    final = diagnoses[-1] if diagnoses else Diagnosis.NONE
    return EpisodeResult(
        scenario=scenario.id, scenario_class=scenario.scenario_class.value, seed=seed, config=config.label,
        success=not trip and not shutdown, trip=trip, trip_reason=state.trip.reason,
        time_to_trip_h=round(state.trip_step * STEP_H, 6) if trip else None, shutdown_ordered=shutdown,
        hours_simulated=round(state.time_h, 6), wall_s=round(time.perf_counter() - t0, 4),
        invocations=len(log), accepted_actions=accepted, rejected_actions=rejected,
        final_diagnosis=final.value, final_diagnosis_correct=final in truth_tags,
        any_diagnosis_correct=any(d in truth_tags for d in diagnoses) or (not diagnoses and final in truth_tags),
        supervisor_faults=faults, **_model_usage(transcripts),
        **endpoints(scenario, rec, horizon_h),
    )
