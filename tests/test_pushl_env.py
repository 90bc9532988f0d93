"""Push-L simulation: geometry, scoring, reset distribution, state round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
import shapely.ops

from policy.pushl.env import PushLEnv
from policy.pushl.render import render_state
from policy.pushl.task import (
    GOAL_AREAS,
    GOAL_POLYGONS,
    OBS_DIM,
    evaluate_poses,
    independent_angles_state,
    observation_from_state,
    reset_state,
)
from transforms.blocks import BLOCKS, keypoints_at

GOALS = np.array([BLOCKS["L0"].goal, BLOCKS["L1"].goal], dtype=float)


@pytest.fixture(scope="module")
def env() -> PushLEnv:
    return PushLEnv()


def test_block_and_goal_areas() -> None:
    assert BLOCKS["L0"].area == pytest.approx(6300.0)
    assert BLOCKS["L1"].area == pytest.approx(4500.0)
    assert GOAL_AREAS == pytest.approx((6300.0, 4500.0))
    union = shapely.ops.unary_union(GOAL_POLYGONS)
    assert union.area == pytest.approx(10800.0)
    assert GOAL_POLYGONS[0].intersection(GOAL_POLYGONS[1]).area == 0.0
    # the goals form one 120 x 90 rectangle, up to the SPEC's rounding of the L1 goal
    # to whole units (exact tiling: (236.36, 263.64)), which leaves a 0.51-unit seam
    rect = union.minimum_rotated_rectangle
    x, y = rect.exterior.coords.xy
    sides = sorted(math.dist((x[i], y[i]), (x[i + 1], y[i + 1])) for i in range(2))
    assert sides == pytest.approx([90.0, 120.0], abs=0.6)
    assert rect.area == pytest.approx(10800.0, rel=0.01)


def test_goals_exactly_give_success_and_reward_one() -> None:
    ev = evaluate_poses(GOALS)
    assert ev["success"] is True
    assert ev["reward"] == pytest.approx(1.0)
    assert ev["coverage"] == pytest.approx(1.0)


def test_swapped_goals_succeed() -> None:
    c = np.asarray(shapely.ops.unary_union(GOAL_POLYGONS).centroid.coords[0])
    swapped = GOALS.copy()
    swapped[:, :2] = 2 * c - GOALS[:, :2]  # the whole rectangle turned by pi about its centre
    swapped[:, 2] += math.pi
    ev = evaluate_poses(swapped)
    assert ev["overlaps"][0][1] > 1000.0  # L0 now covers part of L1's goal
    assert ev["success"] is True
    assert ev["coverage"] > 0.99
    assert ev["reward"] == pytest.approx(1.0)


def _offset_for_coverage(target: float) -> np.ndarray:
    """Poses with L0 slid away from L1 until the summed coverage equals ``target``."""
    d_hat = (GOALS[0, :2] - GOALS[1, :2]) / np.linalg.norm(GOALS[0, :2] - GOALS[1, :2])
    lo, hi = 0.0, 100.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        poses = GOALS.copy()
        poses[0, :2] += mid * d_hat
        if evaluate_poses(poses)["coverage"] > target:
            lo = mid
        else:
            hi = mid
    poses = GOALS.copy()
    poses[0, :2] += 0.5 * (lo + hi) * d_hat
    return poses


@pytest.mark.parametrize("coverage, success", [(0.89, False), (0.91, True)])
def test_success_threshold(coverage: float, success: bool) -> None:
    ev = evaluate_poses(_offset_for_coverage(coverage))
    assert ev["coverage"] == pytest.approx(coverage, abs=1e-6)
    assert ev["success"] is success
    # reward = (c0 + c1) / 1.8 with L1 exactly on its goal
    c0 = (coverage * 10800.0 - 4500.0) / 6300.0
    assert ev["reward"] == pytest.approx(min(1.0, (c0 + 1.0) / 1.8), abs=1e-6)


def test_far_away_blocks_score_zero() -> None:
    ev = evaluate_poses([[100.0, 100.0, 0.0], [400.0, 420.0, 1.0]])
    assert ev["reward"] == 0.0 and ev["success"] is False


def test_seed_gives_same_episode_twice(env: PushLEnv) -> None:
    actions = [(200.0 + 10 * k, 180.0 + 5 * k) for k in range(15)]
    runs = []
    for _ in range(2):
        obs, info = env.reset(seed=100007)
        traj = [obs]
        for a in actions:
            traj.append(env.step(a)[0])
        runs.append(np.array(traj))
    assert np.array_equal(runs[0], runs[1])


def test_reset_distribution_matches_spec() -> None:
    s = reset_state(100000)
    angle = np.random.RandomState(100000).randn() * 2 * np.pi - np.pi
    assert s[2] == angle and s[5] == angle
    rs = np.random.RandomState(100000)
    expect = [rs.randint(50, 450) for _ in range(2)] + [rs.randint(100, 400) for _ in range(4)]
    assert s[[6, 7, 0, 1, 3, 4]].tolist() == expect
    for seed, angle in [(0, 0.0), (1, math.pi / 2), (2, math.pi), (3, -math.pi / 2), (19, -math.pi / 2)]:
        st = reset_state(seed)
        assert st[2] == angle and st[5] == angle
    st = reset_state(19)
    assert 60 <= st[0] < 450 and 430 <= st[1] < 450


@given(st.integers(51, 2**31 - 2))
@settings(max_examples=40, deadline=None)
def test_independent_angles_keep_the_seed_positions_and_turn_only_l1(seed: int) -> None:
    s, base = independent_angles_state(seed), reset_state(seed)
    assert np.array_equal(s[[0, 1, 2, 3, 4, 6, 7]], base[[0, 1, 2, 3, 4, 6, 7]])  # L1's angle alone changes
    rs = np.random.RandomState(seed)
    rs.randn()
    assert s[5] == rs.randn() * 2 * np.pi - np.pi


def test_independent_angles_differ_and_refuse_the_wall_seeds() -> None:
    starts = np.array([independent_angles_state(s) for s in range(1000, 4000)])
    # two independent N(-pi, (2 pi)^2) angles: uncorrelated, their difference has sd 2 pi sqrt(2) = 8.9 rad
    assert abs(np.corrcoef(starts[:, 2], starts[:, 5])[0, 1]) < 0.06
    assert 8.4 < np.std(starts[:, 5] - starts[:, 2]) < 9.4
    with pytest.raises(ValueError, match="seed 50 must be > 50"):
        independent_angles_state(50)


def test_set_state_reads_back_exactly(env: PushLEnv) -> None:
    state = np.array([150.25, 200.5, 0.7, 350.125, 330.0, -2.2, 60.0, 480.5])
    env.set_state(state)
    assert np.array_equal(env.get_state(), state)
    obs = env.observation()
    assert obs.shape == (OBS_DIM,)
    assert np.allclose(obs[:14], keypoints_at("L0", state[0:3]).ravel())
    assert np.allclose(obs[14:28], keypoints_at("L1", state[3:6]).ravel())
    assert np.array_equal(obs[28:], state[6:])
    assert np.allclose(observation_from_state(state), obs)


def test_save_restore_round_trip(env: PushLEnv) -> None:
    env.reset(seed=100003)
    for _ in range(5):
        env.step((250.0, 250.0))
    snap = env.save()
    before = env.get_state()
    for _ in range(5):
        env.step((100.0, 400.0))
    env.restore(snap)
    assert np.array_equal(env.get_state(), before)
    assert env.save() == snap


def test_pusher_reaches_target_and_pushes(env: PushLEnv) -> None:
    env.reset(state=[100.0, 100.0, 0.0, 400.0, 100.0, 0.0, 250.0, 400.0])
    for _ in range(30):
        env.step((250.0, 300.0))
    assert np.allclose(env.agent_pos, (250.0, 300.0), atol=0.5)
    # push L0's left face (x = -60) towards +u: the block moves +u
    env.reset(state=[200.0, 200.0, 0.0, 400.0, 400.0, 0.0, 120.0, 215.0])
    for k in range(20):
        env.step((120.0 + 5 * (k + 1), 215.0))
    st = env.get_state()
    assert st[0] > 230.0 and abs(st[1] - 200.0) < 10.0


def test_render_shapes_and_colours() -> None:
    img = render_state([300.0, 200.0, math.pi / 4, 236.0, 264.0, 5 * math.pi / 4, 100.0, 100.0], 128)
    assert img.shape == (128, 128, 3) and img.dtype == np.uint8
    # L0 drawn at its goal: the pixel at L0's centre of gravity has L0's colour
    cog = keypoints_at("L0", BLOCKS["L0"].goal)[-1]
    px = int(cog[0] * 128 / 512), int((512 - cog[1]) * 128 / 512)
    assert tuple(img[px[1], px[0]]) == BLOCKS["L0"].color_rgb
