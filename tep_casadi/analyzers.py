"""Sample instants of the kernel's two analyzers.

``tefunc`` ("Analyzer Outputs") samples the gas analyzers (reactor feed, purge) when the
output call's time reaches ``tgas`` and the product analyzer when it reaches ``tprod``,
then advances them by (float)0.1 h and 0.25 h; a sample is displayed one period later,
so the period is also the dead time. The clocks start at 0.1 h and 0.25 h. Because the
increments are single-precision constants added in double, gas samples fall on the
first step after each tenth of an hour (0.1005 h, 0.2005 h, ...), product samples on the
quarter hours themselves; both are reproduced here with the kernel's arithmetic.
"""

from __future__ import annotations

import numpy as np

from tep_casadi import constants as k
from tep_casadi.disturbances import STEP_H


def _due_steps(period_h: float, n_steps: int) -> np.ndarray:
    due = np.zeros(n_steps + 1, dtype=bool)
    t_sample = period_h  # teinit/tefunc at time 0: tgas = .1, tprod = .25
    while True:
        step = int(np.ceil(t_sample / STEP_H))
        while step * STEP_H < t_sample:
            step += 1
        while step > 0 and (step - 1) * STEP_H >= t_sample:
            step -= 1
        if step > n_steps:
            return due
        due[step] = True
        t_sample = t_sample + period_h


def sample_schedule(n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Boolean arrays over steps 0..n_steps: gas sample due, product sample due."""
    return _due_steps(k.GAS_ANALYZER_PERIOD_H, n_steps), _due_steps(k.PRODUCT_ANALYZER_PERIOD_H, n_steps)
