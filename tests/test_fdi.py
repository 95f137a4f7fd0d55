"""Fault detection and isolation (estimation.fdi, estimation.glr): the GLR's arithmetic
against its definitions, its signatures against what a faulted plant does to the filter's
innovations, and isolation, correction and release of each kind of fault on runs of the
closed loop. The isolation matrix over every tag is the slow tier's and the study's
(tests/test_fdi_matrix.py, docs/estimation.md "Fault isolation")."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimation import ekf as E
from estimation.fdi import FdiEstimator, FdiSettings
from estimation.glr import GlrBank, signatures
from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.disturbances import IdvSchedule
from tep_casadi.faults import Fault, FaultKind, FaultSchedule
from tep_casadi.regulatory.closed_loop import SCAN_H, ClosedLoopSimulator
from tep_casadi.regulatory.controller import BASELINE

NOISE = dict(zip(tags.XMEAS.names, k.XMEAS_NOISE_STD))


def _bank_case(seed: int = 1):
    rng = np.random.default_rng(seed)
    n, m, nu, window = 30, 5, 3, 12
    phi = np.eye(n) * 0.9 + rng.normal(size=(n, n)) * 0.01
    K = rng.normal(size=(n, m)) * 0.05
    H = rng.normal(size=(m, n)) * 0.3
    S = np.eye(m) * 2 + 0.1
    G = rng.normal(size=(n, nu)) * 0.3
    sig = signatures(phi, K, H, S, G, window, np.zeros((n, 0)), np.zeros(0, bool), np.zeros((m, 0)))
    bank = GlrBank(m, nu, 0, window)
    eps, u = rng.normal(size=(20, m)), np.cumsum(rng.normal(size=(20, nu)), axis=0)
    for i in range(20):
        bank.step(sig, eps[i], u[i])
    return sig, bank, eps, u, m


def test_the_stuck_valve_terms_are_the_sums_they_stand_for():
    """N, R, Br and Bs of every onset, from the running correlations and the Gram forms,
    against the direct sums over rho (the response to the commands' moves since onset)."""
    sig, bank, eps, u, m = _bank_case()
    step = sig.linear[:, :, 2 * m:]
    impulse = np.diff(np.concatenate([np.zeros((1,) + step.shape[1:]), step]), axis=0)
    nn, br, rr = bank._valve_terms(sig)
    k_now = eps.shape[0] - 1
    for j in range(step.shape[2]):
        for lag in range(sig.window):
            th = k_now - lag
            N = R = Br = Bs = 0.0
            for kp in range(th, k_now + 1):
                rho = sum(impulse[kp - i][:, j] * (u[i, j] - u[th, j]) for i in range(th, kp + 1))
                N += rho @ eps[kp]
                R += rho @ rho
                Br += step[kp - th][:, j] @ rho
                Bs += step[kp - th][:, j] @ eps[kp]
            assert np.allclose([N, R, Br, Bs], [nn[lag, j], rr[lag, j], br[lag, j], bank._d[lag, 2 * m + j]])


def test_a_replay_under_the_same_signatures_gives_the_running_sums():
    sig, bank, *_ = _bank_case(2)
    before = bank._d.copy()
    bank.replay(sig)
    assert np.allclose(before, bank._d, rtol=1e-12, atol=1e-12)


def test_the_bias_glr_of_a_pure_signature_is_its_energy():
    """Whitened innovations that are exactly b times a bias's step response from some onset:
    the best onset is that one, the fitted size is b and the statistic is b^2 times the
    signature's energy."""
    sig, _bank, _eps, _u, m = _bank_case(3)
    bank = GlrBank(m, 3, 0, sig.window)
    b, j, onset, scans = 2.5, 1, 4, 10
    for i in range(scans):
        eps = b * sig.linear[i - onset, :, j] if i >= onset else np.zeros(m)
        bank.step(sig, eps, np.zeros(3))
    best = bank.best(sig)[0]
    lag = scans - 1 - onset
    assert best.lag[j] == lag
    assert best.size[j] == pytest.approx(b, rel=1e-12)
    assert best.llr[j] == pytest.approx(b * b * sig.energy[lag, j], rel=1e-12)


def test_a_held_disturbance_signature_is_the_innovations_of_the_filter_it_enters():
    """A disturbance the filter does not estimate, held from onset, that enters the plant
    (``process``) and moves readings by itself (``direct``, raw units): its signature
    against the innovations of the filter's error recursion run scan by scan (gamma_l =
    H e_l + direct, e_(l+1) = Phi (e_l - K gamma_l) + process, e_0 = process), whitened
    once. Both parts count as they do in the plant, neither whitened twice."""
    rng = np.random.default_rng(5)
    n, m, nu, nw, window = 20, 6, 2, 3, 15
    phi = np.eye(n) * 0.85 + rng.normal(size=(n, n)) * 0.02
    K = rng.normal(size=(n, m)) * 0.05
    H = rng.normal(size=(m, n)) * 0.3
    S = np.diag(rng.uniform(0.01, 4.0, m))  # readings of very different noise, as the plant's
    G = rng.normal(size=(n, nu)) * 0.3
    process = rng.normal(size=(n, nw)) * 0.2
    direct = np.zeros((m, nw))
    direct[1, 0], direct[4, 2] = 9.0, -0.3  # two held disturbances that move a reading directly
    held = np.array([True, True, True])
    sig = signatures(phi, K, H, S, G, window, process, held, direct)
    Li = np.linalg.inv(np.linalg.cholesky(S))
    for j in range(nw):
        e, seen = process[:, j].copy(), []
        for _lag in range(window):
            gamma = H @ e + direct[:, j]
            seen.append(Li @ gamma)
            e = phi @ (e - K @ gamma) + process[:, j]
        assert np.allclose(sig.linear[:, :, 2 * m + nu + j], np.array(seen), rtol=1e-10, atol=1e-12), j


def _random_filter(rng, n, m, nu, nw):
    """A stable filter's matrices drawn at random (Phi, K, H, S, the input matrix and the
    disturbances' directions), for the bank's tests against the densities themselves."""
    phi = np.eye(n) * 0.85 + rng.normal(size=(n, n)) * 0.02
    K = rng.normal(size=(n, m)) * 0.05
    H = rng.normal(size=(m, n)) * 0.3
    S = np.diag(rng.uniform(0.01, 4.0, m))
    G = rng.normal(size=(n, nu)) * 0.3
    process = rng.normal(size=(n, nw)) * 0.2
    return phi, K, H, S, G, process


@pytest.mark.parametrize("scans", [7, 15, 23])  # fewer onsets than the window, as many, more
def test_the_walk_competitor_is_the_likelihood_of_the_innovations_under_that_walk(scans):
    """``GlrBank.walks`` against the Gaussian densities themselves: the whitened
    innovations of the last n scans, stacked, are N(0, I) under no fault and
    N(0, I + q A A^T) under a walk of q per scan on a channel (A's columns its step
    responses from each onset); twice the log ratio of the two densities, computed densely
    at every intensity of the grid and maximized (0 where no walk does better than none),
    is what the bank gives from its running correlations, with the walk's spread at that
    intensity. A channel given no walk is not a competitor."""
    from estimation.glr import WALK_GRID
    rng = np.random.default_rng(11)
    n, m, nu, nw, window = 20, 6, 2, 3, 15
    phi, K, H, S, G, process = _random_filter(rng, n, m, nu, nw)
    direct = np.zeros((m, nw))
    direct[2, 1] = 3.0
    q_max = np.array([0.7, 40.0, 0.0])
    sig = signatures(phi, K, H, S, G, window, process, np.array([True, True, False]), direct, walk_var=q_max)
    bank = GlrBank(m, nu, nw, window)
    seen = min(scans, window)
    # innovations with a walk of the first channel in them, faster than the fastest tested
    steps = rng.normal(size=scans) * np.sqrt(q_max[0]) * 3.0  # a step of the walk at every scan
    resp = sig.linear[:, :, 2 * m + nu]
    eps = rng.normal(size=(scans, m))
    for t in range(scans):
        eps[t] += sum(steps[a] * resp[t - a] for a in range(max(0, t - window + 1), t + 1))
    for i in range(scans):
        bank.step(sig, eps[i], np.zeros(nu))
    got = bank.walks(sig)
    r = eps[::-1][:seen].reshape(-1)  # newest first: the scan t ago at rows t*m .. t*m + m
    for j in range(nw):
        if q_max[j] == 0.0:
            assert got.llr[j] == -np.inf
            continue
        step = sig.linear[:, :, 2 * m + nu + j]  # (M, m) step response by lag
        A = np.zeros((seen * m, seen))
        for a in range(seen):  # onset a scans ago: the scan t <= a ago sees lag a - t
            for t in range(a + 1):
                A[t * m:(t + 1) * m, a] = step[a - t]
        dense = []
        for q in q_max[j] * WALK_GRID:
            cov = np.eye(seen * m) + q * A @ A.T
            sign, logdet = np.linalg.slogdet(cov)
            assert sign > 0
            dense.append(float(r @ r - r @ np.linalg.solve(cov, r) - logdet))
        k_best = int(np.argmax(dense))
        assert got.llr[j] == pytest.approx(max(dense[k_best], 0.0), rel=1e-9, abs=1e-9)
        if dense[k_best] > 0:
            assert got.size[j] == pytest.approx(np.sqrt(q_max[j] * WALK_GRID[k_best] * seen), rel=1e-12)
        assert got.lag[j] == seen - 1
    assert got.llr[0] > 10.0  # the walk that drives the innovations is found


@pytest.mark.parametrize("scans", [9, 15, 23])  # fewer onsets than the window, as many, more
def test_the_sticking_test_is_the_likelihood_of_the_innovations_under_the_valve_law(scans):
    """``GlrBank.sticking`` against the innovations' density itself: for each onset and
    band, the valve law run forward over the commands (it stands where the command of the
    scan before the onset put it and moves to a command only when that is more than the
    band away) gives the valve's deviation from its commands at each scan; the innovations
    then carry the response to that deviation (its lag-by-lag convolution with the valve's
    unit-input response), and twice the log ratio of N(that response, I) to N(0, I),
    computed densely and maximized over onsets and bands, is what the bank gives. A band no
    command crosses makes it the stuck-valve test, onset for onset."""
    rng = np.random.default_rng(5)
    n, m, nu, nw, window = 16, 5, 3, 2, 15
    phi, K, H, S, G, process = _random_filter(rng, n, m, nu, nw)
    sig = signatures(phi, K, H, S, G, window, process, np.array([True, False]), np.zeros((m, nw)))
    u = 50.0 + np.cumsum(rng.normal(size=(scans, nu)) * 1.5, axis=0)  # commands, oldest first
    bank = GlrBank(m, nu, nw, window)
    eps = rng.normal(size=(scans, m)) * 2.0
    for i in range(scans):
        bank.step(sig, eps[i], u[i])
    seen = min(scans, window)
    step = sig.linear[:, :, 2 * m:2 * m + nu]  # (M, m, nu): each valve's unit-step response
    impulse = np.concatenate([step[:1], np.diff(step, axis=0)])
    r = eps[::-1][:seen]  # newest first
    uc = u[::-1][:seen]  # the command a scans ago
    valves, bands = np.array([0, 2]), np.array([1.0, 2.5])
    got = bank.sticking(sig, valves, bands, np.arange(window))
    for col, v in enumerate(valves):
        dense = []
        for onset in range(seen):
            for band in bands:
                at = uc[min(onset + 1, seen - 1), v]
                dev = np.zeros(seen)
                for a in range(onset, -1, -1):
                    if abs(uc[a, v] - at) > band:
                        at = uc[a, v]
                    dev[a] = at - uc[a, v]
                # the scan t ago sees the deviation of the scan a ago (a >= t) at lag a - t
                mean = np.array([sum(dev[a] * impulse[a - t, :, v] for a in range(t, seen)) for t in range(seen)])
                dense.append((float(np.sum(r * r) - np.sum((r - mean) ** 2)), onset, band))
        top = max(dense)[0]
        assert got.llr[col] == pytest.approx(top, rel=1e-9, abs=1e-9)
        # the onset and band it names attain that maximum (onsets before the valve's first
        # jump leave the same deviations, so several may)
        at_got = [val for val, onset, band in dense if onset == got.lag[col] and band == got.size[col]]
        assert at_got[0] == pytest.approx(top, rel=1e-9, abs=1e-9)
    never = bank.sticking(sig, np.arange(nu), np.array([1e9]), np.arange(window))
    _bias, _drift, stuck, _ws, _wr = bank.best(sig)
    assert np.allclose(never.llr, stuck.llr, rtol=1e-9, atol=1e-9)
    assert np.array_equal(never.lag, stuck.lag)


@pytest.mark.parametrize("scans", [8, 15, 23])  # fewer onsets than the window, as many, more
def test_a_joint_change_is_the_least_squares_fit_of_its_channels_together(scans):
    """``GlrBank.joint`` against the regression it stands for: for each onset, the
    innovations since it, stacked, regressed on the step (or ramp) responses of every
    channel of the group from that onset at once; twice the log ratio of the fitted
    Gaussian to N(0, I) is the energy the fit explains, r^T A (A^T A)^-1 A^T r. Maximized
    over onsets it is what the bank gives, with the fitted sizes at that onset; for one
    channel it is that channel's own step or ramp test. Innovations made of a step of two
    channels at once give the joint step more than either channel alone."""
    rng = np.random.default_rng(23)
    n, m, nu, nw, window = 18, 6, 2, 4, 15
    phi, K, H, S, G, process = _random_filter(rng, n, m, nu, nw)
    groups = ((0, 2), (1,), (1, 2, 3))
    sig = signatures(phi, K, H, S, G, window, process, np.array([True, False, True, False]), np.zeros((m, nw)),
                     groups=groups)
    w0 = 2 * m + nu
    onset = min(scans, window) // 2  # scans ago
    size = np.array([4.0, -5.0])
    eps = rng.normal(size=(scans, m))
    for t in range(scans):  # t oldest first; the onset is the scan scans - 1 - onset
        lag = t - (scans - 1 - onset)
        if lag >= 0:
            eps[t] += sig.linear[lag, :, w0 + 0] * size[0] + sig.linear[lag, :, w0 + 2] * size[1]
    bank = GlrBank(m, nu, nw, window)
    for i in range(scans):
        bank.step(sig, eps[i], np.zeros(nu))
    got_step, got_ramp, got_sizes = bank.joint(sig)
    seen = min(scans, window)
    r_all = eps[::-1][:seen]  # newest first
    for shape, got in ((0, got_step), (1, got_ramp)):
        for gi, g in enumerate(groups):
            dense = []
            for a in range(seen):  # onset a scans ago: the scan t <= a ago sees lag a - t
                r = r_all[: a + 1].reshape(-1)
                A = np.stack([np.concatenate([sig.linear[a - t, :, w0 + shape * nw + c] for t in range(a + 1)])
                              for c in g], axis=1)
                theta = np.linalg.lstsq(A, r, rcond=None)[0]
                dense.append((float(r @ A @ theta), theta))
            best = int(np.argmax([d[0] for d in dense]))
            assert got.llr[gi] == pytest.approx(dense[best][0], rel=1e-8)
            assert got.lag[gi] == best
            assert np.allclose(got_sizes[shape, gi, : len(g)], dense[best][1], rtol=1e-6, atol=1e-9)
    # one channel alone is that channel's own test
    singles = bank.best(sig)
    assert got_step.llr[1] == pytest.approx(singles[3].llr[1], rel=1e-9)
    assert got_ramp.llr[1] == pytest.approx(singles[4].llr[1], rel=1e-9)
    # the two channels that moved together: the joint fit finds the onset and both sizes,
    # where either channel alone leaves what the other moved unexplained (the noise-free
    # signal's energy outside that channel's response, less the noise's share)
    a = onset
    cols = [np.concatenate([sig.linear[a - t, :, w0 + c] for t in range(a + 1)]) for c in (0, 2)]
    assert got_step.lag[0] == onset
    # within four standard errors of the least-squares fit (its covariance (A^T A)^-1)
    se = np.sqrt(np.diag(np.linalg.inv(np.stack(cols, axis=1).T @ np.stack(cols, axis=1))))
    assert np.all(np.abs(got_sizes[0, 0, :2] - size) < 4.0 * se)
    signal = cols[0] * size[0] + cols[1] * size[1]
    left = min(signal @ signal - (signal @ c) ** 2 / (c @ c) for c in cols)
    assert left > 20.0  # the case is one that tells them apart
    assert got_step.llr[0] - max(singles[3].llr[0], singles[3].llr[2]) > left / 2.0


@pytest.mark.parametrize("scans", [6, 15, 23])  # onsets younger than the fall, as many as the window, more
def test_a_pulses_fall_is_the_fit_of_the_kernels_fall_from_each_onset(scans):
    """``GlrBank.fall`` against its definition: the kernel's pulse falls to zero along a
    cubic in 0.1 h (``tep_casadi.disturbances.pulse_fall``); held at each scan's midpoint it
    is a run of steps of the channel, and the innovations from an onset carry their
    responses. The dense least-squares fit of that path from each onset, maximized over
    onsets, is what the bank gives, with the fitted height; innovations made of a fall are
    fitted by it better than by the channel's step or ramp."""
    from tep_casadi.disturbances import pulse_fall
    rng = np.random.default_rng(29)
    n, m, nu, nw, window = 18, 6, 2, 3, 15
    phi, K, H, S, G, process = _random_filter(rng, n, m, nu, nw)
    sig = signatures(phi, K, H, S, G, window, process, np.array([True, False, True]), np.zeros((m, nw)),
                     falls=(0, 2))
    w0 = 2 * m + nu
    # the path's value at each scan from onset, as the plant's held input (each scan's midpoint)
    path = pulse_fall((np.arange(window) + 0.5) * SCAN_H) - 1.0
    assert path[0] > -0.01 and np.all(path[10:] == -1.0) and np.all(np.diff(path) <= 0.0)
    impulse = np.concatenate([sig.linear[:1], np.diff(sig.linear, axis=0)])  # per-scan input responses
    onset = min(scans, window) - 3  # scans ago: the fall is under way (6) or over (15, 23)
    height = 20.0  # well above the noise: its onset is then not in doubt
    eps = rng.normal(size=(scans, m))
    for t in range(scans):  # the scan t (oldest first) is lag t - (scans - 1 - onset) after onset
        lag = t - (scans - 1 - onset)
        if lag >= 0:  # the fall's input at each scan b <= lag, through the response at lag - b
            eps[t] += height * sum(path[b] * impulse[lag - b, :, w0 + 2] for b in range(lag + 1))
    bank = GlrBank(m, nu, nw, window)
    for i in range(scans):
        bank.step(sig, eps[i], np.zeros(nu))
    got = bank.fall(sig)
    seen = min(scans, window)
    r_all = eps[::-1][:seen]
    for col, c in enumerate((0, 2)):
        dense = []
        for a in range(seen):
            r = r_all[: a + 1].reshape(-1)
            # the scan t ago is lag a - t after the onset a scans ago
            x = np.concatenate([sum(path[b] * impulse[a - t - b, :, w0 + c] for b in range(a - t + 1))
                                for t in range(a + 1)])
            dense.append(((r @ x) ** 2 / (x @ x), (r @ x) / (x @ x)))  # the path falls by 1: its size is the height
        best = int(np.argmax([d[0] for d in dense]))
        assert got.llr[col] == pytest.approx(dense[best][0], rel=1e-8)
        assert got.lag[col] == best
        assert got.size[col] == pytest.approx(dense[best][1], rel=1e-8)
    if scans < window:
        return  # a fall 4 scans in is not yet told from a step by this noise
    # a fall that is over: found at its onset, its height within four standard errors, and
    # better than the step or the ramp of its channel
    assert got.lag[1] == onset
    se = 1.0 / np.sqrt(sig.fall_energy[int(got.lag[1]), 1])
    assert abs(got.size[1] - height) < 4.0 * se
    singles = bank.best(sig)
    assert got.llr[1] > max(singles[3].llr[2], singles[4].llr[2])


def _run(faults=(), hours=3.0, seed=1, settings=None, idv=(), sims=None):
    sim = ClosedLoopSimulator(IdvSchedule(tuple(idv)), horizon_h=hours + 0.1, configuration=BASELINE,
                              noise_seed=float(seed), faults=FaultSchedule(tuple(faults)))
    rec = sim.run(int(round(hours / SCAN_H)))
    if sims is not None:
        sims.append(sim)
    fdi = FdiEstimator(settings)
    first = int(rec.steps[0]) - 1
    offs = np.arange(1, E.STEPS_PER_SCAN + 1)
    timeline = []
    for i in range(rec.steps.size // E.STEPS_PER_SCAN):
        start, rows = first + i * E.STEPS_PER_SCAN, slice(i * E.STEPS_PER_SCAN, (i + 1) * E.STEPS_PER_SCAN)
        g, p = offs[sim.plant.gas_due[start + offs]], offs[sim.plant.product_due[start + offs]]
        fdi.step(rec.xmv[rows][0], rec.y[rows][-1], int(g[0]) if g.size else None, int(p[0]) if p.size else None,
                 rec.diagnostics[i])
        timeline.append((fdi.time_h, fdi.isolated()))
    return fdi, timeline, rec


def _first(timeline, tag, kind):
    return next(((t, f) for t, iso in timeline for f in iso if f.tag == tag and f.kind is kind), (None, None))


def test_signatures_predict_what_a_bias_does_to_the_innovations():
    """The kernel of a 5-sigma reactor-level bias against the difference of the filter's
    innovations on a faulted and a fault-free run with the same noise: the filter's error
    dynamics are the fault's only way into the innovations (the loop's reaction is in the
    commands both the plant and the filter see)."""
    from estimation.fdi import _Config, _FaultAwareEKF

    innovations, sig = [], None
    for faults in ((), (Fault(FaultKind.SENSOR_BIAS, "reactor_level", 2.0, None, 5 * NOISE["reactor_level"]),)):
        sim = ClosedLoopSimulator(IdvSchedule(()), horizon_h=2.6, configuration=BASELINE, noise_seed=1.0,
                                  faults=FaultSchedule(faults))
        rec = sim.run(250)
        if sig is None:  # the signatures at the fault-free filter's linearization just before onset
            fdi = FdiEstimator()
            n = 200 * E.STEPS_PER_SCAN  # through the scan that ends at 2.0 h
            fdi.filter_record(rec.steps[:n], rec.y[:n], rec.xmv[:n], sim.plant.gas_due, sim.plant.product_due,
                              rec.diagnostics[:200])
            fdi._refresh()
            sig = fdi._sig
        ekf = _FaultAwareEKF(_Config(quiet_pace=FdiSettings().quiet_pace))  # the tests' filter, taking nothing in
        first, offs = int(rec.steps[0]) - 1, np.arange(1, 21)
        innov = []
        for i in range(250):
            start, rows = first + i * 20, slice(i * 20, (i + 1) * 20)
            g, p = offs[sim.plant.gas_due[start + offs]], offs[sim.plant.product_due[start + offs]]
            ekf.predict(rec.xmv[rows][0], int(g[0]) if g.size else None, int(p[0]) if p.size else None)
            ekf.update(rec.y[rows][-1], g.size > 0, p.size > 0)
            innov.append(sig.whiten(ekf.innovation))
        innovations.append(np.array(innov))
    clean, faulted = innovations
    j = tags.CONTINUOUS.index("reactor_level")
    onset = 200  # the first scan that starts at 2.0 h, whose reading first carries the bias
    seen = (faulted - clean)[onset:onset + 50]
    expected = sig.linear[:50, :, j] * 5 * NOISE["reactor_level"]  # the step response, lag by lag
    assert np.linalg.norm(seen - expected) <= 0.05 * np.linalg.norm(seen)


@pytest.mark.parametrize("kind, tag, magnitude", [
    (FaultKind.SENSOR_BIAS, "reactor_pressure", -300.0),  # a thousand noise sigmas: the gate, then the bias state
    (FaultKind.SENSOR_BIAS, "stripper_level", 5 * NOISE["stripper_level"]),
    (FaultKind.SENSOR_FREEZE, "separator_pressure", 0.0),
])
def test_a_transmitter_fault_is_isolated_with_its_onset_and_size(kind, tag, magnitude):
    onset = 1.5
    sims = []
    fdi, timeline, rec = _run((Fault(kind, tag, onset, None, magnitude),), hours=2.2, sims=sims)
    t, f = _first(timeline, tag, kind)
    assert t is not None and t - onset <= 0.1, f"isolated at {t}"
    assert abs(f.onset_h - onset) <= 0.03
    others = {(g.tag, g.kind) for _t, iso in timeline for g in iso} - {(tag, kind)}
    assert not others, f"also isolated: {others}"
    final = fdi.isolated()[0]
    if kind is FaultKind.SENSOR_FREEZE:  # the reading it showed at onset, exactly
        assert final.magnitude == sims[0].held_values[0]
    else:
        assert abs(final.magnitude - magnitude) <= 0.25 * abs(magnitude)


def test_a_stuck_valve_is_isolated_at_its_position():
    """The separator underflow valve is one the plant's valves can stick (tep_casadi.constants
    .STICKY_VALVES): until its command is more than the model's dead band from where it stuck,
    a valve sticking would not have moved either, so the two are one hypothesis to the data;
    from then on it is isolated within 0.5 h, at its position."""
    sims = []
    fdi, timeline, rec = _run((Fault(FaultKind.VALVE_STUCK, "separator_underflow", 1.5),), hours=2.5, sims=sims)
    t, f = _first(timeline, "separator_underflow", FaultKind.VALVE_STUCK)
    held = sims[0].held_values[0]  # the position the fault layer holds, in %
    cmd = rec.xmv[E.STEPS_PER_SCAN - 1::E.STEPS_PER_SCAN, tags.XMV.index("separator_underflow")]
    end_h = (np.arange(cmd.size) + 1) * SCAN_H
    apart = end_h[(end_h > 1.5) & (np.abs(cmd - held) > k.VALVE_STICTION_BAND)]
    assert apart.size, "the command never left the dead band: nothing to tell stuck from sticking"
    assert t is not None and t - max(1.5, float(apart[0])) <= 0.5
    assert abs(f.magnitude - held) <= 0.1


def test_the_corrected_estimate_reads_the_plant_not_the_transmitter():
    """A 300-kPa low reactor-pressure transmitter: after isolation the estimate's pressure
    is the true one (the model's output of the estimated state), and the bias state holds
    the offset."""
    fdi, _timeline, rec = _run((Fault(FaultKind.SENSOR_BIAS, "reactor_pressure", 1.0, None, -300.0),), hours=1.6)
    est = fdi.estimate()
    true = rec.true[-1, tags.TRUE_OUTPUTS.index("reactor_pressure_true")]
    y_model = E._outputs()(est.x, np.array([est.disturbances[s.signal] for s in E.ESTIMATED_DISTURBANCES]))[0][0]
    assert abs(y_model[tags.XMEAS.index("reactor_pressure")] - true) <= 3.0
    assert abs(est.sensor_bias["reactor_pressure"] + 300.0) <= 3.0
    assert fdi.restarts == 0


@pytest.mark.parametrize("kind, tag, magnitude", [
    (FaultKind.SENSOR_BIAS, "reactor_pressure", -200.0),
    (FaultKind.SENSOR_FREEZE, "stripper_level", 0.0),
    # (not the reactor's cooling water valve: at the quiet pace, stuck at the base case, its
    # evidence stays below the threshold; docs/results/isolation_matrix.md)
    (FaultKind.VALVE_STUCK, "condenser_cooling_water_flow", 0.0),
])
def test_an_instrument_that_recovers_is_released(kind, tag, magnitude):
    fdi, timeline, _rec = _run((Fault(kind, tag, 1.2, 1.8, magnitude),), hours=2.6)
    t, _f = _first(timeline, tag, kind)
    assert t is not None and t < 1.8
    held_after = [tt for tt, iso in timeline if tt > 1.8 and any(g.tag == tag for g in iso)]
    assert not held_after or max(held_after) <= 1.8 + 0.3, f"still held at {max(held_after)} h"
    assert not fdi.isolated()


def test_a_fault_free_run_isolates_nothing():
    _fdi, timeline, _rec = _run((), hours=4.0, seed=7)
    assert not [iso for _t, iso in timeline if iso]


def test_a_random_variation_faster_than_the_filters_walk_is_a_process_change_not_an_instrument_fault():
    """IDV 11 (the reactor coolant inlet temperature, random, at up to 16 degC per sqrt(h)
    where the filter walks it at 1): its innovations once looked like the cooling water
    valve stuck (isolated from 1.9 h, held for the rest of the run). The random variation's
    competitor and a process change judged against the instruments alone take them as what
    they are: the coolant channels that enter the reactor's energy balance through one term
    are taken in together, and no instrument is isolated."""
    from tep_casadi.disturbances import IdvEvent
    fdi, timeline, _rec = _run((), hours=6.0, seed=1, idv=[IdvEvent(11, 1.0, 1.0)])
    assert not [(t, iso) for t, iso in timeline if iso]
    taken = {c.signal for c in fdi.process_changes()}
    assert {"walk_reactor_coolant_inlet_temperature", "walk_reactor_coolant_valve_range"} <= taken


def test_a_sticking_valve_is_a_change_of_the_process_not_an_instrument_fault():
    """IDV 14 (the reactor cooling water valve sticking, the model's full dead band of 2 %,
    from 1 h): the valve moves only when its command is more than the band from where it
    stands, so the cooling water's flow is not the one the filter assumes and a bias on the
    coolant outlet temperature reading once took those innovations (held for the rest of a
    48-h run). The valve law's own hypothesis takes them: the valve is found sticking with
    that band from the onset, taken into the filter, and no instrument is isolated."""
    from tep_casadi.disturbances import IdvEvent
    # at the operator's full walk, where the onset was measured to the scan; at the quiet
    # pace (the default) the same band is found, its onset at 1.08 h
    fdi, timeline, _rec = _run((), hours=3.0, seed=1, settings=FdiSettings(quiet_pace=1.0),
                               idv=[IdvEvent(14, 1.0, 1.0)])
    assert not [(t, iso) for t, iso in timeline if iso]
    found = [c for c in fdi.process_changes() if c.shape == "sticking"]
    assert [(c.signal, c.size) for c in found] == [("reactor_cooling_water_flow", k.VALVE_STICTION_BAND)]
    assert abs(found[0].onset_scan * SCAN_H - 1.0) <= 0.05


@pytest.mark.parametrize("idv, hours", [(15, 3.0), pytest.param(18, 8.0, marks=pytest.mark.slow)])
def test_a_change_taken_in_from_the_windows_start_leaves_no_instrument_isolated(idv, hours):
    """A random variation's onset is the oldest the window holds, older than any checkpoint
    the history still keeps. The filter taking it in was once rebuilt at the current scan,
    with no measurement update behind it, so the signatures refreshed from it had a zero
    output Jacobian: for the next hour only a transmitter's bias or drift had a signature,
    and one was isolated (IDV 15: the condenser coolant outlet temperature, from 1.25 h;
    IDV 18: the stripper level, from 6.7 h; each held to the end of a 48-h run). Now the
    filter is run again from the oldest checkpoint the history holds, and nothing is."""
    from tep_casadi.disturbances import IdvEvent
    fdi, timeline, _rec = _run((), hours=hours, seed=1, idv=[IdvEvent(idv, 1.0, 1.0)])
    assert fdi.process_changes()  # something of the process was taken in
    assert not [(t, iso) for t, iso in timeline if iso]


def test_two_signals_one_process_drives_together_are_a_change_of_the_process():
    """IDV 13 drives both kinetics factors, each its own random spline. With the filter's
    quiet walk at a tenth, every competitor that moved one signal at a time fitted them
    worse than a drift of the separator temperature transmitter, which was isolated at
    3.3 h (seeds 2 and 3) and held. The joint competitor (both factors' ramps at once)
    takes them: both are taken in and no instrument is isolated."""
    from tep_casadi.disturbances import IdvEvent
    fdi, timeline, _rec = _run((), hours=4.0, seed=2, settings=FdiSettings(quiet_pace=0.1),
                               idv=[IdvEvent(13, 1.0, 1.0)])
    assert not [(t, iso) for t, iso in timeline if iso]
    taken = {c.signal for c in fdi.process_changes()}
    assert {"walk_kinetics_factor_1", "walk_kinetics_factor_2"} <= taken


def test_the_fall_that_ends_a_pulse_is_a_change_of_the_process():
    """IDV 20 drives the reactor effluent flow's pulses: a rise over hours, then a fall to
    zero in 0.1 h. With the filter's quiet walk at a tenth, the fall at 7.6 h fitted a bias
    of the reactor pressure transmitter better than the flow's step or ramp, and the bias
    was held from 7.68 h to the end of a 48-h run. The fall's own competitor takes it, and
    no instrument is isolated."""
    from tep_casadi.disturbances import IdvEvent
    fdi, timeline, _rec = _run((), hours=8.0, seed=1, settings=FdiSettings(quiet_pace=0.1),
                               idv=[IdvEvent(20, 1.0, 1.0)])
    assert not [(t, iso) for t, iso in timeline if iso]
    assert any(c.signal == "walk_reactor_effluent_flow" and c.shape == "fall" for c in fdi.process_changes())


def test_what_a_hypothesis_has_over_its_best_rival_is_its_energy_less_that_rivals_projection():
    """``signature_separability`` against its definition, hypothesis by hypothesis: the
    energy left after projecting out the rival it names, which is the one of all allowed
    rivals (another instrument's bias or drift, a process step or ramp; no stuck valve) that
    explains most. And the physics it must show: a flow transmitter under flow control has
    for its best rival its own supply (the feed valve's range, which moves that reading by
    itself)."""
    fdi, _timeline, _rec = _run((), hours=2.0, seed=1)
    sep, rivals = fdi.signature_separability()
    lin = fdi._sig.linear
    lag = 49  # 0.5 h
    s = lin[: lag + 1].reshape(-1, lin.shape[2])
    energy = np.einsum("ki,ki->i", s, s)
    who, code = fdi._who[: lin.shape[2]], fdi._kind_code[: lin.shape[2]]  # the walks are not linear signatures
    instruments = np.flatnonzero(code == 1)
    for i in instruments:
        allowed = np.flatnonzero((who != who[i]) & (code != 2))
        explained = (s[:, i] @ s[:, allowed]) ** 2 / energy[allowed]
        named = int(np.flatnonzero(allowed == rivals[lag, i])[0])  # some channels' ramps tie exactly
        assert explained[named] == pytest.approx(explained.max(), rel=1e-9)
        assert sep[lag, i] == pytest.approx(energy[i] - explained.max(), rel=1e-9, abs=1e-12)
        assert 0.0 <= sep[lag, i] <= energy[i] * (1 + 1e-12)
    for tag, supply in (("d_feed", "walk_d_feed_valve_range"), ("e_feed", "walk_e_feed_valve_range")):
        assert fdi._tag[rivals[lag, tags.CONTINUOUS.index(tag)]] == supply


def test_a_drifts_kind_separation_is_its_energy_less_the_best_later_step():
    """``kind_separation`` against its definition, onset by onset and horizon by horizon,
    on random signatures; and on a ramp seen directly in white noise, its continuous
    limit: the best step sits a third of the way in and leaves a ninth of the energy."""
    from estimation.glr import kind_separation

    rng = np.random.default_rng(3)
    M, m = 30, 4
    ramp, step = rng.normal(size=(M, m)), rng.normal(size=(M, m))
    left, onset = kind_separation(ramp, step)
    for L in range(M):
        shares = []
        for t0 in range(L + 1):
            a, b = ramp[t0:L + 1].ravel(), step[: L + 1 - t0].ravel()
            shares.append((a @ b) ** 2 / (b @ b))
        assert left[L] == pytest.approx(np.sum(ramp[: L + 1] ** 2) - max(shares), rel=1e-10, abs=1e-12)
        assert shares[onset[L]] == pytest.approx(max(shares), rel=1e-12)
    n = 300
    direct, unit = ((np.arange(n) + 1) / n)[:, None], np.ones((n, 1))
    left, onset = kind_separation(direct, unit)
    assert left[-1] / np.sum(direct ** 2) == pytest.approx(1 / 9, rel=1e-3)
    assert onset[-1] / n == pytest.approx(1 / 3, abs=2 / n)


def test_a_transmitters_kind_separability_is_its_own_drift_over_its_own_bias():
    """``FdiEstimator.kind_separability`` is ``kind_separation`` of each transmitter's drift
    against its own bias, from the filter's signatures; at most the drift's energy; and for
    a transmitter the filter reads directly (the recycle flow, whose drift nothing else
    explains: docs/results/detectability.md) near the direct reading's ninth."""
    from estimation.glr import kind_separation

    fdi, _timeline, _rec = _run((), hours=2.0, seed=1)
    sep = fdi.kind_separability()
    lin, m = fdi._sig.linear, len(tags.CONTINUOUS)
    energy = fdi.signature_energy()
    for j in (0, 5, 11):
        assert np.allclose(sep[:, j], kind_separation(lin[:, :, m + j], lin[:, :, j])[0], rtol=1e-12)
    assert np.all(sep <= energy[:, m:m + m] * (1 + 1e-12))
    j, lag = tags.CONTINUOUS.index("recycle_flow"), int(round(0.5 / SCAN_H)) - 1  # the 0.5 h horizon
    assert 0.5 / 9 < sep[lag, j] / energy[lag, m + j] < 2 / 9


@pytest.mark.parametrize("kwargs, message", [
    ({"false_alarm_per_scan": -0.1}, "false_alarm_per_scan"),
    ({"false_alarm_per_scan": 1.5}, "false_alarm_per_scan"),
    ({"threshold": -3.0}, "threshold"),
    ({"isolation_odds": 0.5}, "isolation_odds"),
    ({"confirm_scans": 0}, "confirm_scans"),
    ({"tags": ("reactor_pressure", "no_such_tag")}, "'no_such_tag' is not an XMEAS tag"),
    ({"tags": ("product_g",)}, "analyzer"),
    ({"valves": ("not_a_valve",)}, "not an XMV"),
    ({"window_h": 0.001}, "window_h"),
    ({"quiet_pace": 0.0}, "quiet_pace"),
    ({"quiet_pace": -0.1}, "quiet_pace"),
    ({"quiet_pace": 1.5}, "quiet_pace"),
])
def test_settings_out_of_range_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        FdiSettings(**kwargs)


def test_a_supervised_episode_holds_what_the_estimate_isolated():
    """scripted-fdi on the second suite's 320-kPa low pressure transmitter (M2, from 3 h):
    the isolation invokes the layer as an alarm does, the summary carries the finding, the
    shadow holds it (so its held projection sees the trip the plain estimate cannot), and the
    rule table compensates the loop through its set-point."""
    from scenarios.campaign import BENCHMARK_V2
    from scenarios.configs import config
    from scenarios.episode import supervised_run
    from scenarios.model import load_suite

    suite = load_suite(BENCHMARK_V2)
    _result, run = supervised_run(suite.scenario("M2"), suite.seeds[0], config("scripted-fdi"), horizon_h=5.0)
    after = [e for e in run.log if e["time_h"] > 3.0]
    first = after[0]
    assert first["trigger"] == "new_alarm" and first["time_h"] < 3.3  # invoked by the finding, not the clock
    health = first["summary"]["instrument_health"]
    assert [(h["tag"], h["kind"]) for h in health] == [("reactor_pressure", "bias")]
    assert abs(health[0]["magnitude"] + 320.0) <= 5.0 and abs(health[0]["since_h"] - 3.0) <= 0.02
    assert [f["tag"] for f in first["shadow"]["faults"]] == ["reactor_pressure"]
    proposal = json.loads(first["attempts"][0]["proposal"])
    assert proposal["diagnosis"] == "sensor_fault"
    assert proposal["action"] == {"kind": "setpoint", "setpoint": "reactor_pressure",
                                  "value": pytest.approx(2705.0 - 86.25, abs=0.01)}
