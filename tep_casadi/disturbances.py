"""Disturbance channels: the IDV schedule and the kernel's random-variation processes.

The twenty random-variation processes of the revised kernel are cubic splines whose
knots are drawn from the process-disturbance generator at pre-determined times
(``tefunc``: "Recalculation of Disturbance Process Parameters", ``tesub5_``,
``tesub8_``; data from ``teinit``: "Data of Disturbance Processes"). With MSFlag bits 5
and 6 their realization depends only on the seed and the IDV schedule, never on the
plant state, so it is generated once per episode, outside the compiled step, and the
step receives the signals already evaluated at its Runge-Kutta stage times.

The kernel renews a process at the first evaluation whose time reaches the process's
``tnext``; the only evaluation times are the stage times of ``stage_times_h``, so the
order of the generator draws is reproduced exactly, including the kernel's grouping of
processes 10-12 after the others within one evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable

import numpy as np

from tep_casadi import rng, tags
from tep_casadi.constants import DEFAULT_SEED
from tep_casadi.msflag import DEFAULT_MSFLAG, MSFlag

STEP_H = 0.0005  # fixed integration step, 1.8 s (the reference kernel's design step)
N_IDV = len(tags.IDV)


def stage_times_h(k: np.ndarray | int) -> np.ndarray:
    """Evaluation times of step ``k``: RK4 stages at t_k, t_k + h/2 and t_(k+1).

    The single definition of simulated time: t_k = k * h, computed in double.
    """
    k = np.asarray(k, dtype=np.float64)
    t0 = k * STEP_H
    return np.stack([t0, t0 + 0.5 * STEP_H, (k + 1.0) * STEP_H], axis=-1)


@dataclass(frozen=True)
class WalkProcess:
    """One random-variation process (teinit wlk_ data) and the IDV channel scaling it."""

    hspan: float
    hzero: float
    sspan: float
    szero: float
    spspan: float
    idv: int  # 1-based IDV channel (tefunc "Assignment of Disturbance Activations")


# teinit "Data of Disturbance Processes"; idvwlk mapping from tefunc.
WALKS: tuple[WalkProcess, ...] = (
    WalkProcess(0.2, 0.5, 0.03, 0.485, 0.0, 8),
    WalkProcess(0.7, 1.0, 0.003, 0.005, 0.0, 8),
    WalkProcess(0.25, 0.5, 10.0, 45.0, 0.0, 9),
    WalkProcess(0.7, 1.0, 10.0, 45.0, 0.0, 10),
    WalkProcess(0.15, 0.25, 10.0, 35.0, 0.0, 11),
    WalkProcess(0.15, 0.25, 10.0, 40.0, 0.0, 12),
    WalkProcess(1.0, 2.0, 0.25, 1.0, 0.0, 13),
    WalkProcess(1.0, 2.0, 0.25, 1.0, 0.0, 13),
    WalkProcess(0.4, 0.5, 0.25, 0.0, 0.0, 16),
    WalkProcess(1.5, 2.0, 0.0, 0.0, 0.0, 17),
    WalkProcess(2.0, 3.0, 0.0, 0.0, 0.0, 18),
    WalkProcess(1.5, 2.0, 0.0, 0.0, 0.0, 20),
    WalkProcess(0.15, 0.25, 10.0, 45.0, 0.0, 21),
    WalkProcess(0.25, 0.5, 10.0, 45.0, 0.0, 22),
    WalkProcess(0.15, 0.25, 5.0, 100.0, 0.0, 23),
    WalkProcess(0.25, 0.5, 20.0, 400.0, 0.0, 24),
    WalkProcess(0.25, 0.5, 20.0, 400.0, 0.0, 25),
    WalkProcess(0.7, 1.0, 75.0, 1500.0, 0.0, 26),
    WalkProcess(0.1, 0.2, 50.0, 1000.0, 0.0, 27),
    WalkProcess(0.1, 0.2, 60.0, 1200.0, 0.0, 28),
)
_GROUP_SPLINE = tuple(range(0, 9)) + tuple(range(12, 20))  # processes 1-9, 13-20
_GROUP_PULSE = (9, 10, 11)  # processes 10-12: heat-transfer and flow "unknowns"
PULSE_PROCESSES = _GROUP_PULSE  # 0-based: these rise and fall in pulses, the others are splines
# A pulse process (tesub8_ with tefunc's renewal for processes 10-12, ``_renew``) rises from
# 0 as idv (t / h)^2 over h = hspan r + hzero hours, then, once above 0.1, falls back to 0 in
# this many hours along the cubic s + sp t - (3 s + 0.2 sp) t^2 / 0.01 + (2 s + 0.1 sp) t^3 / 0.001.
PULSE_FALL_H = 0.1


def pulse_fall(t_h: np.ndarray) -> np.ndarray:
    """The fraction of a pulse's height s still there t_h hours into its fall (the cubic of
    ``_renew`` with s = 1 and sp = 0; the slope at the top, sp = 2 idv / h after a rise of h
    hours, adds at most 0.1 sp 4/27, under 0.03 / h of the height): 1 at the fall's start,
    0 from PULSE_FALL_H on."""
    x = np.clip(np.asarray(t_h, float) / PULSE_FALL_H, 0.0, 1.0)
    return 1.0 - x * x * (3.0 - 2.0 * x)
_FIRST_UPDATE_H = 0.1  # teinit: tnext = .1 for every process


@dataclass(frozen=True)
class IdvEvent:
    """Channel ``channel`` (1-based) takes ``magnitude`` from ``onset_h`` on."""

    channel: int
    magnitude: float = 1.0
    onset_h: float = 0.0

    def __post_init__(self) -> None:
        if not 1 <= self.channel <= N_IDV:
            raise ValueError(f"IDV channel {self.channel} is not in 1..{N_IDV}")
        if not 0.0 <= self.magnitude <= 1.0:
            raise ValueError(f"IDV({self.channel}) magnitude {self.magnitude} is outside [0, 1]")
        if not self.onset_h >= 0.0:
            raise ValueError(f"IDV({self.channel}) onset {self.onset_h} h is negative")

    @property
    def onset_step(self) -> int:
        """First step whose start time reaches the onset."""
        return int(np.ceil(self.onset_h / STEP_H - 1e-9))


@dataclass(frozen=True)
class IdvSchedule:
    """Piecewise-constant IDV magnitudes over steps; later events override earlier ones."""

    events: tuple[IdvEvent, ...] = ()
    msflag: MSFlag = DEFAULT_MSFLAG

    def at_steps(self, steps: np.ndarray) -> np.ndarray:
        """Effective magnitudes (len(steps), 28) as the kernel sees them."""
        steps = np.asarray(steps)
        out = np.zeros((steps.size, N_IDV))
        for ev in sorted(self.events, key=lambda e: e.onset_step):
            out[steps >= ev.onset_step, ev.channel - 1] = ev.magnitude
        if not self.msflag & MSFlag.SCALED_DISTURBANCES:  # setidv: on/off at 0.5
            out = (out >= 0.5).astype(np.float64)
        return out

    def at_step(self, step: int) -> np.ndarray:
        return self.at_steps(np.array([step]))[0]


@dataclass(frozen=True)
class _Segments:
    tlast: list[float] = field(default_factory=list)
    coef: list[tuple[float, float, float, float]] = field(default_factory=list)


class DisturbanceRealization:
    """The realized random-variation processes of one episode, to ``horizon_h``.

    Immutable once built: it is a function of (schedule, seed, msflag, horizon).
    """

    def __init__(self, schedule: IdvSchedule, horizon_h: float, seed: float = DEFAULT_SEED) -> None:
        self.schedule = schedule
        self.seed = float(seed)
        self.horizon_h = float(horizon_h)
        self._segments = self._generate()
        self._tlast = [np.array(s.tlast) for s in self._segments]
        self._coef = [np.array(s.coef) for s in self._segments]
        # a process whose channel stays off keeps its mean exactly (tesub5_ with idv = 0)
        self._constant = [
            float(c[0, 0]) if np.all(c[:, 1:] == 0.0) and np.all(c[:, 0] == c[0, 0]) else None
            for c in self._coef
        ]

    # -- generation ------------------------------------------------------------------
    def _generate(self) -> list[_Segments]:
        timed = bool(self.schedule.msflag & MSFlag.TIMED_DISTURBANCE_UPDATE)
        segs = [_Segments([0.0], [(w.szero, 0.0, 0.0, 0.0)]) for w in WALKS]
        tlast = [0.0] * len(WALKS)
        tnext = [_FIRST_UPDATE_H] * len(WALKS)
        coef = [list(s.coef[0]) for s in segs]
        g = self.seed
        half = 0.5 * STEP_H
        # stop once no process is due before the last stage time of the horizon
        t_stop = float(stage_times_h(int(np.ceil(self.horizon_h / STEP_H)))[-1])
        while True:
            t_due = min(tnext)
            if t_due > t_stop:
                break
            j = max(0, int(t_due / half) - 2)
            while _call_time(j) < t_due:
                j += 1
            t_call = _call_time(j)
            idv = self.schedule.at_step(max(0, (j - 1) // 2))
            for group in (_GROUP_SPLINE, _GROUP_PULSE):
                due = [p for p in group if t_call >= tnext[p]]
                if timed:
                    due = _kernel_sort(due, tnext)
                for p in due:
                    g = self._renew(p, g, coef, tlast, tnext, idv[WALKS[p].idv - 1], group is _GROUP_PULSE)
                    segs[p].tlast.append(tlast[p])
                    segs[p].coef.append(tuple(coef[p]))
        return segs

    @staticmethod
    def _renew(p: int, g: float, coef: list, tlast: list, tnext: list, idv: float, pulse: bool) -> float:
        a, b, c, d = coef[p]
        h = tnext[p] - tlast[p]
        s = a + h * (b + h * (c + h * d))
        sp = b + h * (c * 2.0 + h * 3.0 * d)
        tlast[p] = tnext[p]
        w = WALKS[p]
        if not pulse:  # tesub5_
            g, r1 = rng.uniform_signed(g)
            g, r2 = rng.uniform_signed(g)
            g, r3 = rng.uniform_signed(g)
            hh = w.hspan * r1 + w.hzero
            s1 = w.sspan * r2 * idv + w.szero
            s1p = w.spspan * r3 * idv
            coef[p] = [s, sp, ((s1 - s) * 3.0 - hh * (s1p + sp * 2.0)) / (hh * hh),
                       ((s - s1) * 2.0 + hh * (s1p + sp)) / (hh * (hh * hh))]
            tnext[p] = tlast[p] + hh
        elif s > 0.1:
            coef[p] = [s, sp, -(s * 3.0 + sp * 0.2) / 0.01, (s * 2.0 + sp * 0.1) / 0.001]
            tnext[p] = tlast[p] + 0.1
        else:
            g, r1 = rng.uniform_signed(g)
            hh = w.hspan * r1 + w.hzero
            coef[p] = [s, sp, (idv - 2 * sp * hh) / (hh * hh), sp / (hh * hh)]
            tnext[p] = tlast[p] + hh
        return g

    # -- evaluation ------------------------------------------------------------------
    def walk_values(self, times_h: np.ndarray) -> np.ndarray:
        """tesub8_ for all twenty processes at ``times_h`` (any shape) -> shape + (20,)."""
        times_h = np.asarray(times_h, dtype=np.float64)
        out = np.empty(times_h.shape + (len(WALKS),))
        for p in range(len(WALKS)):
            if self._constant[p] is not None:
                out[..., p] = self._constant[p]
                continue
            i = np.searchsorted(self._tlast[p], times_h, side="right") - 1
            h = times_h - self._tlast[p][i]
            a, b, c, d = (self._coef[p][i, j] for j in range(4))
            out[..., p] = a + h * (b + h * (c + h * d))
        return out

    def signals(self, steps: np.ndarray) -> np.ndarray:
        """Disturbance signal vectors (tags.DISTURBANCE_SIGNALS) at the three stage times
        of each step: shape (len(steps), 3, 27)."""
        steps = np.asarray(steps)
        walks = self.walk_values(stage_times_h(steps))
        idv = self.schedule.at_steps(steps)[:, :7]
        return np.concatenate([walks, np.broadcast_to(idv[:, None, :], walks.shape[:2] + (7,))], axis=-1)

    def renewal_times_h(self, process: int) -> Iterable[float]:
        """Knot times of one process (1-based), for inspection and tests."""
        return tuple(self._tlast[process - 1])


def _kernel_sort(due: list[int], tnext: list[float]) -> list[int]:
    """The kernel's insertion sort of the due processes, literally.

    tefunc compares ``tnext[j - 1]`` - the process *numbered* j-1, not the process at
    position j-1 of the list - with the key. That is a slip in the source, but it fixes
    the order of the generator draws, so it is reproduced as written.
    """
    order = list(due)
    for i in range(1, len(order)):
        key = order[i]
        j = i
        while j > 0 and tnext[j - 1] > tnext[key]:
            order[j] = order[j - 1]
            j -= 1
        order[j] = key
    return order


def _call_time(j: int) -> float:
    """The j-th evaluation time: even j are step starts, odd j the half steps (the same
    double operations as ``stage_times_h``)."""
    t0 = float(j // 2) * STEP_H
    return t0 + 0.5 * STEP_H if j % 2 else t0


def nominal_signals(n_steps: int) -> np.ndarray:
    """Disturbance signals with every channel off and no random variation."""
    base = np.array(tags.DISTURBANCE_SIGNALS.base_vector())
    return np.broadcast_to(base, (n_steps, 3, base.size)).copy()


__all__ = ["STEP_H", "stage_times_h", "IdvEvent", "IdvSchedule", "DisturbanceRealization", "WALKS", "nominal_signals"]
