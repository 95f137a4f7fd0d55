"""Fault isolation measured (``tep-asm study detection --matrix`` and ``--fault-free``).

The isolation matrix injects one fault at a time into the closed loop under the baseline
regulatory layer (the layer the fdi configurations supervise): every continuous XMEAS
with a bias of each sign, a drift of each sign and a freeze, every XMV stuck, at the
base case and again under a process disturbance (IDV 1 and IDV 4 from 1 h). The fault
enters at 2 h and the record runs 1 h past it (1.5 h for a stuck valve, whose evidence
grows only as its loop moves the command). Magnitudes are the isolation criterion's:
a bias of 5 measurement-noise standard deviations, a drift that reaches that in 1 h.
Two methods read the measured record only: the model-based ``estimation.fdi`` and the
data-driven ``estimation.svi`` (trained on fault-free runs of seeds no suite uses).

The fault-free runs: every IDV 1-28 from 1 h over 48 h, and the first suite's 39
episodes under the baseline (its scenarios' disturbances and set-point orders, nobody
acting), each filtered scan by scan; what either method isolates there is false.

This reads the scenario and its injected fault, so it lives in the benchmark's report
layer; the methods never see them.
"""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from estimation import svi
from estimation.fdi import FdiEstimator, FdiSettings
from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.disturbances import STEP_H, IdvEvent, IdvSchedule
from tep_casadi.faults import Fault, FaultKind, FaultSchedule
from tep_casadi.files import atomic_write
from tep_casadi.regulatory.closed_loop import SCAN_H, STEPS_PER_SCAN, ClosedLoopSimulator, ScanRecord
from tep_casadi.regulatory.controller import BASELINE, Configuration

ONSET_H = 2.0
AFTER_H = 1.0
AFTER_VALVE_H = 1.5
IDV_ONSET_H = 1.0
CRITERION_H = 0.5  # isolated to the right tag and kind within this of onset
CRITERION_SIGMAS = 5.0  # a bias of this many noise deviations; a drift that reaches it in 1 h
SUSTAINED_H = 0.25  # a false isolation that lasts this long counts
CONDITIONS = (0, 1, 4)  # base case, IDV 1, IDV 4
TRAINING_SEEDS = (101, 102, 103)  # the comparator's fault-free training runs; no suite uses them
TRAINING_H = 24.0
NOISE = dict(zip(tags.XMEAS.names, k.XMEAS_NOISE_STD))


@dataclass(frozen=True)
class Case:
    tag: str
    kind: FaultKind
    sign: int  # +1 / -1 for a bias or drift, 0 otherwise
    idv: int  # 0: the base case

    @property
    def magnitude(self) -> float:
        if self.kind in (FaultKind.SENSOR_BIAS, FaultKind.SENSOR_DRIFT):
            return self.sign * CRITERION_SIGMAS * NOISE[self.tag]  # a drift: per hour
        return 0.0

    @property
    def fault(self) -> Fault:
        return Fault(self.kind, self.tag, ONSET_H, None, self.magnitude)

    @property
    def criterion(self) -> bool:
        """Whether the isolation criterion covers it (a bias or a drift)."""
        return self.kind in (FaultKind.SENSOR_BIAS, FaultKind.SENSOR_DRIFT)


@dataclass(frozen=True)
class Row:
    tag: str
    kind: str
    sign: int
    idv: int
    injected: float  # the bias or the rate injected (0 for a freeze or a stuck valve)
    truth: float  # the true size: bias, rate, held reading or position
    # model-based
    isolated_h: float | None  # delay from onset to the right tag and kind first held (None: never)
    first_tag: str | None  # what it isolated first, and when (delay)
    first_kind: str | None
    first_h: float | None
    wrong_before: bool  # another instrument was held before the right one (or instead)
    estimated: float | None  # the estimated size at onset + CRITERION_H (or at the end, if isolated later)
    magnitude_error: float | None  # |estimated - truth| / |truth|
    onset_error_h: float | None
    # data-driven
    svi_variable: str | None  # "tag" for a transmitter, "tag (valve)" for a valve's command
    svi_h: float | None
    svi_magnitude_error: float | None
    # the evidence at onset + CRITERION_H, for the reason of a miss
    llr_right: float | None = None  # the injected tag and kind's log-likelihood ratio
    rival: str | None = None  # the strongest other instrument hypothesis ("tag kind")
    llr_rival: float | None = None
    process: str | None = None  # the process changes the filter took in by then
    threshold: float | None = None

    @property
    def met(self) -> bool:
        return self.isolated_h is not None and self.isolated_h <= CRITERION_H + 1e-9 and not self.wrong_before

    @property
    def reason(self) -> str:
        """Why a case missed the criterion, from what the tests saw at onset + CRITERION_H
        (empty for a case that met it)."""
        if self.met:
            return ""
        if self.wrong_before and self.first_tag is not None:
            return f"{self.first_tag} {self.first_kind} isolated first"
        if self.isolated_h is not None:
            return f"isolated late ({self.isolated_h:.2f} h)"
        if self.llr_right is None or self.threshold is None:
            return "not isolated"
        if self.llr_right < self.threshold:
            return f"below the threshold (LLR {self.llr_right:.1f} < {self.threshold:.1f})"
        if self.first_tag == self.tag:
            return f"isolated as {self.first_kind}"
        if self.process:
            return f"taken as a process change ({self.process})"
        if self.rival is not None and self.llr_rival is not None and self.llr_rival >= self.llr_right - 9.21:
            return f"not separable from {self.rival} (LLR {self.llr_right:.1f} against {self.llr_rival:.1f})"
        return f"held back by the fit or authority test (LLR {self.llr_right:.1f})"


def cases(conditions: tuple[int, ...] = CONDITIONS) -> list[Case]:
    """Every case under each condition (0: the base case; an IDV channel on from 1 h)."""
    out = []
    for idv in conditions:
        for t in tags.CONTINUOUS:
            for kind in (FaultKind.SENSOR_BIAS, FaultKind.SENSOR_DRIFT):
                out += [Case(t, kind, s, idv) for s in (1, -1)]
            out.append(Case(t, FaultKind.SENSOR_FREEZE, 0, idv))
        out += [Case(v, FaultKind.VALVE_STUCK, 0, idv) for v in tags.XMV.names]
    return out


def _schedule(idv: int) -> IdvSchedule:
    return IdvSchedule((IdvEvent(idv, 1.0, IDV_ONSET_H),) if idv else ())


class _Readers:
    """Both methods fed scan by scan from a recorded closed loop."""

    def __init__(self, sim: ClosedLoopSimulator, settings: FdiSettings | None = None) -> None:
        self.sim = sim
        self.fdi = FdiEstimator(settings)
        self.svi = svi.SviMonitor(comparator())

    def run(self, rec: ScanRecord, each) -> None:
        first = int(rec.steps[0]) - 1
        offs = np.arange(1, STEPS_PER_SCAN + 1)
        for i in range(rec.steps.size // STEPS_PER_SCAN):
            start, rows = first + i * STEPS_PER_SCAN, slice(i * STEPS_PER_SCAN, (i + 1) * STEPS_PER_SCAN)
            g = offs[self.sim.plant.gas_due[start + offs]]
            p = offs[self.sim.plant.product_due[start + offs]]
            self.fdi.step(rec.xmv[rows][0], rec.y[rows][-1], int(g[0]) if g.size else None,
                          int(p[0]) if p.size else None, rec.diagnostics[i])
            self.svi.step(svi.sample(rec.y[rows][-1], rec.xmv[rows][0]))
            each(self)


@lru_cache(maxsize=2)
def comparator(configuration: Configuration = BASELINE) -> svi.PcaModel:
    """The data-driven model, fitted to fault-free runs at the base case under the
    regulatory layer it will watch, with seeds no suite uses (measurement noise differs,
    the process and its loops are the same). A PCA model is a model of one closed loop's
    correlations: fitted under another layer, every sample of this one is off the model
    and the largest loading difference is named as a fault at once."""
    records = []
    for seed in TRAINING_SEEDS:
        sim = ClosedLoopSimulator(IdvSchedule(()), horizon_h=TRAINING_H + 0.1, configuration=configuration,
                                  noise_seed=float(seed))
        rec = sim.run(int(round(TRAINING_H / SCAN_H)))
        ends = (rec.steps % STEPS_PER_SCAN) == 0
        starts = np.flatnonzero(ends) - (STEPS_PER_SCAN - 1)
        records.append(svi.sample(rec.y[ends], rec.xmv[np.maximum(starts, 0)]))
    return svi.fit(records)


def _truth(case: Case, sim: ClosedLoopSimulator) -> float:
    """The injected size: the bias, the rate, or what the fault layer holds (the reading
    shown at onset, the valve's position at onset)."""
    if case.kind in (FaultKind.SENSOR_BIAS, FaultKind.SENSOR_DRIFT):
        return case.magnitude
    return float(sim.held_values[0])


def run_case(case: Case, seed: int = 1, settings: FdiSettings | None = None) -> Row:
    hours = ONSET_H + (AFTER_VALVE_H if case.kind is FaultKind.VALVE_STUCK else AFTER_H)
    sim = ClosedLoopSimulator(_schedule(case.idv), horizon_h=hours + 0.1, configuration=BASELINE,
                              noise_seed=float(seed), faults=FaultSchedule((case.fault,)))
    rec = sim.run(int(round(hours / SCAN_H)))
    state = {"right": None, "first": None, "wrong": False, "mag": None, "onset": None, "svi": None}

    def each(r: _Readers) -> None:
        now = r.fdi.time_h
        for f in r.fdi.isolated():
            if state["first"] is None:
                state["first"] = (f.tag, f.kind.value, now - ONSET_H)
            right = f.tag == case.tag and f.kind is case.kind
            if right and state["right"] is None:
                state["right"], state["onset"] = now - ONSET_H, f.onset_h - ONSET_H
            if not right and f.tag != case.tag and state["right"] is None:
                state["wrong"] = True
        if state["right"] is not None and state["mag"] is None and now >= ONSET_H + CRITERION_H - 1e-9:
            f = next((g for g in r.fdi.isolated() if g.tag == case.tag and g.kind is case.kind), None)
            state["mag"] = None if f is None else f.magnitude
        if "evidence" not in state and now >= ONSET_H + CRITERION_H - 1e-9:
            ev = r.fdi.evidence()
            mine = [e.llr for e in ev if e.tag == case.tag and e.kind is case.kind]
            others = [e for e in ev if e.tag != case.tag]
            rival = max(others, key=lambda e: e.llr) if others else None
            changes = ", ".join(sorted({f"{c.signal} {c.shape}" for c in r.fdi.process_changes()
                                        if c.onset_scan * SCAN_H >= ONSET_H - 0.1}))
            state["evidence"] = (mine[0] if mine else None, rival, changes or None)
        if state["svi"] is None and r.svi.finding is not None:
            state["svi"] = r.svi.finding

    readers = _Readers(sim, settings)
    readers.run(rec, each)
    if state["right"] is not None and state["mag"] is None:  # isolated after the window: its size at the end
        f = next((g for g in readers.fdi.isolated() if g.tag == case.tag and g.kind is case.kind), None)
        state["mag"] = None if f is None else f.magnitude
    mine, rival, changes = state.get("evidence", (None, None, None))
    truth = _truth(case, sim)
    err = None if state["mag"] is None else abs(state["mag"] - truth) / max(abs(truth), 1e-12)
    found = state["svi"]
    svi_h = None if found is None else found.since_scan * SCAN_H + SCAN_H - ONSET_H
    svi_err = None
    if found is not None and found.variable == case.tag and found.on_valve == case.kind.on_valve and case.criterion:
        svi_err = abs(found.size - truth) / abs(truth)
    first = state["first"]
    return Row(case.tag, case.kind.value, case.sign, case.idv, case.magnitude, truth,
               None if state["right"] is None else round(state["right"], 4),
               None if first is None else first[0], None if first is None else first[1],
               None if first is None else round(first[2], 4), state["wrong"],
               state["mag"], None if err is None else round(err, 4),
               None if state["onset"] is None else round(state["onset"], 4),
               None if found is None else found.variable + (" (valve)" if found.on_valve else ""),
               None if svi_h is None else round(svi_h, 4),
               None if svi_err is None else round(svi_err, 4),
               None if mine is None else round(mine, 2),
               None if rival is None else f"{rival.tag} {rival.kind.value}",
               None if rival is None else round(rival.llr, 2), changes, readers.fdi.settings.llr_threshold())


def _one_thread(fn, *args):
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return fn(*args)


def matrix(out: Path, workers: int = 2, only: list[Case] | None = None,
           settings: FdiSettings | None = None, conditions: tuple[int, ...] = CONDITIONS) -> list[Row]:
    todo = only if only is not None else cases(conditions)
    with ProcessPoolExecutor(workers) as pool:
        rows = list(pool.map(_one_thread, [run_case] * len(todo), todo, [1] * len(todo), [settings] * len(todo)))
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "isolation_matrix.json", json.dumps({"rows": [asdict(r) for r in rows]}, indent=0))
    atomic_write(out / "isolation_matrix.md", matrix_table(rows))
    # what the model says of each condition before any fault: the misses' first reason
    idvs = sorted({c.idv for c in todo})
    margin = (settings or FdiSettings()).margin()
    atomic_write(out / "detectability.md", "\n".join(
        f"## {'Base case' if idv == 0 else f'IDV {idv}'}\n\n" + detectability_table(*detectability(settings, idv), margin)
        for idv in idvs))
    return rows


def _d(v, f="{:.2f}") -> str:
    return "-" if v is None else f.format(v)


def matrix_table(rows: list[Row]) -> str:
    crit = [r for r in rows if r.kind in (FaultKind.SENSOR_BIAS.value, FaultKind.SENSOR_DRIFT.value)]
    met = sum(r.met for r in crit)
    lines = [f"Criterion (bias of {CRITERION_SIGMAS:g} noise deviations, or a drift reaching it in 1 h, isolated "
             f"to the right tag and kind within {CRITERION_H:g} h): {met}/{len(crit)} "
             f"({met / max(len(crit), 1):.3f}).", "",
             "| condition | bias | drift | freeze | stuck valve | criterion |", "| --- | --- | --- | --- | --- | --- |"]
    for idv in sorted({r.idv for r in rows}):
        mine = [r for r in rows if r.idv == idv]
        cells = []
        for kind in (FaultKind.SENSOR_BIAS, FaultKind.SENSOR_DRIFT, FaultKind.SENSOR_FREEZE, FaultKind.VALVE_STUCK):
            k_rows = [r for r in mine if r.kind == kind.value]
            cells.append(f"{sum(r.met for r in k_rows)}/{len(k_rows)}")
        c_rows = [r for r in mine if r.kind in (FaultKind.SENSOR_BIAS.value, FaultKind.SENSOR_DRIFT.value)]
        cells.append(f"{sum(r.met for r in c_rows) / max(len(c_rows), 1):.3f}")
        lines.append(f"| {'base' if idv == 0 else f'IDV {idv}'} | " + " | ".join(cells) + " |")
    lines += ["", "Isolated within the criterion's time, to the right tag and kind, with nothing else isolated first.", "",
             "| condition | tag | kind | sign | isolated after (h) | first isolated | magnitude error | "
             "onset error (h) | PCA/SVI isolated | after (h) | why missed |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        first = "-" if r.first_tag is None else f"{r.first_tag} {r.first_kind} ({r.first_h:.2f} h)"
        lines.append(f"| {'base' if r.idv == 0 else f'IDV {r.idv}'} | {r.tag} | {r.kind} | "
                     f"{'+' if r.sign > 0 else '-' if r.sign < 0 else ''} | {_d(r.isolated_h)} | {first} | "
                     f"{_d(r.magnitude_error, '{:.3f}')} | {_d(r.onset_error_h)} | {r.svi_variable or '-'} | "
                     f"{_d(r.svi_h)} | {r.reason} |")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class FaultFreeRow:
    """One fault-free run: everything either method isolated, and the sustained ones."""

    label: str
    ran_h: float
    fdi: list[tuple[str, str, float, float]]  # (tag, kind, from h, to h)
    fdi_sustained: int
    fdi_held_h: float  # hours any false isolation was held
    svi: str | None  # what the comparator isolated, if anything
    svi_h: float | None


def fault_free_run(label: str, sim: ClosedLoopSimulator, rec: ScanRecord,
                   settings: FdiSettings | None = None) -> FaultFreeRow:
    held: dict[tuple[str, str], float] = {}
    spans: list[tuple[str, str, float, float]] = []

    def each(r: _Readers) -> None:
        now = r.fdi.time_h
        cur = {(f.tag, f.kind.value) for f in r.fdi.isolated()}
        for key in cur - set(held):
            held[key] = now
        for key in set(held) - cur:
            spans.append((*key, held.pop(key), now))

    readers = _Readers(sim, settings)
    readers.run(rec, each)
    end = readers.fdi.time_h
    spans += [(*key, t0, end) for key, t0 in held.items()]
    found = readers.svi.finding
    return FaultFreeRow(label, round(end, 3), [(a, b, round(c, 3), round(d, 3)) for a, b, c, d in spans],
                        sum(d - c >= SUSTAINED_H - 1e-9 for _a, _b, c, d in spans),
                        round(sum(d - c for _a, _b, c, d in spans), 3),
                        None if found is None else found.variable,
                        None if found is None else round(found.since_scan * SCAN_H, 3))


FAULT_FREE_H = 48.0


def _idv_run(idv: int, settings: FdiSettings | None) -> FaultFreeRow:
    sim = ClosedLoopSimulator(_schedule(idv), horizon_h=FAULT_FREE_H + 0.1, configuration=BASELINE, noise_seed=1.0)
    rec = sim.run(int(round(FAULT_FREE_H / SCAN_H)))
    return fault_free_run(f"IDV {idv}", sim, rec, settings)


def _episode_run(scenario_json: str, seed: int, horizon_h: float, settings: FdiSettings | None) -> FaultFreeRow:
    from scenarios.episode import simulator_for
    from scenarios.model import Scenario

    scenario = Scenario.model_validate_json(scenario_json)
    sim = simulator_for(scenario, seed, BASELINE, horizon_h)
    rec = sim.run(int(round(horizon_h / SCAN_H)), scenario.setpoints)
    return fault_free_run(f"{scenario.id} seed {seed}", sim, rec, settings)


def fault_free(out: Path, workers: int = 2, settings: FdiSettings | None = None,
               idvs: tuple[int, ...] = tuple(range(1, len(tags.IDV) + 1)), suite=None) -> list[FaultFreeRow]:
    """Every IDV from 1 h over 48 h from the base case, and every episode of the first
    suite (its disturbances and orders), under the baseline, nobody acting."""
    from scenarios.campaign import BENCHMARK
    from scenarios.model import load_suite

    suite = suite if suite is not None else load_suite(BENCHMARK)
    with ProcessPoolExecutor(workers) as pool:
        jobs = [pool.submit(_one_thread, _idv_run, i, settings) for i in idvs]
        jobs += [pool.submit(_one_thread, _episode_run, s.model_dump_json(by_alias=True), seed, suite.horizon_h,
                             settings) for s in suite.scenarios for seed in suite.seeds]
        rows = [j.result() for j in jobs]
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "fault_free.json", json.dumps({"rows": [asdict(r) for r in rows]}, indent=0))
    atomic_write(out / "fault_free.md", fault_free_table(rows))
    return rows


def fault_free_table(rows: list[FaultFreeRow]) -> str:
    hours = sum(r.ran_h for r in rows)
    sustained = sum(r.fdi_sustained for r in rows)
    svi = sum(r.svi is not None for r in rows)
    lines = [f"{len(rows)} fault-free runs, {hours:.0f} h: {sustained} false isolations held {SUSTAINED_H:g} h or "
             f"longer (model-based), {svi} runs where the PCA validity index isolated a variable.", "",
             f"| run | ran (h) | false isolations | held >= {SUSTAINED_H:g} h | hours held | first | PCA/SVI | at (h) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        first = "-" if not r.fdi else f"{r.fdi[0][0]} {r.fdi[0][1]} {r.fdi[0][2]:.2f}-{r.fdi[0][3]:.2f} h"
        lines.append(f"| {r.label} | {r.ran_h:.2f} | {len(r.fdi)} | {r.fdi_sustained} | {r.fdi_held_h:.2f} | {first} | "
                     f"{r.svi or '-'} | {_d(r.svi_h)} |")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class DetectabilityRow:
    """What the model says of one transmitter before any fault is injected: the expected
    log-likelihood ratio (the GLR's noncentrality, the signature's energy times the size
    squared) of a criterion-size bias after 0.1 h and 0.5 h, and of a criterion-size drift
    after 0.5 h and 1 h, against the detection threshold; and the part of it that no single
    competitor explains (``FdiEstimator.signature_separability``: what it has over its best
    rival, which isolation needs) at 0.5 h for the bias and 1 h for the drift, with that
    rival."""

    tag: str
    bias_01: float
    bias_05: float
    drift_05: float
    drift_1: float
    bias_05_separable: float
    bias_rival: str
    drift_1_separable: float
    drift_rival: str
    drift_05_kind: float


def detectability(settings: FdiSettings | None = None, idv: int = 0) -> tuple[float, list[DetectabilityRow]]:
    """The signatures of the filter at 2 h of a fault-free baseline run (the base case, or
    under ``idv`` from 1 h): (the detection threshold, a row per continuous XMEAS)."""
    fdi = FdiEstimator(settings)
    sim = ClosedLoopSimulator(_schedule(idv), horizon_h=ONSET_H + 0.1, configuration=BASELINE, noise_seed=1.0)
    rec = sim.run(int(round(ONSET_H / SCAN_H)))
    fdi.filter_record(rec.steps, rec.y, rec.xmv, sim.plant.gas_due, sim.plant.product_due, rec.diagnostics)
    energy = fdi.signature_energy()
    separable, rivals = fdi.signature_separability()
    kind = fdi.kind_separability()
    m = len(tags.CONTINUOUS)
    lag = lambda h: int(round(h / SCAN_H)) - 1  # noqa: E731

    def rival(h: float, i: int) -> str:
        j = int(rivals[lag(h), i])
        return f"{fdi._tag[j]} {fdi._kind[j].value if fdi._kind[j] is not None else fdi._shape[j]}"

    rows = []
    for j, t in enumerate(tags.CONTINUOUS):
        b = (CRITERION_SIGMAS * NOISE[t]) ** 2
        rows.append(DetectabilityRow(t, b * energy[lag(0.1), j], b * energy[lag(0.5), j],
                                     b * energy[lag(0.5), m + j], b * energy[lag(1.0), m + j],
                                     b * separable[lag(0.5), j], rival(0.5, j),
                                     b * separable[lag(1.0), m + j], rival(1.0, m + j),
                                     b * kind[lag(0.5), j]))
    return fdi.settings.llr_threshold(), rows


def detectability_table(threshold: float, rows: list[DetectabilityRow], margin: float | None = None) -> str:
    """The table, under a line counting the criterion's cases the model puts out of reach
    by 0.5 h in expectation: a bias or a drift (each sign) whose expected ratio is below
    the threshold then, and the drifts whose kind has less than the isolation margin
    (``margin``, default ``FdiSettings().margin()``) over the same transmitter's bias."""
    margin = FdiSettings().margin() if margin is None else margin
    mark = lambda v, at=threshold: f"{v:.1f}" if v >= at else f"**{v:.1f}**"  # noqa: E731
    below_b = 2 * sum(r.bias_05 < threshold for r in rows)
    below_d = 2 * sum(r.drift_05 < threshold for r in rows)
    kind_d = 2 * sum(r.drift_05 >= threshold and r.drift_05_kind < margin for r in rows)
    n = 4 * len(rows)
    lines = [f"Of the criterion's {n} cases here, {below_b + below_d} are below the detection threshold at 0.5 h "
             f"in expectation ({below_b} biases, {below_d} drifts), and of the drifts above it, {kind_d} have less "
             f"than the isolation margin ({margin:.2f}) over a bias of the same transmitter then "
             "(their kind is the better fit, not yet known at the isolation odds).", "",
             f"Expected log-likelihood ratio of a criterion-size fault (bold: below the detection threshold "
             f"{threshold:.1f}; for the kind, below the isolation margin {margin:.2f}); \"over its best rival\": the "
             "part no single other transmitter's fault or process change explains, which isolation needs; "
             "\"over its own bias\": the part no bias of the same transmitter, from the drift's onset or any scan "
             "after, explains, which its kind needs", "",
             "| tag | bias, 0.1 h | bias, 0.5 h | drift, 0.5 h | drift, 1 h | bias 0.5 h over its best rival | "
             "that rival | drift 1 h over its best rival | that rival | drift 0.5 h over its own bias |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    lines += [f"| {r.tag} | {mark(r.bias_01)} | {mark(r.bias_05)} | {mark(r.drift_05)} | {mark(r.drift_1)} | "
              f"{mark(r.bias_05_separable)} | {r.bias_rival} | {mark(r.drift_1_separable)} | {r.drift_rival} | "
              f"{mark(r.drift_05_kind, margin)} |"
              for r in rows]
    return "\n".join(lines) + "\n"
