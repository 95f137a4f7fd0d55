"""Measurement noise: the kernel's generator and draw order, as an exogenous sequence v_k.

The revised kernel draws its measurement noise in every output call (``tefunc``,
"Adding of Measurement Noise" and "Analyzer Outputs"): twelve uniforms per value
(``tesub6_``) for the 22 continuous measurements, then for the gas analyzer's 14 values
when a gas sample is due and for the product analyzer's 5 when a product sample is due;
MSFlag bit 0 adds draws for the extra measurements. None of this depends on the plant
state, except that a call whose interlock has fired skips the continuous draws. So the
noise of an episode is a function of the seed, the flags and the step only - the
``v_k`` of y(t_k) = h(x(t_k)) + v_k - and is generated here, a block of steps at a time,
outside the compiled step.

The generator (``tesub7_``) is g <- (g * 9228907) mod 2^32 in double arithmetic. From an
odd seed the first products exceed 2^53 and round, which makes g a multiple of 8 within
a few steps; from then on every product is exact (g * 9228907 / 8 < 2^53), so the
sequence is the exact integer recurrence and can be jumped ahead with 64-bit integers:
g_(i+j) = g_i * 9228907^j mod 2^32. The transient is stepped in double arithmetic as the
kernel does; ``tests/test_noise.py`` checks the whole stream against plain stepping.
"""

from __future__ import annotations

from dataclasses import dataclass

from functools import lru_cache

import casadi as ca
import numpy as np

from tep_casadi import constants as k
from tep_casadi.codegen import BufferedFunction, cached_function
from tep_casadi import rng, tags
from tep_casadi.msflag import MSFlag

_A = int(k.RNG_MULTIPLIER)
_MASK = (1 << 32) - 1
_UNIFORMS_PER_VALUE = 12
N_CONTINUOUS = len(tags.CONTINUOUS)
N_GAS = len(tags.GAS_ANALYZER)
N_PRODUCT = len(tags.PRODUCT_ANALYZER)
_EXTRA_CONTINUOUS = 8  # xmeasadd 1-8, MSFlag bit 0
_EXTRA_GAS = 24  # xmeasadd 9-32, drawn with the gas analyzer, MSFlag bit 0
_NOISE_BLOCK = 2000  # calls per compiled noise evaluation


class UniformStream:
    """The generator's draws u_i = g_i / 2^32 (i = 0, 1, ...), by index: a pure function
    of the seed, so any stretch can be produced without stepping through the rest."""

    def __init__(self, seed: float) -> None:
        if not (seed == int(seed) and 1 <= seed < 2**32):
            raise ValueError(f"noise seed {seed!r} must be an integer in 1..{2**32 - 1}")
        g = float(seed)
        transient = []
        while int(g) % 8:  # rounding regime: step as the kernel does
            g = rng.next_state(g)
            transient.append(g)
        self._transient = np.array(transient)
        self._g_exact = int(g)  # g_t, the last transient state (or the seed)

    @property
    def transient_length(self) -> int:
        return len(self._transient)

    def states_before(self, draw_index: np.ndarray) -> np.ndarray:
        """Generator state g_i before draw i, exactly (as doubles), for increasing
        indices i >= transient_length: g_i = g_t * A^(i - t) mod 2^32."""
        exps = np.asarray(draw_index, dtype=np.int64) - len(self._transient)
        if exps.size == 0:
            return np.empty(0)
        # g_i = g_(i-1) * A^(step) mod 2^32: a running product of per-step factors. In
        # uint64 it wraps modulo 2^64, a multiple of 2^32, so the low 32 bits are exact.
        steps, jump = np.unique(np.diff(exps), return_inverse=True)
        factors = np.empty(exps.size, dtype=np.uint64)
        factors[0] = (self._g_exact * pow(_A, int(exps[0]), 1 << 32)) & _MASK
        factors[1:] = np.array([pow(_A, int(d), 1 << 32) for d in steps], dtype=np.uint64)[jump]
        return (np.cumprod(factors, dtype=np.uint64) & np.uint64(_MASK)).astype(np.float64)

    def take(self, i0: int, n: int) -> np.ndarray:
        """Draws i0 .. i0 + n - 1, in [0, 1)."""
        out = np.empty(n)
        t = len(self._transient)
        head = max(0, min(n, t - i0))
        if head:
            out[:head] = self._transient[i0:i0 + head]
        rest = n - head
        if rest:
            # draw i is g_(i+1) = g_t * A^(i + 1 - t)
            powers = _powers(i0 + head - t + 1, rest)
            out[head:] = ((np.uint64(self._g_exact) * powers) & np.uint64(_MASK)).astype(np.float64)
        return out / k.RNG_MODULUS


def _powers(j0: int, n: int) -> np.ndarray:
    """9228907^j mod 2^32 for j = j0 .. j0 + n - 1, as uint64."""
    start = pow(_A, j0, 1 << 32)
    steps = np.full(n, _A, dtype=np.uint64)
    steps[0] = 1
    with np.errstate(over="ignore"):
        return (np.cumprod(steps, dtype=np.uint64) & np.uint64(_MASK)) * np.uint64(start) & np.uint64(_MASK)


@dataclass(frozen=True)
class NoiseBlock:
    """Noise for consecutive steps (rows): continuous values and the analyzers' noise,
    with the variants for a step whose interlock fired (no continuous draws)."""

    continuous: np.ndarray  # (n, 22)
    gas: np.ndarray  # (n, 14)
    gas_if_tripped: np.ndarray
    product: np.ndarray  # (n, 5)
    product_if_tripped: np.ndarray


def _gaussians(u: np.ndarray, start: np.ndarray, count: int, std: np.ndarray) -> np.ndarray:
    """tesub6_ for ``count`` values beginning at draw offsets ``start`` (one row each):
    twelve uniforms summed in the kernel's order, minus 6, times the amplitude."""
    draws = u[start[:, None] + np.arange(count * _UNIFORMS_PER_VALUE)[None, :]]
    draws = draws.reshape(start.size, count, _UNIFORMS_PER_VALUE)
    total = draws[:, :, 0].copy()
    for m in range(1, _UNIFORMS_PER_VALUE):
        total += draws[:, :, m]
    return (total - 6.0) * std[None, :]


def _exact_jump(g, power: int):
    """(g * power) mod 2^32 for integer-valued doubles g, power < 2^32, exactly: the
    product is split at 2^16 so that every partial product stays below 2^53."""
    hi, lo = divmod(power, 1 << 16)
    part = g * float(hi)
    part = part - 65536.0 * ca.floor(part / 65536.0)
    total = g * float(lo) + part * 65536.0
    return total - k.RNG_MODULUS * ca.floor(total / k.RNG_MODULUS)


@lru_cache(maxsize=None)
def _continuous_noise_function(n_values: int, n_steps: int) -> ca.Function:
    return cached_function(f"tep_noise_block{n_steps}", lambda: _noise_block(n_values, n_steps),
                           args=(n_values, n_steps))


def _noise_block(n_values: int, n_steps: int) -> ca.Function:
    """Compiled: the continuous measurements' noise of ``n_steps`` output calls, each
    from the generator state before its first draw. Value j starts from the state
    jumped 12 j draws ahead, then steps twelve times; the values are independent
    chains, which the compiler interleaves."""
    base = ca.SX.sym("base")
    std = ca.SX.sym("std", n_values)
    out = []
    for j in range(n_values):
        g = _exact_jump(base, pow(_A, _UNIFORMS_PER_VALUE * j, 1 << 32)) if j else base
        total = 0.0
        for _ in range(_UNIFORMS_PER_VALUE):
            x = g * k.RNG_MULTIPLIER  # exact: g is a multiple of 8
            g = x - k.RNG_MODULUS * ca.floor(x / k.RNG_MODULUS)
            total = total + g / k.RNG_MODULUS
        out.append((total - 6.0) * std[j])
    f = ca.Function("tep_noise_call", [base, std], [ca.vertcat(*out)], ["base", "std"], ["v"])
    return f.map(f"tep_noise_block{n_steps}", "serial", n_steps, [1], [])


class MeasurementNoise:
    """The noise of one episode: for any stretch of output calls, the noise they add.

    ``gas_due`` and ``product_due`` (analyzers.sample_schedule) fix how many draws each
    call makes; a call whose interlock fires makes fewer, but a tripped plant is never
    stepped again, so draw offsets always count untripped calls.
    """

    def __init__(self, seed: float, msflag: MSFlag, gas_due: np.ndarray, product_due: np.ndarray) -> None:
        self._stream = UniformStream(seed)
        extra = bool(msflag & MSFlag.ADDITIONAL_MEASUREMENTS)
        std = np.zeros(len(tags.XMEAS)) if msflag & MSFlag.NO_MEASUREMENT_NOISE else np.array(k.XMEAS_NOISE_STD)
        self._std_cont = std[[tags.XMEAS.index(n) for n in tags.CONTINUOUS]]
        self._std_gas = std[[tags.XMEAS.index(n) for n in tags.GAS_ANALYZER]]
        self._std_prod = std[[tags.XMEAS.index(n) for n in tags.PRODUCT_ANALYZER]]
        self._per_cont = _UNIFORMS_PER_VALUE * (N_CONTINUOUS + (_EXTRA_CONTINUOUS if extra else 0))
        self._per_gas = _UNIFORMS_PER_VALUE * (N_GAS + (_EXTRA_GAS if extra else 0))
        self._per_prod = _UNIFORMS_PER_VALUE * N_PRODUCT
        self._gas_due = gas_due.astype(np.int64)
        self._prod_due = product_due.astype(np.int64)
        counts = self._per_cont + self._per_gas * self._gas_due + self._per_prod * self._prod_due
        counts[0] = 0  # the output call at t = 0 draws nothing
        self._offset = np.concatenate([[0], np.cumsum(counts)])  # first draw of each call
        self._block_function = BufferedFunction(_continuous_noise_function(N_CONTINUOUS, _NOISE_BLOCK))

    def block(self, first_step: int, n: int) -> NoiseBlock:
        """Noise of the output calls at steps first_step .. first_step + n - 1 (>= 1)."""
        steps = np.arange(first_step, first_step + n)
        gas, prod = self._gas_due[steps] > 0, self._prod_due[steps] > 0
        # analyzer values (a few per block) and calls inside the generator's rounding
        # transient come from the exact stream; the rest from the compiled generator
        u_rows = np.flatnonzero(gas | prod | (self._offset[steps] < self._stream.transient_length))
        continuous = self._continuous(steps)
        block = NoiseBlock(
            continuous=continuous,
            gas=np.zeros((n, N_GAS)), gas_if_tripped=np.zeros((n, N_GAS)),
            product=np.zeros((n, N_PRODUCT)), product_if_tripped=np.zeros((n, N_PRODUCT)),
        )
        for r in u_rows:
            call = int(steps[r])
            start = int(self._offset[call])
            u = self._stream.take(start, int(self._offset[call + 1]) - start + self._per_gas + self._per_prod)
            zero = np.zeros(1, dtype=np.int64)
            if self._offset[call] < self._stream.transient_length:
                continuous[r] = _gaussians(u, zero, N_CONTINUOUS, self._std_cont)[0]
            gas_shift = self._per_gas * int(gas[r])
            if gas[r]:
                block.gas[r] = _gaussians(u, zero + self._per_cont, N_GAS, self._std_gas)[0]
                block.gas_if_tripped[r] = _gaussians(u, zero, N_GAS, self._std_gas)[0]
            if prod[r]:
                block.product[r] = _gaussians(u, zero + self._per_cont + gas_shift, N_PRODUCT, self._std_prod)[0]
                block.product_if_tripped[r] = _gaussians(u, zero + gas_shift, N_PRODUCT, self._std_prod)[0]
        return block

    def _continuous(self, steps: np.ndarray) -> np.ndarray:
        """Continuous-measurement noise of the given calls from the compiled generator
        (valid once the generator is past its rounding transient)."""
        bases = self._stream.states_before(self._offset[steps])
        out = np.empty((steps.size, N_CONTINUOUS))
        f = self._block_function
        for a in range(0, steps.size, _NOISE_BLOCK):
            b = min(a + _NOISE_BLOCK, steps.size)
            chunk = np.zeros(_NOISE_BLOCK)
            chunk[: b - a] = bases[a:b]
            out[a:b] = f(chunk[:, None], self._std_cont)[0][: b - a]
        return out
