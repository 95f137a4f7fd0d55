"""A plant instance: the model's discrete step driven over time, with snapshot/restore.

The true plant and any shadow copy are two instances of ``PlantSimulator``; each owns
its state, its disturbance realization and its noise generator, and nothing is shared.
Time is the integer step count ``k`` (t_k = k * 1.8 s); wall time never enters.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import casadi as ca
import numpy as np

from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.codegen import BufferedFunction, compile_function
from tep_casadi.disturbances import STEP_H, DisturbanceRealization, IdvSchedule, stage_times_h
from tep_casadi.msflag import DEFAULT_MSFLAG, MSFlag
from tep_casadi.plant import NT, NU, NY, PlantFunctions, Trip, build, chunk

CHUNK_SIZES = (200, 20, 1)  # compiled loop lengths, largest first (20 steps = one 36-s scan)
_BLOCK_STEPS = 2000  # exogenous inputs are evaluated an hour at a time


@dataclass(frozen=True)
class PlantState:
    """Everything that evolves: the 50 states and the kernel's discrete memories."""

    step: int
    x: np.ndarray
    vcv: np.ndarray  # valve commands after stiction
    rng: float  # measurement-noise generator state
    an_held: np.ndarray  # analyzer outputs on display
    an_sample: np.ndarray  # analyzer samples waiting out their dead time
    an_clock: np.ndarray  # next gas / product sample times, h
    trip: Trip
    trip_step: int | None
    y: np.ndarray  # last measurement (XMEAS 1..41)
    true: np.ndarray  # last true outputs (tags.TRUE_OUTPUTS)

    @property
    def time_h(self) -> float:
        return self.step * STEP_H


@dataclass(frozen=True)
class AdvanceResult:
    """Per-step records of one call to ``advance`` (rows are t_(k+1), ...)."""

    steps: np.ndarray
    y: np.ndarray
    true: np.ndarray
    xmv: np.ndarray


class NonFiniteStateError(RuntimeError):
    """The integration produced NaN or infinity."""


@lru_cache(maxsize=None)
def _compiled(msflag: MSFlag, n_steps: int) -> ca.Function:
    return compile_function(chunk(build(msflag), n_steps))


@lru_cache(maxsize=None)
def _compiled_initial(msflag: MSFlag) -> ca.Function:
    return compile_function(build(msflag).initial)


class PlantSimulator:
    """One plant instance over a fixed horizon."""

    def __init__(
        self,
        schedule: IdvSchedule = IdvSchedule(),
        horizon_h: float = 48.0,
        noise_seed: float = k.DEFAULT_SEED,
        disturbance_seed: float = k.DEFAULT_SEED,
        x0: np.ndarray | None = None,
    ) -> None:
        self.msflag = schedule.msflag
        self.schedule = schedule
        self.horizon_steps = int(round(horizon_h / STEP_H))
        self.disturbances = DisturbanceRealization(schedule, horizon_h, disturbance_seed)
        self.functions: PlantFunctions = build(self.msflag)
        x0 = np.array(k.INITIAL_STATE if x0 is None else x0, dtype=np.float64)
        w0 = self.disturbances.signals(np.array([0]))[0, 0]
        y0, held, sample, clock, trip, true0 = (np.array(v).ravel() for v in _compiled_initial(self.msflag)(x0, w0))
        self.state = PlantState(
            step=0, x=x0, vcv=x0[tags.VALVE_STATES].copy(), rng=float(noise_seed), an_held=held, an_sample=sample,
            an_clock=clock, trip=Trip(int(trip[0])), trip_step=0 if trip[0] else None, y=y0, true=true0,
        )

    # -- snapshot / restore -------------------------------------------------------------
    def snapshot(self) -> PlantState:
        return self.state

    def restore(self, state: PlantState) -> None:
        self.state = state

    # -- stepping -------------------------------------------------------------------------
    def stiction_band(self, steps: np.ndarray) -> np.ndarray:
        """vst * ivst per step (tefunc: ivst from IDV 14, 15, 19)."""
        idv = self.schedule.at_steps(steps)
        band = np.zeros((steps.size, NU))
        sticky = {
            "reactor_cooling_water_flow": "reactor_coolant_valve_sticking",
            "condenser_cooling_water_flow": "condenser_coolant_valve_sticking",
            "compressor_recycle_valve": "recycle_underflow_steam_valves_sticking",
            "separator_underflow": "recycle_underflow_steam_valves_sticking",
            "stripper_product_flow": "recycle_underflow_steam_valves_sticking",
            "stripper_steam_valve": "recycle_underflow_steam_valves_sticking",
        }
        for valve, channel in sticky.items():
            band[:, tags.XMV.index(valve)] = k.VALVE_STICTION_BAND * idv[:, tags.IDV.index(channel)]
        return band

    def _exogenous(self, step: int, n: int) -> tuple:
        """Disturbance signals at the three stage times, stiction bands, first-call flags
        and step end times for steps step..step+n-1, one row per step."""
        block = getattr(self, "_block", None)
        if block is None or not block[0] <= step or step + n > block[1]:
            steps = np.arange(step, step + max(_BLOCK_STEPS, n))
            w = self.disturbances.signals(steps)
            block = (step, step + steps.size, np.ascontiguousarray(w[:, 0]), np.ascontiguousarray(w[:, 1]),
                     np.ascontiguousarray(w[:, 2]), self.stiction_band(steps),
                     (steps == 0).astype(np.float64)[:, None], stage_times_h(steps)[:, 2:3])
            self._block = block
        a, b = step - block[0], step - block[0] + n
        return tuple(arr[a:b] for arr in block[2:])

    def _loop(self, n: int) -> BufferedFunction:
        loops = self.__dict__.setdefault("_loops", {})
        if n not in loops:
            loops[n] = BufferedFunction(_compiled(self.msflag, n))
        return loops[n]

    def advance(self, xmv: np.ndarray, n_steps: int) -> AdvanceResult:
        """Hold ``xmv`` (12,) or follow it per step ((n_steps, 12)) for ``n_steps`` steps.

        Stops early at an interlock trip; raises NonFiniteStateError on NaN/inf.
        """
        xmv = np.broadcast_to(np.asarray(xmv, dtype=np.float64), (n_steps, NU))
        s = self.state
        ys, trues, done = [], [], 0
        while done < n_steps and s.trip is Trip.NONE:
            n = next(c for c in CHUNK_SIZES if c <= n_steps - done)
            w0, wh, w1, band, first, t_next = self._exogenous(s.step, n)
            x_out, vcv, g, held, sample, clock, _tr, y, code, true = self._loop(n)(
                s.x, s.vcv, s.rng, s.an_held, s.an_sample, s.an_clock, 0.0,
                xmv[done:done + n], band, first, w0, wh, w1, t_next,
            )
            if not np.all(np.isfinite(x_out)):
                raise NonFiniteStateError(self._non_finite_message(s, xmv[done:done + n]))
            code = code[:, 0]
            trip_at = np.flatnonzero(code > 0)
            take = n if trip_at.size == 0 else int(trip_at[0]) + 1
            ys.append(y[:take].copy())
            trues.append(true[:take].copy())
            trip = Trip(int(code[take - 1]))
            # carried values are the loop's final ones; after a trip the kernel freezes x
            # (so x is the trip-step state), and the noise and analyzer memories that ran
            # on are never used again: a tripped plant is not stepped further
            s = PlantState(
                step=s.step + take, x=x_out[0].copy(), vcv=vcv[0].copy(), rng=float(g[0, 0]),
                an_held=held[0].copy(), an_sample=sample[0].copy(), an_clock=clock[0].copy(),
                trip=trip, trip_step=(s.step + take) if trip is not Trip.NONE else None,
                y=ys[-1][-1], true=trues[-1][-1],
            )
            done += take
        self.state = s
        return AdvanceResult(
            steps=np.arange(s.step - done + 1, s.step + 1),
            y=np.concatenate(ys) if ys else np.empty((0, NY)),
            true=np.concatenate(trues) if trues else np.empty((0, NT)),
            xmv=np.array(xmv[:done]),
        )

    def _non_finite_message(self, s: PlantState, xmv: np.ndarray) -> str:
        """Re-run the failing chunk step by step to name the time and first bad state."""
        probe = PlantSimulator.__new__(PlantSimulator)
        probe.__dict__.update(self.__dict__)
        probe.state = s
        for j in range(xmv.shape[0]):
            before = probe.state
            w = probe.disturbances.signals(np.array([before.step]))
            x_next = np.array(probe.functions.rk4(before.x, before.vcv, w[0, 0], w[0, 1], w[0, 2])).ravel()
            bad = np.flatnonzero(~np.isfinite(x_next))
            if bad.size:
                tag = tags.STATES.tags[int(bad[0])]
                return (f"state became non-finite at t = {(before.step + 1) * STEP_H:.4f} h: "
                        f"first non-finite state {tag.symbol} {tag.name}")
            probe.state = replace(before, x=x_next, step=before.step + 1)
        return f"state became non-finite between t = {s.step * STEP_H:.4f} h and {(s.step + xmv.shape[0]) * STEP_H:.4f} h"
