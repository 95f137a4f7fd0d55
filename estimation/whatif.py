"""The operator's what-if simulator: the nominal closed loop rolled forward from an estimate.

A shadow ``PlantSimulator`` (same model, same compiled step) starts from the estimated
plant state and the regulatory layer's own state, with the disturbances held at their
last inferred value (or nominal), no measurement noise, and no access to the true
plant's state or disturbance schedule. It returns what an operator wants to know about a
candidate action: within constraints or not, time to trip and why, the smallest margin
to each hard limit, and the product grade at the end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.disturbances import STEP_H
from tep_casadi.faults import HeldFaults
from tep_casadi.regulatory.actions import INSTRUMENT_ACTIONS, Action, RestoreAction, SubstituteAction, apply, later_steps
from tep_casadi.regulatory.closed_loop import (SCAN_H, STEPS_PER_SCAN, ClosedLoopSimulator,
                                               ScanRecord, activated)
from tep_casadi.regulatory.setpoints import SetpointChange
from tep_casadi.regulatory.controller import Configuration
from tep_casadi.plant import Trip
from tep_casadi.simulator import SHADOW_STRIDES, NonFiniteStateError, PlantSimulator, PlantState

# Hard limits as margins (limit - value, or value - limit), in the limit's unit
HARD_MARGINS = {
    "reactor_pressure_high": ("reactor_pressure_true", k.TRIP_REACTOR_PRESSURE_KPA, +1),
    "reactor_temperature_high": ("reactor_temperature_true", k.TRIP_REACTOR_TEMPERATURE_C, +1),
    "reactor_level_high": ("reactor_liquid_volume", k.TRIP_REACTOR_VOLUME_M3[1], +1),
    "reactor_level_low": ("reactor_liquid_volume", k.TRIP_REACTOR_VOLUME_M3[0], -1),
    "separator_level_high": ("separator_liquid_volume", k.TRIP_SEPARATOR_VOLUME_M3[1], +1),
    "separator_level_low": ("separator_liquid_volume", k.TRIP_SEPARATOR_VOLUME_M3[0], -1),
    "stripper_level_high": ("stripper_liquid_volume", k.TRIP_STRIPPER_VOLUME_M3[1], +1),
    "stripper_level_low": ("stripper_liquid_volume", k.TRIP_STRIPPER_VOLUME_M3[0], -1),
}
DEFAULT_HORIZON_H = 6.0
# A shadow whose integration leaves the finite numbers (an estimate far outside the
# model's valid region, as a faulted measurement can make it) predicts nothing; it is
# reported as a failure at the last finite point, so the validator treats it as a trip.
DIVERGED = "shadow_diverged"
KERNEL_STEP_S = STEP_H * 3600.0  # the true plant's RK4 step, always
# The shadow's RK4 step unless a caller chooses another: a model setting, measured against
# the kernel's step over a campaign's logged starts (docs/estimation.md, "The shadow's step").
SHADOW_STEP_S = KERNEL_STEP_S


def shadow_stride(step_s: float) -> int:
    """Kernel steps per shadow step; a shadow step is 1.8, 3.6 or 7.2 s (it divides the
    36-s scan and the analyzers' sample periods)."""
    m = int(round(step_s / KERNEL_STEP_S)) if math.isfinite(step_s) else 0
    if m not in SHADOW_STRIDES or abs(m * KERNEL_STEP_S - step_s) > 1e-9:
        raise ValueError(f"a shadow step of {step_s:g} s: one of {', '.join(f'{n * KERNEL_STEP_S:g}' for n in SHADOW_STRIDES)} s")
    return m


@dataclass(frozen=True)
class Outcome:
    """What a rollout (predicted or actual) shows over its horizon."""

    within_constraints: bool
    time_to_trip_h: float | None  # hours from the start of the rollout
    trip_reason: str | None
    min_margins: dict[str, float]  # per hard limit, in its unit (kPa, degC, m3)
    pct_g_end: float
    shutdown_ordered: bool = False

    def as_dict(self) -> dict:
        return {"within_constraints": self.within_constraints, "time_to_trip_h": self.time_to_trip_h,
                "trip_reason": self.trip_reason, "min_margins": self.min_margins, "pct_g_end": self.pct_g_end,
                "shutdown_ordered": self.shutdown_ordered}


def margins(true: np.ndarray) -> dict[str, float]:
    out = {}
    for name, (tag, limit, sign) in HARD_MARGINS.items():
        v = true[:, tags.TRUE_OUTPUTS.index(tag)]
        out[name] = float(np.min(sign * (limit - v))) if v.size else float("nan")
    return out


def outcome(loop: ClosedLoopSimulator, rec: ScanRecord, start_step: int) -> Outcome:
    state = loop.state
    trip = state.trip_step is not None
    g = rec.true[:, tags.TRUE_OUTPUTS.index("product_g_true")]
    return Outcome(
        within_constraints=not trip,
        time_to_trip_h=round((state.trip_step - start_step) * STEP_H, 6) if trip else None,
        trip_reason=state.trip.reason, min_margins=margins(rec.true),
        pct_g_end=float(g[-1]) if g.size else float("nan"),
    )


def effective_faults(action: Action | None, faults: HeldFaults, substituted: Sequence[str] = ()) -> HeldFaults:
    """The faults a shadow's loop is affected by under ``action``: a loop on a substituted
    transmitter reads its estimate of the variable, which in the shadow is the shadow's
    own value of it, so that transmitter's fault no longer reaches the loop. ``substituted``:
    the transmitters out of service now; a substitution adds its tag, a restoration puts
    its transmitter (and its fault) back."""
    out = set(substituted)
    if isinstance(action, SubstituteAction):
        out.add(action.tag)
    elif isinstance(action, RestoreAction):
        out.discard(action.tag)
    return faults.without_sensors(out) if out else faults


def roll_out(loop: ClosedLoopSimulator, action: Action | None, horizon_h: float,
             scheduled: Sequence[SetpointChange] = ()) -> Outcome:
    """Apply ``action`` (None: hold) to a closed loop and run it ``horizon_h`` hours;
    ``scheduled``: set-point changes already committed, due whatever the action. An
    instrument action moves no set-point: its effect is the loop's faults
    (``effective_faults``), which the caller built the loop with."""
    start = loop.state.step
    later: tuple[SetpointChange, ...] = tuple(scheduled)
    if action is not None and not isinstance(action, INSTRUMENT_ACTIONS):
        current = dict(zip(tags.SETPOINTS.names, loop.setpoints.tolist()))
        later = tuple(scheduled) + later_steps(action, current, loop.state.time_h)
        if apply(action, loop):
            s = loop.state
            return Outcome(True, None, None, margins(s.true[None, :]), float(s.true[tags.TRUE_OUTPUTS.index(
                "product_g_true")]), shutdown_ordered=True)
    try:
        rec = loop.run(int(round(horizon_h / (20 * STEP_H))), later)
    except NonFiniteStateError:
        return diverged(loop.state, start)
    return outcome(loop, rec, start)


def diverged(last: PlantState, start_step: int) -> Outcome:
    """The outcome of a shadow that left the finite numbers after ``last``."""
    return Outcome(False, round((last.step - start_step) * STEP_H, 6), DIVERGED, margins(last.true[None, :]),
                   float("nan"))


@dataclass(frozen=True)
class _Plan:
    """One action's effect on a shadow's inputs: the controller it starts with and the
    set-points in force at each scan (a procedure's later stages included)."""

    controller: np.ndarray
    setpoints: np.ndarray  # (n_scans, 9)
    shutdown: bool


class _Inputs:
    """What ``apply`` acts on, without a simulator: set-points and controller state."""

    def __init__(self, controller: np.ndarray, setpoints: np.ndarray) -> None:
        self.controller, self.setpoints = np.array(controller, float), np.array(setpoints, float)

    def activate(self, trims: bool = False, overrides: bool = False) -> None:
        self.controller = activated(self.controller, trims, overrides)

    def set_setpoint(self, name: str, value: float) -> None:
        SetpointChange(name, value, 0.0)
        self.setpoints[tags.SETPOINTS.index(name)] = value


def _plan(action: Action | None, controller: np.ndarray, setpoints: np.ndarray, step: int, n_scans: int,
          scheduled: Sequence[SetpointChange] = ()) -> _Plan:
    """The inputs ``roll_out`` gives the loop, scan by scan (its order of application)."""
    inputs = _Inputs(controller, setpoints)
    later: list[SetpointChange] = sorted(scheduled, key=lambda c: c.time_h)
    if action is not None and not isinstance(action, INSTRUMENT_ACTIONS):
        current = dict(zip(tags.SETPOINTS.names, inputs.setpoints.tolist()))
        later = sorted(list(scheduled) + list(later_steps(action, current, step * STEP_H)), key=lambda c: c.time_h)
        if apply(action, inputs):
            return _Plan(inputs.controller, np.empty((0, 9)), True)
    rows = np.empty((n_scans, len(tags.SETPOINTS)))
    first = step // STEPS_PER_SCAN
    for j in range(n_scans):
        while later and later[0].time_h <= (first + j) * SCAN_H + 1e-9:
            change = later.pop(0)
            inputs.set_setpoint(change.name, change.value)
        rows[j] = inputs.setpoints
    return _Plan(inputs.controller, rows, False)


def roll_out_batch(start: PlantState, controller: np.ndarray, setpoints: np.ndarray,
                   actions: Sequence[Action | None], horizon_h: float = DEFAULT_HORIZON_H,
                   w_held: np.ndarray | None = None, step_s: float = SHADOW_STEP_S,
                   faults: HeldFaults = HeldFaults(), scheduled: Sequence[SetpointChange] = (),
                   substituted: Sequence[str] = ()) -> list[Outcome]:
    """``predict`` for many actions from one start, in one call: one shadow, its inputs
    built once for the whole horizon, each copy run through the same compiled loops
    (an hour of scans per call) until it trips. Bit for bit what ``predict`` gives each
    action alone (tests/test_fused.py). CasADi's ``map`` over the copies was measured
    slower here (docs/benchmark.md, "Batched rollouts") and cannot drop a copy that trips."""
    return roll_out_horizons(start, controller, setpoints, actions, (horizon_h,), w_held, step_s, faults,
                             scheduled, substituted=substituted)[0]


@dataclass(frozen=True)
class ShadowPath:
    """One batched rollout's record: the true outputs of every model step (rows, to the
    trip or the horizon), each step's interlock code, kernel steps per model step."""

    true: np.ndarray
    codes: np.ndarray
    stride: int
    diverged: bool = False  # the integration left the finite numbers after the last row

def batched_paths(start: PlantState, controller: np.ndarray, setpoints: np.ndarray,
                  actions: Sequence[Action | None], horizon_h: float, w_held: np.ndarray | None = None,
                  step_s: float = SHADOW_STEP_S, faults: HeldFaults = HeldFaults(),
                  scheduled: Sequence[SetpointChange] = (),
                  loop: ClosedLoopSimulator | None = None, substituted: Sequence[str] = ()) -> list[ShadowPath | None]:
    """The shadow under each action from one start (None where the action is a shutdown):
    one shadow, its inputs built once for the whole horizon, each copy run through the
    same compiled loops (an hour of scans per call) until it trips. Its own loop over the
    compiled calls, not ``ClosedLoopSimulator.run`` per copy: recording every copy's whole
    scan record made a batch of 16 no faster than 16 separate rollouts (494 against 438 ms
    for this loop, measured interleaved).

    ``scheduled``: set-point changes due in every copy (commitments already made).
    ``loop``: run copies of this closed loop instead of a shadow (the benchmark's true
    plant, resumed at ``start``: every copy sees its disturbances and noise); none of its
    faults may capture a value inside the horizon (a frozen reading or a stuck valve held
    from an onset depends on the copy's own path).

    ``substituted``: the transmitters out of service now; the actions whose loops see
    other faults for it (an instrument action's, ``effective_faults``) run as batches of
    their own, one per set of faults."""
    own = [effective_faults(a, faults, substituted) for a in actions]
    if any(f != faults for f in own):
        if loop is not None:
            raise ValueError("an instrument action on the true plant needs the operator's estimate: "
                             "run it in the ASM loop")
        groups: dict[HeldFaults, list[int]] = {}
        for i, f in enumerate(own):
            groups.setdefault(f, []).append(i)
        paths: list[ShadowPath | None] = [None] * len(actions)
        for f, idx in groups.items():
            for i, path in zip(idx, batched_paths(start, controller, setpoints, [actions[i] for i in idx], horizon_h,
                                                   w_held, step_s, f, scheduled), strict=True):
                paths[i] = path
        return paths
    n_scans = int(round(horizon_h / SCAN_H))
    plans = [_plan(a, controller, setpoints, start.step, n_scans, scheduled) for a in actions]
    if loop is None:
        loop = shadow_loop(start, controller, setpoints, n_scans * SCAN_H, w_held, step_s, faults)
    elif loop.faults.captures_within(start.step // STEPS_PER_SCAN, start.step // STEPS_PER_SCAN + n_scans):
        raise ValueError("a fault captures a value inside the horizon: run each copy on its own")
    stride = loop.plant.stride
    per_scan = STEPS_PER_SCAN // stride
    chunks, step, done = [], start.step, 0
    while done < n_scans:  # the shared per-call inputs: sizes, analyzer news, plant and fault-layer inputs
        n = loop._scans_per_call(step // STEPS_PER_SCAN, n_scans - done)
        gas_new, prod_new = loop._analyzer_news(step + STEPS_PER_SCAN * np.arange(n))
        exo = loop.plant.model_inputs(step, n * per_scan) + loop._fault_args(step // STEPS_PER_SCAN, n, start)
        chunks.append((n, done, step, gas_new[:, None], prod_new[:, None], exo))
        step += n * STEPS_PER_SCAN
        done += n
    paths: list[ShadowPath | None] = []
    for plan in plans:
        if plan.shutdown:
            paths.append(None)
            continue
        carried = (start.x, start.vcv, start.an_held, start.an_sample, 0.0, plan.controller, start.y)
        trues, codes = [np.empty((0, start.true.size))], [np.zeros(0)]
        diverged_here = False
        for n, first, step, gas_new, prod_new, exo in chunks:
            res = loop._loop(n)(*carried, plan.setpoints[first:first + n], np.zeros((n, 2)), gas_new, prod_new, *exo)
            if not np.all(np.isfinite(res[0])):
                diverged_here = True
                break
            code = res[8][:, 0]
            hit = np.flatnonzero(code > 0)
            k = code.size if hit.size == 0 else int(hit[0]) + 1
            trues.append(res[9][:k].copy())
            codes.append(code[:k].copy())
            if hit.size:
                break  # a tripped shadow is not stepped further
            carried = (res[0][-1].copy(), res[1][-1].copy(), res[2][-1].copy(), res[3][-1].copy(), 0.0,
                       res[5][-1].copy(), res[7][-1].copy())
        paths.append(ShadowPath(np.concatenate(trues), np.concatenate(codes), stride, diverged_here))
    return paths


def roll_out_horizons(start: PlantState, controller: np.ndarray, setpoints: np.ndarray,
                      actions: Sequence[Action | None], horizons_h: Sequence[float],
                      w_held: np.ndarray | None = None, step_s: float = SHADOW_STEP_S,
                      faults: HeldFaults = HeldFaults(), scheduled: Sequence[SetpointChange] = (),
                      loop: ClosedLoopSimulator | None = None, substituted: Sequence[str] = ()) -> list[list[Outcome]]:
    """``roll_out_batch`` at several horizons at once (outcomes[h][a]): the shadow is
    deterministic and does not depend on its horizon, so a shorter horizon's rollout is
    the first part of the longest one, which alone is run (``batched_paths``: the
    scheduled changes and the loop)."""
    paths = batched_paths(start, controller, setpoints, actions, max(horizons_h), w_held, step_s, faults,
                          scheduled, loop, substituted)
    stride = shadow_stride(step_s) if loop is None else loop.plant.stride
    return path_outcomes(paths, start, horizons_h, stride)


def path_outcomes(paths: Sequence[ShadowPath | None], start: PlantState, horizons_h: Sequence[float],
                  stride: int) -> list[list[Outcome]]:
    """What each path shows over each horizon from its start (outcomes[h][a]); a path of
    None is a shutdown. A horizon is the first rows of the path: at ``stride`` kernel steps
    a row, 20 kernel steps a scan."""
    g = tags.TRUE_OUTPUTS.index("product_g_true")
    out: list[list[Outcome]] = []
    for h in horizons_h:
        rows = int(round(h / SCAN_H)) * (STEPS_PER_SCAN // stride)
        row: list[Outcome] = []
        for path in paths:
            if path is None:
                row.append(Outcome(True, None, None, margins(start.true[None, :]), float(start.true[g]),
                                   shutdown_ordered=True))
                continue
            code = path.codes[:rows]
            hit = np.flatnonzero(code > 0)
            if path.diverged and hit.size == 0 and rows > code.size:  # the horizon reaches the divergence
                row.append(Outcome(False, round(path.stride * code.size * STEP_H, 6), DIVERGED,
                                   margins(path.true if code.size else start.true[None, :]), float("nan")))
                continue
            take = code.size if hit.size == 0 else int(hit[0]) + 1
            true = path.true[:take]
            trip = Trip(int(code[take - 1]))
            row.append(Outcome(
                within_constraints=trip is Trip.NONE,
                time_to_trip_h=round(path.stride * take * STEP_H, 6) if trip is not Trip.NONE else None,
                trip_reason=trip.reason, min_margins=margins(true), pct_g_end=float(true[-1, g])))
        out.append(row)
    return out


def shadow_loop(start: PlantState, controller: np.ndarray, setpoints: np.ndarray, horizon_h: float,
                w_held: np.ndarray | None = None, step_s: float = SHADOW_STEP_S,
                faults: HeldFaults = HeldFaults()) -> ClosedLoopSimulator:
    """The regulatory layer (its own exact state) around a shadow plant from ``start``,
    integrating with an RK4 step of ``step_s``; ``faults``: instrument and valve faults
    the shadow knows of, held from its start (none: sound instruments)."""
    shadow = PlantSimulator.shadow(start, horizon_h, w_held, stride=shadow_stride(step_s))
    schedule, held = faults.schedule(start.time_h)
    return ClosedLoopSimulator(horizon_h=horizon_h, configuration=Configuration(False, False), setpoints=setpoints,
                               plant=shadow, controller=controller, faults=schedule, fault_held=held)


def predict(estimate: PlantState, controller: np.ndarray, setpoints: np.ndarray, action: Action | None,
            horizon_h: float = DEFAULT_HORIZON_H, w_held: np.ndarray | None = None,
            step_s: float = SHADOW_STEP_S, faults: HeldFaults = HeldFaults(),
            scheduled: Sequence[SetpointChange] = (), substituted: Sequence[str] = ()) -> Outcome:
    """The nominal closed loop from ``estimate`` (disturbances held at ``w_held``; None =
    nominal; ``faults`` held) under ``action`` for ``horizon_h`` hours, with the
    ``scheduled`` set-point changes already committed; ``substituted``: the transmitters
    out of service now (``effective_faults``)."""
    return roll_out(shadow_loop(estimate, controller, setpoints, horizon_h, w_held, step_s,
                                effective_faults(action, faults, substituted)), action, horizon_h, scheduled)


def model_reading(x: np.ndarray, w: np.ndarray, tag: str) -> float:
    """What the transmitter ``tag`` would read, noise aside, at state ``x`` and disturbances
    ``w``: the inferential measurement a loop reads while its transmitter is out of service
    (an analyzer's: the composition now, not its last sample)."""
    from tep_casadi.plant import build

    y = np.array(build().outputs(np.asarray(x, float), w)[0]).ravel()
    return float(y[tags.XMEAS.index(tag)])


def estimated_reading(est, tag: str) -> float:
    """``model_reading`` at an estimate's state and inferred disturbances."""
    return model_reading(est.x, est.disturbance_vector(), tag)


def state_from_estimate(est, step: int, y_now: np.ndarray, xmv_now: np.ndarray) -> PlantState:
    """A plant state for the shadow from an EKF estimate: the estimated states and
    analyzer samples, the valve commands in force, and the measurement the controller
    sees now (it is what the real controller acts on at the next scan)."""
    from tep_casadi.plant import build

    x = np.asarray(est.x, float)
    true = np.array(build().outputs(x, est.disturbance_vector())[1]).ravel()
    return PlantState(step=step, x=x, vcv=np.asarray(xmv_now, float).copy(), an_held=est.shown_sample.copy(),
                      an_sample=est.pending_sample.copy(), trip=Trip.NONE, trip_step=None,
                      y=np.asarray(y_now, float).copy(), true=true)
