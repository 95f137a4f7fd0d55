"""Exact derivatives of the plant: Jacobians of the right-hand side, outputs and RK4 step.

Built with CasADi's ``factory`` from the same functions the simulator runs, so the
linear models used by the EKF and the sensitivity tables are those of the simulated
plant, not an approximation of it. Signals keep their tag names (python-control style).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.disturbances import STEP_H
from tep_casadi.plant import build

VALVES = tags.VALVE_STATES


@lru_cache(maxsize=1)
def jacobian_functions() -> dict[str, ca.Function]:
    """CasADi Jacobian functions (named inputs/outputs) of the model's pieces."""
    f = build()
    return {
        "rhs": f.rhs.factory("tep_rhs_jac", ["x", "vcv", "w"], ["xdot", "jac:xdot:x", "jac:xdot:vcv", "jac:xdot:w"]),
        "outputs": f.outputs.factory("tep_outputs_jac", ["x", "w"], ["xmeas", "jac:xmeas:x", "jac:xmeas:w", "jac:true:x"]),
        "rk4": f.rk4.factory(
            "tep_rk4_jac", ["x", "vcv", "w0", "wh", "w1"], ["x_next", "jac:x_next:x", "jac:x_next:vcv"]
        ),
    }


@dataclass(frozen=True)
class Linearization:
    """x' = A dx + B du + E dw;  y = C dx + F dw, about (x, u, w); named signals."""

    x: np.ndarray
    u: np.ndarray
    w: np.ndarray
    xdot: np.ndarray
    y: np.ndarray
    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    C: np.ndarray
    F: np.ndarray
    state_names: tuple[str, ...] = tags.STATES.names
    input_names: tuple[str, ...] = tags.XMV.names
    disturbance_names: tuple[str, ...] = tags.DISTURBANCE_SIGNALS.names
    output_names: tuple[str, ...] = tags.XMEAS.names

    def to_statespace(self):
        """A python-control StateSpace with named states, inputs (XMVs) and outputs."""
        import control

        return control.ss(
            self.A, self.B, self.C, np.zeros((self.C.shape[0], self.B.shape[1])),
            states=list(self.state_names), inputs=list(self.input_names), outputs=list(self.output_names),
        )


def base_point() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Mode-1 base case: kernel initial state, its valve positions, nominal disturbances."""
    x = np.array(k.INITIAL_STATE)
    return x, x[VALVES].copy(), np.array(tags.DISTURBANCE_SIGNALS.base_vector())


def linearize(x: np.ndarray | None = None, u: np.ndarray | None = None, w: np.ndarray | None = None) -> Linearization:
    """Continuous-time linearization of the plant about (x, u, w) (default: base case)."""
    bx, bu, bw = base_point()
    x = bx if x is None else np.asarray(x, float)
    u = bu if u is None else np.asarray(u, float)
    w = bw if w is None else np.asarray(w, float)
    jac = jacobian_functions()
    xdot, A, B, E = (np.array(v) for v in jac["rhs"](x, u, w))
    y, C, F, _ = (np.array(v) for v in jac["outputs"](x, w))
    return Linearization(x=x, u=u, w=w, xdot=xdot.ravel(), y=y.ravel(), A=A, B=B, E=E, C=C, F=F)


def step_jacobian(x: np.ndarray, u: np.ndarray, w0: np.ndarray, wh: np.ndarray, w1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One RK4 step of ``STEP_H`` and its exact Jacobians: (x_next, dx/dx, dx/du)."""
    x_next, ax, au = (np.array(v) for v in jacobian_functions()["rk4"](x, u, w0, wh, w1))
    return x_next.ravel(), ax, au


__all__ = ["Linearization", "linearize", "step_jacobian", "jacobian_functions", "base_point", "STEP_H", "VALVES"]
