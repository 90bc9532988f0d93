"""Rig files (SPEC section 5): cameras with intrinsics and ``T_world_cam``, plus project keys.

File layout (YAML)::

    format: s2r.rig
    version: 1
    cameras:
      cam0: {width, height, K (3x3), dist [k1 k2 p1 p2 k3], depth_scale, T_world_cam (4x4)}
    robot:                       # project key, optional
      T_world_base: 4x4          # controller ``base`` frame in world
      tcp_offset_m: 0.12         # T_tool0_pusher: pure offset along tool z
    sim_mapping: {scale, rotation, sim_origin, offset_xy, push_height}   # optional
    workspace: {min: [x, y, z], max: [x, y, z]}                           # optional, metres, world

Readers ignore keys they do not know. Errors name the file, the camera and the field.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml
from numpy.typing import NDArray

from s2r.core.atomic import write_text_atomic
from s2r.core.errors import ConfigError
from transforms.rigid import as_matrix_list, rigid_problem, rigid_reason
from transforms.sim_mapping import SimMapping
from s2r.core.yaml_file import load_yaml

#: Largest pusher-tip offset along tool z accepted (m).
TCP_OFFSET_MAX_M = 0.5

RIG_FORMAT = "s2r.rig"
RIG_VERSION = 1


@dataclass
class CameraModel:
    """A pinhole RGB-D camera. ``K`` in pixels (OpenCV convention, pixel centres at
    integer coordinates), ``dist`` = (k1, k2, p1, p2, k3), ``depth_scale`` metres per
    depth unit, ``T_world_cam`` maps the OpenCV optical frame (x right, y down,
    z forward) into ``world``."""

    name: str
    width: int
    height: int
    K: NDArray[np.float64]
    dist: NDArray[np.float64] = field(default_factory=lambda: np.zeros(5))
    depth_scale: float = 0.001
    T_world_cam: NDArray[np.float64] | None = None

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "width": int(self.width),
            "height": int(self.height),
            "K": as_matrix_list(self.K),
            "dist": [float(v) for v in np.asarray(self.dist).reshape(-1)],
            "depth_scale": float(self.depth_scale),
        }
        if self.T_world_cam is not None:
            d["T_world_cam"] = as_matrix_list(self.T_world_cam)
        return d


@dataclass
class WorkspaceBox:
    """Axis-aligned box in ``world`` (metres)."""

    min: NDArray[np.float64] = field(default_factory=lambda: np.array([-0.256, -0.256, 0.0]))
    max: NDArray[np.float64] = field(default_factory=lambda: np.array([0.256, 0.256, 0.10]))

    def contains(self, p: Any) -> NDArray[np.bool_]:
        P = np.asarray(p, dtype=float)
        return np.all((P >= self.min) & (P <= self.max), axis=-1)

    def to_dict(self) -> dict[str, Any]:
        return {"min": [float(v) for v in self.min], "max": [float(v) for v in self.max]}


@dataclass
class Rig:
    """Cameras, robot placement, sim mapping and workspace of one table."""

    cameras: dict[str, CameraModel]
    T_world_base: NDArray[np.float64] | None = None
    tcp_offset_m: float = 0.12
    sim_mapping: SimMapping = field(default_factory=SimMapping)
    workspace: WorkspaceBox = field(default_factory=WorkspaceBox)
    extra: dict[str, Any] = field(default_factory=dict)
    source: str = "<memory>"

    def camera(self, name: str) -> CameraModel:
        if name not in self.cameras:
            raise ConfigError(
                f"{self.source}: no camera '{name}' in the rig (cameras: {', '.join(self.cameras) or 'none'})"
            )
        return self.cameras[name]

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"format": RIG_FORMAT, "version": RIG_VERSION}
        d["cameras"] = {n: c.to_dict() for n, c in self.cameras.items()}
        robot: dict[str, Any] = {"tcp_offset_m": float(self.tcp_offset_m)}
        if self.T_world_base is not None:
            robot["T_world_base"] = as_matrix_list(self.T_world_base)
        d["robot"] = robot
        d["sim_mapping"] = self.sim_mapping.to_dict()
        d["workspace"] = self.workspace.to_dict()
        for k, v in self.extra.items():
            d.setdefault(k, v)
        return d


# ---------------------------------------------------------------------------------------
def _matrix(value: Any, shape: tuple[int, ...], where: str) -> NDArray[np.float64]:
    if value is None:
        raise ConfigError(f"{where}: missing (expected a {'x'.join(map(str, shape))} matrix)")
    try:
        A = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: not a numeric {'x'.join(map(str, shape))} matrix") from None
    if A.shape != shape:
        raise ConfigError(f"{where}: has shape {A.shape}, expected {shape}")
    if not np.all(np.isfinite(A)):
        raise ConfigError(f"{where}: contains NaN or inf")
    return A


def _rigid(value: Any, where: str) -> NDArray[np.float64]:
    A = _matrix(value, (4, 4), where)
    problem = rigid_problem(A, tol=1e-5)
    if problem is not None:
        raise ConfigError(f"{where}: not a rigid transform: {rigid_reason(problem)}")
    return A


def camera_from_dict(name: str, d: Any, where: str) -> CameraModel:
    """Validate one camera entry; ``where`` prefixes every error (file and camera)."""
    if not isinstance(d, Mapping):
        raise ConfigError(f"{where}: expected a mapping of camera fields, got {type(d).__name__}")
    for key in ("width", "height", "K"):
        if key not in d:
            raise ConfigError(f"{where}: missing field '{key}'")
    try:
        width, height = int(d["width"]), int(d["height"])
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: width and height must be integers") from None
    if width <= 0 or height <= 0:
        raise ConfigError(f"{where}: width and height must be positive, got {width} x {height}")
    K = _matrix(d["K"], (3, 3), f"{where}.K")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
        raise ConfigError(
            f"{where}.K: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {K.tolist()}"
        )
    dist_raw = d.get("dist", [0, 0, 0, 0, 0])
    dist = np.asarray(dist_raw, dtype=float).reshape(-1) if dist_raw is not None else np.zeros(5)
    if dist.shape != (5,):
        raise ConfigError(f"{where}.dist: expected 5 coefficients [k1, k2, p1, p2, k3], got {dist.size}")
    try:
        depth_scale = float(d.get("depth_scale", 0.001))
    except (TypeError, ValueError):
        raise ConfigError(f"{where}.depth_scale: expected metres per depth unit (e.g. 0.001)") from None
    if not (depth_scale > 0 and math.isfinite(depth_scale)):
        raise ConfigError(f"{where}.depth_scale: must be positive metres per depth unit, got {depth_scale}")
    T = d.get("T_world_cam")
    T_world_cam = _rigid(T, f"{where}.T_world_cam") if T is not None else None
    return CameraModel(name, width, height, K, dist, depth_scale, T_world_cam)


def rig_from_dict(d: Any, source: str = "<memory>", require_extrinsics: bool = True) -> Rig:
    """Validate a parsed rig document. Errors name ``source``, the camera and the field."""
    if not isinstance(d, Mapping):
        raise ConfigError(f"{source}: a rig file must be a YAML mapping, got {type(d).__name__}")
    fmt = d.get("format")
    if fmt != RIG_FORMAT:
        raise ConfigError(f"{source}: field 'format' is {fmt!r}, expected '{RIG_FORMAT}'")
    if d.get("version") != RIG_VERSION:
        raise ConfigError(f"{source}: field 'version' is {d.get('version')!r}, expected {RIG_VERSION}")
    cams = d.get("cameras")
    if not isinstance(cams, Mapping) or not cams:
        raise ConfigError(f"{source}: field 'cameras' must be a non-empty mapping of camera name -> fields")
    cameras: dict[str, CameraModel] = {}
    for name, cd in cams.items():
        where = f"{source}: camera '{name}'"
        cam = camera_from_dict(str(name), cd, where)
        if require_extrinsics and cam.T_world_cam is None:
            raise ConfigError(f"{where}: missing field 'T_world_cam' (run `s2r calibrate extrinsics`)")
        cameras[str(name)] = cam
    robot = d.get("robot") or {}
    if not isinstance(robot, Mapping):
        raise ConfigError(f"{source}: field 'robot' must be a mapping")
    T_world_base = robot.get("T_world_base")
    T_world_base = _rigid(T_world_base, f"{source}: robot.T_world_base") if T_world_base is not None else None
    try:
        tcp = float(robot.get("tcp_offset_m", 0.12))
    except (TypeError, ValueError):
        raise ConfigError(f"{source}: robot.tcp_offset_m must be metres") from None
    if not (math.isfinite(tcp) and 0.0 < tcp <= TCP_OFFSET_MAX_M):
        raise ConfigError(f"{source}: robot.tcp_offset_m must be in (0, {TCP_OFFSET_MAX_M}] m (the pusher tip's "
                          f"offset along tool z, beyond the flange), got {tcp}")
    mapping = SimMapping.from_dict(d.get("sim_mapping"), where=f"{source}: sim_mapping")
    ws = d.get("workspace")
    workspace = WorkspaceBox()
    if ws is not None:
        if not isinstance(ws, Mapping) or "min" not in ws or "max" not in ws:
            raise ConfigError(f"{source}: workspace must have 'min' and 'max' ([x, y, z] metres)")
        lo = _matrix(ws["min"], (3,), f"{source}: workspace.min")
        hi = _matrix(ws["max"], (3,), f"{source}: workspace.max")
        if np.any(hi <= lo):
            raise ConfigError(f"{source}: workspace.max must exceed workspace.min on every axis")
        workspace = WorkspaceBox(lo, hi)
    known = {"format", "version", "cameras", "robot", "sim_mapping", "workspace"}
    extra = {k: v for k, v in d.items() if k not in known}
    return Rig(cameras, T_world_base, tcp, mapping, workspace, extra, source)


def load_rig(path: str | os.PathLike, require_extrinsics: bool = True) -> Rig:
    """Read and validate a rig YAML file."""
    doc = load_yaml(path, "rig file")
    return rig_from_dict(doc, source=str(Path(path)), require_extrinsics=require_extrinsics)


def save_rig(rig: Rig, path: str | os.PathLike) -> None:
    """Write a rig YAML file atomically."""
    text = yaml.safe_dump(rig.to_dict(), sort_keys=False, default_flow_style=None)
    write_text_atomic(path, text)
