"""The revised kernel's structure parameter (MSFlag) as a model setting.

Bit meanings are from the header of ``temexd_mod.c`` ("Parameters (3)", parameter 3).
Output-selection bits 1-3 only choose which monitoring ports a Simulink block exposes;
this model always computes every output, so they are accepted and change nothing.

Default: bits 5, 6 and 7 (224). Bits 5 and 6 (96, the value the revision's authors
recommend) give the process disturbances a generator of their own and update them at
pre-determined times, so the disturbance realization does not depend on the solver,
the step or on how often measurements are taken; bit 7 lets an IDV channel carry a
magnitude in [0, 1] instead of on/off. Bit 0 (extra measurements) is off: the extra
values are available noise-free as true outputs, and leaving it off keeps the XMEAS
noise sequence that of the 41-measurement kernel.
"""

from __future__ import annotations

from enum import IntFlag


class MSFlag(IntFlag):
    ADDITIONAL_MEASUREMENTS = 0x1  # bit 0: extra measured values (and their noise draws)
    MONITOR_RANDOM = 0x2  # bit 1: output port for random-variation values
    MONITOR_PROCESS = 0x4  # bit 2: output port for reaction/analyzer monitors
    MONITOR_CONCENTRATIONS = 0x8  # bit 3: output port for unit concentrations
    NO_MEASUREMENT_NOISE = 0x10  # bit 4
    SEPARATE_GENERATORS = 0x20  # bit 5: own random state for process disturbances
    TIMED_DISTURBANCE_UPDATE = 0x40  # bit 6: recalculation sorted by pre-determined time
    SCALED_DISTURBANCES = 0x80  # bit 7: IDV magnitudes in [0, 1]
    ORIGINAL_STRUCTURE = 0x8000  # bit 15: revert to the 1998 program flow


DEFAULT_MSFLAG = MSFlag.SEPARATE_GENERATORS | MSFlag.TIMED_DISTURBANCE_UPDATE | MSFlag.SCALED_DISTURBANCES

_KNOWN = int(sum(MSFlag))
_REQUIRED = MSFlag.SEPARATE_GENERATORS


class MSFlagError(ValueError):
    """An MSFlag value this model cannot honour."""


def parse_msflag(value: int) -> MSFlag:
    """Validate an MSFlag integer, with one message naming what is wrong."""
    if value < 0 or value & ~_KNOWN:
        raise MSFlagError(f"msflag {value}: unknown bits {value & ~_KNOWN:#x}; known bits are 0-7 and 15")
    flag = MSFlag(value)
    if flag & MSFlag.ORIGINAL_STRUCTURE:
        raise MSFlagError(f"msflag {value}: bit 15 (original 1998 program flow) is not supported")
    if not flag & _REQUIRED:
        raise MSFlagError(
            f"msflag {value}: bit 5 (separate generators) is required; with one shared generator "
            "the disturbance realization would depend on how often measurements are taken"
        )
    return flag
