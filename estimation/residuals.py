"""Consistency residuals derived from the plant schema, and a 2-sigma monitor on them.

Every residual uses measured signals only - the 41 XMEAS and the 12 commanded XMVs as
the simulator records them - never the true state. Each one is a material balance of a
vessel or a coupled-instrument check whose formula is the kernel's own (``tefunc`` in
``temexd_mod.c`` as ported in ``tep_casadi/equations.py``), so that in normal operation
the residual is constant up to noise and slow offsets; an inconsistency (a lost feed, a
sticking valve, a drifting instrument) moves it. ``ResidualMonitor`` compares each
residual with its own trailing 4-h statistics and flags deviations beyond 2 sigma.
See ``docs/residuals.md`` for the derivations, the flag rule and the measured figures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.disturbances import STEP_H

SMOOTH_H = 0.1  # trailing boxcar applied to every residual (one gas-analyzer period)
WINDOW_H = 4.0  # W: the trailing window of the statistics (the paper's W = 4 h, section on the summary)
GUARD_H = 0.2  # the most recent samples left out of the statistics (the smoothing support)
MIN_BASELINE_H = 1.0  # in-tolerance samples a window needs before its statistics are used
Z_FLAG = 2.0  # flag beyond 2 sigma of the rolling deviation (the paper's reporting rule)


def _truncated_sd_factor(z: float) -> float:
    """Standard deviation of a unit normal truncated to |x| < z (0.8796 at z = 2)."""
    mass = math.erf(z / math.sqrt(2.0))
    density = math.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)
    return math.sqrt(1.0 - 2.0 * z * density / mass)


TRUNCATED_SD = _truncated_sd_factor(Z_FLAG)


# --- The measured history -----------------------------------------------------------------
@dataclass(frozen=True)
class History:
    """Recorded measurements on a uniform grid: time_h (n,), y (n, 41 XMEAS), xmv (n, 12, %)."""

    time_h: np.ndarray
    y: np.ndarray
    xmv: np.ndarray

    def __post_init__(self) -> None:
        n = self.time_h.shape[0]
        if self.y.shape != (n, len(tags.XMEAS)) or self.xmv.shape != (n, len(tags.XMV)):
            raise ValueError(f"expected y ({n}, {len(tags.XMEAS)}) and xmv ({n}, {len(tags.XMV)}), "
                             f"got {self.y.shape} and {self.xmv.shape}")
        if n > 1:
            d = np.diff(self.time_h)
            if not np.allclose(d, d[0], rtol=1e-6, atol=1e-12) or d[0] <= 0:
                raise ValueError("time_h must be increasing on a uniform grid")

    @property
    def dt_h(self) -> float:
        return float(self.time_h[1] - self.time_h[0]) if self.time_h.size > 1 else float("nan")

    def samples(self, hours: float) -> int:
        """Number of samples spanning ``hours`` (at least 1)."""
        return max(1, int(round(hours / self.dt_h)))

    def xmeas(self, name: str) -> np.ndarray:
        return self.y[:, tags.XMEAS.index(name)]

    def valve_pct(self, name: str) -> np.ndarray:
        return self.xmv[:, tags.XMV.index(name)]


def _boxcar(x: np.ndarray, n: int) -> np.ndarray:
    """Trailing mean over n samples (cumulative sums); NaN until n samples exist."""
    c = np.concatenate([[0.0], np.cumsum(x, dtype=float)])
    out = np.full(x.shape, np.nan)
    out[n - 1:] = (c[n:] - c[:-n]) / n
    return out


def _lagged(x: np.ndarray, n: int) -> np.ndarray:
    out = np.full(x.shape, np.nan)
    out[n:] = x[:-n]
    return out


def smoothed(h: History, raw: np.ndarray) -> np.ndarray:
    """An instantaneous residual averaged over the trailing SMOOTH_H."""
    return _boxcar(raw, h.samples(SMOOTH_H))


def balance(h: History, holdup: np.ndarray, net_inflow_per_h: np.ndarray) -> np.ndarray:
    """d(holdup)/dt - net inflow (m3 and m3/h, or kscm and kscmh), matched in time: the
    holdup is averaged over SMOOTH_H and differenced over SMOOTH_H, which is its derivative
    filtered by a triangle of width 2 SMOOTH_H; the flows get the same triangle (the boxcar
    twice), so an exact balance gives a zero residual however the flows move."""
    n = h.samples(SMOOTH_H)
    v = _boxcar(holdup, n)
    dvdt = (v - _lagged(v, n)) / (n * h.dt_h)
    f = _boxcar(np.nan_to_num(_boxcar(net_inflow_per_h, n)), n)  # the leading NaNs would poison the cumsum
    f[: 2 * n - 2] = np.nan
    return dvdt - f


# --- Kernel conversions (tefunc "Setting of Measured Values") ----------------------------------
def feed_full_scale(xmv_name: str) -> float:
    """Flow at 100 % valve in the XMEAS unit, from vrng and the kernel's XMEAS formulas."""
    vrng = k.VALVE_RANGE[tags.XMV.index(xmv_name)]  # lb-mol/h
    if xmv_name in ("a_feed_flow", "a_c_feed_flow"):
        return vrng * k.KSCMH_PER_LBMOL_H  # xmeas = ftm * .359 / 35.3145
    comp = {"d_feed_flow": k.D_FEED_COMPOSITION, "e_feed_flow": k.E_FEED_COMPOSITION}[xmv_name]
    molar_mass = sum(x * m for x, m in zip(comp, k.MOLECULAR_WEIGHT))
    return vrng * molar_mass * k.KG_PER_LB  # xmeas = ftm * xmws * .454


def kscmh_per_kg_h(comp: tuple[float, ...]) -> float:
    """A mass flow of the given composition in kscmh: (kg/h) / (xmws * .454) lb-mol/h * .359/35.3145."""
    return k.KSCMH_PER_LBMOL_H / (sum(x * m for x, m in zip(comp, k.MOLECULAR_WEIGHT)) * k.KG_PER_LB)


KSCMH_PER_KG_H_D = kscmh_per_kg_h(k.D_FEED_COMPOSITION)
KSCMH_PER_KG_H_E = kscmh_per_kg_h(k.E_FEED_COMPOSITION)


def stripper_volume_m3(level_pct: np.ndarray) -> np.ndarray:
    """Inverse of the kernel's XMEAS 15: level = (V_ft3 - 78.25) / 156.5 * 100."""
    return (level_pct / 100.0 * k.STRIPPER_VOLUME + k.STRIPPER_LEVEL_OFFSET_FT3) / k.FT3_PER_M3


def separator_volume_m3(level_pct: np.ndarray) -> np.ndarray:
    """Inverse of the kernel's XMEAS 12: level = (V_ft3 - 27.5) / 290 * 100."""
    return (level_pct / 100.0 * k.SEPARATOR_LEVEL_SPAN_FT3 + k.SEPARATOR_LEVEL_OFFSET_FT3) / k.FT3_PER_M3


def torr_abs(kpa_gauge: np.ndarray) -> np.ndarray:
    """Inverse of the kernel's pressure XMEAS: kPa g = (P_torr - 760) / 760 * 101.325."""
    return kpa_gauge / k.KPA_PER_ATM * k.TORR_PER_ATM + k.TORR_PER_ATM


def purge_molar_mass(h: History) -> np.ndarray:
    """Molar mass of the separator vapour (streams 8 and 9), kg/kmol, from the purge analyzer."""
    comps = np.stack([h.xmeas(f"purge_{c}") for c in "abcdefgh"], axis=1)
    return comps @ np.array(k.MOLECULAR_WEIGHT) / np.maximum(comps.sum(axis=1), 1e-9)


# Kernel literals of tefunc "Flows" and "Heat transfer" (equations.py), not in constants.py.
_COMPRESSOR_CURVE_DIVISOR = 1.197  # flcoef = cpflmx / 1.197
_RECYCLE_VALVE_COEF = 53.349  # flms -= vpos[4] * 53.349 * sqrt(ptv - pts)
_PURGE_VALVE_COEF = 0.151169  # flms = vpos[5] * .151169 * sqrt(pts - 760)
_COMPRESSOR_WORK_COEF = 1.8e-6 * 1.9872 * 293.07  # cpdh * 293.07 kW
_STEAM_KG_PER_UNIT = 1040.0 * k.KG_PER_LB  # xmeas 19 = quc * 1040 * .454
_STEAM_BOILING_C = 100.0  # quc = uac * (100 - tcc) below 100 degC
HEADER_TEMPERATURE_C = 86.1  # unmeasured; the Mode-1 base case (equations._GUESS_HEADER_C)


def _compressor_flow(h: History) -> np.ndarray:
    """Compressor curve (lb/h) at the measured pressure ratio: cpflmx + flcoef (1 - pr^3)."""
    pr = np.clip(torr_abs(h.xmeas("stripper_pressure")) / torr_abs(h.xmeas("separator_pressure")),
                 1.0, k.COMPRESSOR_MAX_PRESSURE_RATIO)
    return k.COMPRESSOR_MAX_FLOW + k.COMPRESSOR_MAX_FLOW / _COMPRESSOR_CURVE_DIVISOR * (1.0 - pr ** 3)


# --- The residuals ---------------------------------------------------------------------------
def _stripper_balance(h: History) -> np.ndarray:
    v = stripper_volume_m3(h.xmeas("stripper_level"))
    return balance(h, v, h.xmeas("separator_underflow") - h.xmeas("stripper_underflow"))


def _separator_balance(h: History) -> np.ndarray:
    return balance(h, separator_volume_m3(h.xmeas("separator_level")), -h.xmeas("separator_underflow"))


def header_holdup_kscm(h: History) -> np.ndarray:
    """Vapour in the feed header (stream 6 side), kscm: n = P V / (R T) at the measured
    header ("stripper") pressure, V = 5000 ft3 and the base-case header temperature."""
    t_k = HEADER_TEMPERATURE_C + k.KELVIN_OFFSET
    return torr_abs(h.xmeas("stripper_pressure")) * k.HEADER_VOLUME / (k.GAS_CONSTANT * t_k) * k.KSCMH_PER_LBMOL_H


def _feed_header(h: History) -> np.ndarray:
    inflow = (h.xmeas("a_feed") + h.xmeas("a_c_feed") + h.xmeas("recycle_flow")
              + h.xmeas("d_feed") * KSCMH_PER_KG_H_D + h.xmeas("e_feed") * KSCMH_PER_KG_H_E)
    return balance(h, header_holdup_kscm(h), inflow - h.xmeas("reactor_feed_rate"))


def _valve_check(xmeas_name: str, xmv_name: str) -> Callable[[History], np.ndarray]:
    scale = feed_full_scale(xmv_name) / 100.0

    def residual(h: History) -> np.ndarray:
        return smoothed(h, h.xmeas(xmeas_name) - scale * h.valve_pct(xmv_name))

    return residual


def _steam(h: History) -> np.ndarray:
    vrng = k.VALVE_RANGE[tags.XMV.index("stripper_steam_valve")]
    model = (h.valve_pct("stripper_steam_valve") / 100.0 * vrng
             * np.maximum(_STEAM_BOILING_C - h.xmeas("stripper_temperature"), 0.0) * _STEAM_KG_PER_UNIT)
    return smoothed(h, h.xmeas("stripper_steam_flow") - model)


def _purge(h: History) -> np.ndarray:
    dp = np.maximum(torr_abs(h.xmeas("separator_pressure")) - k.TORR_PER_ATM, 0.0)
    model = h.valve_pct("purge_valve") * _PURGE_VALVE_COEF * np.sqrt(dp) / purge_molar_mass(h) * k.KSCMH_PER_LBMOL_H
    return smoothed(h, h.xmeas("purge_rate") - model)


def _recycle(h: History) -> np.ndarray:
    dp = np.maximum(torr_abs(h.xmeas("stripper_pressure")) - torr_abs(h.xmeas("separator_pressure")), 0.0)
    flow = np.maximum(_compressor_flow(h) - h.valve_pct("compressor_recycle_valve") * _RECYCLE_VALVE_COEF
                      * np.sqrt(dp), 0.001)
    return smoothed(h, h.xmeas("recycle_flow") - flow / purge_molar_mass(h) * k.KSCMH_PER_LBMOL_H)


def _compressor_work(h: History) -> np.ndarray:
    ptv, pts = torr_abs(h.xmeas("stripper_pressure")), torr_abs(h.xmeas("separator_pressure"))
    model = (_compressor_flow(h) * (h.xmeas("separator_temperature") + 273.15) * _COMPRESSOR_WORK_COEF
             * (ptv - pts) / (purge_molar_mass(h) * pts))
    return smoothed(h, h.xmeas("compressor_work") - model)


@dataclass(frozen=True)
class ResidualSpec:
    """One consistency residual: what it checks, its unit, the tags it reads and how.

    ``xmeas[0]`` is the instrument in the residual's unit (its span sets the sigma floor).

    ``exclude_flagged``: True for exact relations with a physical zero (coupled
    instruments): flagged samples are kept out of the statistics, so a persistent
    inconsistency stays flagged. False for balances with an unmeasured, operating-point
    dependent term: every sample enters the statistics, so the residual flags a change
    and a new steady offset is absorbed within about a fifth of the window.
    """

    name: str
    description: str
    unit: str
    xmeas: tuple[str, ...]
    xmv: tuple[str, ...]
    compute: Callable[[History], np.ndarray]
    exclude_flagged: bool

    def __post_init__(self) -> None:
        for n in self.xmeas:
            tags.XMEAS.index(n)
        for n in self.xmv:
            tags.XMV.index(n)

    @property
    def sigma_floor(self) -> float:
        """1e-6 of the first instrument's span: keeps noise-free runs from flagging round-off."""
        return SIGMA_FLOOR_OF_SPAN * tags.XMEAS[self.xmeas[0]].span


SIGMA_FLOOR_OF_SPAN = 1e-6
_PURGE = tuple(f"purge_{c}" for c in "abcdefgh")

RESIDUALS: tuple[ResidualSpec, ...] = (
    ResidualSpec("stripper_balance", "Stripper liquid: dV/dt - (separator underflow - stripper underflow); "
                 "offset from the stripped vapour and the two liquid densities", "m3/h",
                 ("stripper_underflow", "stripper_level", "separator_underflow"), (), _stripper_balance, False),
    ResidualSpec("feed_header", "Header vapour: dn/dt - (A + D + E + A/C feeds + recycle - reactor feed); "
                 "offset = vapour stripped from the separator underflow", "kscmh",
                 ("reactor_feed_rate", "a_feed", "d_feed", "e_feed", "a_c_feed", "recycle_flow", "stripper_pressure"),
                 (), _feed_header, False),
    ResidualSpec("a_feed_valve", "A feed flow - valve x 1.017 kscmh", "kscmh",
                 ("a_feed",), ("a_feed_flow",), _valve_check("a_feed", "a_feed_flow"), True),
    ResidualSpec("d_feed_valve", "D feed flow - valve x 5811 kg/h", "kg/h",
                 ("d_feed",), ("d_feed_flow",), _valve_check("d_feed", "d_feed_flow"), True),
    ResidualSpec("e_feed_valve", "E feed flow - valve x 8354 kg/h", "kg/h",
                 ("e_feed",), ("e_feed_flow",), _valve_check("e_feed", "e_feed_flow"), True),
    ResidualSpec("a_c_feed_valve", "A and C feed flow - valve x 15.25 kscmh", "kscmh",
                 ("a_c_feed",), ("a_c_feed_flow",), _valve_check("a_c_feed", "a_c_feed_flow"), True),
    ResidualSpec("steam_valve", "Stripper steam flow - valve x (100 degC - stripper temperature) law", "kg/h",
                 ("stripper_steam_flow", "stripper_temperature"), ("stripper_steam_valve",), _steam, True),
    ResidualSpec("purge_valve", "Purge rate - valve x sqrt(separator pressure) / purge molar mass", "kscmh",
                 ("purge_rate", "separator_pressure") + _PURGE, ("purge_valve",), _purge, True),
    ResidualSpec("recycle_compressor", "Recycle flow - compressor curve less the recycle-valve bypass", "kscmh",
                 ("recycle_flow", "stripper_pressure", "separator_pressure") + _PURGE,
                 ("compressor_recycle_valve",), _recycle, True),
    ResidualSpec("compressor_work", "Compressor work - curve flow x head at the measured pressures", "kW",
                 ("compressor_work", "stripper_pressure", "separator_pressure", "separator_temperature") + _PURGE,
                 (), _compressor_work, True),
)

# Examined and rejected (docs/residuals.md): the separator's only measured liquid flow is
# its underflow; the inflow (condensate) is unmeasured, so this "residual" is an estimate
# of the condensate rate, which every production or composition change moves.
SEPARATOR_BALANCE = ResidualSpec(
    "separator_balance", "Separator liquid: dV/dt + underflow (= the unmeasured condensate)", "m3/h",
    ("separator_underflow", "separator_level"), (), _separator_balance, False)


# --- The monitor ---------------------------------------------------------------------------------
def trailing_statistics(r: np.ndarray, window: int, guard: int, min_count: int, exclude_flagged: np.ndarray,
                        sigma_floor: np.ndarray | float = 0.0, z: float = Z_FLAG
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Trailing mean, sigma and flags of each column of r (n, m), all (n, m).

    At sample t the statistics use the samples [t - guard - window, t - guard) that are
    finite and, in columns with ``exclude_flagged``, not flagged themselves; there sigma
    is their standard deviation over TRUNCATED_SD (a normal truncated at +-z), so that in
    steady noise it still estimates the untruncated sigma. With fewer than ``min_count``
    such samples the last valid statistics hold (NaN, never flagged, before the first).
    Flag: |r - mean| > z * max(sigma, sigma_floor). Flags at t depend only on flags
    before t - guard, so the series is computed in blocks of ``guard`` samples, each
    vectorized with cumulative sums.
    """
    r = np.asarray(r, dtype=float)
    n, m = r.shape
    excl = np.broadcast_to(np.asarray(exclude_flagged, dtype=bool), (m,))
    floor = np.broadcast_to(np.asarray(sigma_floor, dtype=float), (m,))
    factor = np.where(excl, _truncated_sd_factor(z), 1.0)
    mean = np.full((n, m), np.nan)
    sigma = np.full((n, m), np.nan)
    flag = np.zeros((n, m), dtype=bool)
    finite = np.isfinite(r)
    ref = np.array([np.median(r[finite[:, j], j]) if finite[:, j].any() else 0.0 for j in range(m)])
    x = np.where(finite, r - ref, 0.0)  # centred against cancellation in the sums of squares
    s1, s2, cnt = np.zeros((n + 1, m)), np.zeros((n + 1, m)), np.zeros((n + 1, m))
    last_mu, last_sd = np.full(m, np.nan), np.full(m, np.nan)
    block = max(guard, 1)
    for start in range(0, n, block):
        stop = min(start + block, n)
        hi = np.clip(np.arange(start, stop) - guard, 0, None)
        lo = np.clip(hi - window, 0, None)
        c, a, b = cnt[hi] - cnt[lo], s1[hi] - s1[lo], s2[hi] - s2[lo]
        valid = c >= max(min_count, 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            mu = np.where(valid, a / c, np.nan)
            sd = np.where(valid, np.sqrt(np.maximum(b - a * a / c, 0.0) / (c - 1)) / factor, np.nan)
        # hold the last valid statistics (forward fill, carried across blocks)
        mu, sd = np.vstack([last_mu, mu]), np.vstack([last_sd, sd])
        pos = np.maximum.accumulate(np.where(np.isfinite(mu), np.arange(mu.shape[0])[:, None], 0), axis=0)
        mu, sd = np.take_along_axis(mu, pos, 0)[1:], np.take_along_axis(sd, pos, 0)[1:]
        last_mu, last_sd = mu[-1], sd[-1]
        xb, ok = x[start:stop], finite[start:stop]
        with np.errstate(invalid="ignore"):
            fb = ok & np.isfinite(sd) & (np.abs(xb - mu) > z * np.maximum(sd, floor))
        keep = ok & ~(fb & excl)
        xk = np.where(keep, xb, 0.0)
        s1[start + 1:stop + 1] = s1[start] + np.cumsum(xk, axis=0)
        s2[start + 1:stop + 1] = s2[start] + np.cumsum(xk * xk, axis=0)
        cnt[start + 1:stop + 1] = cnt[start] + np.cumsum(keep, axis=0)
        mean[start:stop], sigma[start:stop], flag[start:stop] = mu + ref, sd, fb
    return mean, sigma, flag


@dataclass(frozen=True)
class ResidualFlag:
    """A residual flagged at one time, for the process-state summary."""

    name: str
    unit: str
    value: float
    mean: float
    sigma: float
    z: float  # (value - mean) / sigma
    flagged_for_h: float  # length of the current unbroken flag run


@dataclass(frozen=True)
class ResidualReport:
    """Residual series (n, m) with their trailing statistics and flags; columns follow ``names``."""

    names: tuple[str, ...]
    units: tuple[str, ...]
    time_h: np.ndarray
    values: np.ndarray
    mean: np.ndarray
    sigma: np.ndarray
    flagged: np.ndarray

    def column(self, name: str) -> int:
        return self.names.index(name)

    @property
    def monitored(self) -> np.ndarray:
        """(n, m): samples that have statistics (past the warm-up)."""
        return np.isfinite(self.sigma) & np.isfinite(self.values)

    def flag_rate(self, start_h: float = -np.inf, end_h: float = np.inf) -> dict[str, float]:
        """Fraction of monitored samples in [start_h, end_h) that are flagged, per residual."""
        sel = ((self.time_h >= start_h) & (self.time_h < end_h))[:, None] & self.monitored
        n = sel.sum(axis=0)
        hits = (self.flagged & sel).sum(axis=0)
        return {nm: float(h / c) if c else float("nan") for nm, h, c in zip(self.names, hits, n)}

    def flagged_for_h(self) -> np.ndarray:
        """(n, m): how long each residual has been flagged without a break, 0 where not flagged."""
        i = np.arange(self.time_h.size)[:, None]
        last_clear = np.maximum.accumulate(np.where(self.flagged, -1, i), axis=0)
        dt = float(self.time_h[1] - self.time_h[0]) if self.time_h.size > 1 else 0.0
        return np.where(self.flagged, (i - last_clear) * dt, 0.0)

    def flags_at(self, index: int = -1) -> tuple[ResidualFlag, ...]:
        """The residuals flagged at sample ``index`` (default: the latest), most deviant first."""
        if self.time_h.size == 0:
            return ()
        dur = self.flagged_for_h()[index]
        out = []
        for j in np.flatnonzero(self.flagged[index]):
            v, mu, sd = (float(a[index, j]) for a in (self.values, self.mean, self.sigma))
            out.append(ResidualFlag(self.names[j], self.units[j], v, mu, sd, (v - mu) / sd if sd > 0 else np.inf,
                                    float(dur[j])))
        return tuple(sorted(out, key=lambda f: -abs(f.z)))

    def latest(self) -> tuple[ResidualFlag, ...]:
        """The residuals flagged at the latest time."""
        return self.flags_at(-1)


@dataclass(frozen=True)
class ResidualMonitor:
    """Computes every residual of ``specs`` over a measured history and flags it (docs/residuals.md)."""

    specs: tuple[ResidualSpec, ...] = RESIDUALS
    window_h: float = WINDOW_H
    guard_h: float = GUARD_H
    min_baseline_h: float = MIN_BASELINE_H
    z: float = Z_FLAG

    def evaluate(self, time_h: np.ndarray, y: np.ndarray, xmv: np.ndarray) -> ResidualReport:
        """Residuals, statistics and flags over the recorded history (time_h (n,), y (n, 41), xmv (n, 12))."""
        h = History(np.asarray(time_h, dtype=float), np.asarray(y, dtype=float), np.asarray(xmv, dtype=float))
        n, m = h.time_h.size, len(self.specs)
        names, units = tuple(s.name for s in self.specs), tuple(s.unit for s in self.specs)
        if n < 2:
            nan = np.full((n, m), np.nan)
            return ResidualReport(names, units, h.time_h, nan, nan, nan, np.zeros((n, m), dtype=bool))
        values = np.stack([s.compute(h) for s in self.specs], axis=1)
        mean, sigma, flagged = trailing_statistics(
            values, h.samples(self.window_h), h.samples(self.guard_h), h.samples(self.min_baseline_h),
            np.array([s.exclude_flagged for s in self.specs]), np.array([s.sigma_floor for s in self.specs]), self.z)
        return ResidualReport(names, units, h.time_h, values, mean, sigma, flagged)

    def evaluate_record(self, record) -> ResidualReport:
        """Convenience for a closed-loop ``ScanRecord`` (steps, y, xmv per 1.8-s step)."""
        return self.evaluate(record.steps * STEP_H, record.y, record.xmv)
