"""The ASM loop: the closed loop with the decision layer in it (paper, Methods), free of
any scenario.

Per 36-s scan: the alarms step on the measurement; the invocation policy decides; on an
invocation the summary is built from the measured window, the supervisor proposes, the
validator judges (one revision allowed) and an accepted action takes effect after the
decision latency. Simulated time only. Every invocation is logged with its summary,
proposal, verdict and reasons.

The loop reads only what a control room has: the measurement, the regulatory layer's own
state and diagnostics, the analyzers' schedule, whether an interlock tripped. Where the
shadow starts is a ``ShadowSource``: the operator's estimate (``EstimatedStart``, here)
or the true state (the benchmark's oracle, which alone may read it). The caller - the
benchmark's episode runner, or a user's script - builds the plant and scores the run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Generator, Protocol, Sequence, TypedDict

import numpy as np

from asm import alarms as alarm_mod
from asm.interface import Diagnosis, Reason, parse_proposal
from asm.invocation import InvocationPolicy, InvocationState, decide, effective_at
from asm.protocol import Reply, Request, ShadowContext, Supervisor
from asm.summary import CONSTRAINED, OVERRIDES, TREND_WINDOW_H, PlanCheck, RecentAction, SummaryInputs, build
from asm.transcript import Transcript
from asm.validator import (Recheck, ValidatorMode, ValidatorSettings, ValidatorState, deviated, is_reversion,
                           plan_recheck, validate)
from estimation.ekf import Estimate, PlantEKF, filter_record
from estimation.fdi import FdiEstimator, FdiSettings, IsolatedFault
from estimation.residuals import GUARD_H, WINDOW_H, ResidualMonitor
from estimation.whatif import Outcome, shadow_loop, state_from_estimate
from tep_casadi import tags
from tep_casadi.disturbances import STEP_H
from tep_casadi.faults import FaultKind, HeldFault, HeldFaults
from tep_casadi.regulatory.actions import Action, SetpointAction, ShutdownAction, apply, later_steps
from tep_casadi.regulatory.closed_loop import SCAN_H, STEPS_PER_SCAN, ClosedLoopSimulator, ScanRecord
from tep_casadi.regulatory.setpoints import SetpointChange
from tep_casadi.simulator import NonFiniteStateError, PlantState


MAX_STRETCH_SCANS = 100  # one compiled call at most (1 h): an alarm's invocation discards the rest
# A bias state is taken for a fault when its estimate is beyond this many standard
# deviations from zero: the 3-sigma limit of a Shewhart chart (Montgomery, Introduction to
# Statistical Quality Control, the statistical basis of the control chart): a Gaussian
# estimate of a zero bias is beyond it in 0.27 % of scans.
BIAS_FLAG_SIGMAS = 3.0


class ShadowSource(Protocol):
    """Where a shadow starts at the current scan."""

    def observe(self, rec: ScanRecord) -> None:
        """Take in the scan just run (an estimator filters it)."""

    def snapshot(self) -> Callable[[], PlantState]:
        """The start at the current scan, built only if called (most are never used)."""

    def held_disturbances(self) -> np.ndarray | None:
        """The disturbance signals the shadow holds from now on (None: nominal)."""

    def held_faults(self) -> HeldFaults:
        """Instrument and valve faults the shadow holds from now on (none: sound)."""

    def instrument_health(self) -> tuple[IsolatedFault, ...]:
        """The faults the operator's estimator has isolated, for the summary (none: it
        isolates nothing, or doubts no instrument)."""


class EstimatedStart:
    """The operator's start: the EKF's estimate at the scan rate, its inferred
    disturbances held. Filters the measured record only.

    ``bias_tags``: continuous XMEAS the filter gives a bias state each (``PlantEKF``); a
    bias estimated beyond ``BIAS_FLAG_SIGMAS`` standard deviations is held by the shadow
    (``held_faults``), so its regulatory layer reads that transmitter as biased as the
    real one. Empty (the default): the filter and the shadow assume sound instruments."""

    def __init__(self, sim: ClosedLoopSimulator, bias_tags: tuple[str, ...] = ()) -> None:
        self.bias_tags = tuple(bias_tags)
        self._ekf = PlantEKF(bias_tags=self.bias_tags)
        self._est = self._ekf.estimate()
        self.restarts = 0  # filter restarts after a breakdown
        self._gas_due, self._product_due = sim.plant.gas_due, sim.plant.product_due
        self._step, self._y = sim.step, sim.measurement
        self._xmv = np.array(tags.XMV.base_vector())

    def observe(self, rec: ScanRecord) -> None:
        self._xmv = rec.xmv[-1].copy()
        self._step, self._y = int(rec.steps[-1]), rec.y[-1]
        try:
            est = filter_record(self._ekf, rec.steps, rec.y, rec.xmv, self._gas_due, self._product_due)[-1]
            ok = bool(np.all(np.isfinite(est.x)))
        except np.linalg.LinAlgError:  # a measurement the model cannot explain broke the update
            ok = False
        if ok:
            self._est = est
        else:  # restart the filter at its last good state, as an operator restarts an estimator
            self.restarts += 1
            bias0 = np.array([self._est.sensor_bias[t] for t in self.bias_tags]) if self.bias_tags else None
            self._ekf = PlantEKF(x0=self._est.x, bias_tags=self.bias_tags, bias0=bias0)  # biases are part of it
            self._est = self._ekf.estimate()

    @property
    def estimate(self) -> Estimate:
        """The filter's estimate at the last scan observed."""
        return self._est

    def snapshot(self) -> Callable[[], PlantState]:
        est, step, y, xmv = self._est, self._step, self._y, self._xmv
        return lambda: state_from_estimate(est, step, y, xmv)

    def held_disturbances(self) -> np.ndarray:
        return self._est.disturbance_vector()

    def held_faults(self) -> HeldFaults:
        """A bias for each transmitter whose bias estimate is beyond BIAS_FLAG_SIGMAS
        standard deviations (none without bias states: sound instruments assumed)."""
        est = self._est
        return HeldFaults(tuple(HeldFault(FaultKind.SENSOR_BIAS, t, b, 0.0) for t, b in est.sensor_bias.items()
                                if abs(b) > BIAS_FLAG_SIGMAS * est.sensor_bias_std[t]))

    def instrument_health(self) -> tuple[IsolatedFault, ...]:
        return ()


class IsolatingStart:
    """The operator's start with fault isolation (``estimation.fdi.FdiEstimator``): the
    EKF's estimate with every isolated transmitter or valve fault taken out of the filter,
    its inferred disturbances held, and the shadow holding the isolated faults as they
    stand (``held_faults``), as the oracle holds the true ones. Filters the measured
    record only; the summary lists what it isolated (``instrument_health``)."""

    def __init__(self, sim: ClosedLoopSimulator, settings: FdiSettings | None = None) -> None:
        self._fdi = FdiEstimator(settings)
        self._gas_due, self._product_due = sim.plant.gas_due, sim.plant.product_due
        self._step, self._y = sim.step, sim.measurement
        self._xmv = np.array(tags.XMV.base_vector())

    def observe(self, rec: ScanRecord) -> None:
        self._xmv = rec.xmv[-1].copy()
        self._step, self._y = int(rec.steps[-1]), rec.y[-1]
        self._fdi.filter_record(rec.steps, rec.y, rec.xmv, self._gas_due, self._product_due, rec.diagnostics)

    @property
    def estimator(self) -> FdiEstimator:
        return self._fdi

    @property
    def estimate(self) -> Estimate:
        """The corrected estimate at the last scan observed."""
        return self._fdi.estimate()

    @property
    def restarts(self) -> int:
        return self._fdi.restarts

    def snapshot(self) -> Callable[[], PlantState]:
        est, step, y, xmv = self._fdi.estimate(), self._step, self._y, self._xmv
        return lambda: state_from_estimate(est, step, y, xmv)

    def held_disturbances(self) -> np.ndarray:
        return self._fdi.estimate().disturbance_vector()

    def held_faults(self) -> HeldFaults:
        return self._fdi.held_faults()

    def instrument_health(self) -> tuple[IsolatedFault, ...]:
        return self._fdi.isolated()


class AttemptEntry(TypedDict, total=False):
    proposal: str
    accepted: bool
    held: bool  # the supervisor faulted and the layer held
    reasons: list[dict]
    transcript: dict


class InvocationEntry(TypedDict):
    """One line of an episode's ``.log.jsonl``."""

    time_h: float
    trigger: str
    summary: dict
    summary_tokens: int
    summary_dropped_tiers: list[str]
    shadow: dict  # ShadowContext.as_dict()
    attempts: list[AttemptEntry]


@dataclass(frozen=True)
class LoopRun:
    """What one run of the loop did: the record of every step, the log, the counts."""

    record: ScanRecord
    log: tuple[InvocationEntry, ...]
    diagnoses: tuple[Diagnosis, ...]  # every valid proposal's diagnosis, in order
    accepted_actions: int  # accepted actions other than "none"
    rejected_actions: int
    shutdown_ordered: bool
    supervisor_faults: int
    transcripts: tuple[Transcript, ...]


@dataclass(frozen=True)
class _Snapshot:
    """What the nominal-model comparison restarts from at one scan."""

    time_h: float
    start: Callable[[], PlantState]
    controller: np.ndarray
    setpoints: np.ndarray


@dataclass(frozen=True)
class _Taken:
    """An accepted action and the shadow's path for it (measurement at each scan end);
    for a set-point move, the value it moved from, and whether it was itself a reversion."""

    time_h: float
    action: dict
    path_time_h: np.ndarray
    path_y: np.ndarray
    moved_from: float | None = None
    reversion: bool = False

    def reverting(self, setpoints: dict[str, float]) -> SetpointAction | None:
        """The move backed out: its set-point back to the value before it. Only a set-point
        move that still stands (nothing has moved that set-point since) and is not itself a
        reversion (no back and forth); an activation is one-way, a procedure is not reverted."""
        if self.action.get("kind") != "setpoint" or self.moved_from is None or self.reversion:
            return None
        name, value = self.action["setpoint"], float(self.action["value"])
        if abs(setpoints[name] - value) > 1e-9 or abs(self.moved_from - value) <= 1e-9:
            return None
        return SetpointAction(kind="setpoint", setpoint=name, value=self.moved_from)

    def recent(self, now_h: float, y_now: np.ndarray) -> RecentAction | None:
        if not self.path_time_h.size or now_h > self.path_time_h[-1] + 1e-9:
            return None
        i = int(np.argmin(np.abs(self.path_time_h - now_h)))
        pick = lambda v: {n: float(v[tags.XMEAS.index(n)]) for n in CONSTRAINED}  # noqa: E731
        return RecentAction(self.time_h, self.action, pick(self.path_y[i]), pick(y_now))


def _scan_ends(rec: ScanRecord) -> tuple[np.ndarray, np.ndarray]:
    ends = (rec.steps % STEPS_PER_SCAN) == 0
    return rec.steps[ends] * STEP_H, rec.y[ends]


def _action_path(start: PlantState, controller: np.ndarray, setpoints: np.ndarray, action: Action,
                 latency_h: float, horizon_h: float, w: np.ndarray | None,
                 step_s: float, faults: HeldFaults = HeldFaults(),
                 scheduled: Sequence[SetpointChange] = ()) -> tuple[np.ndarray, np.ndarray]:
    """The shadow under ``action`` applied after the decision latency: what the layer
    expects. ``scheduled``: commitments due meanwhile (trajectory mode), applied as the
    loop applies them: those due by the action's scan before it, the rest when due."""
    loop = shadow_loop(start, controller, setpoints, horizon_h, w, step_s, faults)
    try:
        first = loop.run(int(round(latency_h / SCAN_H)), tuple(scheduled))
    except NonFiniteStateError:
        return np.empty(0), np.empty((0, len(tags.XMEAS)))
    due = sorted(scheduled, key=lambda c: c.time_h)
    for c in due:  # in time order: the set-points in force at the action's scan
        if c.time_h <= loop.time_h + 1e-9:
            loop.set_setpoint(c.name, c.value)
    current = dict(zip(tags.SETPOINTS.names, loop.setpoints.tolist()))
    later = tuple(c for c in due if c.time_h > loop.time_h + 1e-9) + later_steps(action, current, loop.time_h)
    if apply(action, loop):
        return np.empty(0), np.empty((0, len(tags.XMEAS)))
    try:
        rest = loop.run(int(round((horizon_h - latency_h) / SCAN_H)), later)
    except NonFiniteStateError:  # the expectation stops where the shadow diverged
        return _scan_ends(first)
    return _scan_ends(ScanRecord.concat([first, rest]))


def _nominal(snap: _Snapshot, times_h: np.ndarray, step_s: float) -> np.ndarray | None:
    """The nominal model (no disturbance, no noise) from the window's start, at ``times_h``."""
    span = float(times_h[-1] - snap.time_h)
    try:
        rec = shadow_loop(snap.start(), snap.controller, snap.setpoints, span + SCAN_H, None, step_s).run(
            int(round(span / SCAN_H)))
    except NonFiniteStateError:  # the estimate left the model's region: no comparison to show
        return None
    t, y = _scan_ends(rec)
    if t.size < times_h.size:  # the nominal model tripped inside the window
        return None
    return y[np.searchsorted(t, times_h - 1e-9)]


def _stretch(left: int, step: int, changes: Sequence[SetpointChange], pending: tuple[float, Action] | None,
             policy: InvocationPolicy, inv: InvocationState) -> int:
    """Scans to run in one call from kernel step ``step``: never past the scan at which
    a set-point change or the pending action falls due (they change the loop's inputs),
    and up to the next periodic invocation (an invocation inside a stretch only wastes
    the scans after it, which are discarded)."""

    def scans_until(t_h: float) -> int:
        """The first scan k whose start the loop would apply an event due at ``t_h`` to:
        the same test as the loop's, on the same times."""
        k = max(0, int(np.ceil((t_h - step * STEP_H) / SCAN_H)) - 1)
        while t_h > (step + STEPS_PER_SCAN * k) * STEP_H + 1e-9:
            k += 1
        return k

    limits = [left, MAX_STRETCH_SCANS]
    if changes:
        limits.append(scans_until(changes[0].time_h))
    if pending is not None:
        limits.append(scans_until(pending[0]))
    if inv.used < policy.budget:
        limits.append(scans_until((inv.last_h or 0.0) + policy.periodic_h))
    return max(1, min(limits))


def _plan_check(taken: Sequence[_Taken], now_h: float, y_now: np.ndarray, setpoints: dict[str, float],
                settings: ValidatorSettings,
                batch: Callable[[Sequence[Action | None]], list[Outcome]]) -> tuple[PlanCheck | None,
                                                                                    SetpointAction | None]:
    """Trajectory mode, every invocation: the standing commitment - the last accepted
    action whose expected path still covers now - against the measurement now. Where a
    constrained tag has left the path beyond its tolerance and the commitment is a
    set-point move that can be backed out, holding and reverting are rolled out in one
    batched call (the standing commitments scheduled in both) and ``plan_recheck``
    decides. Returns the summary's record and the recommended reversion (None: hold)."""
    standing = next(((t, r) for t in reversed(taken) if (r := t.recent(now_h, y_now)) is not None), None)
    if standing is None:
        return None, None
    t, seen = standing
    off = deviated(seen.observed, seen.predicted, settings)
    revert = t.reverting(setpoints) if off else None
    recheck = Recheck.HOLD
    if revert is not None:
        hold, back = batch([None, revert])
        recheck = plan_recheck(hold, back, settings)
    chosen = revert if recheck is Recheck.REVERT else None
    return PlanCheck(t.time_h, t.action, seen.observed, seen.predicted, off, recheck,
                     None if chosen is None else chosen.model_dump(mode="json")), chosen


def _active(controller: np.ndarray) -> dict[str, bool]:
    return {"trims": controller[tags.CONTROLLER_STATES.index("trims_on")] > 0.5,
            "overrides": controller[tags.CONTROLLER_STATES.index("overrides_on")] > 0.5}


def run_loop(sim: ClosedLoopSimulator, changes: Sequence[SetpointChange], supervisor: Supervisor,
             settings: ValidatorSettings, policy: InvocationPolicy, source: ShadowSource, n_scans: int,
             operating_target: bool = True, max_stretch_scans: int = MAX_STRETCH_SCANS) -> LoopRun:
    """Run ``n_scans`` scans of ``sim`` (a closed loop on the 36-s grid) with the layer on
    top: scheduled set-point ``changes``, ``supervisor`` judged by the validator under
    ``settings``, invoked by ``policy``, shadows started by ``source``. Stops at a trip or
    an ordered shutdown. ``max_stretch_scans``: scans per compiled call at most (1: scan
    by scan, the unfused loop; the run is the same either way). The loop itself is
    ``LoopSession``; this drives it with ``supervisor``."""
    session = LoopSession(sim, changes, settings, policy, source, n_scans, operating_target, max_stretch_scans)
    while session.request is not None:
        session.answer(supervisor.propose(session.request))
    return session.run


class LoopSession:
    """The ASM loop run by its caller, one supervisor call at a time: ``request`` is the
    call the loop waits on (None once the run has ended), ``answer(reply)`` gives the
    loop the supervisor's reply and returns the validator's record of it, ``run`` is the
    finished run. ``run_loop`` drives it with an in-process supervisor; the MCP server and
    the Gymnasium environment drive it from outside, so a client's episode is the same
    loop, record for record, as a built-in supervisor's."""

    def __init__(self, sim: ClosedLoopSimulator, changes: Sequence[SetpointChange], settings: ValidatorSettings,
                 policy: InvocationPolicy, source: ShadowSource, n_scans: int, operating_target: bool = True,
                 max_stretch_scans: int = MAX_STRETCH_SCANS) -> None:
        self._attempts: list[AttemptEntry] = []
        self._steps = _loop(sim, changes, settings, policy, source, n_scans, operating_target, max_stretch_scans,
                            self._attempts.append)
        self.request: Request | None = None
        self._run: LoopRun | None = None
        self._advance(None)

    def _advance(self, reply: Reply | None) -> None:
        try:
            self.request = next(self._steps) if reply is None else self._steps.send(reply)
        except StopIteration as stop:
            self.request, self._run = None, stop.value

    def answer(self, reply: Reply) -> AttemptEntry:
        """The supervisor's reply to ``request``: the loop validates it and runs on to the
        next call (a revision of a rejected proposal, the next invocation, or the end)."""
        if self.request is None:
            raise RuntimeError("the loop has ended: there is no request to answer")
        self._advance(reply)
        return self._attempts[-1]

    @property
    def done(self) -> bool:
        return self.request is None

    @property
    def run(self) -> LoopRun:
        if self._run is None:
            raise RuntimeError("the loop has not ended")
        return self._run


def _loop(sim: ClosedLoopSimulator, changes: Sequence[SetpointChange], settings: ValidatorSettings,
          policy: InvocationPolicy, source: ShadowSource, n_scans: int, operating_target: bool,
          max_stretch_scans: int, on_attempt: Callable[[AttemptEntry], None]) -> Generator[Request, Reply, LoopRun]:
    """The loop as a generator: it yields each supervisor request and takes the reply
    back. Every invocation logs the layer's standing commitments (staged procedure stages
    not yet applied); in trajectory mode every rollout schedules them (the supervisor's
    what-if, the validator's shadow and the expected path of an accepted action) and the
    plan check runs (``_plan_check``)."""
    changes = sorted(changes, key=lambda s: s.time_h)
    # the layer's own entries of ``changes`` (staged procedure stages not yet applied), by
    # identity: the caller's scheduled changes are not commitments of the layer
    commitments: list[SetpointChange] = []
    trajectory = settings.mode is ValidatorMode.TRAJECTORY
    window = int(round(TREND_WINDOW_H / SCAN_H))
    parts: list[ScanRecord] = []
    times: list[float] = []
    ys: list[np.ndarray] = []
    snaps: list[_Snapshot] = []
    monitor = ResidualMonitor()
    residual_steps = int(round((WINDOW_H + GUARD_H + 1.0) / SCAN_H))
    a_state, inv, v_state = alarm_mod.AlarmState(), InvocationState(), ValidatorState()
    findings: set[tuple[str, FaultKind]] = set()  # the instrument faults the estimate held at the last scan
    pending: tuple[float, Action] | None = None
    taken: list[_Taken] = []
    log: list[InvocationEntry] = []
    diagnoses: list[Diagnosis] = []
    transcripts: list[Transcript] = []
    accepted = rejected = faults = 0
    shutdown = False
    done = 0
    while done < n_scans:
        now = sim.time_h
        while changes and changes[0].time_h <= now + 1e-9:
            c = changes.pop(0)
            commitments = [x for x in commitments if x is not c]
            sim.set_setpoint(c.name, c.value)
        if pending is not None and now >= pending[0] - 1e-9:
            current = dict(zip(tags.SETPOINTS.names, sim.setpoints.tolist()))
            staged = list(later_steps(pending[1], current, now))
            shutdown = apply(pending[1], sim)
            pending = None
            if shutdown:
                break
            changes = sorted(changes + staged, key=lambda c: c.time_h)
            commitments += staged
        # Fused: the closed loop runs to the next event it knows of (a set-point change, the
        # action falling due, a periodic invocation, the end) in one call; the layer then
        # reads the scans one by one, and where an alarm invokes it the loop resumes from
        # that scan's recorded end, so the trajectory is the one scan-by-scan stepping gives.
        stretch = _stretch(min(n_scans - done, max_stretch_scans), sim.step, changes, pending, policy, inv)
        setpoints = sim.setpoints.copy()
        controller = sim.controller.copy()
        fused = sim.advance(stretch, keep_ends=True)
        invoked = False
        for i in range(len(fused.scan_steps)):
            snaps.append(_Snapshot(now, source.snapshot(), controller, setpoints))
            rec = fused.scan(i)
            parts.append(rec)
            done += 1
            end = rec.ends[0]
            if end.plant.trip_step is not None:
                break
            source.observe(rec)
            controller = end.controller
            now = end.plant.time_h
            y = rec.y[-1]
            times.append(now)
            ys.append(y)
            times, ys, snaps = times[-window:], ys[-window:], snaps[-window:]
            a_state, events = alarm_mod.step(a_state, now, y)
            # a new finding of the estimator's fault isolation is an instrument alarm: it
            # invokes the layer as an alarm does (none where the estimate isolates nothing)
            found = {(f.tag, f.kind) for f in source.instrument_health()}
            new_finding, findings = bool(found - findings), found
            trigger, inv = decide(policy, inv, now, bool(events.onsets) or new_finding)
            if trigger is not None and pending is None:
                if i < len(fused.scan_steps) - 1:
                    sim.resume(end)
                invoked = True
                break
        if sim.tripped:
            break
        if not invoked:
            continue
        diag = rec.diagnostics_at(len(rec.scan_steps) - 1)
        sp = dict(zip(tags.SETPOINTS.names, sim.setpoints.tolist()))
        active = _active(sim.controller)
        controller = sim.controller.copy()
        start = source.snapshot()()
        w_now = source.held_disturbances()
        context = ShadowContext(start, controller, sim.setpoints.copy(), w_now, v_state, active, now,
                                settings.shadow_step_s, source.held_faults(), tuple(commitments))
        # trajectory mode: the standing commitments in every rollout, the supervisor's what-if included
        rollout = context.predictor(settings.horizon_h, with_commitments=trajectory)
        batch = context.batch_predictor(settings.horizon_h, with_commitments=trajectory)
        held = rollout(None)
        plan, reversion = _plan_check(taken, now, y, sp, settings, batch) if trajectory else (None, None)

        def shadow(action: Action | None) -> Outcome:
            """The what-if; holding is the same rollout as the summary's projection."""
            return held if action is None else rollout(action)

        flags = monitor.evaluate_record(ScanRecord.concat(parts[-residual_steps:])).latest()
        t_win = np.array(times)
        summ = build(SummaryInputs(
            time_h=t_win, xmeas=np.array(ys), alarms=a_state, setpoints=sp, saturated=diag.saturated,
            overrides=dict(zip(OVERRIDES, (diag.pressure_override_active, diag.recycle_override_active,
                                           diag.feed_saturation_active), strict=True)), protections=active,
            residuals={f.name: (f.z, f.unit) for f in flags},
            recent_actions=tuple(r for r in (t.recent(now, y) for t in taken) if r is not None),
            held_projection=held, nominal=_nominal(snaps[0], t_win, settings.shadow_step_s), operating_target=operating_target,
            plan_check=plan, instrument_health=source.instrument_health()))
        reasons: tuple[Reason, ...] = ()
        entry: InvocationEntry = {
            "time_h": round(now, 6), "trigger": trigger.value, "summary": summ.document,
            "summary_tokens": summ.tokens, "summary_dropped_tiers": list(summ.dropped_tiers),
            "shadow": context.as_dict(), "attempts": []}
        reply: Reply | None = None
        for _attempt in range(2):  # the proposal and one revision
            reply = yield Request(summ, now, shadow, reasons, reply, batch)
            record: AttemptEntry = {"proposal": reply.text}
            proposal = None
            if reply.fault is not None:  # the supervisor could not decide: hold, and say why
                faults += 1
                record.update(accepted=False, held=True, reasons=[reply.fault.as_dict()])
                verdict_ok = False
            else:
                parsed = parse_proposal(reply.text)
                if isinstance(parsed, tuple):
                    verdict_ok, reasons = False, parsed
                else:
                    proposal = parsed
                    verdict, v_state = validate(parsed, settings, v_state, now, sp, active, shadow, reversion)
                    verdict_ok, reasons = verdict.accepted, verdict.reasons
                record.update(accepted=verdict_ok, reasons=[r.as_dict() for r in reasons])
            if reply.transcript is not None:
                transcripts.append(reply.transcript)
                record["transcript"] = reply.transcript.as_dict()
            entry["attempts"].append(record)
            on_attempt(record)
            if reply.fault is not None:
                break
            if proposal is not None:
                diagnoses.append(proposal.diagnosis)
            if verdict_ok:
                if proposal.action.kind != "none":
                    accepted += 1
                    pending = (effective_at(policy, now), proposal.action)
                    if not isinstance(proposal.action, ShutdownAction):
                        path = _action_path(start, controller, sim.setpoints, proposal.action, policy.latency_h,
                                            settings.horizon_h, w_now, settings.shadow_step_s, context.faults,
                                            context.commitments if trajectory else ())
                        moved_from = (sp[proposal.action.setpoint] if isinstance(proposal.action, SetpointAction)
                                      else None)
                        taken.append(_Taken(now, proposal.action.model_dump(mode="json"), *path, moved_from,
                                            is_reversion(proposal.action, reversion)))
                break
            rejected += 1
        log.append(entry)
    return LoopRun(ScanRecord.concat(parts), tuple(log), tuple(diagnoses), accepted, rejected, shutdown, faults,
                   tuple(transcripts))
