"""Pusher-tip IK: closed form, cold and warm starts, continuity, limits, unreachable targets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from s2r.defaults import default_T_world_base
from s2r.core.errors import S2RError
from s2r.robot.analytic import ur_ik_analytic, ur_ik_analytic_one
from s2r.robot.dh import Q_LOWER, Q_UPPER, dh_fk, dh_fk_batch
from s2r.robot.ik import HOME_Q, IKConfig, PusherIK, solve_ik, solve_ik_world, unwrap_to
from s2r.robot.kinematics import pusher_fk


def _push_targets_base(n: int, seed: int = 0, z: float = 0.015) -> np.ndarray:
    """Random pusher targets over the push workspace (world x, y in [-0.24, 0.24]) in base."""
    rng = np.random.default_rng(seed)
    P = np.c_[rng.uniform(-0.24, 0.24, n), rng.uniform(-0.24, 0.24, n), np.full(n, z)]
    T = default_T_world_base()
    return (P - T[:3, 3]) @ T[:3, :3]


@pytest.fixture(scope="module")
def solver() -> PusherIK:
    return PusherIK()


def test_analytic_recovers_random_configurations() -> None:
    Q = np.random.default_rng(3).uniform(-np.pi, np.pi, (200, 6))
    T = dh_fk_batch(Q)
    S, V = ur_ik_analytic(T)
    assert V.any(axis=1).all()
    R = dh_fk_batch(S.reshape(-1, 6)).reshape(200, 8, 4, 4)
    assert np.abs(R - T[:, None])[V].max() < 1e-9
    d = np.abs((S - Q[:, None] + np.pi) % (2 * np.pi) - np.pi).max(axis=2).min(axis=1)
    assert d.max() < 1e-9  # the original configuration is among the branches
    sols, excess = ur_ik_analytic_one(T[0])
    assert excess == 0.0
    np.testing.assert_allclose(np.array(sols), S[0][V[0]], atol=1e-12)


def test_whole_push_workspace_cold(solver: PusherIK) -> None:
    P = _push_targets_base(300, seed=1)
    for p in P:
        r = solver.solve(p)
        assert r.position_error_m < 1e-7
        assert r.axis_error < 1e-7
        assert np.all(r.q >= Q_LOWER) and np.all(r.q <= Q_UPPER)
        assert 0.1625 - 0.425 * math.sin(r.q[1]) > 0.05  # elbow up
        assert r.q[5] == HOME_Q[5]  # free yaw kept at the reference


def test_workspace_corners_and_box_edges_reachable(solver: PusherIK) -> None:
    T = default_T_world_base()
    for x in (-0.256, 0.0, 0.256):
        for y in (-0.256, 0.0, 0.256):
            for z in (0.015, 0.10):
                r = solve_ik_world([x, y, z], T)
                pw = T @ r.T_base_pusher
                np.testing.assert_allclose(pw[:3, 3], [x, y, z], atol=1e-7)
                np.testing.assert_allclose(pw[:3, 2], [0, 0, -1], atol=1e-7)


def test_warm_start_path_is_continuous(solver: PusherIK) -> None:
    """A 2 m pusher path at 9 mm steps: CLIK each step, small joint steps, no 2 pi jumps."""
    T = default_T_world_base()
    t = np.linspace(0, 2 * np.pi, 220)
    path = np.c_[0.2 * np.cos(t), 0.2 * np.sin(2 * t), np.full_like(t, 0.015)]
    q = solve_ik_world(path[0], T).q
    methods = set()
    for p in path[1:]:
        r = solve_ik_world(p, T, q)
        assert r.position_error_m < IKConfig().pos_tol_m  # 0.01 mm
        assert np.max(np.abs(r.q - q)) < 0.1
        assert abs(r.q[5] - q[5]) < 1e-9  # yaw joint untouched by the 5-DOF task
        methods.add(r.method)
        q = r.q
    assert methods == {"clik"}


def test_chord_steps_match_full_lm_steps(solver: PusherIK) -> None:
    """Chord steps (the last Jacobian's factor re-used) land on the same joints as a fresh
    Jacobian every step, from 9 mm and from 10 cm away."""
    full = PusherIK(IKConfig(chord_shrink=1e12))  # every step refreshes the Jacobian
    P = _push_targets_base(40, seed=11)
    rng = np.random.default_rng(2)
    for dist in (0.009, 0.10):
        for p in P:
            d = rng.normal(size=2)
            q0 = solver.solve(p + np.r_[dist * d / np.linalg.norm(d), 0.0]).q
            a, b = solver.solve(p, q0), full.solve(p, q0)
            assert a.method == b.method == "clik"
            assert a.position_error_m < 1e-5 and a.axis_error < 1e-5
            assert np.max(np.abs(a.q - b.q)) < 1e-4  # same solution branch, within tolerance
            assert a.iterations <= 6


def test_warm_start_keeps_unwrapped_angles(solver: PusherIK) -> None:
    p = _push_targets_base(1, seed=5)[0]
    q0 = solver.solve(p).q
    q_wrapped = q0.copy()
    for j in (0, 3, 5):  # the same pose, 2 pi away on three joints (inside the +-2 pi limits)
        q_wrapped[j] -= 2 * np.pi if q0[j] > 0 else -2 * np.pi
    r = solver.solve(p + [0.005, 0.0, 0.0], q_wrapped)
    assert np.max(np.abs(r.q - q_wrapped)) < 0.1
    # cold start with a far reference: branch nearest the reference, unwrapped to it
    r2 = solver.solve(p, None)
    big = solver.solve(p + [0.2, 0.1, 0.0], r2.q)  # 22 cm jump: CLIK or fallback, still near
    assert np.max(np.abs(big.q - r2.q)) < 2.0
    assert unwrap_to([3.0], [-3.0], [-7.0], [7.0]) is not None
    expected = np.full(6, 3.0 - 2 * np.pi)
    expected[2] = 3.0  # the elbow (+-pi) cannot take 3 - 2 pi
    np.testing.assert_allclose(unwrap_to(np.full(6, 3.0), np.full(6, -3.0), Q_LOWER, Q_UPPER), expected)


def test_warm_fallback_to_analytic_when_clik_jumps(solver: PusherIK) -> None:
    P = _push_targets_base(2, seed=9)
    q_far = solver.solve(P[0]).q
    q_far[0] += 2.5  # a pose far from any solution of P[1]
    r = solver.solve(P[1], q_far)
    assert r.position_error_m < 1e-7
    assert r.method in ("clik", "analytic-fallback")


def test_unreachable_says_how_far(solver: PusherIK) -> None:
    with pytest.raises(S2RError, match=r"mm out of the UR5e's reach"):
        solver.solve([1.5, 0.0, 0.015])
    with pytest.raises(S2RError, match=r"out of the UR5e's reach"):
        solver.solve([0.0, 0.0, 0.015])  # on the base axis
    with pytest.raises(S2RError, match="3 finite"):
        solver.solve([np.nan, 0.0, 0.0])
    try:
        solver.solve([1.5, 0.0, 0.015])
    except S2RError as exc:
        mm = float(str(exc).split(" is ")[1].split(" mm")[0])
        assert 500 < mm < 800  # the wrist is ~0.6 m beyond |a2| + |a3|


def test_joint_limits_respected() -> None:
    cfg = IKConfig(q_lower=(-np.pi,) * 6, q_upper=(np.pi,) * 6)
    s = PusherIK(cfg)
    for p in _push_targets_base(20, seed=2):
        r = s.solve(p)
        assert np.all(np.abs(r.q) <= np.pi + 1e-12)
    r = s.solve(_push_targets_base(1, seed=3)[0], np.array([3.1, -1.2, 2.0, -2.3, -1.57, 3.1]))
    assert np.all(np.abs(r.q) <= np.pi + 1e-12)


def test_tilted_tool_axis() -> None:
    axis = np.array([0.2, 0.0, -1.0]) / math.hypot(0.2, 1.0)
    s = PusherIK(IKConfig(tool_axis=tuple(axis)))
    p = _push_targets_base(1, seed=4)[0]
    r = s.solve(p)
    T = pusher_fk(r.q)
    np.testing.assert_allclose(T[:3, 3], p, atol=1e-7)
    np.testing.assert_allclose(T[:3, 2], axis, atol=1e-7)
    r2 = s.solve(p + [0.01, -0.01, 0.0], r.q)
    assert r2.method == "clik" and r2.position_error_m < 1e-5


def test_solve_ik_module_function_and_timing() -> None:
    P = _push_targets_base(60, seed=11)
    q = solve_ik(P[0]).q
    times = []
    for a, b in zip(P[:-1], P[1:]):
        mid = a + 0.01 * (b - a) / np.linalg.norm(b - a)
        r = solve_ik(mid, q)
        times.append(r.time_ms)
        assert r.position_error_m <= 1e-4
        q = solve_ik(b, q).q
    assert np.median(times) < 5.0  # generous: the benchmark measures the real figure
    np.testing.assert_allclose(dh_fk(HOME_Q)[:3, 2], [0, 0, -1], atol=1e-4)


def test_default_placement_keeps_push_workspace_comfortable(solver: PusherIK) -> None:
    """World x, y in [-0.24, 0.24] at the push height: >= 0.30 m from the base axis, and the
    elbow neither near straight (singular) nor folded (self-collision)."""
    T = default_T_world_base()
    g = np.linspace(-0.24, 0.24, 9)
    radii, elbows = [], []
    q = None
    for x in g:
        for y in g:
            r = solve_ik_world([x, y, 0.015], T, q)
            pb = r.T_base_pusher[:3, 3]
            radii.append(np.hypot(pb[0], pb[1]))
            elbows.append(abs(r.q[2]))
            q = r.q
    assert min(radii) >= 0.30
    assert 0.8 <= min(elbows) and max(elbows) <= 2.75
