"""Fault detection and isolation for every transmitter and valve, and the corrected estimate.

The operator's EKF (``estimation.ekf``) assumes that every transmitter reads the plant and
every valve follows its command. ``FdiEstimator`` runs that filter and doubts it. At each
scan it tests, on the filter's own innovations (``estimation.glr``: Willsky and Jones'
GLR, signatures from the model's Jacobians), a bias and a drift on each of the 22
continuous XMEAS and a stuck position on each of the 12 XMVs, against no fault and
against a change of the process itself (a step or a ramp of each of the model's
disturbance signals, a walk of one faster than the filter lets it move, up to the
pace of its kernel process: a random variation, or one of the valves the model lets stick
sticking; a step or a ramp of every signal one IDV drives at once; the fall that ends a
pulse of the kernel's pulse processes); and it tests each continuous reading
for a freeze (a variance test against the model's measurement-noise law: a live
transmitter carries its noise, a frozen one repeats itself). Every hypothesis keeps its evidence (``evidence``): the
log-likelihood ratio against no fault at its best onset, the onset and the fitted size.

Isolation, on ``confirm_scans`` scans in a row: the leading hypothesis crosses the
detection threshold (a false-alarm probability per scan over every hypothesis and onset,
Bonferroni), is the isolation odds likelier than every other instrument and every process
change together (posterior under equal prior odds), explains what it claims (the energy it
leaves is the noise's), and, for a stuck valve, the valve's loop has failed to hold its
variable. The isolated fault is taken into the filter, which is run again from the
fault's onset over the stored scans, so the estimate is the one a filter aware of the
fault from its onset gives:

* a bias or a drift: a bias state for that transmitter (Friedland's augmented state, as
  ``PlantEKF(bias_tags=...)``), started at the GLR's estimate;
* a frozen transmitter: its reading no longer updates the filter (de-weighted);
* a stuck valve: the filter's model moves that valve to its stuck position, not to the
  command;
* a change of the process (isolated the same way): that disturbance signal estimated from
  its onset, at its kernel process's pace (``estimation.ekf.disturbance_model``); a
  sticking valve run by the plant's valve law with the dead band found.

Each reading's innovation is clipped (Huber) before it updates the filter, so that one
reading hundreds of deviations off cannot drag the state out of the model's domain before
the tests isolate it. Release: a transmitter whose reading stepped back by the offset the
filter held (a bias of that known size, tested on the corrected filter's innovations), a
frozen reading that carries noise again, a valve whose innovations show it following its
command again (the known signature of the command's moves since it stuck) are released, and
the filter trusts that instrument again. What the shadow holds is ``held_faults``: the
isolated faults as they stand, as the benchmark's oracle holds the true ones.
Method, figures and what the model says cannot be isolated: docs/estimation.md, "Fault
detection and isolation".
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
from scipy.stats import chi2

from estimation import ekf as E
from estimation import ekf_compiled as C
from estimation.glr import GlrBank, Signatures, kind_separation, signatures
from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.disturbances import PULSE_PROCESSES, STEP_H, WALKS
from tep_casadi.faults import FaultKind, HeldFault, HeldFaults

NU = len(tags.XMV)
NC = len(tags.CONTINUOUS)
NW = len(tags.DISTURBANCE_SIGNALS)
# disturbance signals the filter estimates (a state each) and their position among the states
_ESTIMATED_W = {spec.signal: i for i, spec in enumerate(E.ESTIMATED_DISTURBANCES)}
_NOISE_STD = np.array([k.XMEAS_NOISE_STD[tags.XMEAS.index(t)] for t in tags.CONTINUOUS])
# each disturbance channel's step variance per scan when its kernel process is on
_KERNEL_WALK_VAR = np.array([E._walk_model(s).walk_std_per_sqrt_h ** 2 * E.SCAN_H
                             for s in tags.DISTURBANCE_SIGNALS.names])
# A de-weighted (frozen) transmitter's variance is its noise variance times this: its gain
# in the filter is then below 1e-10 of a sound one's.
DEWEIGHT = 1e12
# Huber's clipping of the innovation (P. J. Huber, "Robust estimation of a location
# parameter", Ann. Math. Statist. 35, 1964; for the Kalman filter, C. J. Masreliez and R. D.
# Martin, IEEE TAC 22(3), 1977): each continuous reading's innovation is clipped at this
# many predicted standard deviations (two-sided probability 1.2e-15 under the model) before
# it updates the filter. A reading several hundred deviations off then moves the state by a
# bounded amount per scan instead of dragging it out of the model's domain, while a real
# jump of the process is still taken up, over a few scans. The tests see the raw innovation.
CLIP_SIGMAS = 8.0
# An isolated fault must leave the noise: the residual energy's z against its chi-square
# at most the standard normal's 0.1 % upper quantile, or the fit takes up this share of
# the energy above the noise's (a large fault's linearized signature leaves more than the
# noise; measured, the share is 0.86-1 for instrument faults, 0.1-0.6 for process changes
# that a transmitter's bias would otherwise explain).
FIT_Z = 3.09
FIT_SHARE = 0.8
# A stuck valve is one whose loop cannot hold its variable: while a loop holds its variable,
# a valve that would not move and a disturbance the loop is compensating leave the same
# innovations (the command moves, the variable does not), so a stuck valve is isolable only
# while its loop's error has been one-sided - its mean this many standard errors from zero -
# over the last two of the loop's reset times, at least AUTHORITY_MIN_H (a PI loop that holds
# its variable brings its error back to zero within a few reset times).
AUTHORITY_T = 3.0
AUTHORITY_MIN_H = 0.1
# A sticking valve (the model's valves that can stick, tep_casadi.constants.STICKY_VALVES):
# its dead band is the model's VALVE_STICTION_BAND times the IDV's magnitude in (0, 1], so
# the test takes the band at the full value and at a half and a quarter of it. Onsets: every
# scan of the last STICKING_RECENT_SCANS, every STICKING_EVERY scans before (a valve that
# sticks is found within a few scans of its first hold, where the deviations, and so the
# fit, depend on the exact onset; an onset long past matters only for a valve whose
# holds were too small to see).
STICKING_BANDS = k.VALVE_STICTION_BAND * np.array([1.0, 0.5, 0.25])
STICKING_RECENT_SCANS = 20
STICKING_EVERY = 5
_STICKY = tuple(t for t in tags.XMV.names if t in k.STICKY_VALVES)
# The disturbance channels one kernel process drives together: the random-variation
# processes that one IDV flag scales (tefunc's idvwlk mapping, ``WALKS``), where it scales
# more than one (IDV 8: stream 4's A and B fractions; IDV 13: both kinetics factors). Their
# steps and ramps at once are the joint competitors (``GlrBank.joint``); the processes come
# first in the disturbance signals, in the kernel's order.
_GROUPS = tuple(g for g in (tuple(p for p, w in enumerate(WALKS) if w.idv == i)
                            for i in sorted({w.idv for w in WALKS})) if len(g) > 1)
# The channels whose kernel process ends each pulse by a fall of known shape (processes
# 10-12: the reactor and condenser heat transfer and the reactor effluent flow), each with
# the fall's own competitor (``GlrBank.fall``).
_FALLS = PULSE_PROCESSES


def _valve_loops() -> dict[int, tuple[int, int]]:
    """XMV index -> (diagnostic column of its loop's error, scans of the authority
    window), for the valves a loop of the regulatory layer moves directly."""
    from tep_casadi.regulatory.loops import LOOPS

    out = {}
    for loop in LOOPS:
        if loop.moves in tags.XMV.names:
            window_h = max(AUTHORITY_MIN_H, 2.0 * loop.ti_h)
            out[tags.XMV.index(loop.moves)] = (tags.CONTROLLER_DIAGNOSTICS.index(f"error_loop{loop.number}"),
                                               int(round(window_h / E.SCAN_H)))
    return out


VALVE_LOOPS = _valve_loops()


@dataclass(frozen=True)
class FdiSettings:
    """The tests' settings; every threshold is a probability or odds, not a tag's number.

    * ``false_alarm_per_scan``: the probability, under no fault, that the largest GLR of
      all hypotheses and onsets crosses the detection threshold in one scan (the threshold
      is the chi-square(1) quantile of this over their number, Bonferroni);
    * ``threshold``: the detection threshold itself (a log-likelihood ratio in chi-square
      units), where given instead of the false-alarm probability;
    * ``isolation_odds``: how many times likelier the isolated instrument must be than
      every other instrument, every process change and no fault together;
    * ``confirm_scans``: scans in a row the same instrument must pass every test;
    * ``window_h``: the oldest onset considered; ``refresh_h``: how often the signatures
      are recomputed at the filter's current linearization;
    * ``freeze_scans``, ``freeze_alpha``: a reading is frozen when the chi-square
      probability of its last ``freeze_scans`` differences being that small under its
      noise is below ``freeze_alpha``;
    * ``tags``, ``valves``: the transmitters (continuous XMEAS) and valves (XMV) doubted;
      None: all of them;
    * ``quiet_pace``: how fast the filter lets each disturbance it estimates walk while no
      test has found that disturbance moving, as a fraction of the operator's default walk
      (``estimation.ekf.ESTIMATED_DISTURBANCES``); one found moving walks at its kernel
      process's pace. A filter that lets every disturbance walk at full pace at all times
      absorbs a transmitter's offset into the disturbance beside it within a few scans;
      the random variation's competitor tests for the faster walk instead. The default, a
      tenth, is the quietest of the paces measured (1, 0.3, 0.1, 0.03) at which no
      fault-free run isolates anything (docs/estimation.md, "A quieter filter")."""

    false_alarm_per_scan: float = 1e-3
    threshold: float | None = None
    isolation_odds: float = 100.0
    confirm_scans: int = 3
    window_h: float = 1.0
    refresh_h: float = 1.0
    freeze_scans: int = 5
    freeze_alpha: float = 1e-9
    tags: tuple[str, ...] | None = None
    valves: tuple[str, ...] | None = None
    quiet_pace: float = 0.1

    def __post_init__(self) -> None:
        if not (np.isfinite(self.quiet_pace) and 0.0 < self.quiet_pace <= 1.0):
            raise ValueError(f"FDI setting quiet_pace = {self.quiet_pace}: a fraction of the default walk, "
                             "above 0 and at most 1")
        for name in ("false_alarm_per_scan", "freeze_alpha"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0.0 < v < 1.0):
                raise ValueError(f"FDI setting {name} = {v}: a probability strictly between 0 and 1")
        if self.threshold is not None and not (np.isfinite(self.threshold) and self.threshold > 0.0):
            raise ValueError(f"FDI setting threshold = {self.threshold}: a positive log-likelihood ratio")
        if not (np.isfinite(self.isolation_odds) and self.isolation_odds >= 1.0):
            raise ValueError(f"FDI setting isolation_odds = {self.isolation_odds}: odds of at least 1")
        for name in ("confirm_scans", "freeze_scans"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"FDI setting {name} = {v}: a whole number of scans, at least 1")
        for name in ("window_h", "refresh_h"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 2 * E.SCAN_H):
                raise ValueError(f"FDI setting {name} = {v} h: at least two scans ({2 * E.SCAN_H:g} h)")
        if self.tags is not None:
            if isinstance(self.tags, str):
                raise ValueError(f"FDI setting tags: a list of XMEAS names, not the string {self.tags!r}")
            for t in self.tags:
                if t not in tags.CONTINUOUS:
                    what = "an analyzer tag (sampled)" if t in tags.XMEAS.names else "not an XMEAS tag"
                    raise ValueError(f"FDI setting tags: {t!r} is {what}; the tests cover the 22 continuous XMEAS")
        if self.valves is not None:
            if isinstance(self.valves, str):
                raise ValueError(f"FDI setting valves: a list of XMV names, not the string {self.valves!r}")
            for t in self.valves:
                if t not in tags.XMV.names:
                    raise ValueError(f"FDI setting valves: {t!r} is not an XMV tag")

    @property
    def window_scans(self) -> int:
        return int(round(self.window_h / E.SCAN_H))

    @property
    def refresh_scans(self) -> int:
        return int(round(self.refresh_h / E.SCAN_H))

    @property
    def sensor_tags(self) -> tuple[str, ...]:
        return tags.CONTINUOUS if self.tags is None else tuple(t for t in tags.CONTINUOUS if t in self.tags)

    @property
    def valve_tags(self) -> tuple[str, ...]:
        return tags.XMV.names if self.valves is None else tuple(t for t in tags.XMV.names if t in self.valves)

    def llr_threshold(self) -> float:
        """The detection threshold on a log-likelihood ratio (chi-square units, 1 dof)."""
        if self.threshold is not None:
            return float(self.threshold)
        n = (2 * len(self.sensor_tags) + len(self.valve_tags)) * self.window_scans
        return float(chi2.isf(self.false_alarm_per_scan / max(n, 1), 1))

    def margin(self) -> float:
        """The isolation margin on a log-likelihood ratio: 2 ln(odds)."""
        return 2.0 * float(np.log(self.isolation_odds))

    def freeze_bound(self) -> float:
        """The sum of squared normalized differences below which a reading is frozen."""
        return float(chi2.ppf(self.freeze_alpha, self.freeze_scans))


@dataclass(frozen=True)
class Evidence:
    """One hypothesis at one scan: its log-likelihood ratio against no fault (twice the
    log, chi-square units) at its best onset, that onset, and the fitted size (a bias in
    the tag's unit, a rate per hour, the held reading, or a stuck valve's position in %)."""

    tag: str
    kind: FaultKind
    llr: float
    onset_h: float
    size: float


@dataclass(frozen=True)
class IsolatedFault:
    """A fault the estimator has isolated and holds: ``magnitude`` is the bias (tag unit),
    the drift's rate per hour, the frozen reading or the stuck position (%); ``offset`` the
    offset now for a bias or drift; ``confidence`` the posterior probability of this
    hypothesis against no fault and every other one at isolation (equal prior odds)."""

    tag: str
    kind: FaultKind
    magnitude: float
    offset: float
    onset_h: float
    isolated_h: float
    confidence: float

    def held(self) -> HeldFault:
        if self.kind is FaultKind.SENSOR_BIAS:
            return HeldFault(self.kind, self.tag, self.offset, 0.0)
        if self.kind is FaultKind.SENSOR_DRIFT:
            return HeldFault(self.kind, self.tag, self.offset, self.magnitude)
        return HeldFault(self.kind, self.tag, self.magnitude, 0.0)


@dataclass(frozen=True)
class _Fault:
    """An isolated fault as the filter takes it: from scan ``onset`` (the estimator's scan
    count) on."""

    tag: str
    kind: FaultKind
    onset: int
    size: float  # the bias at onset, the rate, the held reading, the stuck position
    isolated_scan: int
    confidence: float
    step_onset: int | None = None  # a transmitter's: where a step would start (the bias GLR's onset)
    ramp_onset: int | None = None  # and where a ramp would (the drift GLR's)


@dataclass(frozen=True)
class ProcessChange:
    """A change of the process itself that the tests found (a step or a ramp of one of
    the model's disturbance channels explained the innovations better than any
    instrument fault): the filter takes it in from its onset, estimating that channel
    from then on (or, for a channel it already estimates, widening that state's spread
    by the step), so that the change is not read as an instrument fault later."""

    signal: str  # a disturbance signal, or for shape "sticking" the XMV that sticks
    shape: str  # "step" | "ramp" | "walk" | "fall" | "sticking"
    # the step, the ramp's rate per hour, a walk's spread over the window, a pulse's height
    # that fell (the signal's unit), or a sticking valve's dead band (%)
    size: float
    onset_scan: int
    isolated_scan: int


@dataclass(frozen=True)
class _Config:
    """What the filter assumes of the instruments and the process at one scan."""

    bias_tags: tuple[str, ...] = ()
    deweighted: tuple[str, ...] = ()
    stuck: tuple[tuple[str, float], ...] = ()
    channels: tuple[str, ...] = E._DISTURBANCE_NAMES  # the disturbance signals estimated
    # channels found moving: they walk at their kernel process's pace (estimation.ekf._walk_model)
    moving: tuple[str, ...] = ()
    # valves found sticking, with their dead bands (%): the filter runs them by the plant's valve law
    sticking: tuple[tuple[str, float], ...] = ()
    quiet_pace: float = 1.0  # FdiSettings.quiet_pace: the estimated channels' walk while none is found moving


def _config(faults: tuple[_Fault, ...], scan: int, changes: tuple[ProcessChange, ...] = (),
            quiet_pace: float = 1.0) -> _Config:
    on = [f for f in faults if f.onset <= scan]
    found = tuple(dict.fromkeys(c.signal for c in changes if c.onset_scan <= scan and c.shape != "sticking"))
    sticking = {c.signal: c.size for c in changes if c.onset_scan <= scan and c.shape == "sticking"}
    return _Config(
        tuple(f.tag for f in on if f.kind in (FaultKind.SENSOR_BIAS, FaultKind.SENSOR_DRIFT)),
        tuple(f.tag for f in on if f.kind is FaultKind.SENSOR_FREEZE),
        tuple((f.tag, f.size) for f in on if f.kind is FaultKind.VALVE_STUCK),
        E._DISTURBANCE_NAMES + tuple(c for c in found if c not in _ESTIMATED_W),
        tuple(c for c in found if c in _ESTIMATED_W),
        tuple((t, sticking[t]) for t in _STICKY if t in sticking), quiet_pace)


class _FaultAwareEKF(E.PlantEKF):
    """``PlantEKF`` with the isolated faults in it: bias states (the base class), tags
    de-weighted, valves moved to their stuck positions. Keeps the last innovation (the 22
    continuous XMEAS, bias-corrected) and what the signatures need (prior covariance,
    output Jacobian, variances)."""

    def __init__(self, config: _Config, **kw) -> None:
        super().__init__(bias_tags=config.bias_tags, channels=config.channels, **kw)
        self.config = config
        for i, name in enumerate(self.channels):  # the estimated channels' quiet walk (variance: pace squared)
            if name in _ESTIMATED_W:
                self._q_d[i] *= config.quiet_pace ** 2  # times 1.0 at the default: the filter as before, bit for bit
                self._q[E.NX + i] = self._q_d[i]
        for name in config.moving:  # a channel found moving walks at least at its process's pace
            i = self.channels.index(name)
            q = max(self._q_d[i], E._walk_model(name).walk_std_per_sqrt_h ** 2 * E.SCAN_H)
            self._q_d[i] = q
            self._q[E.NX + i] = q
        self._deweight = np.array([tags.CONTINUOUS.index(t) for t in config.deweighted], dtype=int)
        self._stuck = [(tags.XMV.index(t), c) for t, c in config.stuck]
        self._sticking = [(tags.XMV.index(t), band) for t, band in config.sticking]
        # where each sticking valve stands (None: where its first command puts it)
        self.valve_at: dict[int, float] = {}
        self.innovation = np.zeros(NC)
        self.clipped = np.zeros(NC, dtype=bool)
        self.prior_P = self.filter.P
        self.hc = np.zeros((NC, E.NX + self._nd))
        self.r_cont = E._NOISE_VAR[E._CONT].copy()
        self.xmv_used = np.array(tags.XMV.base_vector())
        self.updated = False  # whether hc, r_cont and prior_P are a measurement update's

    def _deweighted(self, r: np.ndarray) -> np.ndarray:
        """``r`` (the readings' variances, continuous first) with each frozen reading's
        scaled by DEWEIGHT, in place."""
        if self._deweight.size:
            r[self._deweight] *= DEWEIGHT
        return r

    def linearize_here(self, xmv: np.ndarray) -> None:
        """The output Jacobian, variances and prior an update would have used, at the
        current state under commands ``xmv``: for signatures asked of a filter that no
        scan has updated yet (one rebuilt under new assumptions at the current scan;
        without this its output Jacobian would be zero and every hypothesis acting
        through the plant would have no signature)."""
        s = self.filter.x
        self.hc = self._out(s[E.SLICE_X], s[E.NX:E.NX + self._nd])[1].T[E._CONT]
        self.r_cont = self._deweighted(E._NOISE_VAR[E._CONT].copy())
        self.prior_P = self.filter.P
        self.xmv_used = np.array(xmv, float)

    def predict(self, xmv, gas_sample_offset, product_sample_offset) -> None:
        if self._stuck or self._sticking:
            xmv = np.array(xmv, float)
            for j, c in self._stuck:
                xmv[j] = c
            for j, band in self._sticking:  # the plant's valve law (tep_casadi.plant, "Sticky valves")
                at = self.valve_at.get(j, xmv[j])
                if abs(xmv[j] - at) > band:
                    at = xmv[j]
                self.valve_at[j] = at
                xmv[j] = at
        self.xmv_used = xmv
        super().predict(xmv, gas_sample_offset, product_sample_offset)

    def _observed(self, resid, r, hc) -> None:
        self.updated = True
        self._deweighted(r)
        P = self.filter.P
        nxd = E.NX + self._nd
        spread = np.sum((hc @ P[:nxd, :nxd]) * hc, axis=1) + r[:NC]
        if self._bias_cols.size:
            spread[self._bias_rows] += P[self._bias_cols, self._bias_cols]
        self.innovation = resid[:NC].copy()  # raw, for the tests
        bound = CLIP_SIGMAS * np.sqrt(spread)
        self.clipped = np.abs(resid[:NC]) > bound
        if self.clipped.any():
            np.clip(resid[:NC], -bound, bound, out=resid[:NC])
        self.r_cont = r[:NC].copy()
        self.prior_P = self.filter.P
        self.hc = hc

    def H(self) -> np.ndarray:
        """The continuous measurements' Jacobian on the whole augmented state."""
        H = np.zeros((NC, self._n))
        H[:, : E.NX + self._nd] = self.hc
        H[self._bias_rows, self._bias_cols] = 1.0
        return H


@lru_cache(maxsize=1)
def _valve_rhs_jacobian() -> np.ndarray:
    return C.rhs_input_jacobian(E.NX, NU)


def _bias_start(f: _Fault) -> tuple[float, float]:
    """A new bias state's value and standard deviation at the fault's onset: the GLR's
    bias (zero for a drift, whose offset starts at zero) with a spread as large as the
    bias itself (the GLR's size comes from the linearized signature; the filter then
    finds the bias from the first reading), at least the filter's prior spread."""
    prior = E.BIAS_INITIAL_STD_SPAN_FRACTION * tags.XMEAS[f.tag].span
    if f.kind is FaultKind.SENSOR_BIAS:
        return f.size, max(prior, abs(f.size))
    return 0.0, prior


def _labels(config: _Config) -> list[tuple[str, object]]:
    """The filter's state, entry by entry, by name: plant states, estimated channels,
    the analyzers' pending and shown samples, bias states."""
    return ([("x", i) for i in range(E.NX)] + [("d", c) for c in config.channels]
            + [("pending", i) for i in range(E.NA)] + [("shown", i) for i in range(E.NA)]
            + [("b", t) for t in config.bias_tags])


def _resumed(config: _Config, s: np.ndarray, P: np.ndarray, step: int, old: _Config,
             faults: tuple[_Fault, ...] = (), changes: tuple[ProcessChange, ...] = (),
             valves: tuple[np.ndarray, dict[int, float]] | None = None) -> _FaultAwareEKF:
    """A filter under ``config`` continuing from (s, P) of a filter under ``old``: every
    entry kept by name; a new bias state starts as ``_bias_start`` of its fault, a new
    channel at its base value plus the change's step (a ramp from its base), with a spread
    as large as the step or at least its model's prior; released ones are dropped."""
    bias_init = {f.tag: _bias_start(f) for f in faults if f.kind in (FaultKind.SENSOR_BIAS, FaultKind.SENSOR_DRIFT)}
    chan_init = {}
    for c in changes:
        if c.shape == "sticking":
            continue
        spec = E.disturbance_model(c.signal)
        base = tags.DISTURBANCE_SIGNALS[c.signal].base_value
        step_size = c.size if c.shape == "step" else 0.0  # a pulse that fell is back at its base
        spread = 0.0 if c.shape == "ramp" else abs(c.size)  # a walk: where it went is unknown by its spread
        chan_init[c.signal] = (base + step_size, max(spread, spec.initial_std))
    ekf = _FaultAwareEKF(config)
    before = {lab: i for i, lab in enumerate(_labels(old))}
    after = _labels(config)
    kept = [(j, before[lab]) for j, lab in enumerate(after) if lab in before]
    new_j = np.array([j for j, _ in kept], dtype=int)
    old_i = np.array([i for _, i in kept], dtype=int)
    n = len(after)
    s_new, P_new = np.zeros(n), np.zeros((n, n))
    s_new[new_j] = s[old_i]
    P_new[np.ix_(new_j, new_j)] = P[np.ix_(old_i, old_i)]
    for j, (group, name) in enumerate(after):
        if (group, name) in before:
            continue
        value, sd = bias_init[name] if group == "b" else chan_init[name]
        s_new[j], P_new[j, j] = value, sd * sd
    ekf.filter.x = s_new
    ekf.filter.P = P_new
    ekf.prior_P = ekf.filter.P
    ekf.step = step
    # ``valves``: the commands of the scan before and where the sticking valves stood. A
    # valve that was sticking goes on from where it stood; a newly sticking one from the
    # command of the scan before (it followed its commands until then)
    if valves is not None:
        before_xmv, at = valves
        ekf.valve_at = {j: at.get(j, float(before_xmv[j])) for j, _band in ekf._sticking}
    return ekf


@dataclass
class _Scan:
    """One scan's inputs, kept so that the filter can be run again from an onset."""

    xmv: np.ndarray
    y: np.ndarray
    gas: int | None
    product: int | None


@dataclass
class _Checkpoint:
    scan: int  # the estimator's scan count after which (s, P) hold
    step: int
    s: np.ndarray
    P: np.ndarray
    config: _Config
    xmv: np.ndarray  # the commands the filter used at that scan
    valve_at: dict[int, float]  # where its sticking valves stood


class FdiEstimator:
    """The EKF with fault detection and isolation over every continuous XMEAS and XMV.

    ``step`` takes one scan (the command held over it, the measurement at its end, the
    analyzers' sample offsets); ``filter_record`` a recorded stretch, as
    ``estimation.ekf.filter_record``. ``estimate`` is the corrected estimate, ``isolated``
    the faults it holds, ``evidence`` every hypothesis at the last scan."""

    def __init__(self, settings: FdiSettings | None = None) -> None:
        self.settings = settings or FdiSettings()
        s = self.settings
        self._window = s.window_scans
        self._lambda = s.llr_threshold()
        self._margin = s.margin()
        self._freeze_bound = s.freeze_bound()
        self._sensor_idx = np.array([tags.CONTINUOUS.index(t) for t in s.sensor_tags], dtype=int)
        self._valve_idx = np.array([tags.XMV.index(t) for t in s.valve_tags], dtype=int)
        self._faults: tuple[_Fault, ...] = ()
        self._changes: tuple[ProcessChange, ...] = ()
        self._hypothesis_tables()
        self._loops = VALVE_LOOPS
        self._loop_errors: deque[np.ndarray] = deque(maxlen=max(n for _c, n in VALVE_LOOPS.values()))
        self._released: list[tuple[_Fault, int]] = []
        self._ekf = _FaultAwareEKF(_Config(quiet_pace=s.quiet_pace))
        self._bank = GlrBank(NC, NU, NW, self._window)
        self._sig: Signatures | None = None
        self._since_refresh = 0
        self.scan = 0  # scans filtered
        self.restarts = 0
        self._history: deque[_Scan] = deque(maxlen=self._window + 1)
        self._checkpoints: deque[_Checkpoint] = deque()
        self._streak: tuple[tuple[str, FaultKind] | None, int] = (None, 0)
        self._y_prev: np.ndarray | None = None
        self._diff2 = np.zeros((s.freeze_scans, NC))  # normalized squared differences, newest last
        self._flat_since = np.full(NC, -1)  # scan at which each reading's current flat run began
        self._release_count: dict[tuple[str, bool], int] = {}
        # each held bias or drift's bias-state estimate since its onset: (scan, value), newest last
        self._bias_hist: dict[str, deque[tuple[int, float]]] = {}
        self._last = None  # the last scan's best onsets and freeze flags (for ``evidence``)
        self._flat_bound = float(chi2.ppf(s.freeze_alpha, 1))
        self._est_cache = None

    def _hypothesis_tables(self) -> None:
        """Every hypothesis in the bank's order - a bias and a drift on each continuous
        XMEAS, each XMV stuck, a step and a ramp of each disturbance signal - with what is
        faulty in each (``_who``: a transmitter, a valve, a channel; a transmitter's two
        kinds are one, as are a channel's two shapes) and whether it is doubted at all."""
        kinds, names, shapes, who, allowed = [], [], [], [], []
        for kind in (FaultKind.SENSOR_BIAS, FaultKind.SENSOR_DRIFT):
            for j, t in enumerate(tags.CONTINUOUS):
                kinds.append(kind), names.append(t), shapes.append(""), who.append(j)
                allowed.append(j in self._sensor_idx)
        for j, t in enumerate(tags.XMV.names):
            kinds.append(FaultKind.VALVE_STUCK), names.append(t), shapes.append(""), who.append(NC + j)
            allowed.append(j in self._valve_idx)
        for shape in ("step", "ramp", "walk"):  # the bank's order; walks last, not in its linear signatures
            for j, t in enumerate(tags.DISTURBANCE_SIGNALS.names):
                kinds.append(None), names.append(t), shapes.append(shape), who.append(NC + NU + j)
                allowed.append(True)
        self._n_linear = len(kinds) - NW  # the bank's linear hypotheses; the walks after them
        # then each valve that can stick, sticking: a change of the process (the plant's own
        # valve law), not of the instrument the valve is
        for i, t in enumerate(_STICKY):
            kinds.append(None), names.append(t), shapes.append("sticking"), who.append(NC + NU + NW + i)
            allowed.append(tags.XMV.index(t) in self._valve_idx)
        self._n_walk = self._n_linear + NW  # where the sticking valves begin
        # then each group of channels one kernel process drives, a step and a ramp of all of it
        self._n_joint = len(kinds)
        for shape in ("step", "ramp"):
            for gi, g in enumerate(_GROUPS):
                kinds.append(None), names.append("+".join(tags.DISTURBANCE_SIGNALS.names[c] for c in g))
                shapes.append(f"joint {shape}"), who.append(NC + NU + NW + len(_STICKY) + gi), allowed.append(True)
        # then each pulse channel's fall (its channel's own, as its step and ramp are)
        self._n_fall = len(kinds)
        for c in _FALLS:
            kinds.append(None), names.append(tags.DISTURBANCE_SIGNALS.names[c]), shapes.append("fall")
            who.append(NC + NU + c), allowed.append(True)
        self._kind, self._tag, self._shape = tuple(kinds), tuple(names), tuple(shapes)
        self._sticky_idx = np.array([tags.XMV.index(t) for t in _STICKY], dtype=int)
        self._sticking_onsets = np.r_[np.arange(min(STICKING_RECENT_SCANS, self._window)),
                                      np.arange(STICKING_RECENT_SCANS, self._window, STICKING_EVERY)]
        self._kind_code = np.array([3 if k is None else 2 if k.on_valve else 1 for k in kinds])
        self._who = np.array(who)
        self._n_who = NC + NU + NW + len(_STICKY) + len(_GROUPS)
        self._allowed = np.array(allowed)
        self._who_of = {**{(t, False): j for j, t in enumerate(tags.CONTINUOUS)},
                        **{(t, True): NC + j for j, t in enumerate(tags.XMV.names)}}

    @property
    def _est(self) -> E.Estimate:
        if self._est_cache is None:
            self._est_cache = self._ekf.estimate()
        return self._est_cache

    # -- public ---------------------------------------------------------------------------
    @property
    def time_h(self) -> float:
        return self._ekf.step * STEP_H

    def estimate(self) -> E.Estimate:
        return self._est

    def isolated(self) -> tuple[IsolatedFault, ...]:
        est = self._est
        out = []
        for f in self._faults:
            offset, mag = f.size, f.size
            if f.kind in (FaultKind.SENSOR_BIAS, FaultKind.SENSOR_DRIFT):
                offset = est.sensor_bias.get(f.tag, f.size)
                mag = offset if f.kind is FaultKind.SENSOR_BIAS else self._drift_rate(f)
            out.append(IsolatedFault(f.tag, f.kind, float(mag), float(offset), self._onset_h(f.onset),
                                     self._scan_h(f.isolated_scan), f.confidence))
        return tuple(out)

    def _drift_rate(self, f: _Fault) -> float:
        """A drift's rate per hour: the slope of the least-squares line through the bias
        state's estimates since onset, its intercept free (the GLR's rate until they span
        0.1 h). A ramp's onset is the GLR's least certain figure; a line forced through zero
        at an onset placed late takes the offset already there as extra slope."""
        hist = self._bias_hist.get(f.tag)
        if hist is None or len(hist) < 10:
            return f.size
        t = np.array([h[0] for h in hist], float) * E.SCAN_H
        b = np.array([h[1] for h in hist])
        t = t - t.mean()
        return float(t @ (b - b.mean()) / (t @ t))

    def _path_fit(self, f: _Fault) -> tuple[float, float, float] | None:
        """The bias-state path since the onset fitted both ways, in units of its standard
        deviation squared: (RSS as a constant bias - RSS as a ramp from zero, the ramp's
        rate per hour, the constant), or None before the path spans 0.1 h."""
        hist = self._bias_hist.get(f.tag)
        if hist is None or len(hist) < 10:
            return None
        scans, b = np.array([h[0] for h in hist], float), np.array([h[1] for h in hist])
        ramp_from = f.onset if f.ramp_onset is None else f.ramp_onset
        tau = (scans - ramp_from + 1) * E.SCAN_H  # the drift's offset at a scan's end
        rate = float(tau @ b / (tau @ tau))
        # a bias: zero before its step, a constant from it
        after = scans >= (f.onset if f.step_onset is None else f.step_onset)
        mean = float(b[after].mean()) if after.any() else 0.0
        rss_step = np.sum(b[~after] ** 2) + np.sum((b[after] - mean) ** 2)
        sd = max(self._est.sensor_bias_std.get(f.tag, 0.0), 1e-12)
        return float((rss_step - np.sum((b - rate * tau) ** 2)) / sd ** 2), rate, mean

    def held_faults(self) -> HeldFaults:
        return HeldFaults(tuple(f.held() for f in self.isolated()))

    def signature_energy(self) -> np.ndarray:
        """The current signatures' cumulative energy, lag by lag (window, hypotheses: a
        unit bias on each continuous XMEAS, a unit drift per hour on each, a unit held
        deviation of each valve, a unit step and ramp of each disturbance): a fault of size
        b on hypothesis i, present for l + 1 scans, has the expected log-likelihood ratio
        b^2 energy[l, i] - the model's detectability of it at this operating point."""
        if self._sig is None:
            self._refresh()
        return self._sig.energy.copy()

    def signature_separability(self) -> tuple[np.ndarray, np.ndarray]:
        """What of each instrument hypothesis's signature no single competitor explains,
        lag by lag: (window, hypotheses) of its energy left after the best-fitting other
        hypothesis with the same onset is taken out (E_i - max_c <s_i, s_c>^2 / E_c, every
        hypothesis on another transmitter and every process change a competitor), and
        (window, hypotheses) the index of that competitor, lag by lag. A fault
        of size b has the expected log-likelihood ratio b^2 E_sep over its best rival: it is
        isolable in that time only if that clears the detection threshold, whatever its
        energy alone (a flow transmitter under flow control and its supply pressure, for
        one, differ only by the plant's slow response to the flow)."""
        if self._sig is None:
            self._refresh()
        lin = self._sig.linear  # (M, m, H)
        gram = np.cumsum(np.einsum("lmi,lmj->lij", lin, lin), axis=0)  # (M, H, H)
        energy = np.maximum(np.diagonal(gram, axis1=1, axis2=2), 1e-300)  # (M, H)
        explained = gram * gram / energy[:, None, :]  # <s_i, s_c>^2 / E_c
        # a stuck valve is no rival here: it has no free size, its signature is the response
        # to whatever its command does after onset, unknown before the fault
        who, code = self._who[: lin.shape[2]], self._kind_code[: lin.shape[2]]
        rival = (who[:, None] != who[None, :]) & (code != 2)[None, :]
        explained = np.where(rival[None], explained, 0.0)
        best = np.argmax(explained, axis=2)  # (M, H)
        left = energy - np.take_along_axis(explained, best[:, :, None], axis=2)[:, :, 0]
        return np.maximum(left, 0.0), best

    def kind_separability(self) -> np.ndarray:
        """What of each transmitter's drift signature no bias of that same transmitter
        explains, at the drift's onset or any scan after it, lag by lag (window, continuous
        XMEAS; ``estimation.glr.kind_separation``): a drift of rate r has the expected
        log-likelihood ratio r^2 times it over that bias, which telling the two kinds apart
        needs (isolation pools a transmitter's kinds; its label is the better fit)."""
        if self._sig is None:
            self._refresh()
        lin, m = self._sig.linear, NC
        return np.stack([kind_separation(lin[:, :, m + j], lin[:, :, j])[0] for j in range(m)], axis=1)

    def process_changes(self) -> tuple[ProcessChange, ...]:
        """The changes of the process the filter has taken in (each channel estimated
        from then on), in the order found."""
        return self._changes

    def filter_record(self, steps: np.ndarray, y: np.ndarray, xmv: np.ndarray, gas_due: np.ndarray,
                      product_due: np.ndarray, diagnostics: np.ndarray | None = None) -> E.Estimate:
        """Every scan of a recorded closed-loop stretch (as ``estimation.ekf.filter_record``);
        ``diagnostics``: the regulatory layer's per scan (tags.CONTROLLER_DIAGNOSTICS), whose
        loop errors tell a stuck valve from a loop that holds its variable (None: unknown,
        and a stuck valve is judged on the innovations alone)."""
        first = int(steps[0]) - 1
        offsets = np.arange(1, E.STEPS_PER_SCAN + 1)
        for i in range(steps.size // E.STEPS_PER_SCAN):
            start = first + i * E.STEPS_PER_SCAN
            rows = slice(i * E.STEPS_PER_SCAN, (i + 1) * E.STEPS_PER_SCAN)
            gas = offsets[gas_due[start + offsets]]
            prod = offsets[product_due[start + offsets]]
            self.step(xmv[rows][0], y[rows][-1], int(gas[0]) if gas.size else None,
                      int(prod[0]) if prod.size else None, None if diagnostics is None else diagnostics[i])
        return self._est

    def step(self, xmv: np.ndarray, y: np.ndarray, gas: int | None, product: int | None,
             diagnostics: np.ndarray | None = None) -> None:
        """One scan: filter, test, isolate or release (``diagnostics``: the regulatory
        layer's at this scan, as in ``filter_record``)."""
        self.scan += 1
        if diagnostics is not None:
            self._loop_errors.append(np.array([diagnostics[c] for c, _n in self._loops.values()]))
        self._history.append(_Scan(np.array(xmv, float), np.array(y, float), gas, product))
        # the filter replaces, never mutates, its state: this stays the last good one
        good, good_step = self._ekf.filter.x, self._ekf.step
        if not self._filter_one(self._ekf, self._history[-1]):
            self._restart(good, good_step + E.STEPS_PER_SCAN)
            return
        plain = gas is None and product is None
        if self._sig is None or (self._since_refresh >= self.settings.refresh_scans and plain):
            self._refresh()
        self._since_refresh += 1
        eps = self._sig.whiten(self._ekf.innovation)
        self._bank.step(self._sig, eps, np.asarray(xmv, float))
        self._freeze_test(np.asarray(y, float))
        self._decide(np.asarray(xmv, float), np.asarray(y, float))
        self._checkpoint()
        self._est_cache = None  # the estimate is built when asked (most scans never are)
        if self._bias_hist or any(f.kind in (FaultKind.SENSOR_BIAS, FaultKind.SENSOR_DRIFT) for f in self._faults):
            self._record_bias(self.scan, self._est)
        self._revise_kinds()

    def _record_bias(self, scan: int, est: E.Estimate) -> None:
        held = {f.tag for f in self._faults if f.kind in (FaultKind.SENSOR_BIAS, FaultKind.SENSOR_DRIFT)}
        for t in list(self._bias_hist):
            if t not in held:
                del self._bias_hist[t]
        for t in held:
            if t in est.sensor_bias:
                self._bias_hist.setdefault(t, deque(maxlen=self._window)).append((scan, est.sensor_bias[t]))

    def _revise_kinds(self) -> None:
        """A bias and a drift on one transmitter take the same bias state; which one it is
        the state's path since onset says: a step to a constant, or a ramp from zero. The
        label changes when the other fits better by the isolation margin."""
        out, changed = [], False
        for f in self._faults:
            fit = self._path_fit(f) if f.kind in (FaultKind.SENSOR_BIAS, FaultKind.SENSOR_DRIFT) else None
            if fit is not None:
                gain, rate, mean = fit
                if f.kind is FaultKind.SENSOR_BIAS and gain > self._margin:
                    f, changed = replace(f, kind=FaultKind.SENSOR_DRIFT, size=rate), True
                elif f.kind is FaultKind.SENSOR_DRIFT and -gain > self._margin:
                    f, changed = replace(f, kind=FaultKind.SENSOR_BIAS, size=mean), True
            out.append(f)
        if changed:
            self._faults = tuple(out)

    # -- filtering --------------------------------------------------------------------------
    @staticmethod
    def _filter_one(ekf: _FaultAwareEKF, scan: _Scan) -> bool:
        try:
            ekf.predict(scan.xmv, scan.gas, scan.product)
            ekf.update(scan.y, scan.gas is not None, scan.product is not None)
        except np.linalg.LinAlgError:
            return False
        return bool(np.all(np.isfinite(ekf.filter.x)))

    def _restart(self, good: np.ndarray, step: int) -> None:
        """The filter broke down: start again at the last good state ``good`` (the broken
        filter's layout) with its clock at ``step``, as an operator restarts an estimator;
        the isolated faults stay."""
        self.restarts += 1
        old = _labels(self._ekf.config)
        value = {lab: float(v) for lab, v in zip(old, good)}
        config = _config(self._faults, self.scan, self._changes, self.settings.quiet_pace)
        bias0 = np.array([value.get(("b", t), 0.0) for t in config.bias_tags]) if config.bias_tags else None
        ekf = _FaultAwareEKF(config, x0=np.asarray(good[:E.NX], float), bias0=bias0)
        for i, c in enumerate(config.channels):
            ekf.filter.x[E.NX + i] = value.get(("d", c), ekf.filter.x[E.NX + i])
        ekf.step = step
        self._ekf = ekf
        self._sig = None
        self._bank.reset()
        self._checkpoints.clear()
        self._est_cache = None

    def _refresh(self) -> None:
        """The signatures at the filter's current linearization."""
        ekf = self._ekf
        if not ekf.updated:
            ekf.linearize_here(self._history[-1].xmv)
        s = ekf.filter.x
        nd = len(ekf.channels)
        x, d = s[E.SLICE_X], s[E.NX:E.NX + nd]
        stages = ekf._stages(x, d, ekf.xmv_used)[0]
        j1 = C.step_jacobian(stages, E.NX)
        b1 = C.step_input_matrix(stages, _valve_rhs_jacobian(), E.NX)
        w_now = self._est.disturbance_vector()
        fw = C.rhs_disturbance_jacobian(E.NX, NU)(x, ekf.xmv_used, w_now)[0].T
        bw = C.step_input_matrix(stages, fw, E.NX)
        nxd = E.NX + nd
        top = C.top_rows_power(np.hstack([j1, b1, bw]), {E.STEPS_PER_SCAN})[E.STEPS_PER_SCAN]
        n = ekf._n
        phi = np.eye(n)
        phi[: E.NX, :nxd] = top[:, :nxd]
        gamma_u = np.zeros((n, NU))
        gamma_u[: E.NX] = top[:, nxd:nxd + NU]
        # a process disturbance: an input to the plant where the filter does not estimate
        # it, a jump of its state where it does (Phi's column for that state)
        process = np.zeros((n, NW))
        process[: E.NX] = top[:, nxd + NU:]
        held = np.ones(NW, dtype=bool)
        for i, name in enumerate(ekf.channels):
            j = tags.DISTURBANCE_SIGNALS.index(name)
            process[:, j] = phi[:, E.NX + i]
            held[j] = False
        H = ekf.H()
        P = ekf.prior_P
        S = H @ P @ H.T + np.diag(ekf.r_cont)
        K = np.linalg.solve(S, H @ P).T
        # the readings' own dependence on each disturbance, raw (``signatures`` takes it through
        # the whitened bias responses)
        dy = E._outputs_whole()(x, w_now)[1]  # rows [x, w], columns the 41 XMEAS
        direct = np.asarray(dy[E.NX:, E._CONT]).T  # (22, NW)
        # what each channel's kernel process can do beyond the walk the filter already
        # allows it: the competitor of a random variation (``GlrBank.walks``)
        allowed_var = np.zeros(NW)
        for i, name in enumerate(ekf.channels):
            allowed_var[tags.DISTURBANCE_SIGNALS.index(name)] = ekf._q_d[i]
        walk_var = np.maximum(_KERNEL_WALK_VAR - allowed_var, 0.0)
        self._sig = signatures(phi, K, H, S, gamma_u, self._window, process, held, direct, walk_var, _GROUPS, _FALLS)
        self._bank.replay(self._sig)
        self._since_refresh = 0

    def _checkpoint(self) -> None:
        every = max(1, self._window // 20)
        if self.scan % every == 0:
            f = self._ekf.filter
            self._checkpoints.append(_Checkpoint(self.scan, self._ekf.step, f.x.copy(), f.P.copy(),
                                                 self._ekf.config, self._history[-1].xmv,
                                                 dict(self._ekf.valve_at)))
        while self._checkpoints and self._checkpoints[0].scan < self.scan - self._window - 1:
            self._checkpoints.popleft()

    def _refilter(self) -> None:
        """Run the filter again under the isolated faults and process changes, from the
        last checkpoint before the earliest onset among those isolated now that the history
        still holds, to now; where no checkpoint the history holds is that old (an onset
        at the window's start, as every walk's), from the oldest it holds: the new filter
        then still meets the stored scans before it meets new ones."""
        first_scan = self.scan - len(self._history) + 1  # the history's first scan
        earliest = min([f.onset for f in self._faults if f.isolated_scan == self.scan]
                       + [c.onset_scan for c in self._changes if c.isolated_scan == self.scan], default=self.scan)
        held = [c for c in self._checkpoints if first_scan - 1 <= c.scan < self.scan]
        cps = [c for c in held if c.scan < earliest]
        if not cps and not held:
            return self._rebuild_now()
        cp = cps[-1] if cps else held[0]
        ekf = _resumed(cp.config, cp.s, cp.P, cp.step, cp.config, valves=(cp.xmv, cp.valve_at))
        config = cp.config
        kept = [c for c in self._checkpoints if c.scan <= cp.scan]
        self._checkpoints = deque(kept)
        for t, hist in self._bias_hist.items():  # the replay writes the paths again from its start
            self._bias_hist[t] = deque(((sc, b) for sc, b in hist if sc <= cp.scan), maxlen=self._window)
        every = max(1, self._window // 20)
        for scan_no in range(cp.scan + 1, self.scan + 1):
            want = _config(self._faults, scan_no, self._changes, self.settings.quiet_pace)
            if want != config:
                prev_xmv = self._history[scan_no - first_scan - 1].xmv if scan_no > first_scan else ekf.xmv_used
                ekf = _resumed(want, ekf.filter.x, ekf.filter.P, ekf.step, config, self._faults, self._changes,
                               (prev_xmv, ekf.valve_at))
                config = want
            for c in self._changes:  # a step or walk of a channel the filter estimates: widen its spread at onset
                # (or where the replay starts, for one isolated now whose onset is older)
                at = c.onset_scan == scan_no or (scan_no == cp.scan + 1 and c.onset_scan <= cp.scan
                                                 and c.isolated_scan == self.scan)
                if at and c.shape in ("step", "walk", "fall") and c.signal in _ESTIMATED_W:
                    i = E.NX + config.channels.index(c.signal)
                    ekf.filter.P[i, i] += c.size * c.size
            good, good_step = ekf.filter.x, ekf.step
            if not self._filter_one(ekf, self._history[scan_no - first_scan]):
                self._ekf = ekf
                self._restart(good, good_step + E.STEPS_PER_SCAN)  # and the replay goes on from there
                ekf, config = self._ekf, self._ekf.config
                continue
            self._record_bias(scan_no, ekf.estimate())
            if scan_no % every == 0:
                self._checkpoints.append(_Checkpoint(scan_no, ekf.step, ekf.filter.x.copy(), ekf.filter.P.copy(),
                                                     config, self._history[scan_no - first_scan].xmv,
                                                     dict(ekf.valve_at)))
        self._ekf = ekf

    def _rebuild_now(self) -> None:
        want = _config(self._faults, self.scan, self._changes, self.settings.quiet_pace)
        self._ekf = _resumed(want, self._ekf.filter.x, self._ekf.filter.P, self._ekf.step, self._ekf.config,
                             self._faults, self._changes, (self._history[-1].xmv, self._ekf.valve_at))

    # -- tests ------------------------------------------------------------------------------
    def _freeze_test(self, y: np.ndarray) -> None:
        yc = y[E._CONT]
        if self._y_prev is None:
            self._y_prev = yc
            return
        d2 = ((yc - self._y_prev) / _NOISE_STD) ** 2 / 2.0
        self._y_prev = yc
        self._diff2[:-1] = self._diff2[1:]
        self._diff2[-1] = d2
        # the run of differences each below the chi-square(1) quantile of the same
        # probability: a frozen reading repeats, from its onset scan, the one before it
        flat_now = d2 <= self._flat_bound
        self._flat_since = np.where(flat_now, np.where(self._flat_since < 0, self.scan, self._flat_since), -1)

    def _frozen(self) -> np.ndarray:
        """Whether each reading's last ``freeze_scans`` differences are all but noise-free."""
        enough = self.scan > self.settings.freeze_scans
        return (self._diff2.sum(axis=0) <= self._freeze_bound) & enough

    def evidence(self) -> tuple[Evidence, ...]:
        """Every hypothesis at the last scan, with its evidence (built when asked)."""
        if self._last is None:
            return ()
        (bias, drift, valve, _w_step, _w_ramp), frozen = self._last
        now, ev = self.scan, []
        n = self.settings.freeze_scans
        # the freeze test's evidence in chi-square units: -2 ln of the probability of
        # differences this small under the reading's noise (capped: a reading that repeats
        # itself exactly has probability 0)
        fz_llr = (np.minimum(-2.0 * chi2.logcdf(self._diff2.sum(axis=0), n), 1e6) if self.scan > n
                  else np.zeros(NC))
        y = self._history[-1].y[E._CONT]
        for j in self._sensor_idx:
            t = tags.CONTINUOUS[j]
            for kind, best in ((FaultKind.SENSOR_BIAS, bias), (FaultKind.SENSOR_DRIFT, drift)):
                ev.append(Evidence(t, kind, float(best.llr[j]), self._onset_h(now - int(best.lag[j])),
                                   float(best.size[j])))
            onset = int(self._flat_since[j]) if frozen[j] else now
            ev.append(Evidence(t, FaultKind.SENSOR_FREEZE, float(fz_llr[j]), self._onset_h(onset), float(y[j])))
        for j in self._valve_idx:
            lag = int(valve.lag[j])
            ev.append(Evidence(tags.XMV.names[j], FaultKind.VALVE_STUCK, float(valve.llr[j]), self._onset_h(now - lag),
                               float(self._bank.onset_command(lag)[j] + valve.size[j])))
        return tuple(ev)

    def _decide(self, xmv: np.ndarray, y: np.ndarray) -> None:
        bests = self._bank.best(self._sig)
        bias, drift, valve, w_step, w_ramp = bests
        frozen = self._frozen()
        self._last = (bests, frozen)
        now = self.scan
        changed = self._releases(xmv, y, frozen)
        held_tags = {(f.tag, f.kind.on_valve) for f in self._faults}
        # a frozen reading is isolated at once: no other hypothesis repeats a value exactly
        for j in self._sensor_idx:
            t = tags.CONTINUOUS[j]
            if frozen[j] and (t, False) not in held_tags:
                held = float(self._history[-1].y[E._CONT][j])
                self._faults += (_Fault(t, FaultKind.SENSOR_FREEZE, int(self._flat_since[j]), held, now, 1.0),)
                changed = True
        if changed:
            self._after_change()
            return
        # every hypothesis at once, in the bank's order (bias, drift, stuck valve, process
        # step, process ramp), then the process walks, masked to the instruments doubted
        # and not held
        # the walks, the sticking valves and the joint changes: tested only on a detection
        late = NW + len(_STICKY) + 2 * len(_GROUPS) + len(_FALLS)
        llr = np.concatenate([b.llr for b in bests] + [np.full(late, -np.inf)])
        lag = np.concatenate([b.lag for b in bests] + [np.zeros(late, int)])
        size = np.concatenate([b.size for b in bests] + [np.zeros(late)])
        allowed = self._allowed.copy()
        for f in self._faults:
            allowed[self._who == self._who_of[(f.tag, f.kind.on_valve)]] = False
        # a valve the filter already runs as sticking, or holds stuck, is not tested for sticking
        settled = {t for t, _b in self._ekf.config.sticking} | {f.tag for f in self._faults if f.kind.on_valve}
        for i, t in enumerate(_STICKY):
            if t in settled:
                allowed[self._n_walk + i] = False
        score = np.where(allowed, llr, -np.inf)
        joint_sizes = None
        if score.max() >= self._lambda:
            # something is detected: a channel's random walk and a valve's sticking compete
            # too (only then: they matter only against a hypothesis past the threshold; a
            # walk costs an eigendecomposition of each channel's Gram whenever the
            # signatures or the number of onsets seen have changed, sticking a pass of the
            # valve law over the window per onset and band)
            walk = self._bank.walks(self._sig)
            k0, k1 = self._n_linear, self._n_walk
            llr[k0:k1], lag[k0:k1], size[k0:k1] = walk.llr, walk.lag, walk.size
            k2 = self._n_joint
            live = allowed[k1:k2]
            if live.any():
                st = self._bank.sticking(self._sig, self._sticky_idx[live], STICKING_BANDS, self._sticking_onsets)
                llr[k1:k2][live], lag[k1:k2][live], size[k1:k2][live] = st.llr, st.lag, st.size
            if _GROUPS:
                j_step, j_ramp, joint_sizes = self._bank.joint(self._sig)
                ng = len(_GROUPS)
                for at, b in ((k2, j_step), (k2 + ng, j_ramp)):
                    llr[at:at + ng], lag[at:at + ng], size[at:at + ng] = b.llr, b.lag, b.size
            if _FALLS:
                fall, k3 = self._bank.fall(self._sig), self._n_fall
                llr[k3:], lag[k3:], size[k3:] = fall.llr, fall.lag, fall.size
            score = np.where(allowed, llr, -np.inf)
        i = int(np.argmax(score))
        conf = self._leads(score, lag, i, now)
        who = int(self._who[i])
        count = self._streak[1] + 1 if conf is not None and self._streak[0] == who else int(conf is not None)
        self._streak = (who if conf is not None else None, count)
        if count < self.settings.confirm_scans:
            return
        kind, tag = self._kind[i], self._tag[i]
        onset = now - int(lag[i])
        if kind is None:
            # a change of the process: the filter takes it in, on every channel the tests
            # cannot tell from the leading one (within the isolation margin of it): taking
            # in one more nuisance is harmless, leaving out the true channel is not
            known = {x.signal for x in self._changes}
            for j in np.flatnonzero((self._kind_code == 3) & (llr[i] - score < self._margin)):
                if self._n_joint <= j < self._n_fall:
                    # a group at once: each of its channels not yet taken in, with its own
                    # fitted size (unlike a single channel's leading step, a group whose
                    # channels all walk at their processes' pace already adds nothing: its
                    # next jump is left to those walks)
                    shape, gi = divmod(int(j) - self._n_joint, len(_GROUPS))
                    for c, sz in zip(_GROUPS[gi], joint_sizes[shape, gi]):
                        name = tags.DISTURBANCE_SIGNALS.names[c]
                        if name not in known:
                            self._changes += (ProcessChange(name, ("step", "ramp")[shape], float(sz),
                                                            now - int(lag[j]), now),)
                            known.add(name)
                elif self._tag[j] not in known or j == i:
                    self._changes += (ProcessChange(self._tag[j], self._shape[j], float(size[j]), now - int(lag[j]),
                                                    now),)
            self._after_change()
            return
        value = float(size[i])
        if kind is FaultKind.VALVE_STUCK:
            value = float(self._bank.onset_command(int(lag[i]))[tags.XMV.index(tag)] + size[i])
        step_onset = onset if kind is FaultKind.SENSOR_BIAS else None
        ramp_onset = onset if kind is FaultKind.SENSOR_DRIFT else None
        if kind is not FaultKind.VALVE_STUCK:
            # a bias and a drift on one transmitter take one bias state and are told apart
            # by its path (``_revise_kinds``): each kind's own onset, where both are detected
            twin = int(np.flatnonzero((self._who == who) & (np.arange(llr.size) != i))[0])
            if score[twin] >= self._lambda:
                if self._kind[twin] is FaultKind.SENSOR_BIAS:
                    step_onset = now - int(lag[twin])
                else:
                    ramp_onset = now - int(lag[twin])
        self._faults += (_Fault(tag, kind, onset, value, now, conf, step_onset, ramp_onset),)
        self._after_change()

    def _leads(self, score: np.ndarray, lag: np.ndarray, i: int, now: int) -> float | None:
        """Whether hypothesis ``i`` (the leader of ``score``, the masked log-likelihood
        ratios) is isolable at this scan, and its posterior probability if so (None: not
        this scan). Three tests, all of which must hold on ``confirm_scans`` scans in a row:

        * detection: its log-likelihood ratio reaches the threshold;
        * isolation: the competitors are every hypothesis on another instrument and a
          step, a ramp or a faster walk of each of the model's disturbance channels (a
          change of the process itself); under equal prior odds and the GLR's maximized
          likelihoods, this instrument (its kinds together) must be the isolation odds
          times likelier than all of them together and no fault, a channel the odds
          times likelier than every instrument and no fault;
        * fit: it explains what it claims; the innovations' energy left after fitting it
          is the noise's (a chi-square of m (L + 1) degrees of freedom, within the normal
          z of FIT_Z), or, where a large fault's linearized signature leaves more, the fit
          takes up at least FIT_SHARE of the energy above the noise's;

        and, for a stuck valve, its loop has lost its variable (``_lost_authority``).
        """
        lead = float(score[i])
        if lead < self._lambda:
            return None
        half = score / 2.0
        top = float(half[i])
        mass = np.bincount(self._who, weights=np.exp(half - top), minlength=self._n_who)  # each instrument's
        who = int(self._who[i])
        log_mine = top + float(np.log(mass[who]))
        rest = mass.sum() - mass[who]
        if self._kind[i] is None:
            # a change of the process is taken in on every channel the tests cannot tell
            # from it (``_decide``): it must beat the instruments and no fault, not the
            # channels that enter the plant where it does (a disturbance's walk and its
            # step channel, a cooling valve's range and its water's temperature)
            rest = float(mass[: NC + NU].sum())
        log_rest = top + float(np.log(max(np.exp(-top) + rest, 1e-300)))
        if log_mine - log_rest < self._margin / 2.0:
            return None
        e2, dof = self._bank.energy_since(int(lag[i])), NC * (int(lag[i]) + 1)
        if (e2 - lead - dof) / np.sqrt(2.0 * dof) > FIT_Z and lead < FIT_SHARE * (e2 - dof):
            return None
        if self._kind[i] is FaultKind.VALVE_STUCK and not self._lost_authority(tags.XMV.index(self._tag[i])):
            return None
        return float(np.exp(log_mine - np.logaddexp(log_mine, log_rest)))

    def _lost_authority(self, valve: int) -> bool:
        """Whether the loop moving ``valve`` has failed to hold its variable over its
        authority window (True where the valve has no loop of its own or the loop errors
        are not known)."""
        if valve not in self._loops or not self._loop_errors:
            return True
        col = list(self._loops).index(valve)
        n = self._loops[valve][1]
        if len(self._loop_errors) < n:
            return False
        e = np.array([row[col] for row in list(self._loop_errors)[-n:]])
        sd = float(e.std(ddof=1))
        return sd == 0.0 or abs(float(e.mean())) / (sd / np.sqrt(n)) >= AUTHORITY_T

    def _releases(self, xmv: np.ndarray, y: np.ndarray, frozen: np.ndarray) -> bool:
        """Release every isolated fault whose instrument looks sound again."""
        keep, changed = [], False
        for f in self._faults:
            sound = False
            if f.kind in (FaultKind.SENSOR_BIAS, FaultKind.SENSOR_DRIFT):
                # recalibrated: the reading stepped back by the offset the filter held
                # just before, a bias of known size on the corrected filter's innovations
                hist = self._bias_hist.get(f.tag)
                if hist:
                    j = tags.CONTINUOUS.index(f.tag)
                    _llr, lag = self._bank.known_bias(self._sig, j, -hist[-1][1])
                    before = hist[-1 - min(lag + 1, len(hist) - 1)][1]
                    llr, _lag = self._bank.known_bias(self._sig, j, -before)
                    sound = llr >= self._lambda
            elif f.kind is FaultKind.SENSOR_FREEZE:
                sound = not frozen[tags.CONTINUOUS.index(f.tag)] and self._flat_since[tags.CONTINUOUS.index(f.tag)] < 0
            elif f.kind is FaultKind.VALVE_STUCK:
                llr, _lag = self._bank.freed(self._sig, tags.XMV.index(f.tag), f.size)
                sound = llr >= self._lambda
            who = (f.tag, f.kind.on_valve)
            n = self._release_count.get(who, 0) + 1 if sound else 0
            self._release_count[who] = n
            need = 1 if f.kind is FaultKind.SENSOR_FREEZE else self.settings.confirm_scans
            if sound and n >= need:
                self._released.append((f, self.scan))
                self._release_count.pop(who, None)
                changed = True
            else:
                keep.append(f)
        self._faults = tuple(keep)
        return changed

    def _after_change(self) -> None:
        """The filter's assumptions changed: run it again from the new fault's onset (a
        release changes the filter from now on), recompute the signatures, forget the
        onsets the old filter's innovations gave."""
        new = ([f for f in self._faults if f.isolated_scan == self.scan]
               + [c for c in self._changes if c.isolated_scan == self.scan])
        if new:
            self._refilter()
        else:
            self._rebuild_now()
        self._bank.reset()
        self._streak = (None, 0)
        self._refresh()

    # -- times ------------------------------------------------------------------------------
    def _scan_h(self, scan: int) -> float:
        """The time at the end of the estimator's scan ``scan``."""
        return (self._ekf.step - (self.scan - scan) * E.STEPS_PER_SCAN) * STEP_H

    def _onset_h(self, scan: int) -> float:
        """A fault entering at scan ``scan`` took effect from that scan's start."""
        return round(self._scan_h(scan) - E.SCAN_H, 6)
