"""Inverse kinematics for pusher-tip targets: position + tool axis, yaw about the tool axis free.

The task has 5 constraints: the pusher tip position (3, base frame, m) and the tool z
axis (2, default straight down, ``-z`` of ``base``). The tip lies on the tool0 z axis,
so turning joint 6 moves neither: q6 is exactly the free yaw, and this solver keeps it
at its current (or reference) value. The numeric part solves the square 5 x 5 problem
in q1..q5.

- Warm start (``q_init`` given): CLIK with Levenberg-Marquardt damped least squares on
  the Pinocchio frame Jacobian (2-4 iterations), joint limits clamped every step; later
  steps re-use the first step's factor while they converge fast (chord steps: forward
  kinematics only, no new Jacobian or factorisation).
- Cold start (``q_init`` None), or when the warm start fails: the closed-form UR IK
  (:mod:`s2r.robot.analytic`) gives up to 8 branches; each is unwrapped to the
  reference joints, filtered (limits, elbow above ``min_elbow_z_m``), the nearest to
  the reference kept and checked by Pinocchio.
- Angles are unwrapped against the previous solution: no 2 pi jumps.
- Unreachable targets raise :class:`S2RError` saying how far (mm, at the wrist) out of reach.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r.defaults import TCP_OFFSET_M
from s2r.core.errors import S2RError
from s2r.robot.analytic import ur_ik_analytic_one
from s2r.robot.dh import UR5E_A, UR5E_D
from s2r.robot.kinematics import UR5eKinematics, get_kinematics
from transforms.rigid import apply, invert

#: Reference posture for cold starts: elbow up, wrist down, pusher above the workspace
#: centre of the default rig (base x = 0.55 m, z = 0.08 m), tool pointing down.
HOME_Q = np.array([2.8968, -1.2275, 1.9629, -2.3062, -math.pi / 2, 0.0])
TWO_PI = 2.0 * math.pi


@dataclass
class IKConfig:
    """Solver settings. Lengths in metres, angles in radians."""

    #: Tool z axis target in ``base`` (unit vector); default straight down.
    tool_axis: tuple[float, float, float] = (0.0, 0.0, -1.0)
    #: Convergence: pusher tip position error (m) and tool-axis error (|z - z*|, ~rad).
    #: 0.01 mm: a third of the UR5e's +-0.03 mm repeatability; 1e-6 m costs ~0.5 more
    #: iterations per warm solve for no physical gain.
    pos_tol_m: float = 1e-5
    axis_tol: float = 1e-5
    #: Accept a solution only below these (m, rad); else the target counts as failed.
    max_pos_error_m: float = 1e-4
    max_axis_error: float = 1e-3
    max_iter: int = 20
    #: LM damping lambda = damping_min + damping_gain * |e|^2.
    damping_min: float = 1e-8
    damping_gain: float = 1e-3
    #: Weight of the tool-axis residual relative to position (m per unit axis error).
    axis_weight: float = 0.2
    #: Chord steps re-use the last Jacobian while each step divides the residual by at
    #: least this; a slower step triggers a fresh Jacobian (a full LM step).
    chord_shrink: float = 8.0
    #: Largest joint change per CLIK iteration (rad).
    max_step_rad: float = 0.5
    #: Warm start: refuse a CLIK result that moved any joint more than this (rad) -> analytic.
    max_warm_jump_rad: float = 1.0
    #: Cold-start filter: the elbow (frame 3 origin) must stay above this base z (m).
    min_elbow_z_m: float = 0.05
    #: Per-joint weights of the distance to the reference when choosing a branch.
    branch_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 0.5, 0.5, 0.2)
    #: Joint limits (rad); None = the model's (+-2 pi, elbow +-pi).
    q_lower: tuple[float, ...] | None = None
    q_upper: tuple[float, ...] | None = None
    tcp_offset_m: float = TCP_OFFSET_M


@dataclass
class IKResult:
    """One IK solution: joints (rad), achieved pusher pose, errors and cost."""

    q: NDArray[np.float64]
    T_base_pusher: NDArray[np.float64]
    position_error_m: float
    axis_error: float
    iterations: int
    time_ms: float
    method: str  # "clik" (warm), "analytic" (cold), "analytic-fallback" (warm failed)
    candidates: int = 0
    info: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "q": self.q.tolist(),
            "position_error_m": self.position_error_m,
            "axis_error": self.axis_error,
            "iterations": self.iterations,
            "time_ms": self.time_ms,
            "method": self.method,
            "pusher_base": self.T_base_pusher[:3, 3].tolist(),
        }


def unwrap_to(q: ArrayLike, q_ref: ArrayLike, lower: ArrayLike, upper: ArrayLike) -> NDArray[np.float64] | None:
    """Shift each angle of ``q`` by a multiple of 2 pi to be nearest ``q_ref`` within
    [lower, upper]; None if some joint cannot be brought inside its limits."""
    qa, ra = np.asarray(q, dtype=float), np.asarray(q_ref, dtype=float)
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    out = ra + (qa - ra + math.pi) % TWO_PI - math.pi
    out = np.where(out > hi, out - TWO_PI, out)
    out = np.where(out < lo, out + TWO_PI, out)
    if np.any(out > hi + 1e-12) or np.any(out < lo - 1e-12):
        return None
    return out


class PusherIK:
    """IK solver bound to one kinematic model and config (re-uses buffers; not thread-safe)."""

    def __init__(self, config: IKConfig | None = None, kin: UR5eKinematics | None = None) -> None:
        self.config = config or IKConfig()
        c = self.config
        self.kin = kin or get_kinematics(c.tcp_offset_m)
        self.lower = np.asarray(c.q_lower, dtype=float) if c.q_lower is not None else self.kin.q_lower
        self.upper = np.asarray(c.q_upper, dtype=float) if c.q_upper is not None else self.kin.q_upper
        z = np.asarray(c.tool_axis, dtype=float)
        n = float(np.linalg.norm(z))
        if not math.isfinite(n) or n < 1e-9:
            raise S2RError(f"IKConfig.tool_axis must be a non-zero vector, got {c.tool_axis}")
        self.axis = z / n
        self.weights = np.asarray(c.branch_weights, dtype=float)
        self._lo_list, self._hi_list = self.lower.tolist(), self.upper.tolist()
        self._w_list = self.weights.tolist()
        # a tool0 rotation with z column = axis (its yaw is irrelevant: q6 absorbs it)
        helper = np.array([1.0, 0.0, 0.0]) if abs(self.axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(helper, self.axis)
        x /= np.linalg.norm(x)
        self.R_tool = np.column_stack([x, np.cross(self.axis, x), self.axis])
        self._pin = self.kin.pin
        self._LWA = self._pin.LOCAL_WORLD_ALIGNED

    # -- numeric (warm) ----------------------------------------------------------------
    def _clik(
        self, target: NDArray[np.float64], q0: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], int, float, float, NDArray[np.float64]]:
        """Damped least squares (Levenberg-Marquardt) on q1..q5, from ``q0``.

        Returns (q, iterations, position error m, axis error, T_base_pusher at q).

        The 5 x 5 normal equations are solved by a hand-written Cholesky on Python floats
        (at this size faster than numpy's per-call overhead). Chord steps: the factor of
        the last Jacobian is re-used while each step shrinks the residual at least
        ``chord_shrink`` times (the usual warm start: a few mm between consecutive
        targets); otherwise the Jacobian is recomputed (a full LM step).
        """
        c = self.config
        pin, LWA = self._pin, self._LWA
        cfj, fk, upd = pin.computeFrameJacobian, pin.forwardKinematics, pin.updateFramePlacement
        model, data, fid = self.kin.model, self.kin.data, self.kin.pusher_id
        q = q0.copy()
        tx, ty, tz = target.tolist()
        ax, ay, az = self.axis.tolist()
        w = c.axis_weight
        lo, hi = self._lo_list, self._hi_list
        tol_p2, tol_z2 = c.pos_tol_m**2, (c.axis_tol * w) ** 2
        dmin, dgain, maxstep = c.damping_min, c.damping_gain, c.max_step_rad
        shrink2 = c.chord_shrink**2
        sqrt = math.sqrt
        it = 0
        cols: list | None = None  # task Jacobian columns of the current factor
        L: list = []
        last_e2 = math.inf
        J = cfj(model, data, q, fid, LWA)
        M = data.oMf[fid]
        while True:
            (_, _, z0, px), (_, _, z1, py), (_, _, z2, pz), _ = M.homogeneous.tolist()
            e0, e1, e2 = tx - px, ty - py, tz - pz
            e3, e4, e5 = (ax - z0) * w, (ay - z1) * w, (az - z2) * w
            ep2 = e0 * e0 + e1 * e1 + e2 * e2
            ez2 = e3 * e3 + e4 * e4 + e5 * e5
            if (ep2 < tol_p2 and ez2 < tol_z2) or it == c.max_iter:
                break
            it += 1
            e2sum = ep2 + ez2
            if cols is None or e2sum * shrink2 > last_e2:
                if J is None:
                    J = cfj(model, data, q, fid, LWA)
                J0, J1, J2, W0, W1, W2 = J.tolist()
                # task Jacobian columns (joints 1..5): [v; w * d z / dq], d z / dt = omega x z
                wz0, wz1, wz2 = z0 * w, z1 * w, z2 * w
                cols = [
                    (J0[j], J1[j], J2[j], wz2 * W1[j] - wz1 * W2[j], wz0 * W2[j] - wz2 * W0[j], wz1 * W0[j] - wz0 * W1[j])
                    for j in range(5)
                ]
                lam = dmin + dgain * e2sum
                # Cholesky of A = Jt^T Jt + lam I (5 x 5)
                L = [[0.0] * 5 for _ in range(5)]
                for i in range(5):
                    ci, Li = cols[i], L[i]
                    for j in range(i + 1):
                        cj, Lj = cols[j], L[j]
                        s = ci[0] * cj[0] + ci[1] * cj[1] + ci[2] * cj[2] + ci[3] * cj[3] + ci[4] * cj[4] + ci[5] * cj[5]
                        for k in range(j):
                            s -= Li[k] * Lj[k]
                        if i == j:
                            Li[i] = sqrt(s + lam)
                        else:
                            Li[j] = s / Lj[j]
            last_e2 = e2sum
            g = [a0 * e0 + a1 * e1 + a2 * e2 + a3 * e3 + a4 * e4 + a5 * e5 for a0, a1, a2, a3, a4, a5 in cols]
            y = [0.0] * 5
            for i in range(5):
                s, Li = g[i], L[i]
                for k in range(i):
                    s -= Li[k] * y[k]
                y[i] = s / Li[i]
            dq = [0.0] * 5
            for i in range(4, -1, -1):
                s = y[i]
                for k in range(i + 1, 5):
                    s -= L[k][i] * dq[k]
                dq[i] = s / L[i][i]
            m = max(abs(v) for v in dq)
            f = maxstep / m if m > maxstep else 1.0
            qs = q.tolist()
            for j in range(5):
                v = qs[j] + f * dq[j]
                qs[j] = lo[j] if v < lo[j] else (hi[j] if v > hi[j] else v)
            q = np.array(qs)
            fk(model, data, q)  # pose only; the Jacobian is computed when a step needs it
            upd(model, data, fid)
            J = None
        return q, it, sqrt(ep2), sqrt(ez2) / w, M.homogeneous

    # -- analytic (cold) ---------------------------------------------------------------
    def _analytic(self, target: NDArray[np.float64], q_ref: NDArray[np.float64]) -> tuple[NDArray[np.float64] | None, int, str]:
        c = self.config
        T = np.eye(4)
        T[:3, :3] = self.R_tool
        T[:3, 3] = target - self.kin.tcp_offset_m * self.axis  # tool0 = tip - offset * z_tool
        sols, excess = ur_ik_analytic_one(T, q6_singular=float(q_ref[5]))
        if not sols:
            return None, 0, (
                f"target {np.round(target, 4).tolist()} m (base) is {excess * 1000:.1f} mm out of the UR5e's reach"
                " with the tool along " + str(np.round(self.axis, 3).tolist())
            )
        best, best_cost, n_ok = None, math.inf, 0
        reasons = set()
        d1, a2 = UR5E_D[0], UR5E_A[1]
        ref = q_ref.tolist()
        lo, hi, wts = self._lo_list, self._hi_list, self._w_list
        min_elbow = c.min_elbow_z_m
        for s in sols:
            qs = list(s)
            qs[5] = ref[5]  # free yaw: keep the reference wrist-3 angle
            cost = 0.0
            for j in range(6):  # unwrap to the reference, inside the limits
                v = ref[j] + (qs[j] - ref[j] + math.pi) % TWO_PI - math.pi
                if v > hi[j]:
                    v -= TWO_PI
                elif v < lo[j]:
                    v += TWO_PI
                if v > hi[j] + 1e-12 or v < lo[j] - 1e-12:
                    cost = math.inf
                    reasons.add("joint limits")
                    break
                qs[j] = v
                cost += wts[j] * (v - ref[j]) ** 2
            if cost == math.inf:
                continue
            elbow_z = d1 + a2 * math.sin(qs[1])
            if elbow_z < min_elbow:
                reasons.add(f"elbow below z = {min_elbow} m")
                continue
            n_ok += 1
            if cost < best_cost:
                best, best_cost = qs, cost
        if best is None:
            return None, len(sols), (
                f"target {np.round(target, 4).tolist()} m (base): all {len(sols)} closed-form solutions are refused "
                f"({'; '.join(sorted(reasons))})"
            )
        return np.array(best), n_ok, ""

    # -- public ------------------------------------------------------------------------
    def solve(self, target_base: ArrayLike, q_init: ArrayLike | None = None) -> IKResult:
        """Joints placing the pusher tip at ``target_base`` (3, m, controller base frame)
        with the tool along ``config.tool_axis``. ``q_init`` = current joints (rad): warm
        start and continuity reference; None = cold start from :data:`HOME_Q`."""
        t0 = time.perf_counter()
        c = self.config
        target = np.asarray(target_base, dtype=float).reshape(-1)
        if target.shape != (3,) or not math.isfinite(sum(target.tolist())):
            raise S2RError(f"IK target must be 3 finite coordinates (m), got {np.asarray(target_base).tolist()}")
        warm = q_init is not None
        q_ref = self.kin._q(q_init) if warm else HOME_Q.copy()
        method, iters, candidates = "analytic", 0, 0
        q = None
        if warm:
            q, iters, ep, ez, T = self._clik(target, q_ref)
            jump = max(abs(a - b) for a, b in zip(q.tolist(), q_ref.tolist()))
            if ep <= c.max_pos_error_m and ez <= c.max_axis_error and jump <= c.max_warm_jump_rad:
                method = "clik"
            else:
                q, method = None, "analytic-fallback"
        if q is None:
            q, candidates, why = self._analytic(target, q_ref)
            if q is None:
                raise S2RError(why)
            # polish (and check) with Pinocchio; the closed form is exact up to round-off
            q, more, ep, ez, T = self._clik(target, q)
            iters += more
            if ep > c.max_pos_error_m or ez > c.max_axis_error:
                raise S2RError(
                    f"IK for target {np.round(target, 4).tolist()} m (base) did not converge: "
                    f"position error {ep * 1000:.3f} mm, tool-axis error {ez:.2e}"
                )
        return IKResult(q, T, ep, ez, iters, (time.perf_counter() - t0) * 1e3, method, candidates)


def solve_ik(
    target_base: ArrayLike, q_init: ArrayLike | None = None, config: IKConfig | None = None
) -> IKResult:
    """Solve pusher-tip IK once (see :class:`PusherIK.solve`). ``target_base``: (3,) m in the
    controller base frame; ``q_init``: current joints (rad) or None for a cold start.
    Raises :class:`S2RError` when the target is unreachable.

    A one-off solve (the CLI): it builds a :class:`PusherIK` (~0.1 ms; the kinematic model
    itself is shared, :func:`s2r.robot.kinematics.get_kinematics`). Code that solves
    repeatedly holds its own :class:`PusherIK`, as the closed loop does."""
    return PusherIK(config).solve(target_base, q_init)


def solve_ik_world(
    target_world: ArrayLike,
    T_world_base: ArrayLike,
    q_init: ArrayLike | None = None,
    config: IKConfig | None = None,
) -> IKResult:
    """:func:`solve_ik` for a target in ``world`` (m); the tool axis stays ``config.tool_axis``
    in base (for a level base, straight down in world too)."""
    p_base = apply(invert(T_world_base), np.asarray(target_world, dtype=float).reshape(3))
    return solve_ik(p_base, q_init, config)
