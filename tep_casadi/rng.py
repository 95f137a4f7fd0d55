"""The kernel's random generator (tesub7_), reproduced bit for bit.

``g <- d_mod(g * 9228907, 2^32)`` in IEEE double arithmetic. From an odd seed (the
kernel's default is odd) the product exceeds 2^53 and rounds, so the first steps differ
from the exact integer recurrence; the port therefore repeats the double operations in
the kernel's order. ``d_mod`` (x - y * floor(x / y)) is exact here because y is a power
of two.
"""

from __future__ import annotations

import math

from tep_casadi.constants import RNG_MODULUS, RNG_MULTIPLIER

_INV_MODULUS = 1.0 / RNG_MODULUS  # exact: a power of two


def next_state(g: float) -> float:
    """One generator step on a Python float (used for the sparse disturbance events)."""
    x = g * RNG_MULTIPLIER
    return x - RNG_MODULUS * math.floor(x * _INV_MODULUS)


def uniform_signed(g: float) -> tuple[float, float]:
    """tesub7_ with i < 0: the next state and a draw in [-1, 1)."""
    g = next_state(g)
    return g, g * 2.0 / RNG_MODULUS - 1.0
