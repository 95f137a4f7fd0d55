"""Steady-state sensitivity tables from the linearized closed loop.

The closed loop is exactly linearizable scan by scan (the regulatory scan and the plant
step are CasADi functions). The analyzers make it periodic: gas samples every 200 steps,
product samples every 500, so the closed loop repeats every 1000 steps (0.5 h, 50 scans).
On the noise-free periodic orbit at the operating point, the Jacobians of the 1000 plant
steps and the 50 controller scans compose into the period map's Jacobian Psi_s and its
set-point Jacobian Psi_sp; the steady-state gain of every carried quantity is
(I - Psi_s)^-1 Psi_sp, after removing the quantities the loop only carries (components
that are switched off, flags, held capacity estimates: rows of Psi equal to the identity).

Activation of a component is a switch, not a small change: its entry is the difference of
the noise-free steady states with and without it.

Tables are cached on disk by the sha256 of the serialized closed-loop scan function, the
configuration and the operating point, as JSON the prompt generator renders.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from functools import lru_cache
from itertools import pairwise

import casadi as ca
import numpy as np

from tep_casadi import tags
from tep_casadi.files import atomic_write
from tep_casadi.codegen import BufferedFunction, cache_dir, cached_function
from tep_casadi.disturbances import IdvSchedule
from tep_casadi.msflag import DEFAULT_MSFLAG, MSFlag
from tep_casadi.plant import build
from tep_casadi.regulatory.closed_loop import STEPS_PER_SCAN, ClosedLoopSimulator, closed_loop_scan
from tep_casadi.regulatory.controller import Configuration, scan_function

PERIOD_STEPS = 1000  # lcm of the analyzer periods (200 and 500 steps)
# The slowest closed-loop mode has a time constant of about 23 h (largest eigenvalue of the
# 0.5-h period map, 0.978): 150 h leaves 0.15 % of a transient.
SETTLE_H = 150.0  # noise-free settling before the orbit is linearized
STEP_SETTLE_H = 150.0  # settling after a finite step
# what the table reports: the constrained variables and the operating targets (XMEAS)
OUTPUTS = ("reactor_pressure", "reactor_temperature", "reactor_level", "separator_level", "stripper_level",
           "stripper_underflow", "product_g", "separator_temperature", "compressor_work")
NOISE_FREE = DEFAULT_MSFLAG | MSFlag.NO_MEASUREMENT_NOISE


@dataclass(frozen=True)
class SensitivityTable:
    """gains[input][output]: steady-state change of XMEAS ``output`` (its unit) per unit
    of set-point ``input`` (its unit); activations[component][output]: the change when
    the component is switched on."""

    configuration: dict[str, bool]
    operating_point: dict[str, float]
    gains: dict[str, dict[str, float]]
    activations: dict[str, dict[str, float]]
    units: dict[str, str]
    key: str

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1, sort_keys=True)


STEP_JAC_PARTS = 12  # functions the step Jacobian's columns are split into (see _step_jacobian)


def _step_jacobian() -> ca.Function:
    """d(next carried, y)/d(carried) and d(...)/d(xmv) of one plant step, uncompiled.

    The entries are CasADi's symbolic Jacobian of the step, node for node, so compiled at
    any gcc level they are the same numbers. As one C function (486k instructions) gcc -O2
    needs minutes and about 3 GB; the columns are split into STEP_JAC_PARTS SX functions
    of about equal size (each recomputes the part of the step it needs), called by one MX
    function, and the C compiled at -O0 (see docs/estimation.md, "Compiling the
    sensitivity Jacobians")."""
    f = build().step
    sym = {f.name_in(i): ca.SX.sym(f.name_in(i), f.size1_in(i), f.size2_in(i)) for i in range(f.n_in())}
    out = f.call(sym)
    carried = ca.vertcat(sym["x"], sym["vcv"], sym["an_held"], sym["an_sample"])
    nxt = ca.vertcat(out["x_next"], out["vcv_next"], out["an_held_next"], out["an_sample_next"], out["y"])
    inputs = [sym[n] for n in sym]
    jac = ca.densify(ca.horzcat(ca.jacobian(nxt, carried), ca.jacobian(nxt, sym["xmv"])))
    cost = np.array([ca.Function("c", inputs, [jac[:, j]]).n_instructions() for j in range(jac.size2())], float)
    cum = np.concatenate([[0.0], np.cumsum(cost)])
    bounds = sorted({0, jac.size2(), *(int(np.searchsorted(cum, cum[-1] * i / STEP_JAC_PARTS))
                                      for i in range(1, STEP_JAC_PARTS))})
    parts = [ca.Function(f"sens_step_jac_part{i}", inputs, [jac[:, a:b]])
             for i, (a, b) in enumerate(pairwise(bounds))]
    mx = [ca.MX.sym(f.name_in(i), f.size1_in(i), f.size2_in(i)) for i in range(f.n_in())]
    whole = ca.horzcat(*[p(*mx) for p in parts])
    nc = carried.numel()
    return ca.Function("sens_step_jac", mx, [whole[:, :nc], whole[:, nc:]], list(sym), ["d_carried", "d_xmv"])


def _ctrl_jacobian() -> ca.Function:
    """d(xmv, c_next)/d(y, c, setpoints) of one controller scan, uncompiled."""
    g = scan_function()
    gs = {g.name_in(i): ca.SX.sym(g.name_in(i), g.size1_in(i), g.size2_in(i)) for i in range(g.n_in())}
    go = g.call(gs)
    both = ca.vertcat(go["xmv"], go["c_next"])
    return ca.Function("sens_ctrl_jac", [gs[n] for n in gs],
                       [ca.densify(ca.jacobian(both, gs["y"])), ca.densify(ca.jacobian(both, gs["c"])),
                        ca.densify(ca.jacobian(both, gs["setpoints"]))], list(gs), ["dy", "dc", "dsp"])


@lru_cache(maxsize=1)
def _jacobian_functions() -> tuple[BufferedFunction, BufferedFunction]:
    """The two Jacobians compiled (-O0: huge straight-line code, evaluated 1050 times a
    table) and found by source key, so a warm cache builds neither."""
    step = cached_function("sens_step_jac", _step_jacobian, args=(STEP_JAC_PARTS,), sources=(__file__,),
                           optimize="-O0")
    ctrl = cached_function("sens_ctrl_jac", _ctrl_jacobian, sources=(__file__,), optimize="-O0")
    return BufferedFunction(step), BufferedFunction(ctrl)


def _settled(configuration: Configuration, setpoints: np.ndarray) -> ClosedLoopSimulator:
    sim = ClosedLoopSimulator(IdvSchedule((), NOISE_FREE), horizon_h=SETTLE_H + STEP_SETTLE_H + 2.0,
                              configuration=configuration, setpoints=setpoints)
    scans = int(round(SETTLE_H / 0.01))
    scans -= (scans * STEPS_PER_SCAN % PERIOD_STEPS) // STEPS_PER_SCAN  # end on a period boundary
    sim.advance(scans)
    return sim


def steady_outputs(configuration: Configuration, setpoints: np.ndarray, then: np.ndarray | None = None,
                   then_configuration: Configuration | None = None) -> np.ndarray:
    """Noise-free outputs (OUTPUTS) averaged over one period at the settled orbit; with
    ``then`` (set-points) or ``then_configuration``, after that change is applied to the
    settled loop and it has settled again - a finite closed-loop step."""
    sim = _settled(configuration, setpoints)
    if then is not None or then_configuration is not None:
        for name, value in zip(tags.SETPOINTS.names, (setpoints if then is None else then)):
            sim.set_setpoint(name, float(value))
        if then_configuration is not None:
            sim.activate(trims=then_configuration.trims, overrides=then_configuration.overrides)
        sim.advance(int(round(STEP_SETTLE_H / 0.01)))
    rec = sim.advance(PERIOD_STEPS // STEPS_PER_SCAN)
    return np.array([rec.y[:, tags.XMEAS.index(n)].mean() for n in OUTPUTS])


def period_jacobians(configuration: Configuration, setpoints: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(Psi_s, Psi_sp, names of the carried quantities) on the settled periodic orbit."""
    sim = _settled(configuration, setpoints)
    plant, ctrl_c = sim.plant, sim.controller.copy()
    step_jac, ctrl_jac = _jacobian_functions()
    ctrl = scan_function()
    np_ = len(tags.STATES) + len(tags.XMV) + 2 * len(tags.ANALYZED)
    nc, ny, ns = len(tags.CONTROLLER_STATES), len(tags.XMEAS), len(tags.SETPOINTS)
    n = np_ + nc + ny
    psi = np.eye(n)
    gam = np.zeros((n, ns))
    s = plant.state
    p = np.concatenate([s.x, s.vcv, s.an_held, s.an_sample])
    y, c = s.y.copy(), ctrl_c
    one = plant._loop(1)
    for scan in range(PERIOD_STEPS // STEPS_PER_SCAN):
        step0 = plant.state.step
        gas_new, prod_new = (float(v[0]) for v in sim._analyzer_news(np.array([step0])))
        xmv, c_next, _ = (np.array(v).ravel() for v in ctrl(y, c, sim.setpoints, [0.0, 0.0], gas_new, prod_new))
        dy, dc, dsp = (m.T.copy() for m in ctrl_jac(y, c, sim.setpoints, [0.0, 0.0], gas_new, prod_new))
        # scan map on [p, c, y]: controller first
        m_scan = np.zeros((n, n))
        g_scan = np.zeros((n, ns))
        dxmv = np.zeros((len(tags.XMV), n))
        dxmv[:, np_: np_ + nc] = dc[: len(tags.XMV)]
        dxmv[:, np_ + nc:] = dy[: len(tags.XMV)]
        gxmv = dsp[: len(tags.XMV)]
        m_scan[np_: np_ + nc, np_: np_ + nc] = dc[len(tags.XMV):]
        m_scan[np_: np_ + nc, np_ + nc:] = dy[len(tags.XMV):]
        g_scan[np_: np_ + nc] = dsp[len(tags.XMV):]
        dp = np.zeros((np_, n))
        dp[:, :np_] = np.eye(np_)
        gp = np.zeros((np_, ns))
        for j in range(STEPS_PER_SCAN):
            exo = plant._exogenous(plant.state.step, 1)
            args = (p[: len(tags.STATES)], p[len(tags.STATES): len(tags.STATES) + 12],
                    p[len(tags.STATES) + 12: len(tags.STATES) + 12 + len(tags.ANALYZED)],
                    p[len(tags.STATES) + 12 + len(tags.ANALYZED):], 0.0, xmv) + tuple(e[0] for e in exo)
            a, b = (m.T.copy() for m in step_jac(*args))
            out = one(*args[:5], xmv[None, :], *exo)
            p_next = np.concatenate([out[0][0], out[1][0], out[2][0], out[3][0]])
            y_next = out[5][0].copy()
            new_dp = a @ dp + b @ dxmv
            new_gp = a @ gp + b @ gxmv
            dp, gp = new_dp[:np_], new_gp[:np_]
            dyp, gyp = new_dp[np_:], new_gp[np_:]
            p = p_next
            plant.state = plant.state.__class__(
                step=plant.state.step + 1, x=out[0][0].copy(), vcv=out[1][0].copy(), an_held=out[2][0].copy(),
                an_sample=out[3][0].copy(), trip=plant.state.trip, trip_step=None, y=y_next, true=out[7][0].copy())
        m_scan[:np_] = dp
        g_scan[:np_] = gp
        m_scan[np_ + nc:] = dyp
        g_scan[np_ + nc:] = gyp
        psi = m_scan @ psi
        gam = m_scan @ gam + g_scan
        y, c = y_next, c_next
    names = ([f"x:{t}" for t in tags.STATES.names] + [f"vcv:{t}" for t in tags.XMV.names]
             + [f"held:{t}" for t in tags.ANALYZED] + [f"sample:{t}" for t in tags.ANALYZED]
             + [f"c:{t}" for t in tags.CONTROLLER_STATES.names] + [f"y:{t}" for t in tags.XMEAS.names])
    return psi, gam, names


def steady_gains(configuration: Configuration, setpoints: np.ndarray) -> dict[str, dict[str, float]]:
    psi, gam, names = period_jacobians(configuration, setpoints)
    n = psi.shape[0]
    carried_only = [i for i in range(n) if np.array_equal(psi[i], np.eye(n)[i]) and not np.any(gam[i])]
    keep = np.setdiff1d(np.arange(n), carried_only)
    a = np.eye(keep.size) - psi[np.ix_(keep, keep)]
    ds = np.linalg.solve(a, gam[keep])
    full = np.zeros((n, gam.shape[1]))
    full[keep] = ds
    rows = {name: i for i, name in enumerate(names)}
    return {sp_name: {out: float(full[rows[f"y:{out}"], j]) for out in OUTPUTS}
            for j, sp_name in enumerate(tags.SETPOINTS.names)}


def table_key(configuration: Configuration, setpoints: np.ndarray) -> str:
    payload = closed_loop_scan().serialize() + json.dumps([configuration.trims, configuration.overrides,
                                                          [round(float(v), 9) for v in setpoints], SETTLE_H])
    return hashlib.sha256(payload.encode()).hexdigest()[:24]


def sensitivity_table(configuration: Configuration, setpoints: np.ndarray | None = None) -> SensitivityTable:
    """The table for ``configuration`` at ``setpoints`` (default: the base case), from cache."""
    setpoints = np.array(tags.SETPOINTS.base_vector() if setpoints is None else setpoints, float)
    key = table_key(configuration, setpoints)
    path = cache_dir().parent / "sensitivity" / f"{key}.json"
    if path.exists():
        return SensitivityTable(**json.loads(path.read_text()))
    gains = steady_gains(configuration, setpoints)
    base = steady_outputs(configuration, setpoints)
    activations = {}
    for component in ("trims", "overrides"):
        on = Configuration(configuration.trims or component == "trims",
                           configuration.overrides or component == "overrides")
        if on == configuration:
            activations[component] = {o: 0.0 for o in OUTPUTS}
        else:
            shifted = steady_outputs(configuration, setpoints, then_configuration=on)
            activations[component] = {o: float(v) for o, v in zip(OUTPUTS, shifted - base)}
    table = SensitivityTable(
        configuration={"trims": configuration.trims, "overrides": configuration.overrides},
        operating_point=dict(zip(tags.SETPOINTS.names, setpoints.tolist())), gains=gains, activations=activations,
        units={**{n: tags.XMEAS[n].unit for n in OUTPUTS}, **{n: tags.SETPOINTS[n].unit for n in tags.SETPOINTS.names}},
        key=key,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, table.to_json())
    return SensitivityTable(**json.loads(table.to_json()))  # the cached form: one key order, computed or read


def render_text(table: SensitivityTable, threshold: float = 1e-6) -> str:
    """Compact text of the table for a prompt: one line per input, non-negligible entries."""
    lines = [f"Steady-state gains (configuration trims={table.configuration['trims']}, "
             f"overrides={table.configuration['overrides']}); change of each variable per unit set-point change:"]
    for sp_name, row in table.gains.items():
        cells = [f"{o} {v:+.4g} {table.units[o]}/{table.units[sp_name]}" for o, v in row.items() if abs(v) > threshold]
        lines.append(f"- {sp_name}: " + ("; ".join(cells) if cells else "no steady effect"))
    for comp, row in table.activations.items():
        cells = [f"{o} {v:+.4g} {table.units[o]}" for o, v in row.items() if abs(v) > threshold]
        lines.append(f"- activate {comp}: " + ("; ".join(cells) if cells else "no steady effect at this point"))
    return "\n".join(lines)
