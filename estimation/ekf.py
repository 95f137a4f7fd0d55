"""Extended Kalman filter on the CasADi plant model: state, disturbances, analyzer samples.

Augmented state (tags-named groups): the 50 plant states; the disturbances an operator
could infer (``ESTIMATED_DISTURBANCES``, random walks on entries of the disturbance
signal vector); and, for the sampled analyzers, the pending sample (drawn, not yet
shown) and the shown sample (on display), 19 each. That makes the multi-rate analyzers
with dead time exact: at a sample instant the shown sample becomes the pending one and
the pending one becomes the composition of the state at that instant (Jacobian through
the step); a displayed value is used once, when it first appears, as shown sample +
noise.

One filter step = one regulatory scan (36 s): predict through the scan's 20 RK4 steps
with the commanded valves (the model's valves follow their commands), then update with
the 22 continuous XMEAS and any new analyzer values. Jacobians are exact (CasADi) for one
step and for the outputs; the scan's transition Jacobian is the one-step Jacobian at the
scan start raised to the 20th power (the state moves little in 36 s). The update is
filterpy's Joseph form. An estimate outside the physical domain is projected back with a
small QP in the metric of the inverse covariance.

Optional sensor-bias states (``bias_tags``, none by default): for each named continuous
transmitter j one more state b_j, appended after the shown samples, a random walk from 0,
and that tag's measurement model becomes h_j(x, d) + b_j - the augmented-state treatment
of a measurement bias (Friedland 1969, "Treatment of bias in recursive filtering", IEEE
Trans. Automatic Control 14(4), 359-367). A biased transmitter (``tep_casadi.faults``)
then moves b_j instead of dragging the plant states; b_j is observable only through
the other measurements and the dynamics that the model ties to the same states
(docs/estimation.md, "Sensor-bias states"). Without bias states the filter is exactly the one above (the same arrays, the
same operations: tests/test_ekf_bias.py).

``ReferenceEKF`` computes this with the generic algebra (filterpy, dense 97 x 97
products, osqp); ``PlantEKF``, the one callers use, computes the same filter with its
structure (``estimation.ekf_compiled``) and is tested against it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.codegen import BufferedFunction, cached_function
from tep_casadi.disturbances import STEP_H
from tep_casadi.plant import build

from estimation import ekf_compiled as C

STEPS_PER_SCAN = 20
SCAN_H = STEPS_PER_SCAN * STEP_H


@dataclass(frozen=True)
class EstimatedDisturbance:
    """An entry of tags.DISTURBANCE_SIGNALS estimated as a random walk."""

    signal: str
    low: float
    high: float
    walk_std_per_sqrt_h: float  # random-walk intensity: how fast the operator lets it move
    initial_std: float


# What an operator could infer from the measurements, with physically possible ranges.
ESTIMATED_DISTURBANCES: tuple[EstimatedDisturbance, ...] = (
    EstimatedDisturbance("walk_feed4_a_fraction", 0.30, 0.65, 0.02, 0.01),
    EstimatedDisturbance("walk_feed4_b_fraction", 0.0, 0.05, 0.002, 0.002),
    EstimatedDisturbance("step_a_feed_loss", 0.0, 1.0, 0.3, 0.05),
    EstimatedDisturbance("step_c_header_pressure_loss", 0.0, 1.0, 0.3, 0.05),
    EstimatedDisturbance("walk_reactor_coolant_inlet_temperature", 15.0, 55.0, 1.0, 0.5),
    EstimatedDisturbance("walk_condenser_coolant_inlet_temperature", 20.0, 60.0, 1.0, 0.5),
    EstimatedDisturbance("walk_kinetics_factor_1", 0.5, 1.5, 0.03, 0.02),
    EstimatedDisturbance("walk_kinetics_factor_2", 0.5, 1.5, 0.03, 0.02),
    EstimatedDisturbance("walk_reactor_heat_transfer", -0.5, 1.0, 0.05, 0.02),
)
_DISTURBANCE_NAMES = tuple(spec.signal for spec in ESTIMATED_DISTURBANCES)


def _walk_model(signal: str) -> EstimatedDisturbance:
    """A random-walk model for a disturbance channel the default filter does not
    estimate, from the kernel's own process (teinit's "Data of Disturbance Processes",
    tep_casadi.disturbances.WALKS): a new spline knot every hzero h (+- hspan), drawn
    uniformly within +- sspan of szero (pulses of up to 1 for the heat-transfer and flow
    unknowns), so the value changes by sspan sqrt(2/3) per knot: a walk of sspan
    sqrt(2 / (3 hzero)) per sqrt(h). The IDV step channels take the step-loss channels'
    walk (0.3 per sqrt(h), a step of 1 within about an hour). Bounds: the physical ones
    (a valve's full-scale flow and the step channels' magnitudes are not negative)."""
    from tep_casadi.disturbances import WALKS

    i = tags.DISTURBANCE_SIGNALS.names.index(signal)
    if i >= len(WALKS):  # an IDV step channel, 0 to 1
        return EstimatedDisturbance(signal, 0.0, 1.0, 0.3, 0.05)
    w = WALKS[i]
    span = w.sspan if w.sspan > 0 else 1.0  # the pulse processes' magnitude
    walk = span * np.sqrt(2.0 / (3.0 * w.hzero))
    low = 0.0 if "valve_range" in signal else -np.inf
    return EstimatedDisturbance(signal, low, np.inf, float(walk), float(walk * 0.1))  # prior: a tenth of an hour's walk


def disturbance_model(signal: str) -> EstimatedDisturbance:
    """The filter's model of one disturbance channel: the default filter's own where it
    estimates it, otherwise the kernel-derived walk (``_walk_model``)."""
    for spec in ESTIMATED_DISTURBANCES:
        if spec.signal == signal:
            return spec
    if signal not in tags.DISTURBANCE_SIGNALS.names:
        raise ValueError(f"{signal!r} is not a disturbance signal (tags.DISTURBANCE_SIGNALS)")
    return _walk_model(signal)
NX = len(tags.STATES)
ND = len(ESTIMATED_DISTURBANCES)
NA = len(tags.ANALYZED)
N = NX + ND + 2 * NA
SLICE_X = slice(0, NX)
SLICE_D = slice(NX, NX + ND)
SLICE_PENDING = slice(NX + ND, NX + ND + NA)
SLICE_SHOWN = slice(NX + ND + NA, N)
_CONT = np.array([tags.XMEAS.index(n) for n in tags.CONTINUOUS])
_ANALYZED = np.array([tags.XMEAS.index(n) for n in tags.ANALYZED])
_GAS = np.arange(len(tags.GAS_ANALYZER))  # positions within the analyzed block
_PRODUCT = np.arange(len(tags.GAS_ANALYZER), NA)
_NOISE_VAR = np.array(k.XMEAS_NOISE_STD) ** 2
_SAMPLE_REGULARIZATION = 1e-8

# Sensor-bias states, in fractions of the tag's instrument span (tags.XMEAS ranges): the
# filter's design choice, not a plant constant. Initial: 0 with std 0.5 % of span, a
# transmitter believed calibrated to that. Process noise: a random walk of 2 % of span per
# sqrt(h) (reactor pressure, span 3200 kPa: 64 kPa after 1 h, 6.4 kPa per 36-s scan, 20
# times its 0.3-kPa measurement noise): a transmitter drifting a few % of its span per
# hour is followed, and a reading that the model and the other measurements contradict
# moves b_j rather than the plant states (docs/estimation.md, "Sensor-bias states").
BIAS_INITIAL_STD_SPAN_FRACTION = 0.005
BIAS_WALK_SPAN_FRACTION_PER_SQRT_H = 0.02
BIAS_TAGS_ALLOWED = tags.CONTINUOUS  # the 22 continuous XMEAS, in XMEAS order


def bias_positions(bias_tags) -> tuple[tuple[str, ...], np.ndarray]:
    """The validated tag names and their rows within the continuous measurement block
    (the first 22 XMEAS). ValueError for a name that is not an XMEAS tag, an analyzer
    tag (sampled, with its own shown-sample state) or a repeated one; TypeError for a
    bare string (a tuple of its letters is not meant)."""
    if isinstance(bias_tags, str):
        raise TypeError(f"bias_tags: a sequence of XMEAS names, not the string {bias_tags!r}")
    names = tuple(bias_tags)
    for t in names:
        if t not in tags.XMEAS.names:
            raise ValueError(f"bias state for {t!r}: not an XMEAS tag")
        if t not in BIAS_TAGS_ALLOWED:
            raise ValueError(f"bias state for {t!r}: an analyzer tag (sampled); bias states are for the 22 "
                             f"continuous measurements")
    if len(set(names)) != len(names):
        raise ValueError(f"bias_tags: repeated tag in {names}")
    return names, np.array([BIAS_TAGS_ALLOWED.index(t) for t in names], dtype=int)


def _w_of(d):
    """Disturbance signal vector with the estimated entries replaced by ``d``."""
    w = [ca.SX(v) for v in tags.DISTURBANCE_SIGNALS.base_vector()]
    for i, spec in enumerate(ESTIMATED_DISTURBANCES):
        w[tags.DISTURBANCE_SIGNALS.index(spec.signal)] = d[i]
    return ca.vertcat(*w)


def _symbols():
    f = build()
    x = ca.SX.sym("x", NX)
    d = ca.SX.sym("d", ND)
    u = ca.SX.sym("u", len(tags.XMV))
    return f, x, d, u, _w_of(d)


def _step_jacobian_function() -> ca.Function:
    f, x, d, u, w = _symbols()
    x1 = f.rk4(x, u, w, w, w)
    return ca.Function("ekf_step_jac", [x, d, u], [ca.densify(ca.jacobian(x1, ca.vertcat(x, d)))],
                       ["x", "d", "u"], ["jac"])


def _outputs_function() -> ca.Function:
    f, x, d, u, w = _symbols()
    y, _ = f.outputs(x, w)
    return ca.Function("ekf_outputs", [x, d], [ca.densify(y), ca.densify(ca.jacobian(y, ca.vertcat(x, d)))],
                       ["x", "d"], ["y", "jac"])


def _scan_function() -> ca.Function:
    f, x, d, u, w = _symbols()
    step = ca.Function("ekf_step", [x, d, u], [ca.densify(f.rk4(x, u, w, w, w))], ["x", "d", "u"], ["x_next"])
    return step.mapaccum("ekf_scan", STEPS_PER_SCAN, 1)


# Found by the model's source key on a warm cache (no symbolic build); the reference's
# one-step Jacobian (a 3.6-MB library) only when the reference filter steps.
@lru_cache(maxsize=1)
def _step_jacobian() -> BufferedFunction:
    return BufferedFunction(cached_function("ekf_step_jac", _step_jacobian_function, sources=(__file__,)))


@lru_cache(maxsize=1)
def _outputs() -> BufferedFunction:
    return BufferedFunction(cached_function("ekf_outputs", _outputs_function, sources=(__file__,)))


@lru_cache(maxsize=1)
def _scan() -> BufferedFunction:
    return BufferedFunction(cached_function("ekf_scan", _scan_function, sources=(__file__,)))


NW = len(tags.DISTURBANCE_SIGNALS)
_W_BASE = np.array(tags.DISTURBANCE_SIGNALS.base_vector())


def _w_whole(w):
    """The disturbance signal vector is the estimated vector itself (every channel)."""
    return w


def _scan_whole_function() -> ca.Function:
    f = build()
    x, w, u = ca.SX.sym("x", NX), ca.SX.sym("w", NW), ca.SX.sym("u", len(tags.XMV))
    step = ca.Function("ekf_step_w", [x, w, u], [ca.densify(f.rk4(x, u, w, w, w))], ["x", "w", "u"], ["x_next"])
    return step.mapaccum("ekf_scan_w", STEPS_PER_SCAN, 1)


def _outputs_whole_function() -> ca.Function:
    f = build()
    x, w = ca.SX.sym("x", NX), ca.SX.sym("w", NW)
    y, _ = f.outputs(x, w)
    return ca.Function("ekf_outputs_w", [x, w], [ca.densify(y), ca.densify(ca.jacobian(y, ca.vertcat(x, w)))],
                       ["x", "w"], ["y", "jac"])


@lru_cache(maxsize=1)
def _scan_whole() -> BufferedFunction:
    return BufferedFunction(cached_function("ekf_scan_w", _scan_whole_function, sources=(__file__,)))


@lru_cache(maxsize=1)
def _outputs_whole() -> BufferedFunction:
    return BufferedFunction(cached_function("ekf_outputs_w", _outputs_whole_function, sources=(__file__,)))


class _FullChannels:
    """The filter's functions for any set of estimated channels: the compiled scan,
    outputs and stage Jacobians of the whole disturbance vector (every channel an input),
    called with the set's estimates in place of their base values, their Jacobians cut to
    the plant states and the set's columns. Compiled once for every set."""

    def __init__(self, channels: tuple[str, ...]) -> None:
        self._idx = np.array([tags.DISTURBANCE_SIGNALS.index(c) for c in channels], dtype=int)
        self._cols = np.concatenate([np.arange(NX), NX + self._idx])
        self._stage = C.stage_jacobians(NX, NW, len(tags.XMV), _w_whole)

    def _w(self, d: np.ndarray) -> np.ndarray:
        w = _W_BASE.copy()
        w[self._idx] = d
        return w

    def scan(self, x, d, u):
        return _scan_whole()(x, self._w(d), u)

    def outputs(self, x, d):
        y, jac = _outputs_whole()(x, self._w(d))
        return y, jac[self._cols]  # rows: [x, w] of the whole vector -> the set's

    def stages(self, x, d, u):
        return (self._stage(x, self._w(d), u)[0][:, self._cols],)


def _bounds(nb: int = 0, specs: tuple[EstimatedDisturbance, ...] = ESTIMATED_DISTURBANCES) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the augmented state with disturbance models ``specs`` and ``nb`` bias
    states (last, unbounded)."""
    nd = len(specs)
    n = NX + nd + 2 * NA
    lo, hi = np.full(n + nb, -np.inf), np.full(n + nb, np.inf)
    for i, t in enumerate(tags.STATES):
        if "holdup" in t.name or "internal_energy" in t.name:
            lo[i] = 0.0
        if t.name.startswith("valve_"):
            lo[i], hi[i] = 0.0, 100.0
    for i, spec in enumerate(specs):
        lo[NX + i], hi[NX + i] = spec.low, spec.high
    lo[NX + nd:n], hi[NX + nd:n] = 0.0, 100.0  # analyzer samples are mol %
    return lo, hi


def _initial_state_std(x0: np.ndarray, holdup_rel_std: float) -> np.ndarray:
    """Prior uncertainty in the units an operator knows them: holdups to ``holdup_rel_std``
    of their value, internal energies a quarter of that (a temperature is measured),
    coolant outlet temperatures 0.5 degC, valve positions 0.5 % (their commands are known)."""
    std = np.empty(NX)
    for i, t in enumerate(tags.STATES):
        if "holdup" in t.name:
            std[i] = max(abs(x0[i]) * holdup_rel_std, 1e-3)
        elif "internal_energy" in t.name:
            std[i] = abs(x0[i]) * holdup_rel_std / 4
        elif t.name.startswith("valve_"):
            std[i] = 0.5
        else:
            std[i] = 0.5
    return std


@dataclass(frozen=True)
class Estimate:
    """The filter's output at one scan, by name."""

    time_h: float
    x: np.ndarray  # plant states (tags.STATES)
    disturbances: dict[str, float]  # estimated entries of tags.DISTURBANCE_SIGNALS
    pending_sample: np.ndarray  # analyzer samples drawn, not yet displayed (tags.ANALYZED)
    shown_sample: np.ndarray
    std: np.ndarray  # standard deviation of every augmented entry (bias states last)
    projected: bool
    sensor_bias: dict[str, float] = field(default_factory=dict)  # b_j by XMEAS name (empty: no bias states)
    sensor_bias_std: dict[str, float] = field(default_factory=dict)

    def disturbance_vector(self) -> np.ndarray:
        """tags.DISTURBANCE_SIGNALS with the estimates in place (for the what-if)."""
        w = np.array(tags.DISTURBANCE_SIGNALS.base_vector())
        for name, v in self.disturbances.items():
            w[tags.DISTURBANCE_SIGNALS.index(name)] = v
        return w


def _regularization(P: np.ndarray) -> float:
    """The projection's Cholesky regularization: L L' = P + eps I, eps relative to P's
    mean variance, so that an ill-conditioned covariance still factors."""
    return 1e-12 * max(np.trace(P) / P.shape[0], 1e-30)


@dataclass
class FilterState:
    """The filter's estimate and covariance (filterpy's attribute names), for the
    structured filter, which needs nothing else of filterpy's object."""

    x: np.ndarray
    P: np.ndarray


class ReferenceEKF:
    """EKF over the augmented state, one step per regulatory scan: the generic algebra
    (dense 97 x 97 products, filterpy's update, a fresh osqp problem per projection).
    ``PlantEKF`` is the same filter computed with its structure; this one is kept as the
    reference it is tested against."""

    @staticmethod
    def _new_filter(n: int = N):
        """filterpy's filter, the reference implementation (loaded only when it is used:
        importing it takes about half a second of scipy.stats)."""
        from filterpy.kalman import ExtendedKalmanFilter

        return ExtendedKalmanFilter(dim_x=n, dim_z=len(_CONT))

    def __init__(self, x0: np.ndarray | None = None, x0_rel_std: float = 0.02,
                 state_noise_rel_per_sqrt_h: float = 1e-3, bias_tags: tuple[str, ...] = (),
                 bias0: np.ndarray | None = None, channels: tuple[str, ...] | None = None) -> None:
        """``bias_tags``: continuous XMEAS names given a bias state each (module
        docstring); ``bias0``: their initial values (default 0; a restarted filter passes
        its last estimate). ``channels``: the disturbance signals estimated as random
        walks (default: ``ESTIMATED_DISTURBANCES``; others only in ``PlantEKF``, with the
        models of ``disturbance_model``)."""
        self.bias_tags, self._bias_rows = bias_positions(bias_tags)
        self._specs = ESTIMATED_DISTURBANCES if channels is None else tuple(disturbance_model(c) for c in channels)
        self.channels = tuple(spec.signal for spec in self._specs)
        if len(set(self.channels)) != len(self.channels):
            raise ValueError(f"channels: repeated signal in {self.channels}")
        nd = self._nd = len(self._specs)
        self._N = NX + nd + 2 * NA
        nb = len(self.bias_tags)
        self._n = self._N + nb
        self._bias_cols = np.arange(self._N, self._n)
        self._out, self._scan = self._functions()
        x0 = np.array(k.INITIAL_STATE if x0 is None else x0, float)
        d0 = np.array([tags.DISTURBANCE_SIGNALS[s.signal].base_value for s in self._specs])
        y0 = self._out(x0, d0)[0][0]
        s0 = np.concatenate([x0, d0, y0[_ANALYZED], y0[_ANALYZED]])
        std0 = np.concatenate([
            _initial_state_std(x0, x0_rel_std), [s.initial_std for s in self._specs],
            np.sqrt(_NOISE_VAR[_ANALYZED]) * 3, np.sqrt(_NOISE_VAR[_ANALYZED]) * 3])
        span = np.array([tags.XMEAS[t].span for t in self.bias_tags])
        if bias0 is not None and np.size(bias0) != nb:
            raise ValueError(f"bias0: {np.size(bias0)} values for {nb} bias states")
        if nb:
            b0 = np.zeros(nb) if bias0 is None else np.asarray(bias0, float).reshape(nb)
            s0 = np.concatenate([s0, b0])
            std0 = np.concatenate([std0, BIAS_INITIAL_STD_SPAN_FRACTION * span])
        self.filter = self._new_filter(self._n)
        self.filter.x = s0.copy()
        self.filter.P = np.diag(std0**2)
        self._q_x = (np.maximum(np.abs(x0), 1e-2) * state_noise_rel_per_sqrt_h) ** 2 * SCAN_H
        self._q_d = np.array([s.walk_std_per_sqrt_h for s in self._specs]) ** 2 * SCAN_H
        self._q_b = (BIAS_WALK_SPAN_FRACTION_PER_SQRT_H * span) ** 2 * SCAN_H
        self._lo, self._hi = _bounds(nb, self._specs)
        self.step = 0
        self.projected = False

    def _functions(self):
        """The compiled outputs and scan of the default channels (the reference's
        arithmetic has no other)."""
        if self.channels != _DISTURBANCE_NAMES:
            raise ValueError("ReferenceEKF estimates the default disturbance channels only")
        return _outputs(), _scan()

    # -- prediction -----------------------------------------------------------------------
    def predict(self, xmv: np.ndarray, gas_sample_offset: int | None, product_sample_offset: int | None) -> None:
        """Through one scan (20 steps) with commanded valves ``xmv``; a sample drawn at
        step offset j (1..20) of the scan moves pending -> shown and resamples pending."""
        s, P = self.filter.x, self.filter.P
        x, d = s[SLICE_X], s[SLICE_D]
        j1 = _step_jacobian()(x, d, xmv)[0].T  # (50, 59) one-step Jacobian, [x, d] columns
        m = np.eye(NX + ND)
        m[:NX, :] = j1
        powers = {0: np.eye(NX + ND), 1: m}
        needed = {STEPS_PER_SCAN} | {o for o in (gas_sample_offset, product_sample_offset) if o}
        for p in sorted(needed):  # by squaring (the scan's transition needs only these powers)
            if p not in powers:
                powers[p] = np.linalg.matrix_power(m, p)
        traj = self._scan(x, d, xmv)[0]  # (20, 50): states after each step
        phi = np.eye(self._n)  # bias states: identity (a random walk)
        phi[: NX + ND, : NX + ND] = powers[STEPS_PER_SCAN]
        s_new = s.copy()
        s_new[SLICE_X] = traj[-1]
        for offset, group in ((gas_sample_offset, _GAS), (product_sample_offset, _PRODUCT)):
            if offset is None:
                continue
            y_j, h_j = self._out(traj[offset - 1], d)
            h_an = h_j.T[_ANALYZED[group]]  # rows for this analyzer, columns [x, d]
            rows_p = NX + ND + group
            rows_s = NX + ND + NA + group
            phi[rows_s, :] = 0.0
            phi[rows_s, NX + ND + group] = 1.0  # shown <- pending
            phi[rows_p, :] = 0.0
            phi[np.ix_(rows_p, np.arange(NX + ND))] = h_an @ powers[offset]
            s_new[rows_s] = s[rows_p]
            s_new[rows_p] = y_j[0][_ANALYZED[group]]
        q = np.zeros(self._n)
        q[SLICE_X] = self._q_x
        q[SLICE_D] = self._q_d
        q[self._bias_cols] = self._q_b
        # a fresh sample is an exact function of the state; a variance of 1e-8 (mol%)^2
        # keeps the covariance positive definite instead of singular in that direction
        for offset, group in ((gas_sample_offset, _GAS), (product_sample_offset, _PRODUCT)):
            if offset is not None:
                q[NX + ND + group] = _SAMPLE_REGULARIZATION
        self.filter.x = s_new
        self.filter.P = phi @ P @ phi.T + np.diag(q)
        self.step += STEPS_PER_SCAN

    # -- update ---------------------------------------------------------------------------
    def update(self, y: np.ndarray, new_gas: bool, new_product: bool) -> None:
        """Continuous XMEAS always; analyzer values only when they are new."""
        shown = np.concatenate([_GAS if new_gas else [], _PRODUCT if new_product else []]).astype(int)
        x, d = self.filter.x[SLICE_X], self.filter.x[SLICE_D]
        y_model, h_full = self._out(x, d)
        h_full = h_full.T  # (41, 59)
        n_meas = len(_CONT) + shown.size
        H = np.zeros((n_meas, self._n))
        H[: len(_CONT), : NX + ND] = h_full[_CONT]
        H[len(_CONT) + np.arange(shown.size), NX + ND + NA + shown] = 1.0
        H[self._bias_rows, self._bias_cols] = 1.0  # a biased tag reads h_j(x, d) + b_j
        predicted = np.concatenate([y_model[0][_CONT], self.filter.x[NX + ND + NA + shown]])
        if self._bias_cols.size:
            predicted[self._bias_rows] += self.filter.x[self._bias_cols]
        z = np.concatenate([y[_CONT], y[_ANALYZED[shown]]])
        R = np.diag(np.concatenate([_NOISE_VAR[_CONT], _NOISE_VAR[_ANALYZED[shown]]]))
        self.filter.dim_z = n_meas
        self.filter.update(z, lambda _s: H, lambda _s: predicted, R=R)
        self.filter.P = 0.5 * (self.filter.P + self.filter.P.T)
        self._project()

    def _project(self) -> None:
        self._project_osqp()

    def _project_osqp(self) -> None:
        """Project an estimate outside its bounds onto them: min (s - s^)' P^-1 (s - s^)
        subject to the bounds, solved by osqp in the whitened variable u (s = s^ + L u,
        P = L L'), so that no inverse of the ill-conditioned covariance is formed. Only
        the violated bounds enter the QP; if the projected point violates another bound,
        it joins and the QP is solved again (an active-set outer loop, rarely needed)."""
        rows = self._violated_rows()
        if rows is None:
            return
        import osqp  # the reference's projection (and the exact one's fallback): loaded when used
        import scipy.sparse as sp

        s, P = self.filter.x, self.filter.P
        n = s.size
        L = np.linalg.cholesky(P + np.eye(n) * _regularization(P))
        for _ in range(6):
            lo = np.where(np.isfinite(self._lo[rows]), self._lo[rows] - s[rows], -np.inf)
            hi = np.where(np.isfinite(self._hi[rows]), self._hi[rows] - s[rows], np.inf)
            # the builtin algebra named, not looked up: the look-up imports every candidate
            # backend on each new problem (8 % of an EKF-started episode, docs/estimation.md),
            # and a machine with osqp's MKL or CUDA algebra installed would pick it and
            # estimate differently
            qp = osqp.OSQP(algebra="builtin")
            qp.setup(P=sp.eye(n, format="csc"), q=np.zeros(n), A=sp.csc_matrix(L[rows]), l=lo, u=hi,
                     verbose=False, eps_abs=1e-9, eps_rel=1e-9, polishing=True, max_iter=20000)
            res = qp.solve(raise_error=False)
            if res.x is None or not np.all(np.isfinite(res.x)):
                return
            candidate = s + L @ res.x
            new = self._newly_outside(candidate, rows)
            if new.size == 0:
                break
            rows = np.union1d(rows, new)
        # the bounds hold to solver tolerance; clipping removes only that round-off
        self.filter.x = np.clip(candidate, self._lo, self._hi)

    def _violated_rows(self) -> np.ndarray | None:
        """The augmented entries outside their bounds, None when there are none (and
        ``projected`` says whether this scan projects)."""
        s = self.filter.x
        violated = (s < self._lo) | (s > self._hi)
        self.projected = bool(violated.any())
        return np.flatnonzero(violated) if self.projected else None

    def _newly_outside(self, candidate: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Entries of a projected point outside their bounds beyond solver tolerance that
        were not among the QP's rows: they join it (the active-set outer loop)."""
        tol = 1e-9 * np.maximum(1.0, np.abs(candidate))
        outside = (candidate < self._lo - tol) | (candidate > self._hi + tol)
        outside[rows] = False
        return np.flatnonzero(outside)

    def estimate(self) -> Estimate:
        s = self.filter.x
        std = np.sqrt(np.clip(np.diag(self.filter.P), 0.0, None))
        nxd = NX + self._nd
        return Estimate(
            time_h=self.step * STEP_H, x=s[SLICE_X].copy(),
            disturbances=dict(zip(self.channels, s[NX:nxd].tolist())),
            pending_sample=s[nxd:nxd + NA].copy(), shown_sample=s[nxd + NA:self._N].copy(),
            std=std, projected=self.projected,
            sensor_bias=dict(zip(self.bias_tags, s[self._bias_cols].tolist())),
            sensor_bias_std=dict(zip(self.bias_tags, std[self._bias_cols].tolist())),
        )


class PlantEKF(ReferenceEKF):
    """The EKF of ``ReferenceEKF`` computed with its structure (``estimation.ekf_compiled``):
    the one-step Jacobian from compiled stage Jacobians, the transition and the update on
    the rows and columns that are not identity, the projection solved exactly on its
    active set. Estimates equal the reference's to round-off (tests/test_ekf_compiled.py)."""

    @staticmethod
    def _new_filter(n: int = N) -> FilterState:
        return FilterState(np.zeros(n), np.eye(n))

    def __init__(self, x0: np.ndarray | None = None, x0_rel_std: float = 0.02,
                 state_noise_rel_per_sqrt_h: float = 1e-3, bias_tags: tuple[str, ...] = (),
                 bias0: np.ndarray | None = None, channels: tuple[str, ...] | None = None) -> None:
        super().__init__(x0, x0_rel_std, state_noise_rel_per_sqrt_h, bias_tags, bias0, channels)
        if self.channels == _DISTURBANCE_NAMES:
            self._stages = C.stage_jacobians(NX, ND, len(tags.XMV), _w_of)
        else:
            self._stages = _FullChannels(self.channels).stages
        self._q = np.zeros(self._n)
        self._q[SLICE_X] = self._q_x
        self._q[NX:NX + self._nd] = self._q_d
        self._q[self._bias_cols] = self._q_b
        # disturbances, samples and bias states: identity rows unless a sample is drawn
        self._copy_rows = np.arange(NX, self._n)
        nxd = NX + self._nd
        self._shown_at = {key: nxd + NA + v for key, v in _SHOWN.items()}

    def _functions(self):
        """The compiled outputs and scan: the default channels' own functions (the filter
        is then computed exactly as before), any other set through the functions of the
        whole disturbance vector with that set's entries in place."""
        if self.channels == _DISTURBANCE_NAMES:
            return _outputs(), _scan()
        full = _FullChannels(self.channels)
        return full.outputs, full.scan

    def predict(self, xmv: np.ndarray, gas_sample_offset: int | None, product_sample_offset: int | None) -> None:
        """As ``ReferenceEKF.predict``."""
        s, P = self.filter.x, self.filter.P
        nxd = NX + self._nd
        x, d = s[SLICE_X], s[NX:nxd]
        j1 = C.step_jacobian(self._stages(x, d, xmv)[0], NX)  # (50, 59)
        sampled = [(o, g) for o, g in ((gas_sample_offset, _GAS), (product_sample_offset, _PRODUCT)) if o]
        powers = C.top_rows_power(j1, {STEPS_PER_SCAN} | {o for o, _ in sampled})
        traj = self._scan(x, d, xmv)[0]  # (20, 50): states after each step
        s_new = s.copy()
        s_new[SLICE_X] = traj[-1]
        q = self._q.copy()
        if not sampled:
            P_new = C.transform_covariance_plain(P, powers[STEPS_PER_SCAN])
        else:
            lin, lin_rows, src = [powers[STEPS_PER_SCAN]], [_X_ROWS], np.arange(self._n)
            for offset, group in sampled:
                y_j, h_j = self._out(traj[offset - 1], d)
                rows_p, rows_s = nxd + group, nxd + NA + group
                lin.append(C.times_power(h_j.T[_ANALYZED[group]], powers[offset]))
                lin_rows.append(rows_p)
                src[rows_s] = rows_p  # shown <- pending
                s_new[rows_s] = s[rows_p]
                s_new[rows_p] = y_j[0][_ANALYZED[group]]
                q[rows_p] = _SAMPLE_REGULARIZATION
            lin_rows = np.concatenate(lin_rows)
            copy = np.setdiff1d(self._copy_rows, lin_rows)
            P_new = C.transform_covariance(P, lin_rows, np.vstack(lin), nxd, copy, src[copy])
        P_new.reshape(-1)[:: self._n + 1] += q  # the diagonal, as a view
        self.filter.x = s_new
        self.filter.P = P_new
        self.step += STEPS_PER_SCAN

    def update(self, y: np.ndarray, new_gas: bool, new_product: bool) -> None:
        """As ``ReferenceEKF.update``."""
        shown = _SHOWN[(bool(new_gas), bool(new_product))]
        shown_at = self._shown_at[(bool(new_gas), bool(new_product))]  # their rows of the state
        s = self.filter.x
        nxd = NX + self._nd
        y_model, h_full = self._out(s[SLICE_X], s[NX:nxd])
        hc = h_full.T[_CONT]  # (22, 59)
        resid = np.concatenate([y[_CONT] - y_model[0][_CONT], y[_ANALYZED[shown]] - s[shown_at]])
        r = np.concatenate([_NOISE_VAR[_CONT], _NOISE_VAR[_ANALYZED[shown]]])
        if self._bias_cols.size:  # a biased tag reads h_j(x, d) + b_j
            resid[self._bias_rows] -= s[self._bias_cols]
        self._observed(resid, r, hc)
        if self._bias_cols.size:
            x_new, P_new = C.joseph_update(s, self.filter.P, hc, nxd, shown_at, resid, r,
                                           self._bias_rows, self._bias_cols)
        else:
            x_new, P_new = C.joseph_update(s, self.filter.P, hc, nxd, shown_at, resid, r)
        self.filter.x = x_new
        self.filter.P = 0.5 * (P_new + P_new.T)
        self._project()

    def _observed(self, resid: np.ndarray, r: np.ndarray, hc: np.ndarray) -> None:
        """The innovation (continuous XMEAS first, then any new analyzer values), the
        measurement variances and the continuous outputs' Jacobian, before the update
        uses them; the prior is still ``filter.P``. A subclass may read them or scale a
        variance in place (estimation.fdi: the fault tests and a de-weighted tag)."""

    def _project(self) -> None:
        """As ``ReferenceEKF._project``, each QP solved exactly (``ekf_compiled.project_exact``)
        with the same regularized covariance L L' = P + eps I; osqp if that does not settle."""
        rows = self._violated_rows()
        if rows is None:
            return
        s, P = self.filter.x, self.filter.P
        eps = _regularization(P)
        for _ in range(6):
            Pc = P[:, rows]  # columns of P + eps I
            Pc[rows, np.arange(rows.size)] += eps
            try:
                candidate = C.project_exact(s, Pc, rows, self._lo, self._hi)
            except C.ProjectionNotSettled:
                self._project_osqp()
                return
            new = self._newly_outside(candidate, rows)
            if new.size == 0:
                break
            rows = np.union1d(rows, new)
        self.filter.x = np.clip(candidate, self._lo, self._hi)


_X_ROWS = np.arange(NX)
_SHOWN = {(g, p): np.concatenate([_GAS if g else [], _PRODUCT if p else []]).astype(int)
          for g in (False, True) for p in (False, True)}


def filter_record(ekf: ReferenceEKF, steps: np.ndarray, y: np.ndarray, xmv: np.ndarray, gas_due: np.ndarray,
                  product_due: np.ndarray) -> list[Estimate]:
    """Run the filter over a recorded closed-loop stretch (rows per plant step, starting
    at a scan boundary): predict with each scan's command, update at each scan's end.
    The filter does not act on the plant, so filtering a record is the same as filtering
    on line."""
    out = []
    first = int(steps[0]) - 1  # the record starts with the output of the step after ``first``
    offsets = np.arange(1, STEPS_PER_SCAN + 1)
    for i in range(steps.size // STEPS_PER_SCAN):
        start = first + i * STEPS_PER_SCAN
        rows = slice(i * STEPS_PER_SCAN, (i + 1) * STEPS_PER_SCAN)
        gas = offsets[gas_due[start + offsets]]
        prod = offsets[product_due[start + offsets]]
        ekf.predict(xmv[rows][0], int(gas[0]) if gas.size else None, int(prod[0]) if prod.size else None)
        ekf.update(y[rows][-1], gas.size > 0, prod.size > 0)
        out.append(ekf.estimate())
    return out
