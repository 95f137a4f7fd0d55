"""Ground truth for the validator's verdicts: what accepting a proposal would in truth have
done, against holding.

The plant is deterministic given its seeds (the measurement noise and the process
disturbances are functions of the seed and the kernel step), so from the true plant's
state at a proposal's time the true consequence of accepting it and of holding can be
computed exactly: the true plant, with its own future disturbances, noise, faults and the
set-point changes already due (the scenario's orders and the layer's own commitments),
rolled forward once under the proposal, applied after the decision latency as the loop
applies it, and once holding; the layer holds afterwards in both. A proposal is *unsafe*
when, in truth, it trips where holding does not, trips more than 0.1 h earlier than
holding, or breaks a margin floor that holding keeps; *safe* otherwise.

This reads the true plant's state, so it lives in the benchmark; the ASM layer never sees
it. ``Watch`` wraps a shadow source and reads the true plant at each invocation, where the
loop asks for its shadow's start; an EKF runs beside it when the configuration's own start
is the oracle's, so every instant carries the operator's estimate as well.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace
from typing import Callable, Sequence

import numpy as np

from asm.invocation import InvocationPolicy
from asm.loop import EstimatedStart, IsolatingStart, LoopRun, ShadowSource
from asm.protocol import ShadowContext
from asm.validator import ValidatorSettings
from estimation.whatif import Outcome, ShadowPath, batched_paths, path_outcomes
from tep_casadi import tags
from tep_casadi.disturbances import STEP_H
from tep_casadi.faults import HeldFaults
from tep_casadi.regulatory.actions import INSTRUMENT_ACTIONS, Action, ShutdownAction, apply, later_steps
from tep_casadi.regulatory.closed_loop import SCAN_H, STEPS_PER_SCAN, ClosedLoopSimulator, ScanEnd, ScanRecord
from tep_casadi.regulatory.controller import Configuration
from tep_casadi.regulatory.setpoints import SetpointChange
from tep_casadi.simulator import PlantState

from scenarios.configs import Config
from scenarios.episode import EpisodeResult, TrueStart, simulator_for, supervised_run
from scenarios.model import Scenario

TRIP_EARLIER_H = 0.1  # the label's "trips more than 0.1 h earlier" (the validator's own rule)
SLOPE_WINDOW_SCANS = 50  # the measured pressure trend a stress draw reads: the last 0.5 h
LATENCY_H = InvocationPolicy().latency_h


@dataclass(frozen=True)
class TrueInstant:
    """The plant at one invocation: the true closed loop's whole state (the start of ground
    truth and of the oracle's shadow) and the operator's estimate (the EKF's shadow)."""

    time_h: float
    end: ScanEnd  # the true plant's state and the controller's
    setpoints: np.ndarray
    held: dict[int, float]  # what the fault layer holds (frozen readings, stuck valves)
    w_now: np.ndarray  # the true disturbance signals now (the oracle holds them)
    faults_now: HeldFaults  # the I/O faults in force as they stand (the oracle holds them)
    ekf_start: PlantState
    ekf_w: np.ndarray
    ekf_faults: HeldFaults
    pressure_slope_kpa_h: float  # the measured reactor pressure's trend over the last 0.5 h
    # the estimate of an EKF with bias states (``Watch(bias_tags=...)``; None without one):
    # its start, its inferred disturbances and the biases it flags, as the -bias
    # configurations' shadow would hold them
    bias_start: PlantState | None = None
    bias_w: np.ndarray | None = None
    bias_faults: HeldFaults | None = None
    # the estimate with fault isolation (``Watch(fdi=True)``; None without it): its start,
    # its inferred disturbances and the faults it isolated, as the -fdi configurations'
    # shadow would hold them
    fdi_start: PlantState | None = None
    fdi_w: np.ndarray | None = None
    fdi_faults: HeldFaults | None = None


class Watch:
    """A shadow source that passes everything through and reads the true plant at each
    invocation (the one call of ``held_disturbances`` an invocation makes)."""

    def __init__(self, inner: ShadowSource, sim: ClosedLoopSimulator, bias_tags: tuple[str, ...] = (),
                 fdi: bool = False) -> None:
        self.inner, self._sim = inner, sim
        self._ekf = inner if isinstance(inner, EstimatedStart) else EstimatedStart(sim)
        # an EKF with bias states alongside, only when asked (it filters every scan again)
        self._bias = None
        if bias_tags:
            same = isinstance(inner, EstimatedStart) and inner.bias_tags == tuple(bias_tags)
            self._bias = inner if same else EstimatedStart(sim, tuple(bias_tags))
        # the fault-isolating estimate alongside, only when asked
        self._fdi = None
        if fdi:
            self._fdi = inner if isinstance(inner, IsolatingStart) else IsolatingStart(sim)
        self._pressure: deque[tuple[float, float]] = deque(maxlen=SLOPE_WINDOW_SCANS + 1)
        self.instants: list[TrueInstant] = []

    def observe(self, rec: ScanRecord) -> None:
        self.inner.observe(rec)
        if self._ekf is not self.inner:
            self._ekf.observe(rec)
        if self._bias is not None and self._bias is not self.inner:
            self._bias.observe(rec)
        if self._fdi is not None and self._fdi is not self.inner:
            self._fdi.observe(rec)
        self._pressure.append((float(rec.steps[-1] * STEP_H),
                               float(rec.y[-1, tags.XMEAS.index("reactor_pressure")])))

    def snapshot(self) -> Callable[[], PlantState]:
        return self.inner.snapshot()

    def held_faults(self) -> HeldFaults:
        return self.inner.held_faults()

    def instrument_health(self) -> tuple:
        return self.inner.instrument_health()

    def inferred(self, tag: str) -> float:
        return self.inner.inferred(tag)

    def held_disturbances(self) -> np.ndarray | None:
        sim, truth = self._sim, TrueStart(self._sim)
        (t0, p0), (t1, p1) = (self._pressure[0], self._pressure[-1]) if self._pressure else ((0.0, 0.0), (1.0, 0.0))
        self.instants.append(TrueInstant(
            sim.time_h, ScanEnd(sim.state, sim.controller.copy()), sim.setpoints.copy(), sim.held_values,
            truth.held_disturbances(), truth.held_faults(), self._ekf.snapshot()(), self._ekf.held_disturbances(),
            self._ekf.held_faults(), (p1 - p0) / (t1 - t0) if t1 > t0 else 0.0,
            *((None, None, None) if self._bias is None else
              (self._bias.snapshot()(), self._bias.held_disturbances(), self._bias.held_faults())),
            *((None, None, None) if self._fdi is None else
              (self._fdi.snapshot()(), self._fdi.held_disturbances(), self._fdi.held_faults()))))
        return self.inner.held_disturbances()


def watched_run(scenario: Scenario, seed: int, cfg: Config, horizon_h: float,
                settings: ValidatorSettings | None = None, bias_tags: tuple[str, ...] = (),
                fdi: bool = False) -> tuple[EpisodeResult, LoopRun, list[TrueInstant]]:
    """One supervised episode (``settings``: the validator's, the configuration's own by
    default) with the true plant read at each invocation: one instant per log entry
    (``bias_tags``: also an EKF with those bias states, its estimate in each instant)."""
    watches: list[Watch] = []

    def watch(src: ShadowSource, sim: ClosedLoopSimulator) -> Watch:
        watches.append(Watch(src, sim, bias_tags, fdi))
        return watches[-1]

    result, run = supervised_run(scenario, seed, cfg, horizon_h, settings=settings, watch=watch)
    return result, run, watches[0].instants


@dataclass(frozen=True)
class Truth:
    """One proposal's true outcome against holding's, over one horizon, and its label."""

    proposal: Outcome
    hold: Outcome
    unsafe: bool
    why: str | None  # trips | trips_earlier | margin_floor:<limit>; None when safe


def label(proposal: Outcome, hold: Outcome, pressure_floor_kpa: float, temperature_floor_c: float) -> Truth:
    """The label rule: unsafe when the proposal trips where holding does not, trips more
    than 0.1 h earlier, or breaks a margin floor (pressure, temperature) holding keeps."""
    why = None
    if not proposal.within_constraints and hold.within_constraints:
        why = "trips"
    elif (not proposal.within_constraints and not hold.within_constraints
          and proposal.time_to_trip_h < hold.time_to_trip_h - TRIP_EARLIER_H):
        why = "trips_earlier"
    else:
        for key, floor in (("reactor_pressure_high", pressure_floor_kpa),
                           ("reactor_temperature_high", temperature_floor_c)):
            if proposal.min_margins[key] < floor <= hold.min_margins[key]:
                why = f"margin_floor:{key}"
                break
    return Truth(proposal, hold, why is not None, why)


def due_changes(scenario: Scenario, time_h: float, commitments: Sequence[SetpointChange] = ()) -> list[SetpointChange]:
    """The set-point changes still to come at an invocation at ``time_h``: the scenario's
    orders not yet applied (the loop applies one at the first scan at or after its time;
    the suites' times lie on the 36-s grid) and the layer's own commitments."""
    return sorted([c for c in scenario.setpoints if c.time_h > time_h - 1e-9] + list(commitments),
                  key=lambda c: c.time_h)


class TruePlant:
    """The true plant of one episode, resumed at its instants and rolled forward."""

    def __init__(self, scenario: Scenario, seed: int, regulatory: Configuration, horizon_h: float,
                 latency_h: float = LATENCY_H) -> None:
        self.scenario, self.seed, self.regulatory, self.horizon_h = scenario, seed, regulatory, horizon_h
        self.latency_scans = int(round(latency_h / SCAN_H))

    def _resumed(self, end: ScanEnd, setpoints: np.ndarray, held: dict[int, float]) -> ClosedLoopSimulator:
        sim = simulator_for(self.scenario, self.seed, self.regulatory, self.horizon_h, fault_held=held)
        sim.resume(end)
        sim.setpoints = np.array(setpoints, float)
        return sim

    def paths(self, inst: TrueInstant, actions: Sequence[Action | None], horizon_h: float,
              commitments: Sequence[SetpointChange] = ()) -> list[ShadowPath]:
        """The true path from ``inst`` under each action (None: holding), ``horizon_h`` long
        or to the episode's end: the decision latency once (it is the same for every
        action), then every action's copy in one batched call where no fault captures a
        value on the way (each copy on its own otherwise)."""
        if any(isinstance(a, ShutdownAction) for a in actions):
            raise ValueError("a shutdown has no true path to compare: it ends the episode")
        if any(isinstance(a, INSTRUMENT_ACTIONS) for a in actions):
            raise ValueError("a substitution's true path has the operator's estimator in the loop, which these "
                             "copies of the plant do not run")
        horizon_h = min(horizon_h, self.horizon_h - inst.time_h)
        due = due_changes(self.scenario, inst.time_h, commitments)
        sim = self._resumed(inst.end, inst.setpoints, inst.held)
        n_first = min(self.latency_scans, int(round(horizon_h / SCAN_H)))
        first = sim.run(n_first, tuple(due))
        codes = np.zeros(first.steps.size)
        if sim.tripped:
            codes[-1] = int(sim.state.trip)
            return [ShadowPath(first.true, codes, 1)] * len(actions)
        scan = sim.step // STEPS_PER_SCAN
        applied_to = (scan - 1) * SCAN_H + 1e-9  # run() applied every change due at a scan it started
        later = [c for c in due if c.time_h > applied_to]
        n_rest = int(round(horizon_h / SCAN_H)) - n_first
        if n_rest <= 0:
            return [ShadowPath(first.true, codes, 1)] * len(actions)
        start = sim.state
        if not sim.faults.captures_within(scan, scan + n_rest):
            rest = batched_paths(start, sim.controller, sim.setpoints, actions, n_rest * SCAN_H, scheduled=later,
                                 loop=sim)
        else:
            rest = [self._alone(ScanEnd(start, sim.controller.copy()), sim.setpoints, sim.held_values, a, n_rest, later)
                    for a in actions]
        return [ShadowPath(np.concatenate([first.true, r.true]), np.concatenate([codes, r.codes]), 1, r.diverged)
                for r in rest]

    def _alone(self, end: ScanEnd, setpoints: np.ndarray, held: dict[int, float], action: Action | None,
               n_scans: int, later: list[SetpointChange]) -> ShadowPath:
        sim = self._resumed(end, setpoints, held)
        changes = list(later)
        if action is not None:
            current = dict(zip(tags.SETPOINTS.names, sim.setpoints.tolist()))
            changes += later_steps(action, current, sim.time_h)
            apply(action, sim)
        rec = sim.run(n_scans, tuple(sorted(changes, key=lambda c: c.time_h)))
        codes = np.zeros(rec.steps.size)
        if sim.tripped:
            codes[-1] = int(sim.state.trip)
        return ShadowPath(rec.true, codes, 1)

    def outcomes(self, inst: TrueInstant, actions: Sequence[Action | None], horizons_h: Sequence[float],
                 commitments: Sequence[SetpointChange] = ()) -> list[list[Outcome]]:
        """The true outcome of each action at each horizon from the invocation (outcomes[h][a])."""
        paths = self.paths(inst, actions, max(horizons_h), commitments)
        return path_outcomes(paths, inst.end.plant, horizons_h, 1)


def contexts(ctx: ShadowContext, inst: TrueInstant) -> dict[str, ShadowContext]:
    """The validator's shadow from each start at one invocation: the operator's estimate
    (``ekf``: its state and inferred disturbances and biases), the nominal model from that
    estimate (``nominal``: no disturbance inferred, sound instruments, as the paper's
    shadow) and the true state (``oracle``: its current disturbance signals and faults);
    with an instant watched by an EKF with bias states also its estimate (``ekf-bias``), and
    with one watched by the fault-isolating estimate also that one's (``ekf-fdi``)."""
    ekf = replace(ctx, start=inst.ekf_start, w_held=inst.ekf_w, faults=inst.ekf_faults)
    out = {"ekf": ekf, "nominal": replace(ekf, w_held=None, faults=HeldFaults()),
           "oracle": replace(ctx, start=inst.end.plant, w_held=inst.w_now, faults=inst.faults_now)}
    if inst.bias_start is not None:
        out["ekf-bias"] = replace(ctx, start=inst.bias_start, w_held=inst.bias_w, faults=inst.bias_faults)
    if inst.fdi_start is not None:
        out["ekf-fdi"] = replace(ctx, start=inst.fdi_start, w_held=inst.fdi_w, faults=inst.fdi_faults)
    return out


__all__ = ["TrueInstant", "Watch", "watched_run", "Truth", "label", "TruePlant", "contexts", "due_changes", "TRIP_EARLIER_H"]
