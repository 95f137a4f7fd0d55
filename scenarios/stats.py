"""Paired statistics of the benchmark (paper, Methods: "Statistics").

The experimental unit is the episode e = (scenario, seed). For binary endpoints:
exact (binomial) McNemar test on the discordant counts, and Newcombe's square-and-add
interval for the paired difference of proportions (Newcombe 1998, Stat. Med. 17:2635,
method 10: Wilson score limits of the two marginal proportions combined with the phi
correlation of the paired 2x2 table, corrected as Newcombe does - AD - BC reduced by N/2
when it exceeds N/2, 0 when between 0 and N/2 - and taken as 0 when a margin is empty). For
continuous endpoints: paired per-episode differences with a two-stage cluster bootstrap
(scenarios with replacement, then seeds within scenario), percentile interval.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

Z95 = 1.959963984540054  # standard normal 97.5 % quantile


def mcnemar_exact(b: int, c: int) -> float:
    """p = min{1, 2 sum_{i <= min(b, c)} C(b + c, i) / 2^(b + c)}; 1 with no discordant pairs."""
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1))
    return min(1.0, 2.0 * tail / 2.0**n)


def wilson(x: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for x successes in n."""
    if n == 0:
        return 0.0, 1.0
    p = x / n
    centre = p + z * z / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    denom = 1 + z * z / n
    return (centre - half) / denom, (centre + half) / denom


@dataclass(frozen=True)
class PairedTable:
    """Paired 2x2 table of successes: a both, b only A, c only B, d neither."""

    a: int
    b: int
    c: int
    d: int

    @property
    def n(self) -> int:
        return self.a + self.b + self.c + self.d

    @classmethod
    def from_pairs(cls, success_a: Sequence[bool], success_b: Sequence[bool]) -> "PairedTable":
        sa, sb = np.asarray(success_a, bool), np.asarray(success_b, bool)
        return cls(int(np.sum(sa & sb)), int(np.sum(sa & ~sb)), int(np.sum(~sa & sb)), int(np.sum(~sa & ~sb)))


def newcombe_paired(t: PairedTable, z: float = Z95) -> tuple[float, float, float]:
    """(delta, lower, upper) for delta = p_A - p_B = (b - c) / n (Newcombe's method 10)."""
    n = t.n
    if n == 0:
        raise ValueError("no pairs")
    p1, p2 = (t.a + t.b) / n, (t.a + t.c) / n
    l1, u1 = wilson(t.a + t.b, n, z)
    l2, u2 = wilson(t.a + t.c, n, z)
    margins = (t.a + t.b) * (t.c + t.d) * (t.a + t.c) * (t.b + t.d)
    # Newcombe's corrected phi: AD - BC shrunk by N/2 towards 0 when positive
    excess = t.a * t.d - t.b * t.c
    corrected = excess - n / 2 if excess > n / 2 else (excess if excess < 0 else 0.0)
    phi = 0.0 if margins == 0 else corrected / math.sqrt(margins)
    delta = p1 - p2
    lower = delta - math.sqrt(max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2))
    upper = delta + math.sqrt(max(0.0, (u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2))
    return delta, lower, upper


def cluster_bootstrap(differences: dict[str, Sequence[float]], replicates: int = 10_000, seed: int = 20260701,
                      level: float = 0.95) -> tuple[float, float, float]:
    """Mean paired difference and its two-stage cluster-bootstrap percentile interval.

    ``differences`` maps scenario id -> per-seed paired differences (NaN entries are
    dropped). Stage 1 resamples scenarios with replacement, stage 2 seeds within each.
    """
    groups = [np.asarray([v for v in vals if np.isfinite(v)], float) for vals in differences.values()]
    groups = [g for g in groups if g.size]
    if not groups:
        return float("nan"), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = np.empty(replicates)
    for r in range(replicates):
        picked = rng.integers(0, len(groups), len(groups))
        total, count = 0.0, 0
        for gi in picked:
            g = groups[gi]
            sample = g[rng.integers(0, g.size, g.size)]
            total += sample.sum()
            count += sample.size
        means[r] = total / count
    estimate = float(np.concatenate(groups).mean())
    lo, hi = np.quantile(means, [(1 - level) / 2, 1 - (1 - level) / 2])
    return estimate, float(lo), float(hi)
