"""Drive the reference C kernel shipped in tep-studio 0.2.0 the way our model is driven.

The harness calls the kernel's ``tefunc`` through tep-studio's ``NativeTEPKernel``:
RK4 stages at t_k, t_k + h/2 (twice) and t_(k+1) with the derivative call
(Callflag 2), then one output call (Callflag 1) at t_(k+1), which is the call order of a
fixed-step Simulink run of ``temexd_mod``. The revised kernel skips its process
calculation when called twice at the same time (``tlastcomp``), which under an RK4
driver would evaluate the third stage at the second stage's state; Simulink always
precedes a derivative call by an output call, so the harness clears ``tlastcomp``
before every derivative call (it is the struct's second-to-last double) to obtain the
kernel's true right-hand side. Inputs (XMV and IDV) are set before each step's first
stage, as the kernel reads them in ``mdlDerivatives``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tep_casadi import tags
from tep_casadi.disturbances import STEP_H, IdvSchedule, stage_times_h


@dataclass(frozen=True)
class KernelRun:
    steps: np.ndarray  # step index of each record (t = step * h)
    xmeas: np.ndarray
    states: np.ndarray
    monitors: np.ndarray  # xmeasmonitor
    disturbance_monitors: np.ndarray  # xmeasdist
    shutdown_code: float
    shutdown_step: int | None


class ReferenceKernel:
    def __init__(self, x0: np.ndarray, seed: float, msflag: int) -> None:
        from tep_studio.simulation.native import NativeTEPKernel, ffi, lib

        self._ffi, self._lib = ffi, lib
        self.kernel = NativeTEPKernel()
        self.kernel.reset(initial_state=np.asarray(x0, float), seed=float(seed), ms_flag=int(msflag))
        self._size = int(lib.tep_model_size())
        self._buf = ffi.new(f"char[{self._size}]")
        self._check_layout()

    def _tlastcomp_ptr(self):
        return self._ffi.cast("double *", self._buf + self._size - 16)

    def _check_layout(self) -> None:
        x = self.kernel.state
        self.kernel.set_inputs(x[tags.VALVE_STATES], np.zeros(len(tags.IDV)))
        self.kernel.derivatives(1e-7, x)  # before any disturbance renewal (t < 0.1 h)
        self._lib.tep_get_model_bytes(self.kernel._handle, self._buf)
        assert self._tlastcomp_ptr()[0] == 1e-7, "tep-studio model layout changed: tlastcomp not found"
        self._tlastcomp_ptr()[0] = -1.0
        self._lib.tep_set_model_bytes(self.kernel._handle, self._buf)

    def derivative(self, t: float, x: np.ndarray) -> np.ndarray:
        """The kernel's right-hand side at (t, x), computed afresh."""
        self._lib.tep_get_model_bytes(self.kernel._handle, self._buf)
        self._tlastcomp_ptr()[0] = -1.0
        self._lib.tep_set_model_bytes(self.kernel._handle, self._buf)
        return self.kernel.derivatives(t, x)

    def run(self, schedule: IdvSchedule, xmv: np.ndarray, n_steps: int, record_every: int) -> KernelRun:
        x = self.kernel.state.copy()
        idv = schedule.at_step(0)
        self.kernel.set_inputs(xmv, idv)
        out = self.kernel.outputs(0.0, x)
        rec = {"steps": [0], "xmeas": [out["measurements"].copy()], "states": [x.copy()],
               "monitors": [out["process_monitors"].copy()], "dist": [out["disturbance_monitors"].copy()]}
        h = STEP_H
        code, step_sd = 0.0, None
        for k in range(n_steps):
            self.kernel.set_inputs(xmv, schedule.at_step(k))
            t0, th, t1 = stage_times_h(k)
            k1 = self.derivative(t0, x)
            k2 = self.derivative(th, x + (0.5 * h) * k1)
            k3 = self.derivative(th, x + (0.5 * h) * k2)
            k4 = self.derivative(t1, x + h * k3)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            out = self.kernel.outputs(t1, x)
            code = self.kernel.shutdown_status()[0]  # the output call's interlock code (isd)
            if (k + 1) % record_every == 0 or code:
                rec["steps"].append(k + 1)
                rec["xmeas"].append(out["measurements"].copy())
                rec["states"].append(x.copy())
                rec["monitors"].append(out["process_monitors"].copy())
                rec["dist"].append(out["disturbance_monitors"].copy())
            if code:
                step_sd = k + 1
                break
        return KernelRun(
            steps=np.array(rec["steps"]), xmeas=np.array(rec["xmeas"]), states=np.array(rec["states"]),
            monitors=np.array(rec["monitors"]), disturbance_monitors=np.array(rec["dist"]),
            shutdown_code=code, shutdown_step=step_sd,
        )
