"""Generalized likelihood ratio tests for instrument and valve faults on the EKF's innovations.

The method is Willsky and Jones' GLR for abrupt changes in a Kalman filter's innovations
(A. S. Willsky and H. L. Jones, "A generalized likelihood ratio approach to the detection
and estimation of jumps in linear systems", IEEE Trans. Automatic Control 21(1), 108-112,
1976; M. Basseville and I. Nikiforov, *Detection of Abrupt Changes*, 1993, section 7.2):
a fault of known shape and unknown size entering at an unknown scan leaves a signature in
the filter's innovations that the filter's own gains determine, so the innovations are
matched against every signature at every candidate onset of a sliding window.

Signatures. With the filter's state error e = x - x_hat (before the update) and the
innovation gamma = H e + f + v, a measurement offset f on tag j and an input deviation
du on valve j propagate as

    gamma_l = H e_l + f_l,      e_(l+1) = Phi (e_l - K gamma_l) + Gamma du_(l+1),

for the scan transition Phi, the filter's gain K and the scan's input matrix Gamma, all
from the CasADi model's Jacobians at the filter's current estimate. A closed regulatory
loop does not enter: the plant and the filter see the same commands, so only the error
dynamics of the filter carry the fault. The impulse responses (a unit offset on one
scan, a unit input deviation on one scan) are computed for M lags with the matrices of
one scan held (the filter's gain and innovation covariance vary by well under 1 % from
scan to scan at an operating point; docs/estimation.md, "Fault isolation"), and
refreshed every ``refresh_scans`` scans and after every change of the filter.

* a bias of size b from onset theta: gamma_l = b * (step response at lag l);
* a drift of rate r per hour: gamma_l = r * SCAN_H * (ramp response at lag l);
* a valve stuck at c from theta: du_i = c - u_i (the command the filter uses), so
  gamma_l = a * (valve step response) - rho_l(theta), with a = c - u_theta free and
  rho_l the known response to the command's moves since onset.

Test. The innovations are whitened by the innovation covariance's Cholesky factor; for
each hypothesis and onset the log-likelihood ratio against no fault, maximized over the
size, is d^2 / C for the linear hypotheses (d the correlation of whitened innovations and
signature, C the signature's energy) and (B^2 / A) - 2 N - R for the stuck valve (the
known part subtracted). Accumulators are kept per lag and shifted each scan, so a scan
costs a few small contractions, independent of the filter's size.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from estimation.ekf import SCAN_H
from tep_casadi.disturbances import PULSE_FALL_H, pulse_fall


# The intensities a walk is tested at: its largest (the kernel's process less the filter's
# own walk) down to a millionth of it, three to a decade.
WALK_GRID = 10.0 ** (-np.arange(19) / 3.0)


@dataclass(frozen=True)
class Signatures:
    """Whitened innovation signatures of every hypothesis for lags 0..M-1 (M = window).

    ``linear``: the step responses of a unit bias (m columns), a unit drift per hour (m),
    a unit input deviation on each valve (nu), and a unit step and a unit ramp per hour of
    each process disturbance (nw each), lag by lag, arranged (M, m, 2m + nu + 2nw);
    ``energy``: their cumulative energy up to each lag; for each valve,
    G[a, b] = sum_(s <= min(a, b)) V_(a-s) . V_(b-s) over its step response V, what the
    stuck-valve test needs of a command that moved after onset: ``valve_gram_lower`` its
    strictly lower triangle (nu, M, M), ``valve_gram_diag`` its diagonal (M, nu)."""

    whitener: np.ndarray  # L^-1, L the lower Cholesky factor of the innovation covariance
    linear: np.ndarray
    linear_flat: np.ndarray  # the same, (m, M * (2m + nu + 2nw)): one product per scan
    energy: np.ndarray
    valve_gram_lower: np.ndarray
    valve_gram_diag: np.ndarray
    # each disturbance channel's walk beyond the filter's own, at most ``walk_var`` per
    # scan (0: none), and the Gram of its step responses from each pair of onsets (lag
    # coordinates, both triangles: G[a, b] = sum_(s <= min(a, b)) V_(a-s) . V_(b-s)) for
    # the channels with a walk to test, ``walk_live``, in that order along its last axis
    walk_var: np.ndarray  # (nw,)
    walk_live: np.ndarray  # (live,) channel indices
    walk_gram: np.ndarray  # (M, M, live)
    # the channels one kernel process drives together (``signatures``' ``groups``) and, for
    # each group, the cumulative Gram of its channels' step and ramp signatures lag by lag,
    # (2, M, k, k): what a step or a ramp of all of them at once, sizes free, needs
    groups: tuple[np.ndarray, ...]
    group_gram: tuple[np.ndarray, ...]
    # the channels that fall in pulses (``signatures``' ``falls``), the fall's path as steps
    # per scan from its onset (``fall_steps``), and each one's fall signature's cumulative
    # energy lag by lag, (M, falls)
    falls: np.ndarray
    fall_steps: np.ndarray
    fall_energy: np.ndarray

    @property
    def window(self) -> int:
        return self.linear.shape[0]

    def whiten(self, gamma: np.ndarray) -> np.ndarray:
        return self.whitener @ gamma


def _ramp(step: np.ndarray) -> np.ndarray:
    """The response to an input growing by SCAN_H per scan from zero at lag 0, from the
    response to a held unit input: the sum of the step responses of the lags before."""
    out = np.zeros_like(step)
    out[1:] = np.cumsum(step[:-1], axis=0) * SCAN_H
    return out


def signatures(phi: np.ndarray, K: np.ndarray, H: np.ndarray, S: np.ndarray, gamma_u: np.ndarray,
               window: int, process: np.ndarray, held: np.ndarray, direct: np.ndarray,
               walk_var: np.ndarray | None = None, groups: tuple[tuple[int, ...], ...] = (),
               falls: tuple[int, ...] = ()) -> Signatures:
    """The signatures of the filter (Phi, K, H, S), the scan's input matrix Gamma (n, nu)
    and the process disturbances' directions ``process`` (n, nw).

    The filter's error dynamics A = Phi (I - K H); a unit offset on tag j at lag 0 shows
    as e_j in that scan's innovation and enters the state error as -Phi K e_j; a unit input
    deviation over one scan enters as Gamma's column. A disturbance the filter does not
    estimate enters like an input, once per scan it lasts (``held`` True: its column is
    the scan's input matrix for it); one the filter estimates is a state, so a step is
    one jump of that state (its column is Phi's) and a ramp a jump every scan. ``direct``
    (m, nw): the readings' own dependence on each disturbance (a held one moves them like
    a set of sensor offsets as well as through the plant; unused for the estimated ones,
    whose effect on the readings is in H). ``walk_var`` (nw,): the variance per scan of
    each channel's walk beyond the filter's own, for ``GlrBank.walks`` (None: none).
    ``groups``: sets of channels that move together, for ``GlrBank.joint``; ``falls``: the
    channels whose kernel process ends each pulse by a fall of known shape, for
    ``GlrBank.fall``."""
    m, nu, nw = H.shape[0], gamma_u.shape[1], process.shape[1]
    # L^-1 once, by a triangular solve; then every whitening is one small product (the
    # factor of a 22 x 22 covariance is well conditioned)
    Li = np.linalg.inv(np.linalg.cholesky(S))
    phik = phi @ K
    A = phi - phik @ H
    inputs = np.hstack([gamma_u, process])
    # whitened from the left: lag l >= 1 sees L^-1 H A^(l-1) e_1, so the row block
    # R = L^-1 H A^(l-1) (m, n) is carried instead of the n columns of every hypothesis
    R = Li @ H
    w = np.empty((window, m, m + nu + nw))  # sensor offsets, valve inputs, disturbances
    w[0, :, :m] = Li
    w[0, :, m:] = R @ inputs
    e1 = np.hstack([-phik, A @ inputs])
    for lag in range(1, window):
        np.matmul(R, e1, out=w[lag])
        R = R @ A
    step = np.cumsum(w, axis=0)  # held inputs: bias (m), valves (nu), disturbances
    bias, valve = step[:, :, :m], step[:, :, m:m + nu]
    # a drift's offset at lag l is l * SCAN_H (zero at onset, as the fault layer's ramp)
    drift = _ramp(bias)
    held = np.asarray(held, bool)
    # the offsets a held disturbance puts on the readings, through the bias responses (which
    # are whitened already: the raw offsets go in, or the reading is whitened twice and a
    # feed valve's range, which moves its flow reading by itself, would barely move it)
    offsets = np.where(held, direct, 0.0)
    d_step = np.where(held, step[:, :, m + nu:] + bias @ offsets, w[:, :, m + nu:])
    d_ramp = _ramp(d_step)
    linear = np.concatenate([bias, drift, valve, d_step, d_ramp], axis=2)
    energy = np.cumsum((linear * linear).sum(axis=1), axis=0)
    vt = np.ascontiguousarray(valve.transpose(2, 0, 1))  # (nu, M, m)
    gram = _diagonal_sums(np.ascontiguousarray((vt @ vt.transpose(0, 2, 1)).transpose(1, 2, 0)))
    gram = np.ascontiguousarray(gram.transpose(2, 0, 1))  # (nu, M, M) for the bank's batched product
    diag = np.ascontiguousarray(np.diagonal(gram, axis1=1, axis2=2).T)
    walk_var = np.zeros(nw) if walk_var is None else np.asarray(walk_var, float)
    live = np.flatnonzero(walk_var > 0.0)
    groups = tuple(np.asarray(g, int) for g in groups)
    group_gram = tuple(np.cumsum(np.stack([np.einsum("lmi,lmj->lij", x[:, :, g], x[:, :, g]) for x in (d_step, d_ramp)]),
                                 axis=1) for g in groups)
    falls = np.asarray(falls, int)
    steps = fall_steps()
    fall = np.zeros((window, m, falls.size))
    for b, delta in enumerate(steps[:window]):  # the path's step at scan b after onset, from lag b on
        fall[b:] += delta * d_step[: window - b][:, :, falls]
    fall_energy = np.cumsum((fall * fall).sum(axis=1), axis=0)
    return Signatures(Li, np.ascontiguousarray(linear), np.ascontiguousarray(linear.transpose(1, 0, 2).reshape(m, -1)),
                      energy, gram * _strictly_lower(window), diag, walk_var, live, _walk_gram(d_step, live),
                      groups, group_gram, falls, steps, fall_energy)


@lru_cache(maxsize=1)
def _fall_steps() -> tuple[float, ...]:
    k = int(np.ceil(PULSE_FALL_H / SCAN_H - 1e-9)) + 1
    path = pulse_fall((np.arange(k) + 0.5) * SCAN_H) - 1.0  # each scan's mean, from its midpoint
    return tuple(np.diff(np.r_[0.0, path]))


def fall_steps() -> np.ndarray:
    """A pulse's fall of unit height as the input's steps per scan from the fall's onset
    (each scan holds the path at its midpoint): they sum to -1."""
    return np.array(_fall_steps())


def _diagonal_sums(p: np.ndarray) -> np.ndarray:
    """G[a, b] = sum_(s <= min(a, b)) P[a-s, b-s] in place, for a stack of products P laid
    out (M, M, channels): each row is the row before, shifted, plus its own, so every
    channel's recursion runs in one operation per lag on contiguous memory."""
    for a in range(1, p.shape[0]):  # G[a, b] = P[a, b] + G[a-1, b-1]
        p[a, 1:] += p[a - 1, :-1]
    return p


def _walk_gram(d_step: np.ndarray, live: np.ndarray) -> np.ndarray:
    """The Gram of each live channel's step responses (M, m, nw) from each pair of onsets,
    both triangles, laid out (M, M, live)."""
    window = d_step.shape[0]
    g = np.empty((window, window, live.size))
    for i, j in enumerate(live):
        v = d_step[:, :, j]
        g[:, :, i] = v @ v.T
    return _diagonal_sums(g)


@lru_cache(maxsize=4)
def _strictly_lower(window: int) -> np.ndarray:
    return np.tri(window, k=-1)


@dataclass(frozen=True)
class Best:
    """The best onset of one hypothesis: its log-likelihood ratio, lag (scans since the
    onset) and the fitted size (offset, rate per hour; for a stuck valve the known
    a = c - u_theta, c its position at onset)."""

    llr: np.ndarray  # (hypotheses,)
    lag: np.ndarray
    size: np.ndarray


class GlrBank:
    """Running GLR statistics of every hypothesis at every onset of the window.

    Index l of each accumulator is the onset l scans ago (l = 0: this scan). ``step``
    shifts the correlations of the innovations with the step responses by one scan and
    adds the new innovation's; the stuck valve's terms in the commands' moves since onset
    are quadratic forms in those moves (``Signatures.valve_gram``), evaluated afresh each
    scan. ``replay`` recomputes the correlations from the window's innovations under new
    signatures (a refresh), so that no statistic mixes two linearizations."""

    def __init__(self, m: int, nu: int, nw: int, window: int) -> None:
        self.m, self.nu, self.nw, self.window = m, nu, nw, window
        self.scans = 0  # scans seen since the bank was (re)started: no onset older than that
        # correlations: bias, drift, valve step, disturbance step, disturbance ramp
        self._d = np.zeros((window, 2 * m + nu + 2 * nw))
        self._u = np.zeros((window, nu))  # commands: u[l] of the scan l ago, the onset's own for onset l
        self._eps = np.zeros((window, m))  # whitened innovations, newest first
        self._e2 = np.zeros(window)  # the innovations' energy since each onset
        self._valve: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._walk_eig: tuple[Signatures, int, np.ndarray, np.ndarray] | None = None  # per signatures and onsets seen

    def reset(self) -> None:
        """Forget every onset (after the filter changed: earlier innovations belong to
        another filter)."""
        self.__init__(self.m, self.nu, self.nw, self.window)

    def step(self, sig: Signatures, eps: np.ndarray, u: np.ndarray) -> None:
        """One scan: ``eps`` the whitened innovation, ``u`` the command the filter used."""
        for acc in (self._d, self._u, self._eps, self._e2):
            acc[1:] = acc[:-1]
            acc[0] = 0.0
        self._u[0] = u
        self._eps[0] = eps
        self.scans = min(self.scans + 1, self.window)
        n = self.scans
        self._d[:n] += (eps @ sig.linear_flat).reshape(self.window, -1)[:n]
        self._e2[:n] += float(eps @ eps)
        self._valve = None

    def replay(self, sig: Signatures) -> None:
        """Recompute the correlations from the stored innovations under ``sig``: the onset
        l scans ago has seen eps[l - i] at lag i."""
        n = self.scans
        d = np.zeros_like(self._d)
        for i in range(n):
            d[i:n] += self._eps[: n - i] @ sig.linear[i]
        self._d = d
        self._valve = None

    def _valve_terms(self, sig: Signatures) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For every valve and onset l scans ago, with the command's moves after onset
        D_a = u_a - u_(a+1) (a < l): N = sum D_a Bs_a (the moves' response against the
        innovations), Br = sum G[l, a] D_a (against the step from onset) and
        R = sum_(a, b < l) D_a D_b G[a, b] (its energy)."""
        if self._valve is None:
            n, m = self.scans, self.m
            moves = np.zeros((n, self.nu))
            moves[: n - 1] = self._u[: n - 1] - self._u[1:n]
            # sum_(b < a) G[a, b] D_b, every valve in one batched product
            t = np.matmul(sig.valve_gram_lower[:, :n, :n], moves.T[:, :, None])[:, :, 0].T
            bs = self._d[:n, 2 * m:2 * m + self.nu]
            diag = sig.valve_gram_diag[:n]
            excl = lambda x: np.concatenate([np.zeros((1, self.nu)), np.cumsum(x, axis=0)[:-1]])  # noqa: E731
            self._valve = (excl(moves * bs), t, excl(moves * (diag * moves + 2.0 * t)))
        return self._valve

    def best(self, sig: Signatures) -> tuple[Best, Best, Best, Best, Best]:
        """The best onset of every bias, drift, stuck-valve, disturbance-step and
        disturbance-ramp hypothesis."""
        n, m, nu, nw = self.scans, self.m, self.nu, self.nw
        energy = np.maximum(sig.energy[:n], 1e-300)
        d = self._d[:n]
        llr = d * d / energy  # d^2 / C for the linear hypotheses
        nn, br, rr = self._valve_terms(sig)
        v = slice(2 * m, 2 * m + nu)
        # the valve stays where its last command put it: at the onset scan's start it is at
        # the command of the scan before (its lag is seconds), so a = u_(theta-1) - u_theta
        # is known and the hypothesis has no free size (a valve whose command never moves
        # leaves no evidence: stuck or not, it is where it is told to be)
        a = self.stuck_offset(n)
        llr[:, v] = 2.0 * (a * d[:, v] - nn) - (a * a * energy[:, v] - 2.0 * a * br + rr)
        lag = np.argmax(llr, axis=0)
        cols = np.arange(llr.shape[1])
        size = d[lag, cols] / energy[lag, cols]  # the fitted size at each best onset
        size[v] = a[lag[v], cols[v] - 2 * m]
        best = Best(llr[lag, cols], lag, size)
        w0 = 2 * m + nu
        cut = lambda lo, hi: Best(best.llr[lo:hi], best.lag[lo:hi], best.size[lo:hi])  # noqa: E731
        return cut(0, m), cut(m, 2 * m), cut(2 * m, w0), cut(w0, w0 + nw), cut(w0 + nw, w0 + 2 * nw)

    def walks(self, sig: Signatures) -> Best:
        """Each disturbance channel walking faster than the filter lets it, at an unknown
        intensity q up to ``walk_var`` per scan beyond the filter's own: twice the log of
        the window's likelihood ratio against no fault, maximized over q (as the GLR
        maximizes a bias over its size). A walk is a step of N(0, q) at every scan, so the
        whitened innovations r are N(0, I + q A A^T), A's columns the channel's step
        responses from each onset; with G = A^T A = U diag(lambda) U^T and c = U^T A^T r
        (A^T r: the step correlations the bank keeps), Woodbury's identity gives
        2 ln LR(q) = sum_i c_i^2 q / (1 + q lambda_i) - ln(1 + q lambda_i), zero at q = 0,
        evaluated over ``WALK_GRID`` intensities down from the largest. A random variation
        faster than the filter's walk leaves innovations that no single step or ramp
        explains and a fault's signature can mimic (a loop's valve that seems not to act
        while what it acts against moves as fast): this is their competitor. Its lag is the
        oldest onset seen (a walk runs over the whole window), its size the walk's spread
        over the window at the best q."""
        n, m, nu, nw = self.scans, self.m, self.nu, self.nw
        llr = np.full(nw, -np.inf)
        size = np.zeros(nw)
        if n == 0:
            return Best(llr, np.zeros(nw, int), size)
        live = sig.walk_live
        if self._walk_eig is None or self._walk_eig[0] is not sig or self._walk_eig[1] != n:
            lam, vec = np.linalg.eigh(sig.walk_gram[:n, :n].transpose(2, 0, 1))  # n onsets seen: G's leading block
            self._walk_eig = (sig, n, np.maximum(lam, 0.0), vec)
        _sig, _n, lam, vec = self._walk_eig
        w0 = 2 * m + nu
        b = self._d[:n, w0 + live].T  # (live, n): step correlations from each onset
        c2 = np.einsum("jab,ja->jb", vec, b) ** 2
        q = sig.walk_var[live][:, None] * WALK_GRID[None, :]  # (live, K)
        ql = q[:, :, None] * lam[:, None, :]  # (live, K, n)
        val = (c2[:, None, :] * q[:, :, None] / (1.0 + ql) - np.log1p(ql)).sum(axis=2)
        best = np.argmax(val, axis=1)
        top = val[np.arange(live.size), best]
        llr[live] = np.maximum(top, 0.0)
        size[live] = np.sqrt(np.where(top > 0.0, q[np.arange(live.size), best], 0.0) * n)
        return Best(llr, np.full(nw, n - 1), size)

    def joint(self, sig: Signatures) -> tuple[Best, Best, np.ndarray]:
        """A step and a ramp of every channel of each of ``sig.groups`` at once, sizes free
        (the channels one kernel process drives together, which no single channel's step or
        ramp fits, and a transmitter's fault can fit in part): the multivariate GLR,
        d^T C^-1 d with d the channels' correlations and C their signatures' Gram from the
        onset (Willsky and Jones, 1976, for a vector of unknown sizes). Returns the best
        onset of each group's step and ramp (size: the fitted sizes' norm) and the fitted
        sizes at those onsets, (2, groups, k) padded with zeros to the largest group."""
        n, m, nu, nw = self.scans, self.m, self.nu, self.nw
        ng = len(sig.groups)
        kmax = max((g.size for g in sig.groups), default=0)
        llr, lag = np.full((2, ng), -np.inf), np.zeros((2, ng), int)
        sizes = np.zeros((2, ng, kmax))
        if n == 0:
            return Best(llr[0], lag[0], np.zeros(ng)), Best(llr[1], lag[1], np.zeros(ng)), sizes
        w0 = 2 * m + nu
        for gi, (g, gram) in enumerate(zip(sig.groups, sig.group_gram)):
            for shape, base in enumerate((w0, w0 + nw)):
                d = self._d[:n, base + g]  # (n, k)
                c = gram[shape, :n]
                # a ridge of 1e-12 of the Gram's trace: two channels whose signatures are
                # parallel are one direction, not a singular system
                c = c + np.eye(g.size) * (1e-12 * np.trace(c, axis1=1, axis2=2)[:, None, None] + 1e-300)
                theta = np.linalg.solve(c, d[:, :, None])[:, :, 0]
                val = np.einsum("ak,ak->a", d, theta)
                best = int(np.argmax(val))
                llr[shape, gi], lag[shape, gi] = val[best], best
                sizes[shape, gi, : g.size] = theta[best]
        norm = np.linalg.norm(sizes, axis=2)
        return Best(llr[0], lag[0], norm[0]), Best(llr[1], lag[1], norm[1]), sizes

    def fall(self, sig: Signatures) -> Best:
        """Each of ``sig.falls`` ending a pulse from an unknown onset, by an unknown height,
        along its kernel process's fall (``tep_casadi.disturbances.pulse_fall``: down to 0
        in 0.1 h): the fall is a sum of steps delta_b from scan b after onset, so its
        correlation with the innovations from onset l is sum_b delta_b d_(l - b), d the
        step correlations the bank keeps, and its test is d^2 / C as for a step. A pulse's
        fall takes 10 scans; a step fits its end and a ramp its middle, and a transmitter's
        bias can fit it better than either. Size: the height that fell."""
        n, m, nu = self.scans, self.m, self.nu
        nf = sig.falls.size
        if n == 0 or nf == 0:
            return Best(np.full(nf, -np.inf), np.zeros(nf, int), np.zeros(nf))
        d = self._d[:n, 2 * m + nu + sig.falls]  # (n, falls): step correlations from each onset
        corr = np.zeros_like(d)
        for b, delta in enumerate(sig.fall_steps[:n]):
            corr[b:] += delta * d[: n - b]
        energy = np.maximum(sig.fall_energy[:n], 1e-300)
        llr = corr * corr / energy
        lag = np.argmax(llr, axis=0)
        cols = np.arange(nf)
        return Best(llr[lag, cols], lag, corr[lag, cols] / energy[lag, cols])

    def sticking(self, sig: Signatures, valves: np.ndarray, bands: np.ndarray, onsets: np.ndarray) -> Best:
        """Each of ``valves`` sticking from an unknown onset with a dead band of one of
        ``bands`` (%): from the onset it moves to its command only when the command is more
        than the band from where it stands (the plant's own valve law, tefunc), so its
        deviation from the command, delta_a, is known from the commands alone. With that
        deviation as steps Delta_b = delta_b - delta_(b+1) from each scan b, the innovations
        carry sum_b Delta_b V_b (V_b the valve's step response from b), and twice the log
        of the likelihood ratio against no fault is 2 sum_b Delta_b d_b - Delta^T G Delta
        (d_b the step correlations the bank keeps, G the valve's Gram). Maximized over the
        band and over ``onsets`` (scans ago; those not yet seen are left out, the oldest
        seen is added): lag the onset, size the band. A valve that sticks leaves a run of short holds and jumps that a single
        stuck position, a transmitter's bias or a step of the process each fit in part."""
        n, m = self.scans, self.m
        nv, nb = valves.size, bands.size
        llr = np.full(nv, -np.inf)
        if n == 0 or nv == 0:
            return Best(llr, np.zeros(nv, int), np.zeros(nv))
        onsets = np.unique(np.r_[onsets[onsets < n], n - 1]).astype(int)
        no = onsets.size
        u = self._u[:n][:, valves]  # (n, nv): u[a] the command a scans ago
        # where each valve stood before each onset: the command of the scan before (it
        # followed its commands until then); the oldest onset's predecessor is gone
        prev = u[np.minimum(onsets + 1, n - 1)]  # (no, nv)
        p = np.broadcast_to(prev[:, None, :], (no, nb, nv)).copy()
        band = bands[None, :, None]
        delta = np.zeros((n, no, nb, nv))
        for a in range(n - 1, -1, -1):  # oldest scan first: the valve's law runs forward in time
            on = (onsets >= a)[:, None, None]
            p = np.where(on & (np.abs(u[a] - p) > band), u[a], p)
            delta[a] = np.where(on, p - u[a], 0.0)
        steps = delta.copy()
        steps[:-1] -= delta[1:]  # Delta_b = delta_b - delta_(b+1): a step from scan b on
        steps = steps.reshape(n, no * nb, nv)
        d = self._d[:n, 2 * m + valves]  # (n, nv)
        lower = sig.valve_gram_lower[valves][:, :n, :n]
        gram = lower + lower.transpose(0, 2, 1)
        idx = np.arange(n)
        gram[:, idx, idx] = sig.valve_gram_diag[:n][:, valves].T
        st = steps.transpose(2, 1, 0)  # (nv, no * nb, n)
        quad = np.einsum("vkb,vkb->vk", st @ gram, st)
        val = 2.0 * np.einsum("vkb,bv->vk", st, d) - quad  # (nv, no * nb)
        best = np.argmax(val, axis=1)
        llr = val[np.arange(nv), best]
        return Best(llr, onsets[best // nb], bands[best % nb].astype(float))

    def freed(self, sig: Signatures, valve: int, held: float) -> tuple[float, int]:
        """A valve the filter holds at ``held`` has been following its command since some
        onset: the innovations then carry the response to (u_i - held), known entirely.
        Returns the best log-likelihood ratio against "still stuck" and its lag."""
        n = self.scans
        if n == 0:
            return 0.0, 0
        nn, br, rr = self._valve_terms(sig)
        col = 2 * self.m + valve
        a = self._u[:n, valve] - held  # u_theta - held at each onset
        llr = 2.0 * (nn[:, valve] + a * self._d[:n, col]) - (rr[:, valve] + 2.0 * a * br[:, valve]
                                                              + a * a * sig.energy[:n, col])
        lag = int(np.argmax(llr))
        return float(llr[lag]), lag

    def known_bias(self, sig: Signatures, tag: int, size: float) -> tuple[float, int]:
        """The best log-likelihood ratio, over onsets, of a bias of known ``size`` on
        measured tag ``tag`` against none (a recalibrated transmitter: the filter's bias
        state at ``size`` and the reading back to the truth is an offset of -size), and
        its lag."""
        n = self.scans
        if n == 0:
            return 0.0, 0
        llr = 2.0 * size * self._d[:n, tag] - size * size * sig.energy[:n, tag]
        lag = int(np.argmax(llr))
        return float(llr[lag]), lag

    def stuck_offset(self, n: int) -> np.ndarray:
        """For each onset l scans ago (l < n) and valve: the command of the scan before the
        onset minus the onset's own (zero for the oldest onset, whose predecessor is gone)."""
        a = np.zeros((n, self.nu))
        a[: n - 1] = self._u[1:n] - self._u[: n - 1]
        return a

    def energy_since(self, lag: int) -> float:
        """The whitened innovations' energy from the onset ``lag`` scans ago to now."""
        return float(self._e2[lag])

    def onset_command(self, lag: int) -> np.ndarray:
        """The commands at the onset ``lag`` scans ago."""
        return self._u[lag].copy()


def _pick(llr: np.ndarray, size: np.ndarray) -> Best:
    lag = np.argmax(llr, axis=0)
    cols = np.arange(llr.shape[1])
    return Best(llr[lag, cols], lag, size[lag, cols])


def kind_separation(ramp: np.ndarray, step: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What of a ramp's whitened signature (M, m) no step of the same input explains, with
    the step's onset at the ramp's or any scan after it, horizon by horizon: (M,) the
    ramp's energy over lags 0..L less the best such step's share, max over t0 in 0..L of
    <ramp[t0..L], step[0..L-t0]>^2 / |step[0..L-t0]|^2, and (M,) that t0. A drift of rate
    r then has the expected log-likelihood ratio r^2 times it over a bias of the same
    transmitter: how well its kind is known by then. A step placed a third of the way
    in fits a ramp seen directly with white noise but for a ninth of its energy (the
    continuous limit), so a drift's kind needs nine times the evidence its detection does.
    A step before the ramp's onset is no rival: the readings before it contradict it."""
    window = ramp.shape[0]
    prod = ramp.reshape(window, -1) @ step.reshape(window, -1).T  # [l, s] = ramp[l] . step[s]
    step_energy = np.maximum(np.cumsum(np.sum(step * step, axis=1)), 1e-300)
    best = np.zeros(window)
    onset = np.zeros(window, dtype=int)
    for t0 in range(window):
        cross = np.cumsum(np.diagonal(prod, offset=-t0))  # horizons L = t0 .. M-1
        share = cross * cross / step_energy[: window - t0]
        better = share > best[t0:]
        best[t0:][better] = share[better]
        onset[t0:][better] = t0
    energy = np.cumsum(np.sum(ramp * ramp, axis=1))
    return np.maximum(energy - best, 0.0), onset
