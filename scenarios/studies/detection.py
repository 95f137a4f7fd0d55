"""Estimation that sees faults, measured (``tep-asm study detection``).

For every (scenario, seed) of a suite with I/O faults, the plant runs under the
reference regulatory layer (no supervisor: what the control room records when nobody
acts) to its horizon or its trip, and two detectors read the measured record only:

* the consistency residuals (``estimation.residuals.ResidualMonitor``, 2-sigma flags on
  trailing 4-h statistics): the detection delay is the first flag of any residual at or
  after the first fault's onset; the false-flag rate is the share of monitored samples,
  summed over residuals, flagged before the first fault or disturbance onset;
* the EKF's sensor-bias states (``estimation.ekf.PlantEKF(bias_tags=...)``): the delay is
  the first scan at or after the first onset whose bias estimate exceeds 3 standard
  deviations on any bias tag; false flags are the scans flagged before it;
* the fault isolation (``estimation.fdi``, every transmitter and valve doubted): the delay
  to the first fault's tag and kind held, what it held first, the magnitude error when it
  holds the right one, and the scans it held anything before the first onset;
* the data-driven comparator on the same record (``estimation.svi``, PCA with the sensor
  validity index, fitted to fault-free runs of the reference layer it watches): the
  variable it isolates and when.

This reads the scenario (its onsets), so it lives in the benchmark's report layer; the
detectors themselves never see it.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from asm.loop import BIAS_FLAG_SIGMAS, EstimatedStart
from estimation import svi
from estimation.fdi import FdiEstimator, FdiSettings
from estimation.residuals import ResidualMonitor
from scenarios.configs import BIAS_TAGS, Regulatory
from scenarios.episode import simulator_for
from scenarios.model import Suite
from tep_casadi.disturbances import STEP_H
from tep_casadi.files import atomic_write
from tep_casadi.regulatory.closed_loop import SCAN_H, STEPS_PER_SCAN


SUSTAINED_H = 0.25  # the scripted supervisor's "sustained alarm" age (asm.scripted.SUSTAINED_H)


@dataclass(frozen=True)
class DetectionRow:
    scenario: str
    seed: int
    first_onset_h: float
    ran_to_h: float  # the trip or the horizon
    residual_delay_h: float | None  # None: never flagged after the onset
    residual_first: str | None  # which residual flagged first
    residual_false_flag_rate: float | None  # sustained, before the first onset (None: no monitored sample there)
    residual_raw_flag_rate: float | None  # any 2-sigma sample, before the first onset
    bias_delay_h: float | None
    bias_false_flag_scans: int
    bias_scans_before_onset: int
    filter_restarts: int  # the EKF broke down on a measurement it could not explain and was restarted
    fdi_delay_h: float | None = None  # to the first fault's tag and kind held (None: never)
    fdi_first: str | None = None  # what it held first ("tag kind"), if anything
    fdi_magnitude_error: float | None = None  # relative, when it first holds the right fault
    fdi_scans_before_onset: int = 0  # scans it held anything before the first onset
    svi_variable: str | None = None
    svi_delay_h: float | None = None


def _first_onset_h(scenario) -> float:
    times = [f.onset_h for f in scenario.faults] + [d.onset_h for d in scenario.disturbances if d.magnitude > 0]
    return min(times) if times else float("inf")


def _true_size(fault, sim) -> float:
    """The injected fault's size as the estimator reports it: the bias, the drift's rate,
    or what the fault layer holds (the frozen reading, the stuck valve's position)."""
    from tep_casadi.faults import FaultKind

    if fault.kind in (FaultKind.SENSOR_BIAS, FaultKind.SENSOR_DRIFT):
        return fault.magnitude
    index = sim.faults.faults.index(fault.fault())  # the suite's fault as the fault layer holds it
    return float(sim.held_values.get(index, float("nan")))


def detect(scenario, seed: int, horizon_h: float, bias_tags: tuple[str, ...] = BIAS_TAGS,
           settings: FdiSettings | None = None) -> DetectionRow:
    layer = Regulatory.REFERENCE.configuration
    sim = simulator_for(scenario, seed, layer, horizon_h)
    source = EstimatedStart(sim, bias_tags)  # the operator's filter, restarted as in an episode if it breaks
    rec = sim.run(int(round(horizon_h / SCAN_H)), scenario.setpoints)
    fault_h = min((f.onset_h for f in scenario.faults), default=_first_onset_h(scenario))
    quiet_h = _first_onset_h(scenario)
    report = ResidualMonitor().evaluate_record(rec)
    after = report.time_h >= fault_h - 1e-9
    raw = report.flagged & report.monitored
    flagged = raw & (report.flagged_for_h() >= SUSTAINED_H - 1e-9)
    hits = np.flatnonzero(after & flagged.any(axis=1))
    before = (report.time_h < quiet_h)[:, None] & report.monitored
    rate = float((flagged & before).sum() / before.sum()) if before.sum() else None
    raw_rate = float((raw & before).sum() / before.sum()) if before.sum() else None
    first = None
    if hits.size:
        first = report.names[int(np.flatnonzero(flagged[hits[0]])[0])]
    ests = []
    fdi, pca = FdiEstimator(settings), svi.SviMonitor(_comparator(layer))  # fitted to the layer it watches
    first_fault = min(scenario.faults, key=lambda f: f.onset_h) if scenario.faults else None
    fdi_delay = fdi_first = fdi_err = svi_found = None
    fdi_before = 0
    for i in range(rec.scan_steps.size):
        part = rec.scan(i)
        if part.steps.size < STEPS_PER_SCAN:  # the scan the trip cut short
            break
        source.observe(part)
        ests.append(source.estimate)
        fdi.filter_record(part.steps, part.y, part.xmv, sim.plant.gas_due, sim.plant.product_due, part.diagnostics)
        pca.step(svi.sample(part.y[-1], part.xmv[0]))
        now, held = fdi.time_h, fdi.isolated()
        if held and now < quiet_h - 1e-9:
            fdi_before += 1
        if held and fdi_first is None and now >= fault_h - 1e-9:
            fdi_first = f"{held[0].tag} {held[0].kind.value}"
        right = [f for f in held if first_fault is not None and f.tag == first_fault.tag and f.kind is first_fault.kind]
        if right and fdi_delay is None:
            fdi_delay = now - fault_h
            truth = _true_size(first_fault, sim)
            fdi_err = abs(right[0].magnitude - truth) / max(abs(truth), 1e-12)
        if svi_found is None and pca.finding is not None and now >= fault_h - 1e-9:
            svi_found = (pca.finding.variable + (" (valve)" if pca.finding.on_valve else ""), now - fault_h)
    t_scan = (rec.scan_steps[:len(ests)] + STEPS_PER_SCAN) * STEP_H  # the end of each scan
    flag = np.array([any(abs(e.sensor_bias[t]) > BIAS_FLAG_SIGMAS * e.sensor_bias_std[t] for t in bias_tags)
                     for e in ests])
    b_hits = np.flatnonzero(flag & (t_scan >= fault_h - 1e-9))
    pre = t_scan < quiet_h
    return DetectionRow(
        scenario=scenario.id, seed=seed, first_onset_h=round(fault_h, 4), ran_to_h=round(sim.time_h, 4),
        residual_delay_h=round(float(report.time_h[hits[0]] - fault_h), 4) if hits.size else None,
        residual_first=first, residual_false_flag_rate=None if rate is None else round(rate, 5),
        residual_raw_flag_rate=None if raw_rate is None else round(raw_rate, 5),
        bias_delay_h=round(float(t_scan[b_hits[0]] - fault_h), 4) if b_hits.size else None,
        bias_false_flag_scans=int((flag & pre).sum()), bias_scans_before_onset=int(pre.sum()),
        filter_restarts=source.restarts,
        fdi_delay_h=None if fdi_delay is None else round(fdi_delay, 4), fdi_first=fdi_first,
        fdi_magnitude_error=None if fdi_err is None else round(fdi_err, 4), fdi_scans_before_onset=fdi_before,
        svi_variable=None if svi_found is None else svi_found[0],
        svi_delay_h=None if svi_found is None else round(svi_found[1], 4))


def _comparator(configuration):
    from scenarios.studies.isolation import comparator

    return comparator(configuration)


def _detect_one(args):
    from threadpoolctl import threadpool_limits

    scenario_json, seed, horizon_h, settings = args
    from scenarios.model import Scenario

    with threadpool_limits(1):
        return detect(Scenario.model_validate_json(scenario_json), seed, horizon_h, settings=settings)


def study(suite: Suite, out: Path, settings: FdiSettings | None = None, workers: int = 1) -> list[DetectionRow]:
    from concurrent.futures import ProcessPoolExecutor

    jobs = [(s.model_dump_json(by_alias=True), seed, suite.horizon_h, settings)
            for s in suite.scenarios if s.faults for seed in suite.seeds]
    if workers > 1:
        with ProcessPoolExecutor(workers) as pool:
            rows = list(pool.map(_detect_one, jobs))
    else:
        rows = [_detect_one(j) for j in jobs]
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "detection.json", json.dumps({"suite": suite.name, "suite_sha256": suite.sha256(),
                                                    "bias_tags": list(BIAS_TAGS),
                                                    "rows": [asdict(r) for r in rows]}, indent=1))
    atomic_write(out / "detection.md", table(rows))
    return rows


def table(rows: list[DetectionRow]) -> str:
    dash = lambda v, f="{:.2f}": "never" if v is None else f.format(v)  # noqa: E731
    lines = [f"| scenario | seed | first fault (h) | ran to (h) | residual delay (h, flag held {SUSTAINED_H:g} h) | "
             "first residual | sustained false-flag rate before onset | raw 2-sigma rate before onset | "
             "bias-state delay (h) | bias false flags before onset | filter restarts | "
             "FDI delay (h) | FDI first | FDI magnitude error | FDI scans held before onset | PCA/SVI | after (h) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r.scenario} | {r.seed} | {r.first_onset_h:g} | {r.ran_to_h:.2f} | {dash(r.residual_delay_h)} | "
                     f"{r.residual_first or '-'} | {dash(r.residual_false_flag_rate, '{:.4f}')} | "
                     f"{dash(r.residual_raw_flag_rate, '{:.4f}')} | "
                     f"{dash(r.bias_delay_h)} | {r.bias_false_flag_scans}/{r.bias_scans_before_onset} | "
                     f"{r.filter_restarts} | {dash(r.fdi_delay_h)} | {r.fdi_first or '-'} | "
                     f"{dash(r.fdi_magnitude_error, '{:.3f}')} | {r.fdi_scans_before_onset} | {r.svi_variable or '-'} | "
                     f"{dash(r.svi_delay_h)} |")
    return "\n".join(lines) + "\n"
