"""The one definition of the Push-L blocks: geometry, goals and keypoints (SPEC section 3).

Everything here is in the **block frame** in **sim units** unless a function
says otherwise: the block body origin at (0, 0), +x / +y the body axes. In the
world the block frame ``block:<name>`` is the same origin scaled to metres
(``SimMapping.scale``), z = 0 on the block's bottom face, z up.

The simulation, the synthetic scene, perception and the policy all import
this module; nothing else may restate a block's shape or keypoints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Block names, in observation order.
BLOCK_NAMES: tuple[str, str] = ("L0", "L1")

#: Block height in metres (SPEC section 7).
BLOCK_HEIGHT_M = 0.030

#: Pusher (agent) radius in sim units; the real pusher cylinder has this radius at 1 mm / unit.
PUSHER_RADIUS = 15.0

#: Workspace size in sim units.
WORKSPACE_SIZE = 512.0


@dataclass(frozen=True)
class BlockSpec:
    """One L block.

    Attributes:
        name: ``"L0"`` or ``"L1"``.
        pieces: the two convex pieces (counter-clockwise vertices), block frame, sim units.
        outline: the outline of the union (counter-clockwise), block frame, sim units.
        cog: centre of gravity used by the simulation (plain mean of the piece
            centroids, not area-weighted), block frame, sim units.
        goal: goal pose (u, v, theta) in the simulation.
        color_rgb: default sRGB colour.
    """

    name: str
    pieces: tuple[NDArray[np.float64], NDArray[np.float64]]
    outline: NDArray[np.float64]
    cog: NDArray[np.float64]
    goal: tuple[float, float, float]
    color_rgb: tuple[int, int, int]

    @property
    def area(self) -> float:
        """Area in square sim units."""
        return float(sum(polygon_area(p) for p in self.pieces))

    @property
    def keypoints(self) -> NDArray[np.float64]:
        """The fixed keypoints (K, 2) in the block frame, sim units (see :data:`KEYPOINTS`)."""
        return KEYPOINTS[self.name]


def _rect(x0: float, x1: float, y0: float, y1: float) -> NDArray[np.float64]:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def polygon_area(poly: ArrayLike) -> float:
    """Signed area (shoelace; positive when counter-clockwise)."""
    P = np.asarray(poly, dtype=float)
    x, y = P[:, 0], P[:, 1]
    return float(0.5 * (np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def polygon_centroid(poly: ArrayLike) -> NDArray[np.float64]:
    """Area centroid of a simple polygon."""
    P = np.asarray(poly, dtype=float)
    x, y = P[:, 0], P[:, 1]
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    a = cross.sum() / 2.0
    cx = ((x + np.roll(x, -1)) * cross).sum() / (6 * a)
    cy = ((y + np.roll(y, -1)) * cross).sum() / (6 * a)
    return np.array([cx, cy])


def _make_block(name: str, pieces, outline, goal, color) -> BlockSpec:
    pieces = tuple(np.asarray(p, dtype=float) for p in pieces)
    cog = np.mean([polygon_centroid(p) for p in pieces], axis=0)
    return BlockSpec(name, pieces, np.asarray(outline, dtype=float), cog, goal, color)


BLOCKS: dict[str, BlockSpec] = {
    "L0": _make_block(
        "L0",
        (_rect(-60, 60, 0, 30), _rect(-30, 60, 30, 60)),
        [[-60, 0], [60, 0], [60, 60], [-30, 60], [-30, 30], [-60, 30]],
        (300.0, 200.0, math.pi / 4),
        (31, 119, 180),
    ),
    "L1": _make_block(
        "L1",
        (_rect(-60, 60, 0, 30), _rect(30, 60, 30, 60)),
        [[-60, 0], [60, 0], [60, 60], [30, 60], [30, 30], [-60, 30]],
        (236.0, 264.0, 5 * math.pi / 4),
        (255, 127, 14),
    ),
}

#: Fixed keypoints per block, block frame, sim units: the six outline corners
#: (counter-clockwise from the bottom-left) followed by the centre of gravity.
#: Order is part of the observation layout: never reorder.
KEYPOINTS: dict[str, NDArray[np.float64]] = {
    name: np.vstack([spec.outline, spec.cog[None]]) for name, spec in BLOCKS.items()
}

#: Number of keypoints per block.
NUM_KEYPOINTS = 7

#: Table colour, sRGB (SPEC section 7).
TABLE_RGB: tuple[int, int, int] = (200, 200, 200)


def pose_matrix2d(pose: ArrayLike) -> NDArray[np.float64]:
    """3x3 homogeneous 2D transform of a planar pose (u, v, theta)."""
    u, v, th = np.asarray(pose, dtype=float).reshape(3)
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s, u], [s, c, v], [0.0, 0.0, 1.0]])


def transform_points2d(pose: ArrayLike, points: ArrayLike) -> NDArray[np.float64]:
    """Points (N, 2) in the block frame -> the pose's parent frame (same units)."""
    u, v, th = np.asarray(pose, dtype=float).reshape(3)
    c, s = math.cos(th), math.sin(th)
    P = np.asarray(points, dtype=float)
    return P @ np.array([[c, s], [-s, c]]) + np.array([u, v])


def keypoints_at(name: str, pose: ArrayLike) -> NDArray[np.float64]:
    """Keypoints (K, 2) of block ``name`` at planar pose (u, v, theta), in the pose's frame."""
    return transform_points2d(pose, KEYPOINTS[name])


def outline_at(name: str, pose: ArrayLike) -> NDArray[np.float64]:
    """Outline (6, 2) of block ``name`` at planar pose (u, v, theta)."""
    return transform_points2d(pose, BLOCKS[name].outline)


def goal_rectangle() -> NDArray[np.float64]:
    """Outline of the union of both goals (the 120 x 90 rectangle), sim units.

    Computed from the two goals so it cannot disagree with them.
    """
    pts = np.vstack([outline_at(n, BLOCKS[n].goal) for n in BLOCK_NAMES])
    return pts


def goal_rectangle_centre() -> NDArray[np.float64]:
    """Centre (u, v) of the goal rectangle (the two goals' union), sim units.

    Turning the whole scene by pi about this point maps the nominal tiling onto the swapped
    one (the blocks exchange goal areas); both count as success.
    """
    import shapely.geometry as sg
    import shapely.ops

    polys = [sg.Polygon(outline_at(n, BLOCKS[n].goal)) for n in BLOCK_NAMES]
    return np.asarray(shapely.ops.unary_union(polys).minimum_rotated_rectangle.centroid.coords[0])


def block_vertices_m(name: str, scale: float = 0.001) -> NDArray[np.float64]:
    """Outline (6, 2) in metres in the block frame ``block:<name>`` (``scale`` m per sim unit)."""
    return BLOCKS[name].outline * scale


def keypoints_m(name: str, scale: float = 0.001) -> NDArray[np.float64]:
    """Keypoints (K, 3) in metres in the block frame (z at half height)."""
    kp = KEYPOINTS[name] * scale
    return np.hstack([kp, np.full((len(kp), 1), BLOCK_HEIGHT_M / 2)])
