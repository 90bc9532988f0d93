"""The frame of the block nearest the pusher: a Push-L state and its pusher targets seen
from the block being pushed.

A learner that sees the table in the world frame must learn the same push again at every
place and angle of the block; seen from the block, a push is one pattern wherever the
block lies. Session 16 (seeds 5000-5049, 200 demonstrations; `benchmarks/policy_levers.md`):
a nearest-neighbour lookup that carries the retrieved targets over in this frame instead
of as offsets from the pusher scores 0.555-0.601 (5-8/50) against 0.492-0.495 (5-6/50);
the plain MLP with inputs and targets in this frame 0.35-0.43 against 0.22-0.28; the state
diffusion policy (``PolicyConfig.frame = "block"``) 0.350 / 0.331 against 0.270 / 0.274.

Conventions (sim units, radians; layout of :mod:`policy.pushl.task`: state = 2 blocks x 7
keypoints x (u, v), then the pusher (u, v)):

* the **frame** of a state is the pose (u, v, theta) of the block whose outline is nearest
  the pusher (ties: L0), read from that block's keypoints by a 2-D Kabsch fit (exact for
  the simulation's keypoints; perception's keypoints give the least-squares pose), with
  that block's index ``j``;
* a point ``p`` (world) is ``R(theta)^T (p - (u, v))`` in the frame;
* a state in the frame lists the frame block's keypoints first, then the other block's,
  then the pusher, so the first 14 entries always belong to the block being pushed;
* :func:`frame_features` hand the frame's own pose to the learner (where the block is
  and which one it is), so nothing about the goal is lost;
* :func:`goal_features` (optional, ``PolicyConfig.goal_condition``) hand it the goal error
  in the frame as well: where the nearer goal tiling puts each keypoint, less where the
  keypoint is, so the last units of an insertion are read directly, not computed by the
  network from the frame's world pose.

Torch tensors throughout (the trainer and the runtime call these per batch).
"""

from __future__ import annotations

import numpy as np
import torch

from transforms.blocks import BLOCK_NAMES, BLOCKS, KEYPOINTS, WORKSPACE_SIZE

#: Keypoints per block and the width of a Push-L state's keypoint part.
N_KEYPOINTS = len(KEYPOINTS[BLOCK_NAMES[0]])
KEYPOINT_WIDTH = 2 * 2 * N_KEYPOINTS
#: State length of the layout these functions read (keypoints, then the pusher).
STATE_WIDTH = KEYPOINT_WIDTH + 2
#: Length of :func:`frame_features`.
FRAME_FEATURES = 5
#: Length of :func:`goal_features`: one (du, dv) per keypoint of both blocks.
GOAL_FEATURES = KEYPOINT_WIDTH
#: Scale (sim units) of the goal error's compression ``asinh(error / GOAL_SCALE)``: linear
#: within a few units of the goal (a 1-unit error is 0.25), logarithmic far from it (a
#: 200-unit error is 4.6), so the condition stays O(1) across the table.
GOAL_SCALE = 4.0

_KP = torch.as_tensor(np.stack([KEYPOINTS[n] for n in BLOCK_NAMES]), dtype=torch.float64)  # (2, K, 2), block frame
_OUTLINE = [torch.as_tensor(np.asarray(BLOCKS[n].outline), dtype=torch.float64) for n in BLOCK_NAMES]


def _rot(theta: torch.Tensor) -> torch.Tensor:
    """(...,) angles -> (..., 2, 2) rotations R(theta)."""
    c, s = torch.cos(theta), torch.sin(theta)
    return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)


def block_poses(states: torch.Tensor) -> torch.Tensor:
    """States (..., 30) -> the two blocks' poses (..., 2, 3) (u, v, theta), by a 2-D Kabsch
    fit of each block's 7 keypoints to :data:`transforms.blocks.KEYPOINTS`."""
    kp = states[..., :KEYPOINT_WIDTH].reshape(*states.shape[:-1], 2, N_KEYPOINTS, 2).double()
    q = _KP - _KP.mean(-2, keepdim=True)
    p = kp - kp.mean(-2, keepdim=True)
    H = torch.einsum("bki,...bkj->...bij", q, p)
    theta = torch.atan2(H[..., 0, 1] - H[..., 1, 0], H[..., 0, 0] + H[..., 1, 1])
    origin = kp.mean(-2) - torch.einsum("...bij,bj->...bi", _rot(theta), _KP.mean(-2))
    return torch.cat([origin, theta[..., None]], -1).to(states.dtype)


def _outline_distance(local: torch.Tensor, j: int) -> torch.Tensor:
    """Points (..., 2) in block ``j``'s frame -> their distance to its outline (...)."""
    a = _OUTLINE[j]
    ab = torch.roll(a, -1, 0) - a
    t = ((local[..., None, :] - a) * ab).sum(-1) / (ab * ab).sum(-1)
    near = a + t.clamp(0.0, 1.0)[..., None] * ab
    return (local[..., None, :] - near).norm(dim=-1).amin(-1)


def to_frame_points(points: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """World points (B, ..., 2) -> the frame ``pose`` (B, 3): ``R^T (p - (u, v))``."""
    shape = (pose.shape[0],) + (1,) * (points.dim() - 2) + (2,)
    d = points - pose[:, :2].reshape(shape)
    R = _rot(pose[:, 2]).reshape(pose.shape[0], *(1,) * (points.dim() - 2), 2, 2)
    return torch.einsum("...ji,...j->...i", R, d)


def from_frame_points(points: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`to_frame_points`: frame points (B, ..., 2) -> world."""
    shape = (pose.shape[0],) + (1,) * (points.dim() - 2) + (2,)
    R = _rot(pose[:, 2]).reshape(pose.shape[0], *(1,) * (points.dim() - 2), 2, 2)
    return torch.einsum("...ij,...j->...i", R, points) + pose[:, :2].reshape(shape)


def pusher_frame(states: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """States (B, 30) -> (j (B,) long, pose (B, 3)): the block whose outline is nearest the
    pusher, and its pose (ties go to L0)."""
    poses = block_poses(states)
    pusher = states[:, KEYPOINT_WIDTH:STATE_WIDTH]
    d = torch.stack([_outline_distance(to_frame_points(pusher.double(), poses[:, j].double()), j)
                     for j in range(2)], -1)
    j = (d[:, 1] < d[:, 0]).long()
    return j, poses[torch.arange(len(j)), j]


def _map_states(states: torch.Tensor, j: torch.Tensor, pose: torch.Tensor, points) -> torch.Tensor:
    """States (B, T, 30) with every point mapped by ``points`` (:func:`to_frame_points` or
    :func:`from_frame_points`) and the two blocks' keypoints swapped where ``j`` = 1 (the
    swap is its own inverse, so one function serves both ways)."""
    B, T, _ = states.shape
    pts = points(states[..., :STATE_WIDTH].reshape(B, T, STATE_WIDTH // 2, 2), pose)
    kp = pts[:, :, : 2 * N_KEYPOINTS].reshape(B, T, 2, N_KEYPOINTS * 2)
    swap = j.bool()[:, None, None]
    first = torch.where(swap, kp[:, :, 1], kp[:, :, 0])
    second = torch.where(swap, kp[:, :, 0], kp[:, :, 1])
    return torch.cat([first, second, pts[:, :, -1]], -1).to(states.dtype)


def states_to_frame(states: torch.Tensor, j: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """States (B, T, 30) (world) -> the frame (j, pose) of each window (B,): every point
    turned into the frame, the frame block's keypoints first."""
    return _map_states(states, j, pose, to_frame_points)


def states_from_frame(states: torch.Tensor, j: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`states_to_frame`: states (B, T, 30) in the frame (j, pose) of each
    window (B,) -> world states, L0's keypoints first again."""
    return _map_states(states, j, pose, from_frame_points)


def frame_features(j: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """(j (B,), pose (B, 3)) -> (B, 5): the frame's origin scaled to [-1, 1] over the
    workspace, cos and sin of its angle, and +-1 for L1 / L0 (a normalised condition)."""
    half = WORKSPACE_SIZE / 2.0
    return torch.cat([pose[:, :2] / half - 1.0, torch.cos(pose[:, 2:3]), torch.sin(pose[:, 2:3]),
                      (2.0 * j.to(pose.dtype) - 1.0)[:, None]], -1)


def goal_features(state: torch.Tensor, j: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """The goal error of world states (B, 30) seen from their frames (j (B,), pose (B, 3))
    -> (B, :data:`GOAL_FEATURES`): for each keypoint (the frame block's 7 first, as in
    :func:`states_to_frame`), ``asinh((goal - keypoint) / GOAL_SCALE)`` per frame axis,
    where ``goal`` is where the nearer of the two goal tilings
    (:data:`policy.pushl.goal_distance.TILING_KEYPOINTS`, the ranking's definition) puts
    that keypoint. Zero at a filled goal; turning the scene by a half turn about the goal
    centre leaves it unchanged (the two tilings turn into each other)."""
    from policy.pushl.goal_distance import TILING_KEYPOINTS, tiling_distances

    world = state[:, :STATE_WIDTH].double()
    tilings = torch.as_tensor(TILING_KEYPOINTS, dtype=torch.float64)  # (2, 14, 2)
    nearer = torch.as_tensor(tiling_distances(world[:, :KEYPOINT_WIDTH]).argmin(-1))  # (B,), ties: the nominal one
    goal_state = torch.cat([tilings[nearer].flatten(1), world[:, KEYPOINT_WIDTH:]], -1)
    framed = states_to_frame(torch.stack([world, goal_state], 1), j, pose.double())[..., :KEYPOINT_WIDTH]
    return torch.asinh((framed[:, 1] - framed[:, 0]) / GOAL_SCALE).to(state.dtype)


def window_to_frame(states: torch.Tensor, actions: torch.Tensor | None = None, current: int = -1,
                    goal: bool = False
                    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor, torch.Tensor, torch.Tensor]:
    """World windows -> the frame of each window's step ``current``.

    ``states`` (B, T, 30) and ``actions`` (B, T', 2) or None, sim units. Returns (states in
    the frame, actions in the frame or None, the condition's features: :func:`frame_features`
    (B, 5), followed with ``goal`` by :func:`goal_features` of step ``current`` (B, 28), the
    frame's pose (B, 3), for :func:`from_frame_points`, and the frame's block index (B,))."""
    j, pose = pusher_frame(states[:, current])
    s = states_to_frame(states, j, pose)
    a = None if actions is None else to_frame_points(actions.double(), pose.double()).to(actions.dtype)
    feats = frame_features(j, pose).to(states.dtype)
    if goal:
        feats = torch.cat([feats, goal_features(states[:, current], j, pose)], -1)
    return s, a, feats, pose, j
