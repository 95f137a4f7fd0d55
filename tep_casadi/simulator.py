"""A plant instance: the model's discrete step driven over time, with snapshot/restore.

The true plant and any shadow copy are two instances of ``PlantSimulator``; each owns
its state and its exogenous sequences (disturbance realization, measurement noise,
analyzer sample instants), and nothing is shared. Time is the integer step count k
(t_k = k * 1.8 s); wall time never enters. The exogenous sequences are pure functions
of (seed, schedule, flags, step), so a snapshot is just the ``PlantState``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import casadi as ca
import numpy as np

from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.analyzers import sample_schedule
from tep_casadi.codegen import BufferedFunction, cached_function
from tep_casadi.disturbances import STEP_H, DisturbanceRealization, IdvSchedule
from tep_casadi.msflag import DEFAULT_MSFLAG, MSFlag
from tep_casadi.noise import MeasurementNoise, NoiseBlock
from tep_casadi.plant import NT, NU, NY, Trip, build, chunk

CHUNK_SIZES = (200, 20, 1)  # compiled loop lengths, largest first (20 steps = one 36-s scan)
_BLOCK_STEPS = 2000  # exogenous inputs are generated an hour at a time
SHADOW_STRIDES = (1, 2, 4)  # model steps of 1.8, 3.6 and 7.2 s: divide the 36-s scan and the analyzer periods


@dataclass(frozen=True)
class PlantState:
    """Everything that evolves: the 50 states and the kernel's discrete memories."""

    step: int
    x: np.ndarray
    vcv: np.ndarray  # valve commands after stiction
    an_held: np.ndarray  # analyzer outputs on display
    an_sample: np.ndarray  # analyzer samples waiting out their dead time
    trip: Trip
    trip_step: int | None
    y: np.ndarray  # last measurement (XMEAS 1..41)
    true: np.ndarray  # last true outputs (tags.TRUE_OUTPUTS)

    @property
    def time_h(self) -> float:
        return self.step * STEP_H


# The longest run a command or a suite may ask for: every plant step is recorded (XMEAS,
# XMV, true outputs: about 1.3 MB per simulated hour), so a run is bounded in memory.
MAX_RUN_H = 200.0


@dataclass(frozen=True)
class AdvanceResult:
    """Per-step records of one call to ``advance`` (rows are t_(k+1), ...)."""

    steps: np.ndarray
    y: np.ndarray
    true: np.ndarray
    xmv: np.ndarray


class HeldDisturbance:
    """Disturbance signals held at one value (tags.DISTURBANCE_SIGNALS) - the shadow's
    "last inferred value", or the nominal base vector."""

    def __init__(self, w: np.ndarray | None = None) -> None:
        base = np.array(tags.DISTURBANCE_SIGNALS.base_vector())
        self.w = base if w is None else np.asarray(w, dtype=np.float64)

    def signals(self, steps: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self.w, (np.asarray(steps).size, 3, self.w.size)).copy()


class NoNoise:
    """Noise-free measurements (the shadow's nominal model)."""

    def block(self, first_step: int, n: int) -> NoiseBlock:
        z = lambda m: np.zeros((n, m))  # noqa: E731
        return NoiseBlock(z(len(tags.CONTINUOUS)), z(len(tags.GAS_ANALYZER)), z(len(tags.GAS_ANALYZER)),
                          z(len(tags.PRODUCT_ANALYZER)), z(len(tags.PRODUCT_ANALYZER)))


DisturbanceSource = DisturbanceRealization | HeldDisturbance
NoiseSource = MeasurementNoise | NoNoise


class NonFiniteStateError(RuntimeError):
    """The integration produced NaN or infinity."""


@lru_cache(maxsize=None)
def _compiled(n_steps: int) -> ca.Function:
    # found by the model's source key on a warm cache: no symbolic build at start-up
    return cached_function(f"tep_chunk{n_steps}", lambda: chunk(build(), n_steps), args=(n_steps,))


@lru_cache(maxsize=1)
def _compiled_initial() -> ca.Function:
    return cached_function("tep_initial", lambda: build().initial)


class PlantSimulator:
    """One plant instance over a fixed horizon."""

    def __init__(
        self,
        schedule: IdvSchedule = IdvSchedule(),
        horizon_h: float = 48.0,
        noise_seed: float = k.DEFAULT_SEED,
        disturbance_seed: float = k.DEFAULT_SEED,
        x0: np.ndarray | None = None,
        disturbances: "DisturbanceSource | None" = None,
        noise: "NoiseSource | None" = None,
        initial: PlantState | None = None,
        stride: int = 1,
    ) -> None:
        self.msflag = schedule.msflag
        # model steps of ``stride`` kernel steps (stride x 1.8 s): a shadow's choice; the
        # true plant is always stepped at the kernel's 1.8 s
        if stride not in SHADOW_STRIDES:
            raise ValueError(f"a plant step is one of {[m * STEP_H * 3600 for m in SHADOW_STRIDES]} s")
        if stride != 1 and not (isinstance(disturbances, HeldDisturbance) and isinstance(noise, NoNoise)):
            raise ValueError("only a shadow (held disturbances, no noise) integrates with a coarser step")
        self.stride = stride
        self.schedule = schedule
        start = 0 if initial is None else initial.step
        self.horizon_steps = start + int(round(horizon_h / STEP_H))
        self.disturbances = disturbances or DisturbanceRealization(schedule, horizon_h, disturbance_seed)
        self.gas_due, self.product_due = sample_schedule(self.horizon_steps + _BLOCK_STEPS)
        self.noise = noise or MeasurementNoise(noise_seed, self.msflag, self.gas_due, self.product_due)
        self._loops: dict[int, BufferedFunction] = {}
        self._block: tuple | None = None
        if initial is not None:
            self.state = initial
            return
        x0 = np.array(k.INITIAL_STATE if x0 is None else x0, dtype=np.float64)
        w0 = self.disturbances.signals(np.array([0]))[0, 0]
        y0, held, sample, trip, true0 = (np.array(v).ravel() for v in _compiled_initial()(x0, w0))
        self.state = PlantState(
            step=0, x=x0, vcv=x0[tags.VALVE_STATES].copy(), an_held=held, an_sample=sample,
            trip=Trip(int(trip[0])), trip_step=0 if trip[0] else None, y=y0, true=true0,
        )

    @classmethod
    def shadow(cls, state: PlantState, horizon_h: float, w_held: np.ndarray | None = None,
               msflag: MSFlag = DEFAULT_MSFLAG, stride: int = 1) -> "PlantSimulator":
        """A second instance on the same model, started from ``state``: no measurement
        noise, disturbances held at ``w_held`` (nominal if None), no knowledge of the true
        plant's disturbance schedule; its RK4 step is ``stride`` x 1.8 s."""
        return cls(IdvSchedule((), msflag), horizon_h, disturbances=HeldDisturbance(w_held), noise=NoNoise(),
                   initial=state, stride=stride)

    # -- snapshot / restore -------------------------------------------------------------
    def snapshot(self) -> PlantState:
        return self.state

    def restore(self, state: PlantState) -> None:
        self.state = state

    # -- exogenous inputs -------------------------------------------------------------------
    def stiction_band(self, steps: np.ndarray) -> np.ndarray:
        """vst * ivst per step (tefunc: ivst from IDV 14, 15, 19)."""
        idv = self.schedule.at_steps(steps)
        band = np.zeros((steps.size, NU))
        for valve, channel in k.STICKY_VALVES.items():
            band[:, tags.XMV.index(valve)] = k.VALVE_STICTION_BAND * idv[:, tags.IDV.index(channel)]
        return band

    def model_inputs(self, step: int, n: int) -> tuple[np.ndarray, ...]:
        """The compiled loop's per-step inputs for ``n`` model steps from kernel step
        ``step``: ``_exogenous`` itself at stride 1; at a coarser stride the inputs of each
        model step's first kernel step (a shadow's are constant: held disturbances, no
        stiction) and the output flags of its last (analyzer samples fall every 200 and 500
        kernel steps, so on a model step's end; shadows start on the 36-s grid)."""
        m = self.stride
        if m == 1:
            return self._exogenous(step, n)
        fine = self._exogenous(step, n * m)
        band, first, w0, wh, w1 = (a[0::m] for a in fine[:5])
        return (band, first, w0, wh, w1) + tuple(a[m - 1::m] for a in fine[5:])

    def _exogenous(self, step: int, n: int) -> tuple[np.ndarray, ...]:
        """Per-step inputs of the compiled loop for steps step..step+n-1, one row each, in
        the loop's input order: stiction bands, first-call flags, disturbance signals at
        the three stage times, then, for the output call each step ends with, analyzer
        sample flags and noise."""
        block = self._block
        if block is None or not block[0] <= step or step + n > block[1]:
            steps = np.arange(step, step + max(_BLOCK_STEPS, n))
            w = self.disturbances.signals(steps)
            calls = steps + 1
            v = self.noise.block(int(calls[0]), calls.size)
            block = (step, step + steps.size, self.stiction_band(steps), (steps == 0).astype(np.float64)[:, None],
                     np.ascontiguousarray(w[:, 0]), np.ascontiguousarray(w[:, 1]), np.ascontiguousarray(w[:, 2]),
                     self.gas_due[calls].astype(np.float64)[:, None],
                     self.product_due[calls].astype(np.float64)[:, None],
                     v.continuous, v.gas, v.gas_if_tripped, v.product, v.product_if_tripped)
            self._block = block
        a, b = step - block[0], step - block[0] + n
        return tuple(arr[a:b] for arr in block[2:])

    def _loop(self, n: int) -> BufferedFunction:
        if n not in self._loops:
            self._loops[n] = BufferedFunction(_compiled(n))
        return self._loops[n]

    # -- stepping ---------------------------------------------------------------------------
    def advance(self, xmv: np.ndarray, n_steps: int) -> AdvanceResult:
        """Hold ``xmv`` (12,) or follow it per step ((n_steps, 12)) for ``n_steps`` steps.

        Stops early at an interlock trip; raises NonFiniteStateError on NaN/inf.
        """
        if self.stride != 1:
            raise ValueError("the open-loop advance runs at the kernel's step; a coarser step is a closed-loop shadow's")
        xmv = np.broadcast_to(np.asarray(xmv, dtype=np.float64), (n_steps, NU))
        s = self.state
        ys, trues, done = [], [], 0
        while done < n_steps and s.trip is Trip.NONE:
            n = next(c for c in CHUNK_SIZES if c <= n_steps - done)
            x_out, vcv, held, sample, _tripped, y, code, true = self._loop(n)(
                s.x, s.vcv, s.an_held, s.an_sample, 0.0, xmv[done:done + n], *self._exogenous(s.step, n),
            )
            if not np.all(np.isfinite(x_out)):
                raise NonFiniteStateError(self._non_finite_message(s, n))
            code = code[:, 0]
            trip_at = np.flatnonzero(code > 0)
            take = n if trip_at.size == 0 else int(trip_at[0]) + 1
            ys.append(y[:take].copy())
            trues.append(true[:take].copy())
            trip = Trip(int(code[take - 1]))
            # carried values are the loop's final ones; after a trip the kernel freezes x
            # (so x is the trip-step state), and the analyzer memories that ran on are
            # never used again: a tripped plant is not stepped further
            s = PlantState(
                step=s.step + take, x=x_out[0].copy(), vcv=vcv[0].copy(),
                an_held=held[0].copy(), an_sample=sample[0].copy(),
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

    def _non_finite_message(self, s: PlantState, n: int) -> str:
        """Re-run the failing stretch one RK4 step at a time to name the time and the
        first non-finite state."""
        x, step = s.x, s.step
        for _ in range(n):
            _band, _first, w0, wh, w1, *_ = self._exogenous(step, 1)
            x = np.array(build().rk4(x, s.vcv, w0[0], wh[0], w1[0])).ravel()
            step += 1
            bad = np.flatnonzero(~np.isfinite(x))
            if bad.size:
                tag = tags.STATES.tags[int(bad[0])]
                return (f"state became non-finite at t = {step * STEP_H:.4f} h: "
                        f"first non-finite state {tag.symbol} {tag.name}")
        return f"state became non-finite between t = {s.step * STEP_H:.4f} h and {(s.step + n) * STEP_H:.4f} h"


__all__ = ["PlantSimulator", "PlantState", "AdvanceResult", "NonFiniteStateError", "CHUNK_SIZES", "replace"]
