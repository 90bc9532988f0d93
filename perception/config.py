"""Configuration of block perception: colour ranges, cloud filtering, registration, status.

All lengths in metres, angles in radians unless a field name says ``_deg``; hue in
OpenCV units (0..180, i.e. degrees / 2), saturation and value 0..255.
"""

from __future__ import annotations

import colorsys
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Mapping

from s2r.core.errors import ConfigError
from transforms.blocks import BLOCK_NAMES, BLOCKS


@dataclass(frozen=True)
class HueRange:
    """Pixels with hue in [h_lo, h_hi] (OpenCV 0..180; h_lo > h_hi wraps through 0),
    saturation >= s_min and value >= v_min belong to a block."""

    h_lo: float
    h_hi: float
    s_min: float = 90.0
    v_min: float = 40.0

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str) -> "HueRange":
        try:
            return cls(**{f.name: float(d[f.name]) for f in fields(cls) if f.name in d})
        except (TypeError, ValueError, KeyError) as exc:
            raise ConfigError(f"{where}: expected h_lo, h_hi[, s_min, v_min] numbers ({exc})") from None


def hue_of_rgb(rgb: tuple[int, int, int]) -> float:
    """OpenCV hue (0..180) of an sRGB colour."""
    h, _, _ = colorsys.rgb_to_hsv(*(c / 255.0 for c in rgb))
    return h * 180.0


def default_hue_range(name: str, half_width: float = 10.0) -> HueRange:
    """Hue window of +-``half_width`` (OpenCV units) around the block's default colour
    (``transforms.blocks.BLOCKS[name].color_rgb``). Shading changes value and
    saturation but barely hue, so only hue is narrow."""
    h = hue_of_rgb(BLOCKS[name].color_rgb)
    return HueRange((h - half_width) % 180.0, (h + half_width) % 180.0)


@dataclass
class PerceptionConfig:
    """Every tunable of :class:`perception.estimator.BlockPoseEstimator`.

    Attributes:
        colors: per block hue range (default: around ``BLOCKS[name].color_rgb``).
        blocks: which blocks to estimate.
        erode_px: mask erosion (pixels) before back-projection; drops the flying
            pixels at depth edges.
        pixel_stride: back-project every n-th row / column of a block's mask (the fused
            cloud of four cameras is dense enough at 2).
        min_depth_m, max_depth_m: valid depth window per camera.
        crop_margin_m: the workspace box is grown by this in x/y; z runs from
            ``z_min_m`` to ``min(z_max_m, workspace top)``.
        z_min_m: points below this height (table, shadows) are dropped.
        z_max_m: points above this height are dropped (blocks are 30 mm tall; this keeps
            a blue robot arm passing above the table out of L0's cloud).
        voxel_m: voxel size of the fused block cloud.
        outlier_radius_m, outlier_min_neighbors: radius outlier removal (0 disables).
        model_spacing_m: sample spacing of the block model clouds.
        min_points: fewer fused points than this -> the block is "lost".
        max_points: fused points beyond this are randomly subsampled (0 = keep all).
        init_points: points used to rank the initialisation hypotheses.
        icp_max_dist_m: correspondence gates of the coarse-to-fine ICP (tracking).
        icp_iters: ICP iterations per stage.
        init_yaw_hypotheses: yaw hypotheses tried by the global initialisation
            (spread evenly over 2 pi, plus the two principal-axis yaws).
        init_keep: best pre-scored hypotheses refined by (coarse) ICP at initialisation;
            the winner is refined with the finest gate on all points.
        inlier_dist_m: distance for the fitness / RMSE quality record.
        found_fitness: minimum fitness (fraction of scene points within
            ``inlier_dist_m`` of the model) for "found".
        found_rmse_m: maximum inlier RMSE for "found".
        max_track_jump_m, max_track_jump_rad: tracking that moves farther than this in one
            frame is distrusted and re-initialised.
        planar: snap the result to lie flat on the table (z = 0, roll = pitch = 0);
            ``T_world_block`` is then exactly the planar pose.
        registration: ``"planar"`` (default: 4-DoF x, y, z, yaw point-to-plane ICP in numpy),
            ``"open3d"`` (6-DoF point-to-plane, then snapped flat) or ``"kiss"`` (kiss-icp's
            robust point-to-point registration against a voxel map of the model).
    """

    colors: dict[str, HueRange] = field(default_factory=lambda: {n: default_hue_range(n) for n in BLOCK_NAMES})
    blocks: tuple[str, ...] = BLOCK_NAMES
    erode_px: int = 1
    pixel_stride: int = 2
    min_depth_m: float = 0.15
    max_depth_m: float = 2.0
    crop_margin_m: float = 0.02
    z_min_m: float = 0.004
    z_max_m: float = 0.045
    voxel_m: float = 0.003
    outlier_radius_m: float = 0.0
    outlier_min_neighbors: int = 4
    model_spacing_m: float = 0.002
    min_points: int = 60
    max_points: int = 800
    init_points: int = 400
    icp_max_dist_m: tuple[float, ...] = (0.012, 0.004)
    icp_iters: int = 12
    init_yaw_hypotheses: int = 8
    init_keep: int = 3
    inlier_dist_m: float = 0.004
    found_fitness: float = 0.7
    found_rmse_m: float = 0.0035
    max_track_jump_m: float = 0.03
    max_track_jump_rad: float = 0.35
    planar: bool = True
    registration: str = "planar"

    def __post_init__(self) -> None:
        for b in self.blocks:
            if b not in BLOCKS:
                raise ConfigError(f"perception config: unknown block '{b}' (known: {', '.join(BLOCKS)})")
            if b not in self.colors:
                raise ConfigError(f"perception config: no colour range for block '{b}'")
        if self.registration not in ("planar", "open3d", "kiss"):
            raise ConfigError(
                f"perception config: registration must be 'planar', 'open3d' or 'kiss', got {self.registration!r}"
            )
        if self.voxel_m <= 0 or self.model_spacing_m <= 0:
            raise ConfigError("perception config: voxel_m and model_spacing_m must be positive metres")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None, where: str = "perception") -> "PerceptionConfig":
        """Build from a mapping (e.g. the ``perception`` key of a rig file); unknown keys
        are an error so typos do not pass silently. ``colors`` maps block -> hue range."""
        if d is None:
            return cls()
        if not isinstance(d, Mapping):
            raise ConfigError(f"{where}: expected a mapping")
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ConfigError(f"{where}: unknown keys {sorted(unknown)} (known: {sorted(names)})")
        kw: dict[str, Any] = {}
        for k, v in d.items():
            if k == "colors":
                colors = {n: default_hue_range(n) for n in BLOCK_NAMES}
                if not isinstance(v, Mapping):
                    raise ConfigError(f"{where}.colors: expected block -> {{h_lo, h_hi, s_min, v_min}}")
                for b, hv in v.items():
                    colors[str(b)] = HueRange.from_dict(hv, f"{where}.colors.{b}")
                kw[k] = colors
            elif k in ("blocks", "icp_max_dist_m"):
                kw[k] = tuple(v)
            else:
                kw[k] = v
        return cls(**kw)
