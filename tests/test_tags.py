"""The tag table is complete, consistent and the only index authority."""

import re
from pathlib import Path

import numpy as np

from tep_casadi import constants as k
from tep_casadi import tags

ROOT = Path(__file__).resolve().parents[1]


def test_group_sizes_and_symbols():
    assert len(tags.STATES) == 50 and len(tags.XMV) == 12 and len(tags.XMEAS) == 41 and len(tags.IDV) == 28
    assert tags.XMEAS.symbols == tuple(f"XMEAS({i})" for i in range(1, 42))
    assert tags.XMV.symbols == tuple(f"XMV({i})" for i in range(1, 13))
    assert tags.IDV.symbols == tuple(f"IDV({i})" for i in range(1, 29))
    assert tags.STATES.symbols == tuple(f"X({i})" for i in range(1, 51))


def test_names_are_snake_case_and_unique():
    for group in (tags.STATES, tags.XMV, tags.XMEAS, tags.IDV, tags.DISTURBANCE_SIGNALS, tags.TRUE_OUTPUTS):
        assert all(re.fullmatch(r"[a-z][a-z0-9_]*", n) for n in group.names), group.kind
        assert len(set(group.names)) == len(group)


def test_xmeas_ranges_contain_base_values_and_limits_are_outside_normal_range():
    for t in tags.XMEAS:
        assert t.range_low <= t.base_value <= t.range_high, t.name
        if t.hard_high is not None:
            assert t.hard_high > t.base_value
        if t.hard_low is not None:
            assert t.hard_low < t.base_value
    assert tags.XMEAS["reactor_pressure"].hard_high == k.TRIP_REACTOR_PRESSURE_KPA
    # the level interlocks act on volume; in indicated level they lie outside 0-100 %
    assert tags.XMEAS["reactor_level"].hard_low < 0 < 100 < tags.XMEAS["reactor_level"].hard_high


def test_true_output_interlock_limits():
    t = tags.TRUE_OUTPUTS
    assert (t["reactor_liquid_volume"].hard_low, t["reactor_liquid_volume"].hard_high) == k.TRIP_REACTOR_VOLUME_M3
    assert (t["separator_liquid_volume"].hard_low, t["separator_liquid_volume"].hard_high) == k.TRIP_SEPARATOR_VOLUME_M3
    assert (t["stripper_liquid_volume"].hard_low, t["stripper_liquid_volume"].hard_high) == k.TRIP_STRIPPER_VOLUME_M3


def test_analyzers_partition_the_compositions():
    assert len(tags.GAS_ANALYZER) == 14 and len(tags.PRODUCT_ANALYZER) == 5 and len(tags.CONTINUOUS) == 22
    assert set(tags.ANALYZED) | set(tags.CONTINUOUS) == set(tags.XMEAS.names)


def test_valve_states_follow_xmv_order():
    names = tags.STATES.names[tags.VALVE_STATES]
    assert names == tuple(f"valve_{n}" for n in tags.XMV.names)
    assert np.allclose(np.array(k.INITIAL_STATE)[tags.VALVE_STATES], tags.XMV.base_vector(), atol=6e-3)


def test_no_module_outside_the_kernel_port_indexes_state_vectors_by_number():
    """Numeric slices of plant vectors belong in tags.py (or the kernel-array port)."""
    allowed = {"tags.py", "equations.py", "constants.py"}
    pattern = re.compile(r"\b(x|x0|state|y|xmeas|xmv)\[\s*\d+\s*(:\s*\d+\s*)?\]")
    for path in (ROOT / "tep_casadi").glob("*.py"):
        if path.name in allowed:
            continue
        hits = [line for line in path.read_text().splitlines() if pattern.search(line)]
        assert not hits, f"{path.name}: {hits}"
