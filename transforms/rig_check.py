"""Self-checks of a rig's transforms: round trips and a plain-words description of every camera.

Used by ``s2r verify transforms``. All distances in metres, angles in degrees
in the report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from transforms.frame_graph import FrameGraph
from transforms.rig import CameraModel, Rig
from transforms.rigid import apply, invert, rigid_problem
from transforms.sim_mapping import wrap_angle

#: Round-trip tolerance (m): anything above is a failure (floating-point error is ~1e-16).
ROUNDTRIP_TOL_M = 1e-9


@dataclass
class CameraDescription:
    """Where a camera is and what it sees, in world (metres / degrees)."""

    name: str
    position: list[float]
    distance_to_centre_m: float
    height_m: float
    azimuth_deg: float
    tilt_below_horizontal_deg: float
    looks_at_table_xy: list[float] | None
    workspace_corners_in_view: int
    workspace_corners_total: int
    corners_seen: list[bool] = field(default_factory=list)

    def sentence(self) -> str:
        p = self.position
        look = (
            f"its optical axis meets the table at ({self.looks_at_table_xy[0]:+.3f}, {self.looks_at_table_xy[1]:+.3f}) m"
            if self.looks_at_table_xy is not None
            else "its optical axis never meets the table (it looks up or sideways)"
        )
        return (
            f"{self.name}: at ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}) m, {self.distance_to_centre_m:.3f} m from the "
            f"workspace centre, {self.height_m:.3f} m above the table, azimuth {self.azimuth_deg:+.1f} deg, "
            f"tilted {self.tilt_below_horizontal_deg:.1f} deg below horizontal; {look}; sees "
            f"{self.workspace_corners_in_view}/{self.workspace_corners_total} workspace corners"
        )


@dataclass
class RigCheckReport:
    """Result of :func:`check_rig`."""

    ok: bool
    max_roundtrip_error_m: float
    roundtrip_errors_m: dict[str, float]
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    cameras: list[CameraDescription] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "max_roundtrip_error_m": self.max_roundtrip_error_m,
            "roundtrip_errors_m": self.roundtrip_errors_m,
            "problems": self.problems,
            "warnings": self.warnings,
            "cameras": [c.__dict__ | {"description": c.sentence()} for c in self.cameras],
        }


def project(cam: CameraModel, p_cam: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pinhole projection (no distortion) of camera-frame points (N, 3) to pixels (N, 2)."""
    z = p_cam[:, 2:3]
    return (p_cam[:, :2] / z) * np.array([cam.fx, cam.fy]) + np.array([cam.cx, cam.cy])


def describe_camera(cam: CameraModel, rig: Rig) -> CameraDescription:
    """Plain-words geometry of one camera relative to the workspace centre (world origin)."""
    T = cam.T_world_cam
    assert T is not None
    pos = T[:3, 3]
    axis = T[:3, 2]
    centre = (rig.workspace.min + rig.workspace.max) / 2
    centre[2] = 0.0
    look = None
    if axis[2] < -1e-9:
        s = -pos[2] / axis[2]
        look = [float(v) for v in (pos + s * axis)[:2]]
    lo, hi = rig.workspace.min, rig.workspace.max
    corners = np.array([[x, y, 0.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
    pc = apply(invert(T), corners)
    in_front = pc[:, 2] > 1e-6
    uv = project(cam, np.where(in_front[:, None], pc, 1.0))
    inside = in_front & (uv[:, 0] >= 0) & (uv[:, 0] <= cam.width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= cam.height - 1)
    rel = pos - centre
    return CameraDescription(
        name=cam.name,
        position=[float(v) for v in pos],
        distance_to_centre_m=float(np.linalg.norm(rel)),
        height_m=float(pos[2]),
        azimuth_deg=math.degrees(math.atan2(rel[1], rel[0])),
        tilt_below_horizontal_deg=math.degrees(math.asin(float(np.clip(-axis[2], -1, 1)))),
        looks_at_table_xy=look,
        workspace_corners_in_view=int(inside.sum()),
        workspace_corners_total=4,
        corners_seen=[bool(v) for v in inside],
    )


def build_frame_graph(rig: Rig) -> FrameGraph:
    """world, every camera, and (when the rig places the robot) base, tool-free."""
    g = FrameGraph()
    for name, cam in rig.cameras.items():
        if cam.T_world_cam is not None:
            g.add("world", name, cam.T_world_cam)
    if rig.T_world_base is not None:
        g.add("world", "base", rig.T_world_base)
    return g


def check_rig(rig: Rig, n_samples: int = 200, seed: int = 0) -> RigCheckReport:
    """Validate every transform of ``rig`` and run round trips on sample points.

    Round trips: sim -> world -> base -> world -> sim (on sim points spread over the
    workspace, with planar poses), and world -> camera -> world for every camera.
    """
    rng = np.random.default_rng(seed)
    problems: list[str] = []
    warnings: list[str] = []
    errors: dict[str, float] = {}

    for name, cam in rig.cameras.items():
        if cam.T_world_cam is None:
            problems.append(f"camera '{name}' has no T_world_cam")
            continue
        why = rigid_problem(cam.T_world_cam, tol=1e-9)
        if why is not None:
            problems.append(f"camera '{name}': T_world_cam {why}")
    if rig.T_world_base is None:
        warnings.append("rig has no robot.T_world_base: the base round trip is skipped")
    else:
        why = rigid_problem(rig.T_world_base, tol=1e-9)
        if why is not None:
            problems.append(f"robot.T_world_base {why}")

    graph = build_frame_graph(rig)
    m = rig.sim_mapping
    uv = rng.uniform(0.0, 512.0, size=(n_samples, 2))
    theta = rng.uniform(-math.pi, math.pi, size=(n_samples, 1))
    # sim -> world (-> base -> world) -> sim
    p_world = m.sim_to_world_point(uv)
    if graph.has("base"):
        T_base_world = graph.get("base", "world")
        T_world_base = graph.get("world", "base")
        p_world_back = apply(T_world_base, apply(T_base_world, p_world))
    else:
        p_world_back = p_world
    uv_back = m.world_to_sim_xy(p_world_back[:, :2])
    errors["sim_world_base_world_sim"] = float(np.max(np.linalg.norm(uv_back - uv, axis=1)) * m.scale)
    pose = np.hstack([uv, theta])
    pose_back = m.world_to_sim_pose2d(m.sim_to_world_pose2d(pose))
    dth = np.abs(wrap_angle(pose_back[:, 2] - pose[:, 2]))
    errors["sim_pose2d_roundtrip"] = float(
        max(np.max(np.linalg.norm(pose_back[:, :2] - uv, axis=1)) * m.scale, np.max(dth) * 0.1)
    )  # 0.1 m lever arm converts the angle error to metres at a block's size
    # world -> camera -> world
    table = np.column_stack(
        [
            rng.uniform(rig.workspace.min[0], rig.workspace.max[0], n_samples),
            rng.uniform(rig.workspace.min[1], rig.workspace.max[1], n_samples),
            rng.uniform(rig.workspace.min[2], rig.workspace.max[2], n_samples),
        ]
    )
    for name in rig.cameras:
        if not graph.has(name):
            continue
        p_cam = apply(graph.get(name, "world"), table)
        back = apply(graph.get("world", name), p_cam)
        errors[f"world_{name}_world"] = float(np.max(np.linalg.norm(back - table, axis=1)))
        if graph.has("base"):
            # a chain through two edges: base -> world -> cam and back
            p_c = apply(graph.get(name, "base"), apply(graph.get("base", "world"), table))
            back2 = apply(graph.get("world", name), p_c)
            errors[f"world_base_{name}_world"] = float(np.max(np.linalg.norm(back2 - table, axis=1)))

    max_err = max(errors.values()) if errors else float("nan")
    for key, e in errors.items():
        if not e <= ROUNDTRIP_TOL_M:
            problems.append(f"round trip {key} has error {e:.3g} m > {ROUNDTRIP_TOL_M:g} m")

    cams = []
    for name, cam in rig.cameras.items():
        if cam.T_world_cam is None:
            continue
        d = describe_camera(cam, rig)
        cams.append(d)
        if d.looks_at_table_xy is None:
            problems.append(f"camera '{name}' does not look down at the table (optical axis z = {cam.T_world_cam[2, 2]:+.3f})")
    if cams:
        seen_by = np.sum([c.corners_seen for c in cams], axis=0)
        lo, hi = rig.workspace.min, rig.workspace.max
        corner_xy = [(x, y) for x in (lo[0], hi[0]) for y in (lo[1], hi[1])]
        for (x, y), n in zip(corner_xy, seen_by):
            if n < min(2, len(cams)):
                warnings.append(
                    f"workspace corner ({x:+.3f}, {y:+.3f}) m is seen by {int(n)} camera(s): "
                    "aim a camera at it so that at least two see every corner"
                )
    return RigCheckReport(not problems, max_err, errors, problems, warnings, cams)
