"""The scripted Push-L expert solves fixed seeds (deterministic: same result every run)."""

from __future__ import annotations

import numpy as np
import pytest

from policy.pushl.env import PushLEnv
from policy.pushl.evaluate import run_episode
from policy.pushl.expert import ExpertConfig, ExpertPolicy, target_poses, wall_excess
from policy.pushl.task import evaluate_poses
from transforms.blocks import BLOCK_NAMES, outline_at


def test_swapped_targets_tile_the_goal_rectangle() -> None:
    assert evaluate_poses(target_poses(False))["success"] is True
    assert evaluate_poses(target_poses(True))["success"] is True


def test_wall_excess_measures_depth_into_a_wall() -> None:
    poses = target_poses(False)
    assert wall_excess(poses) == 0.0
    # move L1 so that its highest outline vertex sits 5 units past the top wall's face (504)
    moved = poses.copy()
    top = outline_at(BLOCK_NAMES[1], moved[1])[:, 1].max()
    moved[1, 1] += 504.0 - top + 5.0
    V = outline_at(BLOCK_NAMES[1], moved[1])
    expected = float(np.clip(V[:, 1] - 503.0, 0.0, None).sum())  # 1 unit of slack
    assert expected >= 4.0
    assert wall_excess(moved) == pytest.approx(expected, abs=1e-9)


# 100030: before the wall penalty the expert forced L1 through the top wall and lost it
@pytest.mark.parametrize("seed, max_steps", [(100000, 300), (100022, 300), (100030, 500)])
def test_expert_solves_fixed_seeds(seed: int, max_steps: int) -> None:
    r = run_episode(ExpertPolicy(), PushLEnv(), seed=seed, max_steps=max_steps)
    assert r.success is True
    assert r.steps < max_steps
    # piecewise-linear targets: nearly every step moves the target by at most the approach
    # speed (a new primitive restarts from the lagging pusher: rare jumps up to ~35 units),
    # and many steps keep the previous direction and speed (zero second difference)
    step = np.linalg.norm(np.diff(r.actions, axis=0), axis=1)
    assert np.mean(step <= ExpertConfig().approach_speed + 1e-6) > 0.97
    assert step.max() < 40.0
    second = np.linalg.norm(np.diff(r.actions, n=2, axis=0), axis=1)
    assert np.mean(second < 1e-6) > 0.2
