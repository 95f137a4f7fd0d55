"""The data-driven comparator (estimation/svi.py) against the algebra and the statistics of
its sources, on data whose correlation structure is known (a few latent factors and
independent noise, as PCA assumes): Jackson and Mudholkar's limit holds its confidence,
reconstruction along a variable's own direction removes a fault on it exactly (Dunia et
al. 1996, eq. for SPE_i), and a fault on one variable is isolated to that variable and
sized, whichever variable it is; a variable that never moved is never named."""

from __future__ import annotations

import numpy as np
import pytest

from estimation import svi

N_VAR = len(svi.VARIABLES)
HELD = (N_VAR - 1, N_VAR - 3)  # two commands that never move in the records (as held valves do)
FACTORS = 4


def _records(rng, n_records=3, samples=3000, loadings=None):
    """Consecutive samples of x = A t + e with slowly varying factors t (an AR(1) of the
    scan, as a closed loop's variables are), the held columns constant."""
    A = loadings if loadings is not None else rng.normal(size=(N_VAR, FACTORS))
    out = []
    for _ in range(n_records):
        t = np.zeros((samples, FACTORS))
        for i in range(1, samples):
            t[i] = 0.9 * t[i - 1] + np.sqrt(1 - 0.81) * rng.normal(size=FACTORS)
        x = t @ A.T + 0.3 * rng.normal(size=(samples, N_VAR)) + 10.0
        x[:, list(HELD)] = 42.0
        out.append(x)
    return out, A


@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(7)
    records, A = _records(rng)
    return svi.fit(records), A


def test_the_spe_limit_holds_its_confidence_on_fresh_fault_free_data(fitted):
    model, A = fitted
    fresh, _ = _records(np.random.default_rng(8), n_records=1, samples=20000, loadings=A)
    z = model.scaled(fresh[0])
    r = z @ model.residual_projector.T
    rate = float(np.mean(np.sum(r * r, axis=1) > model.spe_limit))
    assert 0.005 <= rate <= 0.02  # alpha = 0.01, the limit's own confidence
    assert model.loadings.shape[1] == FACTORS  # Qin and Dunia's criterion finds the factors
    assert not model.live[list(HELD)].any()


def test_reconstruction_removes_a_fault_along_its_own_direction_exactly(fitted):
    model, A = fitted
    x = _records(np.random.default_rng(9), n_records=1, samples=50, loadings=A)[0][0][-1]
    for i in (0, 5, 21, 22, 30):
        spe_i = []
        for a in (0.0, 3.0, -40.0):
            moved = x.copy()
            moved[i] += a * model.scale[i]
            mon = svi.SviMonitor(model)  # the first sample is not filtered: eta and SPE as they are
            mon.step(moved)
            spe_i.append(mon.eta[i] * mon.spe)
        assert np.allclose(spe_i, spe_i[0], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("variable", [0, 3, 9, 14, 21, 23, 28])
def test_a_bias_on_one_variable_is_isolated_to_it_and_sized(fitted, variable):
    model, A = fitted
    x = _records(np.random.default_rng(100 + variable), n_records=1, samples=600, loadings=A)[0][0]
    bias = 8.0 * model.scale[variable]
    x[300:, variable] += bias
    mon = svi.SviMonitor(model)
    findings = [mon.step(row) for row in x]
    assert all(f is None for f in findings[:300]), findings[299]
    found = findings[-1]
    assert found is not None and found.variable == svi.VARIABLES[variable]
    assert found.on_valve == (variable >= 22) and found.since_scan >= 300
    assert found.size == pytest.approx(bias, rel=0.25)


def test_a_variable_that_never_moved_is_never_named(fitted):
    model, A = fitted
    x = _records(np.random.default_rng(11), n_records=1, samples=400, loadings=A)[0][0]
    x[200:, HELD[0]] += 5.0  # a held command that now moves: outside the model, not a finding
    x[200:, 4] += 8.0 * model.scale[4]
    mon = svi.SviMonitor(model)
    for row in x:
        mon.step(row)
    assert mon.finding is not None and mon.finding.variable == svi.VARIABLES[4]
