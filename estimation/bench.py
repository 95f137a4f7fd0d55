"""The estimator's timings for ``tep-asm bench``: one EKF step (one 36-s scan), one 6-h
what-if rollout from its estimate at the kernel's 1.8-s step and at 3.6 s, and 16
candidate actions rolled out from that estimate in one batched call, on the base case
under the reference controller. Compilation excluded; rollouts are the best of three."""

from __future__ import annotations

import time
import warnings

from tep_casadi.bench import best_time_s
from tep_casadi.disturbances import IdvSchedule
from tep_casadi.regulatory.closed_loop import ClosedLoopSimulator
from tep_casadi.regulatory.controller import REFERENCE

from estimation.ekf import PlantEKF, filter_record
from estimation.whatif import KERNEL_STEP_S, predict, roll_out_batch, state_from_estimate
from tep_casadi.regulatory.actions import parse_action

# 16 admissible candidates a search over the interface would roll out from one state:
# moves of each set-point both ways, both activations, the procedures, and holding
CANDIDATES = (None, '{"kind":"activate","component":"trims"}', '{"kind":"activate","component":"overrides"}',
              *(f'{{"kind":"setpoint","setpoint":"{n}","value":{v}}}' for n, v in (
                  ("production_rate", 21.9), ("production_rate", 23.9), ("reactor_pressure", 2755),
                  ("reactor_pressure", 2655), ("reactor_level", 70), ("reactor_level", 80),
                  ("separator_level", 45), ("stripper_level", 45), ("pct_g", 52), ("reactor_temperature", 121.9))),
              '{"kind":"procedure","procedure":"staged_cut_25"}', '{"kind":"procedure","procedure":"depressurize_step"}',
              '{"kind":"procedure","procedure":"min_rate_park"}')


COARSE_STEP_S = 2 * KERNEL_STEP_S  # the 3.6-s shadow step, timed beside the default
WARM_UP_STEPS = 2000  # plant steps filtered before timing (the filter's start-up transient)


def run_estimation_benchmark() -> dict[str, float]:
    sim = ClosedLoopSimulator(IdvSchedule(), horizon_h=4.0, configuration=REFERENCE)
    rec = sim.advance(300)
    ekf = PlantEKF()
    due = (sim.plant.gas_due, sim.plant.product_due)
    n = WARM_UP_STEPS
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        filter_record(ekf, rec.steps[:n], rec.y[:n], rec.xmv[:n], *due)
        t0 = time.perf_counter()
        est = filter_record(ekf, rec.steps[n:], rec.y[n:], rec.xmv[n:], *due)
        t_ekf = (time.perf_counter() - t0) / len(est)
    start = state_from_estimate(est[-1], sim.step, sim.measurement, rec.xmv[-1])
    w = est[-1].disturbance_vector()
    predict(start, sim.controller, sim.setpoints, None, 6.0, w, step_s=KERNEL_STEP_S)  # load the compiled code
    predict(start, sim.controller, sim.setpoints, None, 6.0, w, step_s=COARSE_STEP_S)
    actions = [None if a is None else parse_action(a) for a in CANDIDATES]
    roll_out_batch(start, sim.controller, sim.setpoints, actions, 6.0, w, KERNEL_STEP_S)
    one = best_time_s(lambda: predict(start, sim.controller, sim.setpoints, None, 6.0, w, step_s=KERNEL_STEP_S), 3)
    coarse = best_time_s(lambda: predict(start, sim.controller, sim.setpoints, None, 6.0, w, step_s=COARSE_STEP_S), 3)
    batch = best_time_s(lambda: roll_out_batch(start, sim.controller, sim.setpoints, actions, 6.0, w, KERNEL_STEP_S), 2)
    alone = best_time_s(lambda: [predict(start, sim.controller, sim.setpoints, a, 6.0, w, step_s=KERNEL_STEP_S) for a in actions], 1)
    return {"ekf_step_ms": round(t_ekf * 1e3, 3), "whatif_6h_ms": round(one * 1e3, 2),
            "whatif_6h_3p6s_step_ms": round(coarse * 1e3, 2), "batch_16x6h_ms": round(batch * 1e3, 1),
            "batch_16x6h_over_one": round(batch / one, 2), "sixteen_alone_16x6h_ms": round(alone * 1e3, 1)}


def run_fdi_benchmark(rounds: int = 5, scans: int = 100) -> dict[str, float]:
    """One scan of the fault-isolating estimator (the fault-aware filter and every test)
    beside one scan of the plain ``PlantEKF`` on the same record (the base case under the
    reference controller, past the filters' start-up), interleaved ``rounds`` times so that
    the shared machine's load falls on both alike; median, fastest and slowest per scan of
    each, and their ratio per round. Memory per episode: what the estimator holds after
    filtering the record (its window of scans, checkpoints, accumulators and signatures;
    bounded by the window, so the same after 48 h), measured with tracemalloc."""
    import statistics
    import tracemalloc

    from estimation.fdi import FdiEstimator

    n_warm = WARM_UP_STEPS // 20
    sim = ClosedLoopSimulator(IdvSchedule(), horizon_h=(n_warm + rounds * scans) * 0.01 + 0.1, configuration=REFERENCE)
    rec = sim.advance(n_warm + rounds * scans)
    due = (sim.plant.gas_due, sim.plant.product_due)
    warm = slice(0, WARM_UP_STEPS)
    ekf = PlantEKF()
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    fdi = FdiEstimator()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        filter_record(ekf, rec.steps[warm], rec.y[warm], rec.xmv[warm], *due)
        fdi.filter_record(rec.steps[warm], rec.y[warm], rec.xmv[warm], *due, rec.diagnostics[:n_warm])
        held_mb = (tracemalloc.get_traced_memory()[0] - before) / 1e6
        tracemalloc.stop()
        t_ekf, t_fdi = [], []
        for r in range(rounds):
            rows = slice(WARM_UP_STEPS + r * scans * 20, WARM_UP_STEPS + (r + 1) * scans * 20)
            diag = rec.diagnostics[n_warm + r * scans:n_warm + (r + 1) * scans]
            t0 = time.perf_counter()
            filter_record(ekf, rec.steps[rows], rec.y[rows], rec.xmv[rows], *due)
            t1 = time.perf_counter()
            fdi.filter_record(rec.steps[rows], rec.y[rows], rec.xmv[rows], *due, diag)
            t2 = time.perf_counter()
            t_ekf.append((t1 - t0) / scans)
            t_fdi.append((t2 - t1) / scans)
    ratios = [b / a for a, b in zip(t_ekf, t_fdi)]
    ms = lambda v: round(v * 1e3, 3)  # noqa: E731
    return {"fdi_ekf_step_ms": ms(statistics.median(t_ekf)), "fdi_ekf_step_ms_min": ms(min(t_ekf)),
            "fdi_ekf_step_ms_max": ms(max(t_ekf)), "fdi_step_ms": ms(statistics.median(t_fdi)),
            "fdi_step_ms_min": ms(min(t_fdi)), "fdi_step_ms_max": ms(max(t_fdi)),
            "fdi_over_ekf": round(statistics.median(ratios), 2), "fdi_over_ekf_min": round(min(ratios), 2),
            "fdi_over_ekf_max": round(max(ratios), 2), "fdi_memory_mb": round(held_mb, 1)}
