"""``tep-asm bench``: what a simulated hour costs, measured in one process.

Reported: one right-hand-side evaluation (compiled, timed inside a C loop), one
discrete plant step (RK4's four evaluations plus the output evaluation, noise and
analyzers), an open-loop run of the requested simulated time through the public
simulator, a 48-h closed-loop episode under the reference controller with IDV(1) from
1 h, and - when tep-studio is importable - tep-studio's own runs of the same simulated
time (open loop: RK4, 0.01 h calls; closed loop: its Ricker controller at a 0.01 h
control interval). Compilation is excluded (it is cached on disk); each figure is the
best of a few repeats. The estimator's figures are ``estimation.bench``'s; ``tep-asm
bench`` prints both.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.codegen import BufferedFunction, compile_function
from tep_casadi.disturbances import STEP_H, IdvSchedule
from tep_casadi.linearize import base_point
from tep_casadi.msflag import DEFAULT_MSFLAG
from tep_casadi.plant import build
from tep_casadi.simulator import CHUNK_SIZES, PlantSimulator, _compiled

RK4_EVALUATIONS_PER_STEP = 4
_CHAIN = 2000
_UNROLL = 20


def best_time_s(fn, repeats: int = 5) -> float:
    """The shortest wall time of ``repeats`` calls of ``fn``: on a shared machine the
    least disturbed run is the closest to the code's own cost (every layer's bench)."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def rhs_evaluation_s() -> float:
    """One compiled RHS evaluation: a dependent chain of evaluations, unrolled in one
    symbolic function (so no per-call overhead is counted) and looped in C."""
    f = build().rhs
    x = ca.SX.sym("x", len(tags.STATES))
    u = ca.SX.sym("u", len(tags.XMV))
    w = ca.SX.sym("w", len(tags.DISTURBANCE_SIGNALS))
    z = x
    for _ in range(_UNROLL):
        z = z + 1e-12 * f(z, u, w)
    link = ca.Function("bench_rhs_link", [x, u, w], [z], ["x", "u", "w"], ["x_next"])
    chain = BufferedFunction(compile_function(link.mapaccum("bench_rhs_chain", _CHAIN // _UNROLL, 1)))
    x0, u0, w0 = base_point()
    chain(x0, u0, w0)
    return best_time_s(lambda: chain(x0, u0, w0)) / _CHAIN


def step_s() -> float:
    """One discrete plant step inside the largest compiled loop (no Python in between)."""
    n = CHUNK_SIZES[0]
    sim = PlantSimulator(IdvSchedule(), horizon_h=n * STEP_H)
    s = sim.state
    xmv = np.tile(s.x[tags.VALVE_STATES], (n, 1))
    f = BufferedFunction(_compiled(n))
    args = (s.x, s.vcv, s.an_held, s.an_sample, 0.0, xmv, *sim._exogenous(0, n))
    f(*args)
    return best_time_s(lambda: f(*args)) / n


def open_loop_run_s(hours: float) -> tuple[float, float]:
    """(construction, advance) wall time of an open-loop run: construction generates the
    episode's disturbance realization and analyzer schedule; advance is the stepping,
    including the measurement noise, block by block."""
    n = int(round(hours / STEP_H))
    xmv = np.array(k.INITIAL_STATE)[tags.VALVE_STATES]
    PlantSimulator(IdvSchedule(), horizon_h=hours).advance(xmv, min(n, 400))  # load compiled code
    best = (float("inf"), float("inf"))
    for _ in range(3):
        t0 = time.perf_counter()
        sim = PlantSimulator(IdvSchedule(), horizon_h=hours)
        t1 = time.perf_counter()
        sim.advance(xmv, n)
        t2 = time.perf_counter()
        best = min(best, (t1 - t0, t2 - t1), key=sum)
    return best


def tep_studio_run_s(hours: float) -> float | None:
    try:
        from tep_studio.simulation.core import TennesseeEastmanProcess
    except ImportError:
        return None

    def run():
        plant = TennesseeEastmanProcess(ms_flag=int(DEFAULT_MSFLAG))
        plant.reset(seed=k.DEFAULT_SEED)
        u = plant.state[tags.VALVE_STATES].copy()
        for _ in range(int(round(hours / 0.01))):
            plant.advance(u, control_interval=0.01)

    return best_time_s(run, 3)


def closed_loop_run_s(hours: float = 48.0) -> float:
    """A 48-h episode under the reference controller with IDV(1) from 1 h."""
    from tep_casadi.disturbances import IdvEvent
    from tep_casadi.regulatory.closed_loop import ClosedLoopSimulator
    from tep_casadi.regulatory.controller import REFERENCE

    schedule = IdvSchedule((IdvEvent(1, 1.0, 1.0),))
    ClosedLoopSimulator(schedule, horizon_h=1.0, configuration=REFERENCE).advance(100)  # load compiled code

    def run():
        sim = ClosedLoopSimulator(schedule, horizon_h=hours, configuration=REFERENCE)
        sim.advance(int(round(hours / 0.01)))

    return best_time_s(run, 2)


def tep_studio_closed_loop_s(hours: float = 48.0) -> float | None:
    """tep-studio's own Ricker controller on its kernel, 0.01 h control interval, IDV(1) from 1 h."""
    try:
        from tep_studio import TennesseeEastmanProcess
        from tep_studio.control import ClosedLoopSimulation, RickerMultiLoopController
    except ImportError:
        return None

    def schedule(t: float) -> np.ndarray:
        d = np.zeros(len(tags.IDV))
        d[tags.IDV.index("a_c_feed_ratio_step")] = 1.0 if t >= 1.0 else 0.0
        return d

    def run():
        runner = ClosedLoopSimulation(
            simulator=TennesseeEastmanProcess(ms_flag=int(DEFAULT_MSFLAG)),
            controller=RickerMultiLoopController(enable_overrides=True), control_interval=0.01, horizon=hours)
        runner.run(seed=k.DEFAULT_SEED, disturbance_schedule=schedule, record_every=100)

    return best_time_s(run, 1)


def run_benchmark(hours: float = 2.0) -> dict[str, float | int | None]:
    steps = int(round(hours / STEP_H))
    t_rhs = rhs_evaluation_s()
    t_step = step_s()
    t_init, t_advance = open_loop_run_s(hours)
    t_run = t_init + t_advance
    t_ts = tep_studio_run_s(hours)
    t_cl = closed_loop_run_s()
    t_ts_cl = tep_studio_closed_loop_s()
    n_rhs = RK4_EVALUATIONS_PER_STEP * steps
    return {
        "simulated_hours": hours,
        "steps": steps,
        "rhs_evaluation_us": round(t_rhs * 1e6, 3),
        "step_us": round(t_step * 1e6, 3),
        "construct_s": round(t_init, 5),
        "advance_s": round(t_advance, 5),
        "run_s": round(t_run, 5),
        "advance_us_per_step": round(t_advance / steps * 1e6, 3),
        "rhs_evaluations": n_rhs,
        "advance_over_rhs_bound": round(t_advance / (n_rhs * t_rhs), 3),
        "tep_studio_run_s": None if t_ts is None else round(t_ts, 5),
        "speedup_vs_tep_studio": None if t_ts is None else round(t_ts / t_run, 3),
        "hours_per_wall_second": round(hours / t_run, 1),
        "closed_loop_48h_s": round(t_cl, 4),
        "tep_studio_closed_loop_48h_s": None if t_ts_cl is None else round(t_ts_cl, 4),
        "closed_loop_speedup_vs_tep_studio": None if t_ts_cl is None else round(t_ts_cl / t_cl, 3),
    }
