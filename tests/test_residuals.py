"""Consistency residuals (estimation/residuals.py): kernel identities, the 2-sigma monitor
on synthetic data, the base case's false-flag rate and the flags under IDV 6."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tep_casadi import constants as k
from tep_casadi import equations, tags
from tep_casadi.disturbances import STEP_H, IdvEvent, IdvSchedule
from tep_casadi.linearize import base_point
from tep_casadi.regulatory.closed_loop import ClosedLoopSimulator
from tep_casadi.regulatory.controller import REFERENCE

from estimation.residuals import (
    GUARD_H, KSCMH_PER_KG_H_D, KSCMH_PER_KG_H_E, RESIDUALS, History, ResidualMonitor, _boxcar,
    feed_full_scale, separator_volume_m3, stripper_volume_m3, trailing_statistics,
)

EXACT = tuple(s.name for s in RESIDUALS if s.exclude_flagged)  # the coupled-instrument relations
BASE_RATE_MAX = 0.10  # per residual, base case (measured 4.3-8.5 % over four seeds)
BASE_RATE_MEAN_MAX = 0.08  # mean over the residuals (measured 6.2-6.7 %)
SUSTAINED_H = 0.5  # no base-case flag run lasts this long (longest measured: 0.30 h, four seeds)
IDV6_ONSET_H = 2.0
IDV6_DETECT_H = 0.01  # the A-feed check must flag within this of the onset (measured: one step)


def _runs_h(f: np.ndarray) -> np.ndarray:
    """Lengths (h) of the runs of True in a boolean series."""
    d = np.diff(np.concatenate([[0], f.astype(int), [0]]))
    return (np.flatnonzero(d == -1) - np.flatnonzero(d == 1)) * STEP_H


def _closed_loop(schedule: IdvSchedule, seed: float = k.DEFAULT_SEED):
    sim = ClosedLoopSimulator(schedule, horizon_h=48.0, configuration=REFERENCE, noise_seed=seed)
    rec = sim.advance(4800)
    assert sim.state.trip_step is None
    return rec


@pytest.fixture(scope="module")
def base_report():
    rec = _closed_loop(IdvSchedule())
    t0 = time.perf_counter()
    rep = ResidualMonitor().evaluate_record(rec)
    return rep, time.perf_counter() - t0


@pytest.fixture(scope="module")
def idv6_report():
    return ResidualMonitor().evaluate_record(_closed_loop(IdvSchedule((IdvEvent(6, 1.0, IDV6_ONSET_H),))))


# --- Conversions and kernel identities ------------------------------------------------------
def test_conversions_follow_the_kernel():
    # full-scale flows of Downs and Vogel Table 3, recovered from vrng and the XMEAS formulas
    for xmv, xmeas in (("a_feed_flow", "a_feed"), ("d_feed_flow", "d_feed"), ("e_feed_flow", "e_feed"),
                       ("a_c_feed_flow", "a_c_feed")):
        assert feed_full_scale(xmv) == pytest.approx(tags.XMEAS[xmeas].range_high, rel=1e-3)
    # kg/h -> kscmh: 400 lb-mol/h of D (E) at full scale
    assert KSCMH_PER_KG_H_D * feed_full_scale("d_feed_flow") == pytest.approx(400 * k.KSCMH_PER_LBMOL_H, rel=1e-12)
    assert KSCMH_PER_KG_H_E * feed_full_scale("e_feed_flow") == pytest.approx(400 * k.KSCMH_PER_LBMOL_H, rel=1e-12)
    for v in (1.0, 4.5, 8.0):
        assert stripper_volume_m3(np.array(k.stripper_level_pct(v))) == pytest.approx(v, rel=1e-12)
        assert separator_volume_m3(np.array(k.separator_level_pct(v))) == pytest.approx(v, rel=1e-12)


@pytest.mark.parametrize("perturbed", [False, True])
def test_exact_relations_vanish_on_the_kernels_outputs(perturbed):
    """Noise-free kernel outputs at a state: the coupled-instrument residuals are round-off,
    and the header balance's offset is the stripped vapour F5 - F4."""
    x, u, w = base_point()
    if perturbed:
        rng = np.random.default_rng(7)
        x = x * (1 + 0.02 * rng.standard_normal(x.size))
        u = np.clip(u * (1 + 0.2 * rng.standard_normal(u.size)), 1.0, 99.0)
        x[tags.VALVE_STATES] = u
    eq = equations.evaluate(list(x), list(u), list(w))
    y = np.array([float(v) for v in eq.xmeas])
    n = 600
    h = History(np.arange(1, n + 1) * STEP_H, np.tile(y, (n, 1)), np.tile(u, (n, 1)))
    for spec in RESIDUALS:
        r = spec.compute(h)
        assert np.isnan(r[0]) and np.isfinite(r[-1]), spec.name
        if spec.exclude_flagged:
            assert abs(r[-1]) < 1e-9 * tags.XMEAS[spec.xmeas[0]].span, (spec.name, r[-1])
    # header: constant pressure in the record, so the residual is F5 - F4 - dn/dt (true);
    # 1e-6 because the kernel's single-precision feed compositions sum to 1 only within ~3e-8
    ftm = [float(v) for v in eq.internals["ftm"]]
    dndt = sum(float(eq.xdot[tags.STATES.index(f"header_holdup_{c}")]) for c in "abcdefgh")
    header = RESIDUALS[[s.name for s in RESIDUALS].index("feed_header")].compute(h)[-1]
    assert header == pytest.approx((ftm[4] - ftm[3] - dndt) * k.KSCMH_PER_LBMOL_H, rel=1e-6)


# --- The monitor on synthetic data ----------------------------------------------------------
def _synthetic(hours: float = 48.0, seed: int = 3) -> History:
    """Base-case XMEAS with the kernel's noise amplitudes, constant XMVs, the A feed consistent
    with its valve."""
    n = int(round(hours / STEP_H))
    rng = np.random.default_rng(seed)
    y = np.array(tags.XMEAS.base_vector()) + rng.standard_normal((n, len(tags.XMEAS))) * np.array(k.XMEAS_NOISE_STD)
    xmv = np.tile(tags.XMV.base_vector(), (n, 1))
    ia = tags.XMEAS.index("a_feed")
    consistent = feed_full_scale("a_feed_flow") / 100 * xmv[0, tags.XMV.index("a_feed_flow")]
    y[:, ia] += consistent - tags.XMEAS["a_feed"].base_value
    return History(np.arange(1, n + 1) * STEP_H, y, xmv)


def test_pure_noise_flags_at_the_two_sigma_rate():
    """White noise flags at the normal tail 4.55 %; the same noise after the 0.1-h boxcar
    somewhat more, because the 4-h window then holds only ~40 independent values."""
    rng = np.random.default_rng(0)
    white = rng.standard_normal((384000, 2))  # 192 h of 1.8-s samples
    smooth = np.stack([_boxcar(white[:, j], 200) for j in range(2)], axis=1)
    for x, lo, hi in ((white, 0.042, 0.050), (smooth, 0.045, 0.075)):
        for excl in (False, True):
            _, sd, f = trailing_statistics(x, 8000, 400, 2000, np.full(2, excl))
            ok = np.isfinite(sd)
            rate = (f & ok).sum(axis=0) / ok.sum(axis=0)
            assert np.all((rate > lo) & (rate < hi)), (excl, rate)
            if x is white:
                assert np.nanmedian(sd, axis=0) == pytest.approx(1.0, abs=0.02)


def test_a_step_in_one_instrument_is_flagged():
    """An A-feed meter reading 0.2 kscmh low from 10 h: the valve check flags at once and
    stays flagged; the header balance (adaptive baseline) flags the change and absorbs it;
    residuals not reading the A feed are unaffected."""
    h = _synthetic()
    y = h.y.copy()
    onset = 10.0
    y[h.time_h > onset, tags.XMEAS.index("a_feed")] -= 0.2
    rep = ResidualMonitor().evaluate(h.time_h, y, h.xmv)
    t = rep.time_h
    a, hdr = rep.column("a_feed_valve"), rep.column("feed_header")
    first = t[np.flatnonzero(rep.flagged[:, a] & (t > onset))[0]]
    assert first - onset < 0.01
    assert rep.flagged[t > onset + 0.01, a].all()
    # the step does not hide in its own statistics: sigma just before the guard expires is the pre-step one
    i0, i1 = np.searchsorted(t, onset), np.searchsorted(t, onset + GUARD_H - 0.01)
    assert rep.sigma[i1, hdr] < 1.5 * rep.sigma[i0, hdr]
    assert rep.flagged[(t > onset + 0.05) & (t < onset + 0.5), hdr].all()
    assert rep.flag_rate(onset + 2.0)["feed_header"] < BASE_RATE_MAX
    for name in ("d_feed_valve", "e_feed_valve", "a_c_feed_valve", "stripper_balance", "steam_valve"):
        assert rep.flag_rate(onset)[name] < BASE_RATE_MAX, name
    latest = {f.name: f for f in rep.latest()}
    a_flag = latest["a_feed_valve"]
    assert a_flag.z < -100 and a_flag.flagged_for_h == pytest.approx(48 - onset, abs=0.02)
    assert a_flag.value == pytest.approx(-0.2, rel=0.01)


def test_history_is_checked_and_short_histories_are_quiet():
    with pytest.raises(ValueError):
        History(np.arange(3.0), np.zeros((3, 40)), np.zeros((3, 12)))
    with pytest.raises(ValueError):
        History(np.array([0.0, 1.0, 3.0]), np.zeros((3, 41)), np.zeros((3, 12)))
    h = _synthetic(hours=0.5)
    rep = ResidualMonitor().evaluate(h.time_h, h.y, h.xmv)
    assert not rep.flagged.any() and rep.latest() == ()  # still in the warm-up
    one = ResidualMonitor().evaluate(h.time_h[:1], h.y[:1], h.xmv[:1])
    assert one.values.shape == (1, len(RESIDUALS)) and one.latest() == ()


# --- Closed loop: base case and IDV 6 ---------------------------------------------------------
def _print_rates(title: str, rep) -> dict[str, float]:
    rates = rep.flag_rate()
    longest = {n: float(_runs_h(rep.flagged[:, j]).max(initial=0.0)) for j, n in enumerate(rep.names)}
    print(f"\n{title}: monitored from {rep.time_h[rep.monitored.all(axis=1)][0]:.2f} h")
    for n in rep.names:
        print(f"  {n:20s} flagged {100 * rates[n]:5.2f} %  longest run {longest[n]:.3f} h")
    return rates


def test_base_case_false_flag_rate(base_report, capsys):
    rep, wall_s = base_report
    with capsys.disabled():
        rates = _print_rates("base case, reference controller, 48 h, default seed", rep)
        print(f"  mean {100 * np.mean(list(rates.values())):.2f} %; any residual flagged "
              f"{100 * rep.flagged[rep.monitored.all(axis=1)].any(axis=1).mean():.1f} % of samples; "
              f"monitor {wall_s:.2f} s for {rep.time_h.size} samples")
    assert all(r < BASE_RATE_MAX for r in rates.values()), rates
    assert np.mean(list(rates.values())) < BASE_RATE_MEAN_MAX
    assert all(_runs_h(rep.flagged[:, j]).max(initial=0.0) < SUSTAINED_H for j in range(len(rep.names)))
    assert wall_s < 5.0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1.0, 2.0, 3.0])
def test_base_case_false_flag_rate_other_seeds(seed, capsys):
    rep = ResidualMonitor().evaluate_record(_closed_loop(IdvSchedule(), seed))
    with capsys.disabled():
        rates = _print_rates(f"base case, seed {seed:g}", rep)
    assert all(r < BASE_RATE_MAX for r in rates.values()), rates
    assert all(_runs_h(rep.flagged[:, j]).max(initial=0.0) < SUSTAINED_H for j in range(len(rep.names)))


def test_idv6_flags_the_a_feed_check_persistently(idv6_report, capsys):
    rep = idv6_report
    t = rep.time_h
    after = t > IDV6_ONSET_H
    with capsys.disabled():
        print(f"\nIDV 6 (A feed loss) at {IDV6_ONSET_H:g} h, reference controller, default seed:")
        for j, n in enumerate(rep.names):
            hits = np.flatnonzero(rep.flagged[:, j] & after)
            first = f"{t[hits[0]] - IDV6_ONSET_H:.4f} h" if hits.size else "never"
            print(f"  {n:20s} first flag +{first}, flagged {100 * rep.flagged[after, j].mean():5.1f} % of "
                  f"[2, 48) h, longest run {_runs_h(rep.flagged[:, j] & after).max(initial=0.0):.2f} h")
        print("  flagged at 48 h:", [(f.name, round(f.value, 4), f.unit, round(f.z), f.flagged_for_h)
                                     for f in rep.latest()])
    a = rep.column("a_feed_valve")
    assert not rep.flagged[~after, a].any()
    assert t[np.flatnonzero(rep.flagged[:, a] & after)[0]] - IDV6_ONSET_H <= IDV6_DETECT_H
    assert rep.flagged[t > IDV6_ONSET_H + IDV6_DETECT_H, a].all()  # persistently, to 48 h
    assert rep.values[-1, a] == pytest.approx(-tags.XMEAS["a_feed"].base_value, abs=0.02)  # the lost flow
    assert [f.name for f in rep.latest()][0] == "a_feed_valve"
    # healthy instruments unaffected by the loss never show a sustained flag
    for name in ("d_feed_valve", "e_feed_valve", "a_c_feed_valve", "steam_valve", "recycle_compressor",
                 "compressor_work"):
        assert _runs_h(rep.flagged[:, rep.column(name)]).max(initial=0.0) < SUSTAINED_H, name
    assert "a_feed_valve" in EXACT  # persistent because its baseline leaves flagged samples out
