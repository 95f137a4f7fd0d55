"""The EKF's arithmetic without the generic 97 x 97 algebra (docs/estimation.md, "Speed"): the same filter
as ``estimation.ekf.ReferenceEKF`` (filterpy), computed with its structure.

* **One-step Jacobian** by the chain rule through the four RK4 stages: one compiled call
  gives the right-hand side's Jacobians at the stage points, BLAS composes them
  (dk_i = F_i + c_i A_i dk_(i-1), J1 = [I 0] + h/6 (dk_1 + 2 dk_2 + 2 dk_3 + dk_4)). The
  same derivative as CasADi's Jacobian of the whole step, a different rounding; that
  Jacobian's generated code (350,000 instructions) took 0.32 ms, as much as the target
  for the whole filter step.
* **Scan transition** J1^20 by repeated squaring, as before, on the 50 rows that are not
  identity ([[X, Y], [0, I]]^2 = [[X^2, XY + Y], [0, I]]); the powers at the analyzer
  offsets are products of the squares already formed.
* **phi P phi'**: phi is identity except the 50 plant-state rows (the power above, on the
  59 [x, d] columns), the pending rows of a sampled analyzer (its output Jacobian times
  the power at the sample offset) and that analyzer's shown rows (copies of the pending
  ones), so phi P phi' is formed as two thin products and row/column copies.
* **Update**: filterpy's Joseph form (filterpy ``ExtendedKalmanFilter.update``; Simon 2006,
  *Optimal State Estimation*, eq. 5.19), K = P H' (H P H' + R)^-1, x += K (z - h),
  P = (I - KH) P (I - KH)' + K R K', with the products distributed over I - KH so that
  only the m = 22..41 measurement columns are multiplied:
  (I - KH) P = P - K (HP) and [(I - KH) P](I - KH)' + K R K' = Q - (Q H' - K R) K' for
  Q = (I - KH) P. H is the continuous outputs' Jacobian on the [x, d] columns and a
  selection of the shown samples; with sensor-bias states, the biased tags' rows also
  select their bias column (the measurement h_j + b_j).
* **Projection**: the reference's QP, min ||u||^2 subject to the violated bounds on
  s^ + L u (P = L L'), has the solution u = L_W' mu on its active set W, so the projected
  estimate is s^ + P_(:,W) mu with P_WW mu = b_W (the estimate projection of Simon & Chia
  2002, Simon 2006 section 7.5, with W = P^-1): solved exactly by a small primal-dual
  active-set loop instead of a fresh osqp problem per scan; osqp remains the fall-back
  if the loop does not settle.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np
from scipy.linalg.lapack import dpotrf as _dpotrf
from scipy.linalg.lapack import dtrtri as _dtrtri

from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.codegen import BufferedFunction, cached_function
from tep_casadi.disturbances import STEP_H
from tep_casadi.plant import build


_EKF_SOURCE = Path(__file__).with_name("ekf.py")  # w_of, the augmented disturbances, is defined there


@lru_cache(maxsize=1)
def stage_jacobians(nx: int, nd: int, nu: int, w_of) -> BufferedFunction:
    """(x, d, u) -> the right-hand side's Jacobian on [x, d] at the four RK4 stage points
    of one step (``tep_casadi.plant.build``'s rk4, valves at their commands), stacked as
    a (4 * nx, nx + nd) array."""
    return BufferedFunction(cached_function("ekf_stage_jacobians", lambda: _stage_jacobians(nx, nd, nu, w_of),
                                            args=(nx, nd, nu), sources=(__file__, _EKF_SOURCE)))


def _stage_jacobians(nx: int, nd: int, nu: int, w_of) -> ca.Function:
    f = build()
    x, d, u = ca.SX.sym("x", nx), ca.SX.sym("d", nd), ca.SX.sym("u", nu)
    w = w_of(d)
    xd = ca.vertcat(x, d)
    h = STEP_H
    jf = ca.Function("ekf_rhs_jac", [x, d, u], [ca.jacobian(f.rhs(x, u, w), xd)])
    k1 = f.rhs(x, u, w)
    x2 = x + (0.5 * h) * k1
    k2 = f.rhs(x2, u, w)
    x3 = x + (0.5 * h) * k2
    k3 = f.rhs(x3, u, w)
    x4 = x + h * k3
    # each (nx, nx + nd) block transposed, so that the C-ordered buffer holds them row-wise
    out = ca.horzcat(*[ca.densify(jf(p, d, u)).T for p in (x, x2, x3, x4)])
    return ca.Function("ekf_stage_jacobians", [x, d, u], [out], ["x", "d", "u"], ["jac"])


def step_jacobian(stages: np.ndarray, nx: int) -> np.ndarray:
    """One RK4 step's Jacobian (nx, nx + nd) from the stage Jacobians F_i = [A_i, B_i]:
    dk_1 = F_1, dk_2 = F_2 + h/2 A_2 dk_1, dk_3 = F_3 + h/2 A_3 dk_2, dk_4 = F_4 + h A_4 dk_3,
    J1 = [I 0] + h/6 (dk_1 + 2 dk_2 + 2 dk_3 + dk_4) (in place: the products are BLAS's,
    the rest is a few microseconds of temporaries)."""
    h = STEP_H
    f1, f2, f3, f4 = stages[:nx], stages[nx:2 * nx], stages[2 * nx:3 * nx], stages[3 * nx:]
    dk2 = f2[:, :nx] @ f1
    dk2 *= 0.5 * h
    dk2 += f2
    dk3 = f3[:, :nx] @ dk2
    dk3 *= 0.5 * h
    dk3 += f3
    dk4 = f4[:, :nx] @ dk3
    dk4 *= h
    dk4 += f4
    j = dk2
    j += dk3
    j *= 2.0
    j += f1
    j += dk4
    j *= h / 6.0
    j.reshape(-1)[:: j.shape[1] + 1] += 1.0
    return j


def top_rows_power(t1: np.ndarray, powers: set[int]) -> dict[int, np.ndarray]:
    """The top rows T_p of M^p for M = [[X, Y], [0, I]] (T_1 = [X, Y]) at each p in
    ``powers``: squares T_(2p) = X_p T_p + [0, Y_p], then products of the squares by
    the binary digits of p (as numpy's matrix_power, on the rows that are not identity)."""
    nx = t1.shape[0]
    squares = {1: t1}
    top = max(powers)
    q = 1
    while 2 * q <= top:
        t = squares[q]
        t2 = t[:, :nx] @ t
        t2[:, nx:] += t[:, nx:]
        squares[2 * q] = t2
        q *= 2
    out = {}
    for p in powers:
        r = None
        for bit in sorted(squares):
            if p & bit:
                if r is None:
                    r = squares[bit]
                else:  # M^a M^b on the top rows: X_a T_b + [0, Y_a]
                    nr = r[:, :nx] @ squares[bit]
                    nr[:, nx:] += r[:, nx:]
                    r = nr
        out[p] = r
    return out


def times_power(c: np.ndarray, t: np.ndarray) -> np.ndarray:
    """C M^p for a row block C on [x, d] and T the top rows of M^p (M^p's bottom rows are
    [0, I])."""
    nx = t.shape[0]
    r = c[:, :nx] @ t
    r[:, nx:] += c[:, nx:]
    return r


def transform_covariance(P: np.ndarray, lin_rows: np.ndarray, lin: np.ndarray, ncols: int,
                         copy_rows: np.ndarray, copy_src: np.ndarray) -> np.ndarray:
    """phi P phi' for a symmetric P and phi whose rows ``lin_rows`` are ``lin`` on the
    first ``ncols`` columns and whose rows ``copy_rows`` select the entries ``copy_src``:
    with G = lin P[:ncols], the blocks are G[:, :ncols] lin' (linear-linear), G[:, src]
    (linear-copy, and its transpose) and P[src, src] (copy-copy)."""
    n = P.shape[0]
    G = lin @ P[:ncols]
    out = np.empty((n, n))
    out[np.ix_(lin_rows, lin_rows)] = G[:, :ncols] @ lin.T
    cross = G[:, copy_src]
    out[np.ix_(lin_rows, copy_rows)] = cross
    out[np.ix_(copy_rows, lin_rows)] = cross.T
    out[np.ix_(copy_rows, copy_rows)] = P[np.ix_(copy_src, copy_src)]
    return out


def transform_covariance_plain(P: np.ndarray, A: np.ndarray) -> np.ndarray:
    """phi P phi' for a symmetric P and phi = [[A, 0], [0, I]] with A on the first
    A.shape[1] columns and rows 0..A.shape[0]-1 (a scan without analyzer samples; the
    rows between A.shape[0] and A.shape[1] are identity)."""
    r, c = A.shape
    G = A @ P[:c]
    out = np.empty_like(P)
    out[:r, :r] = G[:, :c] @ A.T
    out[:r, r:] = G[:, r:]
    out[r:, :r] = G[:, r:].T
    out[r:, r:] = P[r:, r:]
    return out


def joseph_update(s: np.ndarray, P: np.ndarray, hc: np.ndarray, ncols: int, shown: np.ndarray,
                  resid: np.ndarray, r: np.ndarray, bias_rows: np.ndarray | None = None,
                  bias_cols: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """filterpy's EKF update with H = [[hc on the first ``ncols`` columns], [selection of
    ``shown``]] and R = diag(r): the state and the Joseph-form covariance (not yet
    symmetrized). P is taken as symmetric (P H' = (H P)'; the predicted P is symmetric to
    round-off), and K' = S^-1 (H P) from S's Cholesky factor and its triangular inverse
    (LAPACK dpotrf, dtrtri) instead of filterpy's explicit inverse: the same K to
    round-off, in a third of the time of numpy's inv and a solve at this size.

    ``bias_rows``/``bias_cols`` (distinct rows of hc, sensor-bias states): H's row
    bias_rows[i] also has a 1 in column bias_cols[i], so H P gains P's row bias_cols[i]
    there and H P H' (and Q H') the column bias_cols[i] of H P (of Q). None: no such rows,
    the arithmetic exactly as without the arguments."""
    nc = hc.shape[0]
    m = nc + shown.size
    bias = bias_rows is not None and len(bias_rows) > 0
    hp = np.empty((m, P.shape[0]))  # H P
    np.matmul(hc, P[:ncols], out=hp[:nc])
    hp[nc:] = P[shown]
    if bias:
        hp[bias_rows] += P[bias_cols]
    S = np.empty((m, m))  # H P H' + R
    np.matmul(hp[:, :ncols], hc.T, out=S[:, :nc])
    S[:, nc:] = hp[:, shown]
    if bias:
        S[:, bias_rows] += hp[:, bias_cols]
    S.reshape(-1)[:: m + 1] += r
    c, info = _dpotrf(S, lower=1)
    if info == 0:
        c, info = _dtrtri(c, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"innovation covariance not positive definite (LAPACK info {info})")
    kt = c.T @ (c @ hp)  # K' = S^-1 H P, S^-1 = L^-T L^-1
    x = s + resid @ kt
    Q = P - kt.T @ hp  # (I - KH) P
    qht = np.empty((P.shape[0], m))  # Q H' - K R
    np.matmul(Q[:, :ncols], hc.T, out=qht[:, :nc])
    qht[:, nc:] = Q[:, shown]
    if bias:
        qht[:, bias_rows] += Q[:, bias_cols]
    qht -= kt.T * r
    Q -= qht @ kt
    return x, Q


class ProjectionNotSettled(RuntimeError):
    """The active-set loop did not settle (the caller falls back to osqp)."""


def project_exact(s: np.ndarray, Pc: np.ndarray, rows: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                  max_iter: int = 50) -> np.ndarray:
    """The minimizer of (t - s)' P^-1 (t - s) subject to lo <= t <= hi on ``rows``, given
    the columns Pc = P[:, rows]: t = s + P_(:,W) mu, P_WW mu = b_W on the active set W
    (b the active bound minus s), mu >= 0 at a lower bound and <= 0 at an upper one, the
    other rows within their bounds (the KKT conditions). Primal-dual active set: start
    from the violated side of each row, free the active row with the most wrong-signed
    multiplier, or activate the most violated free row, until the KKT conditions hold."""
    s_r, lo_r, hi_r = s[rows], lo[rows], hi[rows]
    Prr = Pc[rows]
    side = np.where(s_r < lo_r, -1, np.where(s_r > hi_r, 1, 0))  # -1 lower active, +1 upper, 0 free
    for _ in range(max_iter):
        act = np.flatnonzero(side)
        b = np.where(side[act] < 0, lo_r[act], hi_r[act]) - s_r[act]
        mu = np.linalg.solve(Prr[np.ix_(act, act)], b) if act.size > 1 else b / Prr[act, act]
        wrong = side[act] * mu  # > 0 where the sign is wrong (lower: mu < 0; upper: mu > 0)
        # round-off tolerances, so that a degenerate row (mu ~ 0 on its bound) cannot cycle
        if act.size and wrong.max() > 1e-13 * np.abs(mu).max():
            side[act[int(wrong.argmax())]] = 0
            continue
        if act.size < rows.size:
            moved = s_r + Prr[:, act] @ mu
            free = side == 0
            below = np.where(free, lo_r - moved, -np.inf)
            above = np.where(free, moved - hi_r, -np.inf)
            worst = np.maximum(below, above) - 1e-13 * np.maximum(1.0, np.abs(moved))
            if worst.max() > 0:
                i = int(worst.argmax())
                side[i] = -1 if below[i] >= above[i] else 1
                continue
        return s + Pc[:, act] @ mu
    raise ProjectionNotSettled(f"active set did not settle in {max_iter} iterations")


@lru_cache(maxsize=1)
def rhs_input_jacobian(nx: int, nu: int) -> np.ndarray:
    """d(rhs)/d(valve commands), (nx, nu): the commands enter the model only through the
    valves' first-order lags (tep_casadi.equations, "Calculation of State Derivative":
    dv_i/dt = (vcv_i - v_i) / tau_i, the valve states last), so the right-hand side is
    linear in them and its Jacobian is 1 / tau_i on each valve's own row."""
    out = np.zeros((nx, nu))
    first = tags.STATES.index(f"valve_{tags.XMV.names[0]}")
    out[first + np.arange(nu), np.arange(nu)] = 1.0 / np.array(k.VALVE_TAU_H)
    return out


@lru_cache(maxsize=1)
def rhs_disturbance_jacobian(nx: int, nu: int) -> BufferedFunction:
    """(x, u, w) -> d(rhs)/d(disturbance signals), (nx, len(tags.DISTURBANCE_SIGNALS)):
    the directions in which every disturbance channel of the model moves the plant, for
    the fault tests' process hypotheses (estimation.fdi)."""
    nw = len(tags.DISTURBANCE_SIGNALS)

    def make() -> ca.Function:
        f = build()
        x, u, w = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("w", nw)
        return ca.Function("rhs_dw", [x, u, w], [ca.densify(ca.jacobian(f.rhs(x, u, w), w))], ["x", "u", "w"], ["jac"])

    return BufferedFunction(cached_function("rhs_dw", make, args=(nx, nu, nw), sources=(__file__,)))


def step_input_matrix(stages: np.ndarray, fu: np.ndarray, nx: int) -> np.ndarray:
    """One RK4 step's Jacobian with respect to inputs held over the step (nx, inputs), by
    the same chain rule through the stages as ``step_jacobian``, with d rhs/d input =
    ``fu`` at every stage: exact for the commands (the rhs is linear in them), to first
    order in the step for the disturbance signals (their Jacobian at the step's start)."""
    h = STEP_H
    a2, a3, a4 = stages[nx:2 * nx, :nx], stages[2 * nx:3 * nx, :nx], stages[3 * nx:, :nx]
    dk1 = fu
    dk2 = fu + 0.5 * h * (a2 @ dk1)
    dk3 = fu + 0.5 * h * (a3 @ dk2)
    dk4 = fu + h * (a4 @ dk3)
    return (h / 6.0) * (dk1 + 2.0 * dk2 + 2.0 * dk3 + dk4)
