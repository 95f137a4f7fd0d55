"""The ASM loop: the closed loop with the decision layer in it (paper, Methods), free of
any scenario.

Per 36-s scan: the **alarms** step on the measurement (``_alarms``); the **invocation**
policy decides (``_invocation``); on an invocation the **summary** is built from the
measured window (``_summary``), the supervisor makes its **proposal** (``_proposal``), the
validator's **verdict** judges it, one revision allowed (``_verdict``), and an accepted
action is **scheduled** (``_schedule``) to take **effect** after the decision latency
(``_effect``). Simulated time only. Every invocation is logged with its summary,
proposal, verdict and reasons.

The loop reads only what a control room has: the measurement, the regulatory layer's own
state and diagnostics, the analyzers' schedule, whether an interlock tripped. Where the
shadow starts is a ``ShadowSource``: the operator's estimate (``EstimatedStart``, here)
or the true state (the benchmark's oracle, which alone may read it). The caller - the
benchmark's episode runner, or a user's script - builds the plant and scores the run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Generator, Protocol, Sequence, TypedDict

import numpy as np

from asm import alarms as alarm_mod
from asm.interface import Diagnosis, Proposal, Reason, parse_proposal
from asm.invocation import InvocationPolicy, InvocationState, Trigger, decide, effective_at
from asm.protocol import Reply, Request, ShadowContext, Supervisor
from asm.summary import (CONSTRAINED, OVERRIDES, TREND_WINDOW_H, PlanCheck, RecentAction, Summary, SummaryInputs,
                         build)
from asm.transcript import Transcript
from asm.validator import (Recheck, ValidatorMode, ValidatorSettings, ValidatorState, deviated, is_reversion,
                           plan_recheck, validate)
from estimation.ekf import Estimate, PlantEKF, filter_record
from estimation.fdi import FdiEstimator, FdiSettings, IsolatedFault
from estimation.residuals import GUARD_H, WINDOW_H, ResidualMonitor
from estimation.whatif import Outcome, effective_faults, estimated_reading, shadow_loop, state_from_estimate
from tep_casadi import tags
from tep_casadi.disturbances import STEP_H
from tep_casadi.faults import FaultKind, HeldFault, HeldFaults
from tep_casadi.regulatory.actions import (INSTRUMENT_ACTIONS, Action, ActionSet, SetpointAction, ShutdownAction,
                                           SubstituteAction, apply, later_steps)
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

    def inferred(self, tag: str) -> float:
        """The variable a transmitter measures as the start has it now: what a loop reads
        while its transmitter is substituted (the instrument actions)."""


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

    def inferred(self, tag: str) -> float:
        return estimated_reading(self._est, tag)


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

    def inferred(self, tag: str) -> float:
        """The corrected estimate's value: with the transmitter's isolated fault taken out."""
        return estimated_reading(self._fdi.estimate(), tag)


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
    # an instrument action moves nothing here: its effect is in ``faults`` (its effective
    # ones, from the start: the expectation's few minutes of latency under the old ones aside)
    if not isinstance(action, INSTRUMENT_ACTIONS) and apply(action, loop):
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
             operating_target: bool = True, max_stretch_scans: int = MAX_STRETCH_SCANS,
             action_set: ActionSet = ActionSet.BASE) -> LoopRun:
    """Run ``n_scans`` scans of ``sim`` (a closed loop on the 36-s grid) with the layer on
    top: scheduled set-point ``changes``, ``supervisor`` judged by the validator under
    ``settings``, invoked by ``policy``, shadows started by ``source``. Stops at a trip or
    an ordered shutdown. ``max_stretch_scans``: scans per compiled call at most (1: scan
    by scan, the unfused loop; the run is the same either way). ``action_set``: the
    interface's kinds (the base five, or with the instrument actions). The loop itself is
    ``LoopSession``; this drives it with ``supervisor``."""
    session = LoopSession(sim, changes, settings, policy, source, n_scans, operating_target, max_stretch_scans,
                          action_set)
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
                 max_stretch_scans: int = MAX_STRETCH_SCANS, action_set: ActionSet = ActionSet.BASE) -> None:
        self._attempts: list[AttemptEntry] = []
        self._state = _LoopState(sorted(changes, key=lambda s: s.time_h), action_set=ActionSet(action_set))
        self._steps = _loop(sim, self._state, settings, policy, source, n_scans, operating_target,
                            max_stretch_scans, self._attempts.append)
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

    def so_far(self) -> LoopRun:
        """The record up to now: for a loop stopped by an exception out of its source (the
        caller ends the episode there and keeps what was run and logged)."""
        return self._run if self._run is not None else _record(self._state)


@dataclass
class _LoopState:
    """What the loop carries from scan to scan (its own; the caller gets ``LoopRun``)."""

    changes: list[SetpointChange]  # scheduled set-point changes, by time
    # the layer's own entries of ``changes`` (staged procedure stages not yet applied), by
    # identity: the caller's scheduled changes are not commitments of the layer
    commitments: list[SetpointChange] = field(default_factory=list)
    parts: list[ScanRecord] = field(default_factory=list)
    times: list[float] = field(default_factory=list)  # the trend window's scan ends
    ys: list[np.ndarray] = field(default_factory=list)
    snaps: list[_Snapshot] = field(default_factory=list)
    alarms: alarm_mod.AlarmState = field(default_factory=alarm_mod.AlarmState)
    invocation: InvocationState = field(default_factory=InvocationState)
    validator: ValidatorState = field(default_factory=ValidatorState)
    findings: set[tuple[str, FaultKind]] = field(default_factory=set)  # the estimate's instrument faults, last scan
    pending: tuple[float, Action] | None = None  # an accepted action and when it takes effect
    taken: list[_Taken] = field(default_factory=list)
    log: list[InvocationEntry] = field(default_factory=list)
    diagnoses: list[Diagnosis] = field(default_factory=list)
    transcripts: list[Transcript] = field(default_factory=list)
    accepted: int = 0
    rejected: int = 0
    action_set: ActionSet = ActionSet.BASE  # the interface's kinds, which the proposals are parsed against
    faults: int = 0
    shutdown: bool = False
    done: int = 0  # scans run


@dataclass(frozen=True)
class _Invocation:
    """One invocation's view: the summary, the shadow its proposal is judged on, and the
    plant's state the proposal is made in."""

    now_h: float
    trigger: Trigger
    summary: Summary
    context: ShadowContext
    shadow: Callable[[Action | None], Outcome]
    batch: Callable[[Sequence[Action | None]], list[Outcome]]
    reversion: SetpointAction | None
    setpoints: dict[str, float]
    active: dict[str, bool]


def _effect(st: _LoopState, sim: ClosedLoopSimulator, source: ShadowSource) -> bool:
    """The action taking effect: scheduled set-point changes now due, and the accepted
    action once its decision latency has passed (a staged procedure's later stages join the
    schedule as the layer's commitments; a substitution's loop reads ``source``'s value of
    the variable from then on, refreshed every scan by ``_scans``). True: an ordered
    shutdown has ended the run."""
    now = sim.time_h
    while st.changes and st.changes[0].time_h <= now + 1e-9:
        c = st.changes.pop(0)
        st.commitments = [x for x in st.commitments if x is not c]
        sim.set_setpoint(c.name, c.value)
    if st.pending is not None and now >= st.pending[0] - 1e-9 and isinstance(st.pending[1], INSTRUMENT_ACTIONS):
        action = st.pending[1]
        st.pending = None
        if isinstance(action, SubstituteAction):
            sim.substitute(action.tag, source.inferred(action.tag))
        else:
            sim.restore(action.tag)
        return False
    if st.pending is not None and now >= st.pending[0] - 1e-9:
        current = dict(zip(tags.SETPOINTS.names, sim.setpoints.tolist()))
        staged = list(later_steps(st.pending[1], current, now))
        st.shutdown = apply(st.pending[1], sim)
        st.pending = None
        if st.shutdown:
            return True
        st.changes = sorted(st.changes + staged, key=lambda c: c.time_h)
        st.commitments += staged
    return False


def _alarms(st: _LoopState, source: ShadowSource, now: float, y: np.ndarray) -> bool:
    """The alarms step on the measurement; a new finding of the estimator's fault
    isolation is an instrument alarm (none where the estimate isolates nothing). True: an
    alarm began this scan."""
    st.alarms, events = alarm_mod.step(st.alarms, now, y)
    found = {(f.tag, f.kind) for f in source.instrument_health()}
    new_finding, st.findings = bool(found - st.findings), found
    return bool(events.onsets) or new_finding


def _invocation(st: _LoopState, policy: InvocationPolicy, now: float, alarmed: bool) -> Trigger | None:
    """The invocation policy decides; no invocation while an accepted action is pending."""
    trigger, st.invocation = decide(policy, st.invocation, now, alarmed)
    return trigger if st.pending is None else None


def _scans(st: _LoopState, sim: ClosedLoopSimulator, source: ShadowSource, policy: InvocationPolicy,
           stretch: int, window: int) -> tuple[Trigger, ScanRecord] | None:
    """Run the closed loop to the next event it knows of in one call, then read the scans
    one by one: the source observes each, the alarms step, the policy decides. Where it
    invokes, the loop resumes from that scan's recorded end, so the trajectory is the one
    scan-by-scan stepping gives. Returns the trigger and its scan (None: no invocation)."""
    now = sim.time_h
    setpoints = sim.setpoints.copy()
    controller = sim.controller.copy()
    for tag in sim.substituted:  # a substituted loop reads the estimate as it stands (a stretch is a scan)
        sim.substitute(tag, source.inferred(tag))
    fused = sim.advance(stretch, keep_ends=True)
    for i in range(len(fused.scan_steps)):
        st.snaps.append(_Snapshot(now, source.snapshot(), controller, setpoints))
        rec = fused.scan(i)
        st.parts.append(rec)
        st.done += 1
        end = rec.ends[0]
        if end.plant.trip_step is not None:
            return None
        source.observe(rec)
        controller = end.controller
        now = end.plant.time_h
        y = rec.y[-1]
        st.times.append(now)
        st.ys.append(y)
        st.times, st.ys, st.snaps = st.times[-window:], st.ys[-window:], st.snaps[-window:]
        trigger = _invocation(st, policy, now, _alarms(st, source, now, y))
        if trigger is not None:
            if i < len(fused.scan_steps) - 1:
                sim.resume(end)
            return trigger, rec
    return None


def _summary(st: _LoopState, sim: ClosedLoopSimulator, source: ShadowSource, settings: ValidatorSettings,
             trigger: Trigger, rec: ScanRecord, monitor: ResidualMonitor, residual_steps: int,
             operating_target: bool) -> _Invocation:
    """The summary, built from the measured window, and the shadow the proposal will be
    judged on (in trajectory mode the standing commitments in every rollout, the
    supervisor's what-if included, and the plan check)."""
    trajectory = settings.mode is ValidatorMode.TRAJECTORY
    now, y = st.times[-1], st.ys[-1]
    diag = rec.diagnostics_at(len(rec.scan_steps) - 1)
    sp = dict(zip(tags.SETPOINTS.names, sim.setpoints.tolist()))
    active = _active(sim.controller)
    context = ShadowContext(source.snapshot()(), sim.controller.copy(), sim.setpoints.copy(),
                            source.held_disturbances(), st.validator, active, now, settings.shadow_step_s,
                            source.held_faults(), tuple(st.commitments))
    rollout = context.predictor(settings.horizon_h, with_commitments=trajectory)
    batch = context.batch_predictor(settings.horizon_h, with_commitments=trajectory)
    held = rollout(None)
    plan, reversion = _plan_check(st.taken, now, y, sp, settings, batch) if trajectory else (None, None)

    def shadow(action: Action | None) -> Outcome:
        """The what-if; holding is the same rollout as the summary's projection."""
        return held if action is None else rollout(action)

    flags = monitor.evaluate_record(ScanRecord.concat(st.parts[-residual_steps:])).latest()
    t_win = np.array(st.times)
    summ = build(SummaryInputs(
        time_h=t_win, xmeas=np.array(st.ys), alarms=st.alarms, setpoints=sp, saturated=diag.saturated,
        overrides=dict(zip(OVERRIDES, (diag.pressure_override_active, diag.recycle_override_active,
                                       diag.feed_saturation_active), strict=True)), protections=active,
        residuals={f.name: (f.z, f.unit) for f in flags},
        recent_actions=tuple(r for r in (t.recent(now, y) for t in st.taken) if r is not None),
        held_projection=held, nominal=_nominal(st.snaps[0], t_win, settings.shadow_step_s),
        operating_target=operating_target, plan_check=plan, instrument_health=source.instrument_health(),
        substituted=tuple(sim.substituted)))
    return _Invocation(now, trigger, summ, context, shadow, batch, reversion, sp, active)


def _verdict(st: _LoopState, reply: Reply, call: _Invocation,
             settings: ValidatorSettings) -> tuple[AttemptEntry, Proposal | None, bool, tuple[Reason, ...]]:
    """The validator's verdict on one reply: a supervisor's fault holds (and says why), an
    unparsable reply is rejected with the parser's reasons, a proposal is judged on the
    shadow. Returns the attempt's record, the proposal, whether it was accepted, and the
    reasons a revision is given."""
    record: AttemptEntry = {"proposal": reply.text}
    proposal, reasons = None, ()
    if reply.fault is not None:
        st.faults += 1
        record.update(accepted=False, held=True, reasons=[reply.fault.as_dict()])
        ok = False
    else:
        parsed = parse_proposal(reply.text, st.action_set)
        if isinstance(parsed, tuple):
            ok, reasons = False, parsed
        else:
            proposal = parsed
            verdict, st.validator = validate(parsed, settings, st.validator, call.now_h, call.setpoints,
                                             call.active, call.shadow, call.reversion)
            ok, reasons = verdict.accepted, verdict.reasons
        record.update(accepted=ok, reasons=[r.as_dict() for r in reasons])
    if reply.transcript is not None:
        st.transcripts.append(reply.transcript)
        record["transcript"] = reply.transcript.as_dict()
    return record, proposal, ok, reasons


def _schedule(st: _LoopState, sim: ClosedLoopSimulator, call: _Invocation, action: Action,
              policy: InvocationPolicy, settings: ValidatorSettings) -> None:
    """An accepted action is scheduled to take effect after the decision latency, with
    the path the shadow expects of it (what later invocations check it against)."""
    st.accepted += 1
    st.pending = (effective_at(policy, call.now_h), action)
    if isinstance(action, ShutdownAction):
        return
    trajectory = settings.mode is ValidatorMode.TRAJECTORY
    ctx = call.context
    path = _action_path(ctx.start, ctx.controller, sim.setpoints, action, policy.latency_h, settings.horizon_h,
                        ctx.w_held, settings.shadow_step_s,
                        effective_faults(action, ctx.faults, ctx.validator.substituted),
                        ctx.commitments if trajectory else ())
    moved_from = call.setpoints[action.setpoint] if isinstance(action, SetpointAction) else None
    st.taken.append(_Taken(call.now_h, action.model_dump(mode="json"), *path, moved_from,
                           is_reversion(action, call.reversion)))


def _proposal(st: _LoopState, sim: ClosedLoopSimulator, call: _Invocation, settings: ValidatorSettings,
              policy: InvocationPolicy, on_attempt: Callable[[AttemptEntry], None]) -> Generator[Request, Reply, None]:
    """The supervisor's proposal and one revision: each reply judged (``_verdict``), an
    accepted one scheduled (``_schedule``), the invocation logged."""
    entry: InvocationEntry = {
        "time_h": round(call.now_h, 6), "trigger": call.trigger.value, "summary": call.summary.document,
        "summary_tokens": call.summary.tokens, "summary_dropped_tiers": list(call.summary.dropped_tiers),
        "shadow": call.context.as_dict(), "attempts": []}
    reasons: tuple[Reason, ...] = ()
    reply: Reply | None = None
    held = call.context.faults
    doubted = tuple(dict.fromkeys(f.tag for f in held.faults if not f.kind.on_valve)) if held else ()
    for _attempt in range(2):
        reply = yield Request(call.summary, call.now_h, call.shadow, reasons, reply, call.batch, doubted)
        record, proposal, ok, reasons = _verdict(st, reply, call, settings)
        entry["attempts"].append(record)
        on_attempt(record)
        if reply.fault is not None:
            break
        if proposal is not None:
            st.diagnoses.append(proposal.diagnosis)
        if ok:
            if proposal.action.kind != "none":
                _schedule(st, sim, call, proposal.action, policy, settings)
            break
        st.rejected += 1
    st.log.append(entry)


def _record(st: _LoopState) -> LoopRun:
    return LoopRun(ScanRecord.concat(st.parts), tuple(st.log), tuple(st.diagnoses), st.accepted, st.rejected,
                   st.shutdown, st.faults, tuple(st.transcripts))


def _loop(sim: ClosedLoopSimulator, st: _LoopState, settings: ValidatorSettings, policy: InvocationPolicy,
          source: ShadowSource, n_scans: int, operating_target: bool, max_stretch_scans: int,
          on_attempt: Callable[[AttemptEntry], None]) -> Generator[Request, Reply, LoopRun]:
    """The loop as a generator: it yields each supervisor request and takes the reply
    back; ``st`` is its state, the caller's to read if the loop is stopped. Per stretch
    of scans: the action taking effect (``_effect``), the scans with the
    alarms and the invocation policy (``_scans``), and on an invocation the summary
    (``_summary``) and the proposal with its verdict and revision (``_proposal``). Every
    invocation logs the layer's standing commitments (staged procedure stages not yet
    applied); in trajectory mode every rollout schedules them."""
    window = int(round(TREND_WINDOW_H / SCAN_H))
    monitor = ResidualMonitor()
    residual_steps = int(round((WINDOW_H + GUARD_H + 1.0) / SCAN_H))
    while st.done < n_scans:
        if _effect(st, sim, source):
            break
        stretch = _stretch(min(n_scans - st.done, 1 if sim.substituted else max_stretch_scans), sim.step,
                           st.changes, st.pending, policy, st.invocation)
        invoked = _scans(st, sim, source, policy, stretch, window)
        if sim.tripped:
            break
        if invoked is None:
            continue
        call = _summary(st, sim, source, settings, *invoked, monitor, residual_steps, operating_target)
        yield from _proposal(st, sim, call, settings, policy, on_attempt)
    return _record(st)
