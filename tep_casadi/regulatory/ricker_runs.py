"""Comparison with Ricker's 1996 closed-loop runs (original kernel, his noise).

Each run switches IDV(N) on at 1 h and lasts 50 h, sampled every 10 min. The files are
not part of this project; point ``root`` at a copy (``../shared/reference/ricker1996``
beside the project checkout). Hourly means of reactor pressure (XMEAS 7), production
(XMEAS 17), reactor level (XMEAS 8) and %G (XMEAS 40) are compared.

Tolerance on an hourly mean, stated before comparing: 3 sqrt(2) sigma_quiet + 1 % of
the instrument span, where sigma_quiet is the standard deviation of Ricker's hourly
means in his least-disturbed run (IDV 3, a D-feed temperature step that the strategy
absorbs), i.e. the spread that measurement noise and the noise-driven control action
alone produce in an hourly mean, for two independent realizations, at three standard
deviations; 1 % of span allows for the kernel revision (revised vs original kernel) and
the details his code does not publish (measurement handling, loop-8 set-point). For the
random-variation channel IDV 8 the realizations differ, so the run means are compared
with the same tolerance and the hourly standard deviations within a factor of 2.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tep_casadi import tags
from tep_casadi.disturbances import STEP_H, IdvEvent, IdvSchedule

COMPARED = ("reactor_pressure", "stripper_underflow", "reactor_level", "product_g")
RANDOM_CHANNELS = frozenset(range(8, 13)) | frozenset(range(16, 21))
HOURS = 50
ONSET_H = 1.0
_QUIET_RUN = 3


@dataclass(frozen=True)
class Comparison:
    idv: int
    shutdown: str | None
    ours: dict[str, np.ndarray]  # hourly means, hours 1..50
    his: dict[str, np.ndarray]
    tolerance: dict[str, float]

    def max_difference(self, name: str) -> float:
        return float(np.max(np.abs(self.ours[name] - self.his[name])))

    def passes(self) -> bool:
        if self.shutdown is not None:
            return False
        for name in COMPARED:
            tol = self.tolerance[name]
            if self.idv in RANDOM_CHANNELS:
                if abs(self.ours[name].mean() - self.his[name].mean()) > tol:
                    return False
                ratio = self.ours[name].std() / max(self.his[name].std(), 1e-12)
                if not 0.5 <= ratio <= 2.0:
                    return False
            elif self.max_difference(name) > tol:
                return False
        return True


def available(root: Path) -> list[int]:
    return sorted(int(p.name[3:]) for p in Path(root).glob("idv*") if (p / "y.dat").exists())


def his_hourly(root: Path, idv: int) -> dict[str, np.ndarray]:
    """Hourly means of his run: hour h averages the samples in (h, h + 1]."""
    y = np.loadtxt(Path(root) / f"idv{idv}" / "y.dat")
    t = np.loadtxt(Path(root) / f"idv{idv}" / "t.dat")[:, 0]
    return {n: np.array([y[(t > h) & (t <= h + 1), tags.XMEAS.index(n)].mean() for h in range(HOURS)])
            for n in COMPARED}


def tolerances(root: Path) -> dict[str, float]:
    quiet = his_hourly(root, _QUIET_RUN)
    return {n: 3.0 * np.sqrt(2.0) * quiet[n].std() + 0.01 * tags.XMEAS[n].span for n in COMPARED}


def our_hourly(idv: int, seed: float = 1431655765.0) -> tuple[str | None, dict[str, np.ndarray]]:
    from tep_casadi.regulatory.closed_loop import ClosedLoopSimulator
    from tep_casadi.regulatory.controller import REFERENCE

    sim = ClosedLoopSimulator(IdvSchedule((IdvEvent(idv, 1.0, ONSET_H),)), horizon_h=HOURS, configuration=REFERENCE,
                              noise_seed=seed)
    rec = sim.advance(HOURS * 100)
    t = rec.steps * STEP_H
    means = {n: np.array([rec.y[(t > h) & (t <= h + 1), tags.XMEAS.index(n)].mean() for h in range(HOURS)])
             for n in COMPARED}
    return sim.state.trip.reason, means


def compare(root: Path, idv: int) -> Comparison:
    shutdown, ours = our_hourly(idv)
    return Comparison(idv=idv, shutdown=shutdown, ours=ours, his=his_hourly(root, idv), tolerance=tolerances(root))
