"""The measurement-noise generator: bit for bit the kernel's double-precision stepping."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tep_casadi import rng, tags
from tep_casadi.analyzers import sample_schedule
from tep_casadi.constants import XMEAS_NOISE_STD
from tep_casadi.msflag import DEFAULT_MSFLAG, MSFlag
from tep_casadi.noise import MeasurementNoise, UniformStream


def stepped(seed: float, n: int) -> np.ndarray:
    g, out = seed, []
    for _ in range(n):
        g = rng.next_state(g)
        out.append(g / 2.0**32)
    return np.array(out)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(1, 2**32 - 1), i0=st.integers(0, 50), n=st.integers(1, 3000))
def test_stream_equals_plain_stepping(seed, i0, n):
    ref = stepped(float(seed), i0 + n)
    assert np.array_equal(UniformStream(float(seed)).take(i0, n), ref[i0:])


def test_kernel_default_seed_rounds_before_it_settles():
    """From the kernel's default (odd) seed the first product exceeds 2^53 and rounds,
    so the double recurrence is not the integer one; the stream follows the double one."""
    g = 1431655765.0
    assert rng.next_state(g) != (int(g) * 9228907) % 2**32
    assert np.array_equal(UniformStream(g).take(0, 5), stepped(g, 5))


@pytest.mark.parametrize("bad", [0.0, -3.0, 1.5, 2.0**32])
def test_bad_seeds(bad):
    with pytest.raises(ValueError):
        UniformStream(bad)


def test_analyzer_schedule_matches_the_kernel_clock():
    gas, prod = sample_schedule(2000)
    assert np.flatnonzero(gas)[:3].tolist() == [201, 401, 601]  # (float)0.1 > 0.1: one step late
    assert np.flatnonzero(prod)[:3].tolist() == [500, 1000, 1500]


def test_blocks_are_random_access():
    gas, prod = sample_schedule(3000)
    a = MeasurementNoise(77.0, DEFAULT_MSFLAG, gas, prod)
    whole = a.block(1, 1200)
    part = a.block(601, 600)
    assert np.array_equal(whole.continuous[600:], part.continuous)
    assert np.array_equal(whole.gas[600:], part.gas)


def test_noise_off_keeps_the_draws():
    gas, prod = sample_schedule(3000)
    on = MeasurementNoise(77.0, DEFAULT_MSFLAG, gas, prod).block(1, 400)
    off = MeasurementNoise(77.0, DEFAULT_MSFLAG | MSFlag.NO_MEASUREMENT_NOISE, gas, prod).block(1, 400)
    assert np.all(off.continuous == 0.0) and np.any(on.continuous != 0.0)


def test_noise_amplitudes():
    gas, prod = sample_schedule(20000)
    v = MeasurementNoise(5.0, DEFAULT_MSFLAG, gas, prod).block(1, 20000).continuous
    std = np.array([XMEAS_NOISE_STD[tags.XMEAS.index(n)] for n in tags.CONTINUOUS])
    assert np.allclose(v.std(axis=0) / std, 1.0, atol=0.03)
    assert np.allclose(v.mean(axis=0) / std, 0.0, atol=0.03)


def test_generator_states_by_running_product_equal_direct_modular_powers():
    """``states_before`` jumps the generator by a running uint64 product (it wraps modulo
    2^64, a multiple of 2^32); each state must equal g_t * A^(i - t) mod 2^32 computed
    directly with Python's exact integers, for irregular index sets and several seeds."""
    from tep_casadi.noise import _A, UniformStream

    rng = np.random.default_rng(0)
    for seed in (1431655765.0, 1.0, 7.0, 4294967295.0, 123456789.0):
        stream = UniformStream(seed)
        t = stream.transient_length
        g_t = stream._g_exact
        for _ in range(5):
            idx = t + np.cumsum(rng.integers(0, 5000, size=int(rng.integers(1, 2000))))
            direct = [float((g_t * pow(_A, int(i) - t, 1 << 32)) % (1 << 32)) for i in idx]
            assert stream.states_before(idx).tolist() == direct
