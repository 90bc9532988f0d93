"""The Push-L simulation plane <-> the table (``world``) frame (SPEC section 2).

The simulation is a 2D right-handed plane with coordinates (u, v) in sim units,
workspace [0, 512]^2; a body angle theta turns +u towards +v. The mapping is a
similarity with positive determinant:

    [x, y] = offset_xy + scale * Rz(rotation) @ ([u, v] - sim_origin)
    yaw    = theta + rotation

Default: sim_origin (256, 256), offset (0, 0) m, scale 0.001 m per unit (1 unit
= 1 mm), rotation 0. A mapping with a reflection (det < 0) is refused: it would
mirror the L blocks.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r.core.errors import ConfigError


def wrap_angle(a: ArrayLike) -> NDArray[np.float64] | float:
    """Wrap angles (radians) to [-pi, pi)."""
    out = (np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi
    return float(out) if out.ndim == 0 else out


@dataclass(frozen=True)
class SimMapping:
    """Similarity from the sim plane (units) to the world table plane (metres).

    Attributes:
        scale: metres per sim unit (> 0).
        rotation: radians; the world yaw of the sim +u axis.
        sim_origin: the sim point (units) that lands on ``offset_xy``.
        offset_xy: world (x, y) in metres of ``sim_origin``.
        push_height: world z in metres of the pusher tip while pushing.
    """

    scale: float = 0.001
    rotation: float = 0.0
    sim_origin: tuple[float, float] = (256.0, 256.0)
    offset_xy: tuple[float, float] = (0.0, 0.0)
    push_height: float = 0.015

    def __post_init__(self) -> None:
        if not (isinstance(self.scale, (int, float)) and math.isfinite(self.scale)) or self.scale <= 0:
            raise ConfigError(
                f"sim mapping: scale must be a positive number of metres per sim unit, got {self.scale!r}"
                + (" (a negative scale would mirror the blocks)" if isinstance(self.scale, (int, float)) and self.scale < 0 else "")
            )
        if not math.isfinite(self.rotation):
            raise ConfigError(f"sim mapping: rotation must be finite radians, got {self.rotation!r}")
        if not (isinstance(self.push_height, (int, float)) and math.isfinite(self.push_height)):
            raise ConfigError(f"sim mapping: push_height must be finite metres above the table, got {self.push_height!r}")
        for key in ("sim_origin", "offset_xy"):
            v = getattr(self, key)
            if len(v) != 2 or not all(math.isfinite(float(x)) for x in v):
                raise ConfigError(f"sim mapping: {key} must be 2 finite numbers, got {list(v)!r}")

    # --- construction -------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None, where: str = "sim_mapping") -> "SimMapping":
        """Build from a config mapping. Accepts ``scale``, ``rotation`` (rad) or
        ``rotation_deg``, ``sim_origin``, ``offset_xy``, ``push_height``, or a
        2x2 ``linear`` matrix (must be a scaled rotation with det > 0)."""
        if d is None:
            return cls()
        if not isinstance(d, Mapping):
            raise ConfigError(f"{where}: expected a mapping, got {type(d).__name__}")
        known = {"scale", "rotation", "rotation_deg", "sim_origin", "offset_xy", "push_height", "linear"}
        kwargs: dict[str, Any] = {}
        try:
            if "linear" in d:
                A = np.asarray(d["linear"], dtype=float)
                if A.shape != (2, 2):
                    raise ConfigError(f"{where}.linear: expected a 2x2 matrix, got shape {A.shape}")
                det = float(np.linalg.det(A))
                if det <= 0:
                    raise ConfigError(
                        f"{where}.linear has det = {det:.4g} <= 0: a reflection would mirror the L blocks; "
                        "flip one world axis in the rig instead"
                    )
                s = math.sqrt(det)
                if not np.allclose(A.T @ A, s * s * np.eye(2), atol=1e-9 + 1e-6 * s * s):
                    raise ConfigError(f"{where}.linear is not a scaled rotation (it shears or stretches)")
                kwargs["scale"] = s
                kwargs["rotation"] = math.atan2(A[1, 0], A[0, 0])
            if "scale" in d:
                kwargs["scale"] = float(d["scale"])
            if "rotation" in d:
                kwargs["rotation"] = float(d["rotation"])
            if "rotation_deg" in d:
                kwargs["rotation"] = math.radians(float(d["rotation_deg"]))
            for key in ("sim_origin", "offset_xy"):
                if key in d:
                    v = tuple(float(x) for x in d[key])
                    if len(v) != 2:
                        raise ConfigError(f"{where}.{key}: expected 2 numbers, got {len(v)}")
                    kwargs[key] = v
            if "push_height" in d:
                kwargs["push_height"] = float(d["push_height"])
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{where}: invalid value ({exc})") from None
        unknown = set(d) - known
        if unknown:
            # readers ignore keys they do not know (SPEC 5) -- nothing to do
            pass
        try:
            return cls(**kwargs)
        except ConfigError as exc:  # name the file and key, not just "sim mapping"
            msg = str(exc)
            raise ConfigError(f"{where}.{msg[len('sim mapping: '):]}" if msg.startswith("sim mapping: ")
                              else f"{where}: {msg}") from None

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for YAML / JSON."""
        d = asdict(self)
        d["sim_origin"] = list(self.sim_origin)
        d["offset_xy"] = list(self.offset_xy)
        return d

    # --- maps ---------------------------------------------------------------------------
    @property
    def R2(self) -> NDArray[np.float64]:
        """2x2 rotation of the mapping."""
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        return np.array([[c, -s], [s, c]])

    def sim_to_world_xy(self, uv: ArrayLike) -> NDArray[np.float64]:
        """Sim points (..., 2) in units -> world (x, y) (..., 2) in metres."""
        P = np.asarray(uv, dtype=float)
        return (P - np.asarray(self.sim_origin)) @ (self.scale * self.R2).T + np.asarray(self.offset_xy)

    def world_to_sim_xy(self, xy: ArrayLike) -> NDArray[np.float64]:
        """World (x, y) (..., 2) in metres -> sim (u, v) (..., 2) in units."""
        P = np.asarray(xy, dtype=float)
        return (P - np.asarray(self.offset_xy)) @ self.R2 / self.scale + np.asarray(self.sim_origin)

    def sim_to_world_point(self, uv: ArrayLike, z: float | None = None) -> NDArray[np.float64]:
        """Sim points (..., 2) -> world points (..., 3); z defaults to ``push_height``."""
        xy = self.sim_to_world_xy(uv)
        zz = np.full(xy.shape[:-1] + (1,), self.push_height if z is None else z)
        return np.concatenate([xy, zz], axis=-1)

    def sim_to_world_pose2d(self, pose: ArrayLike) -> NDArray[np.float64]:
        """Sim planar pose(s) (u, v, theta) -> world (x, y, yaw); yaw wrapped to [-pi, pi)."""
        P = np.asarray(pose, dtype=float)
        xy = self.sim_to_world_xy(P[..., :2])
        yaw = wrap_angle(P[..., 2] + self.rotation)
        return np.concatenate([xy, np.asarray(yaw)[..., None]], axis=-1)

    def world_to_sim_pose2d(self, pose: ArrayLike) -> NDArray[np.float64]:
        """World planar pose(s) (x, y, yaw) -> sim (u, v, theta); theta wrapped to [-pi, pi)."""
        P = np.asarray(pose, dtype=float)
        uv = self.world_to_sim_xy(P[..., :2])
        th = wrap_angle(P[..., 2] - self.rotation)
        return np.concatenate([uv, np.asarray(th)[..., None]], axis=-1)

    def T_world_simplane(self) -> NDArray[np.float64]:
        """4x4 transform (rotation + translation, no scale) placing the sim plane's
        axes in world: a sim point maps as ``p_world = T @ [scale*(uv - origin), 0, 1]``."""
        T = np.eye(4)
        T[:2, :2] = self.R2
        T[:2, 3] = self.offset_xy
        return T
