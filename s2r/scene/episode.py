"""Scene contents over time for synthetic recordings: initial block poses from the Push-L
reset distribution, small random motion between frames, calibration-board view poses.

All poses are world planar poses (x, y, yaw) in metres / radians unless stated.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from shapely.geometry import Point, Polygon

from transforms.blocks import BLOCK_NAMES, BLOCKS, PUSHER_RADIUS, transform_points2d
from transforms.rigid import make_T, rotation_about_z
from transforms.sim_mapping import SimMapping


def reset_sim_state(seed: int) -> NDArray[np.float64]:
    """The Push-L initial state (8,) ``[u0 v0 th0 u1 v1 th1 au av]`` (sim units) of ``seed``
    (SPEC section 3; :func:`policy.pushl.task.reset_state`)."""
    from policy.pushl.task import reset_state

    return np.asarray(reset_state(int(seed)), dtype=float)


def block_polygon(name: str, pose2d: NDArray, scale: float) -> Polygon:
    """Outline of block ``name`` at world pose (x, y, yaw), metres."""
    return Polygon(transform_points2d(pose2d, BLOCKS[name].outline * scale))


def blocks_overlap(poses: dict[str, NDArray], scale: float, clearance: float = 0.0) -> bool:
    a, b = (block_polygon(n, poses[n], scale) for n in BLOCK_NAMES)
    return a.distance(b) <= clearance if clearance > 0 else a.intersects(b) and a.intersection(b).area > 1e-12


def separate_blocks(poses: dict[str, NDArray], scale: float, step_m: float = 0.005, clearance: float = 0.002) -> dict[str, NDArray]:
    """Move L1 away from L0 (along the line between their outlines' centroids) until they are
    ``clearance`` apart; the reset distribution can spawn overlapping blocks."""
    out = {n: np.asarray(p, dtype=float).copy() for n, p in poses.items()}
    a = block_polygon("L0", out["L0"], scale)
    for _ in range(400):
        b = block_polygon("L1", out["L1"], scale)
        if a.distance(b) > clearance:
            break
        d = np.array(b.centroid.coords[0]) - np.array(a.centroid.coords[0])
        n = np.linalg.norm(d)
        d = d / n if n > 1e-9 else np.array([1.0, 0.0])
        out["L1"][:2] += step_m * d
    return out


def initial_poses(seed: int, mapping: SimMapping | None = None) -> tuple[dict[str, NDArray], NDArray]:
    """World block poses ``{name: (x, y, yaw)}`` and the pusher (x, y) for ``seed``, blocks
    separated if the reset spawned them overlapping."""
    mp = mapping or SimMapping()
    s = reset_sim_state(seed)
    poses = {n: mp.sim_to_world_pose2d(s[3 * k : 3 * k + 3]) for k, n in enumerate(BLOCK_NAMES)}
    poses = separate_blocks(poses, mp.scale)
    return poses, mp.sim_to_world_xy(s[6:8])


def pusher_height(xy: NDArray, poses: dict[str, NDArray], scale: float, push_height: float, lift: float = 0.06) -> float:
    """``push_height`` where the pusher (radius 15 sim units) is clear of the blocks, else ``lift``."""
    r = PUSHER_RADIUS * scale
    p = Point(float(xy[0]), float(xy[1]))
    clear = all(block_polygon(n, poses[n], scale).distance(p) > r + 0.002 for n in BLOCK_NAMES)
    return push_height if clear else lift


def random_motion(
    rng: np.random.Generator,
    poses: dict[str, NDArray],
    pusher_xy: NDArray,
    scale: float,
    step_m: float = 0.003,
    step_rad: float = math.radians(1.5),
    limit_m: float = 0.2,
) -> tuple[dict[str, NDArray], NDArray]:
    """One small random step of every block (N(0, step_m) in x, y; N(0, step_rad) in yaw)
    and the pusher, rejected per block when it would overlap the other block or leave
    ``|x|, |y| <= limit_m``."""
    out = {n: p.copy() for n, p in poses.items()}
    for n in BLOCK_NAMES:
        trial = out[n] + np.array([*rng.normal(0, step_m, 2), rng.normal(0, step_rad)])
        cand = {**out, n: trial}
        if np.all(np.abs(trial[:2]) <= limit_m) and not blocks_overlap(cand, scale, clearance=0.001):
            out = cand
    p = np.clip(np.asarray(pusher_xy, dtype=float) + rng.normal(0, 2 * step_m, 2), -limit_m, limit_m)
    return out, p


def board_view_poses(
    rng: np.random.Generator,
    n: int,
    centre_board: NDArray,
    max_tilt_rad: float = math.radians(35),
    xy_range_m: float = 0.10,
    z_range_m: tuple[float, float] = (0.0, 0.15),
    lying_first: bool = True,
    thickness_m: float = 0.004,
) -> list[NDArray[np.float64]]:
    """``n`` board poses ``T_world_board`` with the printed face up (board z = -world z up
    to a tilt), the board centre (``centre_board``, board frame, e.g. the mean of
    ``BoardSpec.outline()``) within ``xy_range_m`` of the origin. With ``lying_first`` the
    first pose lies flat on the table, centred (printed face at z = thickness)."""
    centre_b = np.asarray(centre_board, dtype=float).reshape(3)
    w = 2 * float(np.max(np.abs(centre_b[:2])))
    out = []
    for i in range(n):
        if i == 0 and lying_first:
            R = rotation_about_z(0.0) @ np.diag([1.0, -1.0, -1.0])
            c = np.array([0.0, 0.0, thickness_m])
        else:
            yaw = rng.uniform(-math.pi, math.pi)
            tilt = rng.uniform(0, max_tilt_rad)
            axis_az = rng.uniform(-math.pi, math.pi)
            axis = np.array([math.cos(axis_az), math.sin(axis_az), 0.0])
            K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
            R_tilt = np.eye(3) + math.sin(tilt) * K + (1 - math.cos(tilt)) * K @ K
            R = R_tilt @ rotation_about_z(yaw) @ np.diag([1.0, -1.0, -1.0])
            c = np.array([*rng.uniform(-xy_range_m, xy_range_m, 2), rng.uniform(*z_range_m) + 0.5 * w * math.sin(tilt)])
        out.append(make_T(R, c - R @ centre_b))
    return out
