"""Benchmark: pusher-tip IK (tool down, yaw free) over the push workspace.

Targets: uniform in the default rig's workspace box (world x, y) at the push height,
mapped to the controller base frame with ``default_T_world_base()``. Success = pusher
position error <= 0.1 mm, tool-axis error <= 1e-3, joints inside the limits.

- baseline ``pinv``: plain undamped Jacobian pseudo-inverse CLIK (full steps, same
  5-DOF residual), cold from q = 0 and from HOME_Q, warm from a neighbour's solution;
- baseline ``scipy``: ``scipy.optimize.least_squares`` (LM) on the same residual, cold
  from HOME_Q;
- baseline ``full LM``: our warm solver with a fresh Jacobian at every step
  (``IKConfig(chord_shrink=inf)``, the session-2 solver);
- ours: :func:`s2r.robot.ik.solve_ik`, cold (closed-form seed) and warm (CLIK + LM,
  chord steps re-using the first Jacobian's factor).

Warm start = the solution of a target 9 mm away (one Push-L step at the seed's push
speed). Run: ``python benchmarks/ik.py [--n 500] [--json]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from s2r.commands._util import print_json  # noqa: E402
from s2r.defaults import default_rig  # noqa: E402
from s2r.core.errors import S2RError  # noqa: E402
from s2r.robot.dh import Q_LOWER, Q_UPPER  # noqa: E402
from s2r.robot.ik import HOME_Q, IKConfig, PusherIK  # noqa: E402
from s2r.robot.kinematics import get_kinematics  # noqa: E402

AXIS = np.array([0.0, 0.0, -1.0])
POS_OK, AXIS_OK = 1e-4, 1e-3


def targets(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rig = default_rig()
    rng = np.random.default_rng(seed)
    lo, hi = rig.workspace.min, rig.workspace.max
    z = rig.sim_mapping.push_height
    P = np.c_[rng.uniform(lo[0], hi[0], n), rng.uniform(lo[1], hi[1], n), np.full(n, z)]
    d = rng.normal(size=(n, 2))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    N = P.copy()
    N[:, :2] += 0.009 * d  # neighbour 9 mm away, for warm starts
    T = rig.T_world_base
    to_base = lambda X: (X - T[:3, 3]) @ T[:3, :3]  # noqa: E731
    return to_base(P), to_base(N)


def residual(kin, q: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = kin.pusher_fk(q)
    return np.r_[p - T[:3, 3], 0.2 * (AXIS - T[:3, 2])]


def pinv_clik(kin, p: np.ndarray, q0: np.ndarray, max_iter: int = 100) -> tuple[np.ndarray, int]:
    """Undamped pseudo-inverse CLIK on the 6 joints (full steps)."""
    pin = kin.pin
    q = q0.astype(float).copy()
    for it in range(max_iter):
        J = pin.computeFrameJacobian(kin.model, kin.data, q, kin.pusher_id, pin.LOCAL_WORLD_ALIGNED)
        M = kin.data.oMf[kin.pusher_id]
        z = M.rotation[:, 2]
        e = np.r_[p - M.translation, 0.2 * (AXIS - z)]
        if np.linalg.norm(e[:3]) < 1e-6 and np.linalg.norm(e[3:]) < 2e-7:
            return q, it
        S = np.array([[0, z[2], -z[1]], [-z[2], 0, z[0]], [z[1], -z[0], 0]])
        Jt = np.r_[J[:3], 0.2 * S @ J[3:]]
        q = q + np.linalg.pinv(Jt) @ e
    return q, max_iter


def scipy_ls(kin, p: np.ndarray, q0: np.ndarray) -> tuple[np.ndarray, int]:
    from scipy.optimize import least_squares

    r = least_squares(lambda q: residual(kin, q, p), q0, method="lm", xtol=1e-12, ftol=1e-12)
    return r.x, int(r.nfev)


def score(kin, name: str, results: list[tuple[np.ndarray | None, float]], P: np.ndarray) -> dict:
    ok, errs, times = [], [], []
    for (q, dt), p in zip(results, P):
        times.append(dt * 1e3)
        if q is None:
            ok.append(False)
            errs.append(math.inf)
            continue
        T = kin.pusher_fk(q)
        ep = float(np.linalg.norm(T[:3, 3] - p))
        ez = float(np.linalg.norm(T[:3, 2] - AXIS))
        inside = bool(np.all(q >= Q_LOWER - 1e-9) and np.all(q <= Q_UPPER + 1e-9))
        ok.append(ep <= POS_OK and ez <= AXIS_OK and inside)
        errs.append(ep)
    e_ok = np.array(errs)[np.array(ok)] if any(ok) else np.array([math.nan])
    t = np.array(times)
    return {
        "method": name,
        "success_rate": float(np.mean(ok)),
        "median_ms": float(np.median(t)),
        "p95_ms": float(np.percentile(t, 95)),
        "median_pos_err_mm": float(np.median(e_ok) * 1e3),
        "max_pos_err_mm": float(np.max(e_ok) * 1e3),
    }


def run(n: int, seed: int) -> list[dict]:
    kin = get_kinematics()
    ours = PusherIK(kin=kin)
    full_lm = PusherIK(IKConfig(chord_shrink=math.inf), kin=kin)
    P, N = targets(n, seed)
    q_nb = [ours.solve(x).q for x in N]  # neighbour solutions (warm starts), not timed
    # warm up caches / JIT-free paths
    for x in P[:5]:
        ours.solve(x)
        pinv_clik(kin, x, HOME_Q)

    def timed(fn) -> list[tuple[np.ndarray | None, float]]:
        out = []
        for i, x in enumerate(P):
            t0 = time.perf_counter()
            try:
                q = fn(i, x)
            except (S2RError, np.linalg.LinAlgError, FloatingPointError):
                q = None
            out.append((q, time.perf_counter() - t0))
        return out

    rows = []
    with np.errstate(all="ignore"):
        rows.append(score(kin, "baseline pinv CLIK, cold from q=0", timed(lambda i, x: pinv_clik(kin, x, np.zeros(6))[0]), P))
        rows.append(score(kin, "baseline pinv CLIK, cold from HOME_Q", timed(lambda i, x: pinv_clik(kin, x, HOME_Q)[0]), P))
        rows.append(score(kin, "baseline scipy least_squares, cold from HOME_Q", timed(lambda i, x: scipy_ls(kin, x, HOME_Q)[0]), P))
        rows.append(score(kin, "baseline pinv CLIK, warm (9 mm neighbour)", timed(lambda i, x: pinv_clik(kin, x, q_nb[i])[0]), P))
    rows.append(score(kin, "baseline full LM steps, warm (9 mm neighbour)", timed(lambda i, x: full_lm.solve(x, q_nb[i]).q), P))
    rows.append(score(kin, "ours solve_ik, cold (closed-form seed)", timed(lambda i, x: ours.solve(x).q), P))
    rows.append(score(kin, "ours solve_ik, warm (9 mm neighbour)", timed(lambda i, x: ours.solve(x, q_nb[i]).q), P))
    return rows


def main(argv: list[str] | None = None) -> int:
    from s2r import argtypes as at
    from s2r.cli import S2RArgumentParser

    ap = S2RArgumentParser(prog="benchmarks/ik.py", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=at.int_in(1, 1_000_000, "a number of targets"), default=500, help="number of targets")
    ap.add_argument("--seed", type=at.seed, default=0)
    ap.add_argument("--json", action="store_true")
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:
        if exc.code in (0, None):
            raise
        return 2
    rows = run(args.n, args.seed)
    if args.json:
        print_json({"n": args.n, "results": rows})
        return 0
    print(f"IK over {args.n} push-workspace targets (success: error <= 0.1 mm, tool axis <= 1e-3, in limits)")
    print(f"{'method':52s} {'success':>8s} {'median ms':>10s} {'p95 ms':>8s} {'med err mm':>11s} {'max err mm':>11s}")
    for r in rows:
        print(
            f"{r['method']:52s} {100 * r['success_rate']:7.1f}% {r['median_ms']:10.3f} {r['p95_ms']:8.3f} "
            f"{r['median_pos_err_mm']:11.2e} {r['max_pos_err_mm']:11.2e}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
