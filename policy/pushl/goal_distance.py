"""How far a Push-L state's blocks are from filling the goal: the score that ranks a state
policy's candidate plans (:attr:`policy.diffusion.config.DiffusionConfig.num_candidates`).

The goal rectangle (120 x 90 sim units) is symmetric under a half turn about its centre, and
turning the goal tiling by a half turn puts L0 on L1's goal pose and L1 on L0's: a second
tiling that fills the same rectangle, which the task's summed-coverage test accepts (SPEC
section 3: overlaps of all four block-goal pairs). So the distance of a state is the
smaller of its distances to the two tilings, where the distance to one tiling is the mean
distance (sim units) of the 14 keypoints (7 per block) to where that tiling puts them.

Zero at a filled goal, smooth in the block poses, and unlike the task's reward not flat
(zero) while the blocks are far from the goal: a plan that brings the blocks nearer ranks
higher anywhere on the table.
"""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from policy.pushl.expert import target_poses
from transforms.blocks import BLOCK_NAMES, NUM_KEYPOINTS, keypoints_at

#: The keypoints (2 tilings, 2 blocks x 7, 2) the goal tilings put the blocks' keypoints at,
#: sim units: [0] the nominal tiling, [1] the swapped one (the expert's
#: :func:`policy.pushl.expert.target_poses`, the one definition of both).
TILING_KEYPOINTS: NDArray[np.float64] = np.stack([
    np.concatenate([keypoints_at(name, pose) for name, pose in zip(BLOCK_NAMES, target_poses(swapped))])
    for swapped in (False, True)
])


def tiling_distances(keypoints: ArrayLike | torch.Tensor) -> NDArray[np.float64]:
    """Keypoints (..., 28) (L0's 7 then L1's 7, (u, v) pairs, world frame, sim units) -> the
    mean keypoint distance (..., 2) to each goal tiling of :data:`TILING_KEYPOINTS`, sim units."""
    kp = keypoints.detach().cpu().double().numpy() if isinstance(keypoints, torch.Tensor) else np.asarray(keypoints, float)
    if kp.shape[-1] != 4 * NUM_KEYPOINTS:
        raise ValueError(f"goal_distance: expected (..., {4 * NUM_KEYPOINTS}) keypoints, got shape {kp.shape}")
    pts = kp.reshape(*kp.shape[:-1], 1, 2 * NUM_KEYPOINTS, 2)
    return np.linalg.norm(pts - TILING_KEYPOINTS, axis=-1).mean(-1)


def goal_distance(keypoints: ArrayLike | torch.Tensor) -> NDArray[np.float64]:
    """Keypoints (..., 28) (as :func:`tiling_distances`) -> the mean keypoint distance (...,)
    to the nearer of the two goal tilings, sim units."""
    return tiling_distances(keypoints).min(-1)
