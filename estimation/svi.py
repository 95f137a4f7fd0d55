"""The data-driven comparator: PCA with reconstruction and the sensor validity index.

S. Dunia, S. J. Qin, T. F. Edgar and T. J. McAvoy, "Identification of faulty sensors using
principal component analysis", AIChE Journal 42(10), 2797-2812, 1996; the number of
components by the variance of the reconstruction error (S. J. Qin and R. Dunia,
"Determining the number of principal components for best reconstruction", J. Process
Control 10, 245-250, 2000); the SPE control limit of J. E. Jackson and G. S. Mudholkar,
"Control procedures for residuals associated with principal component analysis",
Technometrics 21(3), 341-349, 1979.

The model knows nothing of the plant's equations: it is fitted to fault-free records
(the 22 continuous XMEAS and the 12 XMV commands, scaled to unit variance). A sample x is
checked by its squared prediction error SPE = |C x|^2, C = I - P P' (P: the retained
loadings). Reconstructing variable i along its own direction removes the part of x that a
fault on i would explain, f_i = xi_i' C x / xi_i' C xi_i, and the sensor validity index
eta_i = SPE_i / SPE compares what is left with what there was: near 0 for the faulty
variable, near 1 for the others. Both are exponentially filtered, as Dunia et al. do, so
that a persistent fault stands out of the noise. A variable is isolated when the filtered
SPE has been above its limit for ``confirm_scans`` scans and its filtered index is the
smallest and below the index's own fault-free 0.1 % quantile.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import norm

from tep_casadi import tags

VARIABLES = tuple(tags.CONTINUOUS) + tuple(tags.XMV.names)
_CONT = np.array([tags.XMEAS.index(t) for t in tags.CONTINUOUS])


def sample(y: np.ndarray, xmv: np.ndarray) -> np.ndarray:
    """The model's variables at one scan: the continuous readings and the commands."""
    return np.concatenate([np.asarray(y)[..., _CONT], np.asarray(xmv)], axis=-1)


def _spe_limit(residual_eigenvalues: np.ndarray, alpha: float) -> float:
    """Jackson and Mudholkar's limit on SPE at confidence 1 - alpha."""
    th1, th2, th3 = (float(np.sum(residual_eigenvalues ** k)) for k in (1, 2, 3))
    h0 = 1.0 - 2.0 * th1 * th3 / (3.0 * th2 ** 2)
    c = norm.isf(alpha)
    return th1 * (c * np.sqrt(2.0 * th2 * h0 ** 2) / th1 + 1.0 + th2 * h0 * (h0 - 1.0) / th1 ** 2) ** (1.0 / h0)


@dataclass(frozen=True)
class PcaModel:
    """A fitted model: the scaling, the retained loadings, the SPE limit, and each
    variable's fault-free 0.1 % quantile of its filtered validity index."""

    mean: np.ndarray
    scale: np.ndarray
    loadings: np.ndarray  # (variables, components)
    spe_limit: float
    eta_limit: np.ndarray
    forgetting: float  # the exponential filter's weight on the past (Dunia et al.: 0.9-0.99)
    live: np.ndarray  # the variables in the model (those that moved in the training records)

    @property
    def residual_projector(self) -> np.ndarray:
        """I - P P' on the model's variables (zero rows and columns for the others)."""
        P = self.loadings
        return np.diag(self.live.astype(float)) - P @ P.T

    def scaled(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, float) - self.mean) / self.scale


def fit(records: list[np.ndarray], forgetting: float = 0.95, alpha: float = 0.01) -> PcaModel:
    """The model from fault-free records (each (samples, variables), consecutive scans).
    Variables that never move in them (held commands) carry no information: they stay out
    of the model (a loading of zero, never reconstructed). The number of components
    minimizes the total variance of the reconstruction error over the others (Qin and
    Dunia 2000): for each variable, u_i = xi' C R C xi / (xi' C xi)^2 with C the residual
    projector of l components and R the correlation matrix."""
    X = np.vstack(records)
    mean = X.mean(axis=0)
    sd = X.std(axis=0)
    live = sd > 1e-9 * np.maximum(np.abs(mean), 1.0)
    scale = np.where(live, sd, 1.0)
    Z = ((X - mean) / scale)[:, live]
    R = np.corrcoef(Z, rowvar=False)
    w, V = np.linalg.eigh(R)
    order = np.argsort(w)[::-1]
    w, V = w[order], V[:, order]
    n = R.shape[0]
    best, best_l = np.inf, 1
    for l in range(1, n):
        Ct = np.eye(n) - V[:, :l] @ V[:, :l].T
        c = np.diag(Ct)
        vre = float(np.sum(np.diag(Ct @ R @ Ct) / c ** 2))
        if vre < best:
            best, best_l = vre, l
    P = np.zeros((mean.size, best_l))
    P[live] = V[:, :best_l]
    base = PcaModel(mean, scale, P, _spe_limit(np.maximum(w[best_l:], 0.0), alpha), np.zeros(mean.size), forgetting,
                    live)
    # the filtered index's fault-free 0.1 % quantile, record by record
    etas = []
    for rec in records:
        mon = SviMonitor(base)
        for x in rec:
            mon.step(x)
            etas.append(mon.eta.copy())
    eta = np.array(etas[len(etas) // 20:])  # past the filters' start-up
    return PcaModel(mean, scale, P, base.spe_limit, np.quantile(eta, 0.001, axis=0), forgetting, live)


@dataclass(frozen=True)
class SviFinding:
    variable: str  # an XMEAS (continuous) or XMV name
    on_valve: bool
    since_scan: int
    size: float  # the reconstructed fault, in the variable's unit


class SviMonitor:
    """The model run scan by scan: filtered SPE and validity indices, and what it isolates."""

    def __init__(self, model: PcaModel, confirm_scans: int = 3) -> None:
        self.model = model
        self._C = model.residual_projector
        self._diag = np.diag(self._C)
        self._live = model.live & (self._diag > 1e-9)
        self.confirm_scans = confirm_scans
        self.scan = 0
        self.spe = 0.0  # filtered
        self.eta = np.ones(model.mean.size)
        self.fault = np.zeros(model.mean.size)  # filtered reconstruction, scaled units
        self._over = 0
        self._f_since = np.zeros(model.mean.size)  # the raw reconstructions summed since the SPE went over
        self.finding: SviFinding | None = None

    def step(self, x: np.ndarray) -> SviFinding | None:
        m = self.model
        z = m.scaled(x)
        r = self._C @ z
        spe = float(r @ r)
        f = np.where(self._live, r / np.where(self._live, self._diag, 1.0), 0.0)  # xi_i' C z / xi_i' C xi_i
        spe_i = spe - f * r  # |C (z - xi_i f_i)|^2 = SPE - f_i^2 c_ii = SPE - f_i r_i
        lam = m.forgetting
        first = self.scan == 0
        self.spe = spe if first else lam * self.spe + (1 - lam) * spe
        eta_now = np.where(self._live, spe_i / max(spe, 1e-300), 1.0)
        self.eta = eta_now if first else lam * self.eta + (1 - lam) * eta_now
        self.fault = f if first else lam * self.fault + (1 - lam) * f
        self.scan += 1
        self._over = self._over + 1 if self.spe > m.spe_limit else 0
        self._f_since = self._f_since + f if self._over else np.zeros_like(f)
        if self.finding is None and self._over >= self.confirm_scans and np.any(m.eta_limit > 0):
            i = int(np.argmin(np.where(self._live, self.eta, np.inf)))
            if self.eta[i] < m.eta_limit[i]:
                name = VARIABLES[i]
                # the size: the mean raw reconstruction since the SPE went over its limit (the
                # filtered one, started from zero before the fault, holds only 1 - lambda^k of it)
                self.finding = SviFinding(name, i >= len(tags.CONTINUOUS), self.scan - self._over,
                                          float(self._f_since[i] / self._over * m.scale[i]))
        return self.finding
