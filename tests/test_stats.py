"""Paired statistics against published worked examples and edge cases."""

import math

import numpy as np
import pytest

from scenarios.stats import PairedTable, cluster_bootstrap, mcnemar_exact, newcombe_paired, wilson


def test_newcombe_square_and_add_published_example():
    """Fagerland, Lydersen and Laake, Statistical Analysis of Contingency Tables (2017),
    ch. 8, complete response before and after consolidation therapy (Cavo et al. 2012),
    table [[59, 6], [16, 80]]: estimate -0.0621, Newcombe square-and-add 95 % CI -0.1186
    to -0.0046."""
    delta, lo, hi = newcombe_paired(PairedTable(59, 6, 16, 80))
    assert (round(delta, 4), round(lo, 4), round(hi, 4)) == (-0.0621, -0.1186, -0.0046)


def test_the_papers_headline_numbers():
    """Paper: model 39/39 vs baseline 24/39, all 15 discordant: +0.385 [+0.22, +0.54],
    exact McNemar p = 6e-5; no discordant pairs with the reference: [-0.09, +0.09]."""
    delta, lo, hi = newcombe_paired(PairedTable(24, 15, 0, 0))
    assert (round(delta, 3), round(lo, 2), round(hi, 2)) == (0.385, 0.22, 0.54)
    assert f"{mcnemar_exact(15, 0):.0e}" == "6e-05"
    delta, lo, hi = newcombe_paired(PairedTable(39, 0, 0, 0))
    assert delta == 0 and (round(lo, 2), round(hi, 2)) == (-0.09, 0.09)


def test_mcnemar_exact_values():
    # b + c = 11, min 3: 2 (1 + 11 + 55 + 165) / 2^11
    assert mcnemar_exact(3, 8) == pytest.approx(464 / 2048)
    assert mcnemar_exact(8, 3) == mcnemar_exact(3, 8)
    assert mcnemar_exact(0, 0) == 1.0  # no discordant pairs
    assert mcnemar_exact(0, 1) == 1.0 and mcnemar_exact(1, 1) == 1.0
    assert mcnemar_exact(0, 5) == pytest.approx(2 / 32)
    assert mcnemar_exact(0, 20) == pytest.approx(2 / 2**20)  # all discordant one way


def test_wilson_limits():
    lo, hi = wilson(0, 10)
    assert lo == pytest.approx(0.0, abs=1e-15) and hi == pytest.approx(0.2775, abs=1e-4)
    assert wilson(10, 10)[1] == pytest.approx(1.0)


@pytest.mark.parametrize("table", [(1, 0, 0, 0), (0, 1, 0, 0), (0, 0, 1, 0), (0, 0, 0, 1), (0, 7, 0, 0), (0, 0, 7, 0)])
def test_newcombe_edge_cases(table):
    delta, lo, hi = newcombe_paired(PairedTable(*table))
    assert -1.0 <= lo <= delta <= hi <= 1.0 and all(map(math.isfinite, (delta, lo, hi)))


def test_all_discordant_gives_a_one_sided_interval():
    delta, lo, hi = newcombe_paired(PairedTable(0, 15, 0, 0))
    assert delta == 1.0 and hi == pytest.approx(1.0) and lo > 0.5


def test_cluster_bootstrap_is_seeded_and_covers_the_mean():
    rng = np.random.default_rng(0)
    diffs = {f"s{i}": list(rng.normal(1.0, 0.5, 3)) for i in range(13)}
    a = cluster_bootstrap(diffs, replicates=2000, seed=3)
    assert a == cluster_bootstrap(diffs, replicates=2000, seed=3)
    est, lo, hi = a
    assert lo < est < hi and lo < 1.0 < hi
    assert cluster_bootstrap({"s": [2.0, 2.0]}, replicates=100) == (2.0, 2.0, 2.0)
