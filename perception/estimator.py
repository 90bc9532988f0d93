"""The per-frame block pose pipeline: segment in the image, back-project, fuse, register.

``BlockPoseEstimator(rig, config).estimate(frame)`` returns ``{block: BlockEstimate}``
for one multi-view frame. The estimator keeps the previous poses and tracks from
them (short ICP); a block with no usable previous pose, or whose tracking fails the
quality gate, is re-initialised globally (planar prior: yaw hypotheses + ICP).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from perception.cloud import (
    CameraGeometry,
    backproject_pixels,
    block_crop_bounds,
    crop_box,
    radius_outliers,
    voxel_downsample,
)
from perception.config import PerceptionConfig
from perception.models import block_model
from perception.pose import (
    ModelTarget,
    RegResult,
    T_from_planar,
    footprint_score,
    planar_from_T,
    planar_hypotheses,
    snap_planar,
)
from perception.segment import block_pixels
from s2r.core.errors import ConfigError
from transforms.blocks import keypoints_at
from transforms.rig import Rig
from transforms.sim_mapping import wrap_angle

#: Status codes (also the encoding of ``/blocks/<block>/status`` in a poses file).
STATUS_LOST = 0
STATUS_FOUND = 1
STATUS_NAMES = {STATUS_LOST: "lost", STATUS_FOUND: "found"}


@dataclass
class BlockEstimate:
    """The estimate of one block in one frame.

    Attributes:
        name: block name.
        found: True when the pose passed the quality gate.
        T_world_block: 4x4 (NaN when lost).
        pose2d: (x, y, yaw) in world metres / radians (NaN when lost).
        keypoints_sim: (K, 2) keypoints in the simulation frame (sim units; NaN when lost).
        fitness: fraction of the block's fused points within ``inlier_dist_m`` of the model.
        rmse: inlier RMSE (m).
        n_points: fused (downsampled) points used.
        n_cameras: cameras that saw the block.
        mode: ``"track"``, ``"init"`` or ``"none"``.
        latency_ms: time spent on this block (registration only).
        points: the fused block points (world), for visualisation.
    """

    name: str
    found: bool
    T_world_block: NDArray[np.float64]
    pose2d: NDArray[np.float64]
    keypoints_sim: NDArray[np.float64]
    fitness: float = 0.0
    rmse: float = float("nan")
    n_points: int = 0
    n_cameras: int = 0
    mode: str = "none"
    latency_ms: float = 0.0
    points: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)), repr=False)

    @property
    def status(self) -> int:
        return STATUS_FOUND if self.found else STATUS_LOST


def frame_views(frame: Any) -> dict[str, tuple[NDArray[np.uint8], NDArray[np.uint16]]]:
    """Normalise a frame into ``{camera: (color RGB uint8 (H, W, 3), depth uint16 (H, W))}``.

    Accepts an ``s2r.recording.MultiViewFrame`` (``.views``), a mapping camera ->
    ``(color, depth)`` or camera -> object with ``.color`` / ``.depth``."""
    views = getattr(frame, "views", frame)
    if not isinstance(views, Mapping):
        raise TypeError("frame must be a MultiViewFrame or a mapping camera -> (color, depth)")
    out = {}
    for name, v in views.items():
        if isinstance(v, tuple):
            out[name] = (v[0], v[1])
        else:
            out[name] = (v.color, v.depth)
    return out


class BlockPoseEstimator:
    """Estimate the L blocks' poses from one multi-view RGB-D frame.

    Args:
        rig: cameras (with ``T_world_cam``), workspace and sim mapping.
        config: tunables (:class:`PerceptionConfig`).

    Call :meth:`estimate` once per frame; :meth:`reset` forgets the tracked poses.
    """

    def __init__(self, rig: Rig, config: PerceptionConfig | None = None) -> None:
        self.rig = rig
        self.config = config or PerceptionConfig()
        cfg = self.config
        self.geoms = {n: CameraGeometry.from_camera(c) for n, c in rig.cameras.items()}
        scale = rig.sim_mapping.scale
        self.targets = {b: _target(b, scale, cfg.model_spacing_m) for b in cfg.blocks}
        self.crop_lo, self.crop_hi = block_crop_bounds(rig.workspace, cfg.crop_margin_m, cfg.z_min_m, cfg.z_max_m)
        self._prev: dict[str, NDArray[np.float64]] = {}
        self.last_timing: dict[str, float] = {}

    def reset(self) -> None:
        """Forget the tracked poses: the next frame initialises globally."""
        self._prev.clear()

    def set_pose(self, name: str, T_world_block: NDArray[np.float64]) -> None:
        """Seed tracking of ``name`` from a known pose."""
        self._prev[name] = np.asarray(T_world_block, float).copy()

    # -- stage 1: image segmentation and back-projection ---------------------------------
    def rois(self, name: str, T_world_block: NDArray[np.float64]) -> dict[str, tuple[int, int, int, int] | None]:
        """Per camera the pixel box (x0, y0, x1, y1) where block ``name`` at ``T_world_block``
        can appear, grown by the largest trusted motion (``max_track_jump_m``) and a margin."""
        model = self.targets[name].model
        ol = model.outline
        corners = np.vstack([np.column_stack([ol, np.zeros(len(ol))]), np.column_stack([ol, np.full(len(ol), model.height)])])
        Pw = corners @ np.asarray(T_world_block)[:3, :3].T + np.asarray(T_world_block)[:3, 3]
        out: dict[str, tuple[int, int, int, int] | None] = {}
        for cam, g in self.geoms.items():
            uv, z = g.project(Pw)
            if np.any(z <= 0.05) or not np.all(np.isfinite(uv)):
                out[cam] = None
                continue
            m = float(g.K[0, 0]) * self.config.max_track_jump_m / float(z.min()) + 6.0
            x0, y0 = np.floor(uv.min(axis=0) - m).astype(int)
            x1, y1 = np.ceil(uv.max(axis=0) + m).astype(int) + 1
            out[cam] = (int(x0), int(y0), int(x1), int(y1))
        return out

    def check_views(self, frame: Any) -> dict[str, tuple[NDArray[np.uint8], NDArray[np.uint16]]]:
        """The frame's views, checked against the rig (camera names and image sizes)."""
        views = frame_views(frame)
        for cam, (color, depth) in views.items():
            g = self.geoms.get(cam)
            if g is None:
                raise ConfigError(
                    f"frame has camera '{cam}' that is not in rig {self.rig.source} "
                    f"(rig cameras: {', '.join(self.geoms)})"
                )
            if color.shape != (g.height, g.width, 3) or depth.shape != (g.height, g.width):
                raise ConfigError(
                    f"camera '{cam}': colour is {color.shape}, depth {depth.shape}; rig says "
                    f"{g.width}x{g.height} (expected ({g.height}, {g.width}, 3) and ({g.height}, {g.width}))"
                )
        return views

    def block_points(
        self,
        frame: Any,
        blocks: tuple[str, ...] | None = None,
        rois: Mapping[str, Mapping[str, tuple[int, int, int, int] | None]] | None = None,
    ) -> tuple[dict[str, NDArray[np.float64]], dict[str, int]]:
        """Fused, cropped, downsampled world points per block and the number of cameras
        that contributed to each.

        Args:
            frame: see :func:`frame_views`; cameras must be in the rig.
            blocks: which blocks (default all configured).
            rois: block -> camera -> pixel box to search (see :meth:`rois`); a block
                absent here is searched in the whole image.
        """
        cfg = self.config
        views = self.check_views(frame)
        blocks = blocks or cfg.blocks
        per_block: dict[str, list[NDArray[np.float64]]] = {b: [] for b in blocks}
        ncam = {b: 0 for b in blocks}
        ranges = {b: cfg.colors[b] for b in blocks}
        for cam, (color, depth) in views.items():
            g = self.geoms[cam]
            cam_rois = {b: rois[b].get(cam) for b in blocks if rois and b in rois} if rois else None
            if cam_rois is not None:
                skip = [b for b in cam_rois if cam_rois[b] is None]
            else:
                skip = []
            use = {b: r for b, r in ranges.items() if b not in skip}
            pix = block_pixels(color, use, cfg.erode_px, cam_rois, cfg.pixel_stride)
            for b, (ys, xs) in pix.items():
                if len(ys) == 0:
                    continue
                P = backproject_pixels(g, depth, ys, xs, cfg.min_depth_m, cfg.max_depth_m)
                P = crop_box(P, self.crop_lo, self.crop_hi)
                if len(P):
                    per_block[b].append(P)
                    ncam[b] += 1
        fused = {}
        for b, parts in per_block.items():
            P = np.concatenate(parts) if parts else np.zeros((0, 3))
            P = voxel_downsample(P, cfg.voxel_m)
            if cfg.outlier_radius_m > 0:
                P = radius_outliers(P, cfg.outlier_radius_m, cfg.outlier_min_neighbors)
            if cfg.max_points and len(P) > cfg.max_points:
                P = P[np.random.default_rng(0).choice(len(P), cfg.max_points, replace=False)]
            fused[b] = P
        return fused, ncam

    # -- stage 2: registration ----------------------------------------------------------
    def _refine(self, tgt: ModelTarget, P: NDArray[np.float64], T0: NDArray[np.float64],
                max_dists: tuple[float, ...], iters: int, method: str | None = None) -> RegResult:
        cfg = self.config
        method = method or cfg.registration
        if method == "planar":
            T, fit, rmse = tgt.icp_planar(P, T0, max_dists, iters, cfg.inlier_dist_m)
            return RegResult(T, fit, rmse)
        if method == "kiss":
            T = tgt.icp_kiss(P, T0, max_dists, iters)
        else:
            T = tgt.icp_open3d(P, T0, max_dists, iters)
        if cfg.planar:
            T = snap_planar(T)
        fit, rmse = tgt.score(P, T, cfg.inlier_dist_m)
        return RegResult(T, fit, rmse)

    def _good(self, r: RegResult) -> bool:
        cfg = self.config
        return r.fitness >= cfg.found_fitness and r.rmse <= cfg.found_rmse_m

    def initialise(self, name: str, P: NDArray[np.float64]) -> RegResult:
        """Global initialisation of block ``name`` from its fused points (no prior pose):
        yaw hypotheses from the top face's principal axis plus evenly spaced yaws,
        pre-scored by how many top-face points fall inside the footprint, the best
        ``init_keep`` refined by ICP; the best fitness (then RMSE) wins."""
        cfg = self.config
        tgt = self.targets[name]
        model = tgt.model
        top = P[P[:, 2] > model.height * 0.7]
        if len(top) < 10:
            top = P
        xy = top[:, :2]
        hyps = planar_hypotheses(xy, model, cfg.init_yaw_hypotheses)
        scored = sorted(hyps, key=lambda h: -footprint_score(xy, model, h))
        sub = P
        if len(P) > cfg.init_points:
            sub = P[np.random.default_rng(1).choice(len(P), cfg.init_points, replace=False)]
        coarse = (0.02,) + tuple(cfg.icp_max_dist_m[:-1])
        best: RegResult | None = None
        for h in scored[: cfg.init_keep]:
            r = self._refine(tgt, sub, T_from_planar(h), coarse, cfg.icp_iters, "planar")
            fit, rmse = tgt.score_planar(sub, r.T_world_block, cfg.inlier_dist_m)
            if best is None or (fit, -rmse) > (best.fitness, -best.rmse):
                best = RegResult(r.T_world_block, fit, rmse)
        assert best is not None
        return self._refine(tgt, P, best.T_world_block, tuple(cfg.icp_max_dist_m[-1:]), cfg.icp_iters)

    def track(self, name: str, P: NDArray[np.float64], T_prev: NDArray[np.float64]) -> RegResult:
        """Refine from the previous pose (coarse-to-fine ICP)."""
        cfg = self.config
        return self._refine(self.targets[name], P, T_prev, tuple(cfg.icp_max_dist_m), cfg.icp_iters)

    # -- the pipeline ------------------------------------------------------------------
    def estimate(self, frame: Any) -> dict[str, BlockEstimate]:
        """Estimate every configured block in ``frame`` (see :func:`frame_views`).

        Uses the poses of the previous call as tracking priors; a block is
        re-initialised when it has no prior or when tracking fails the quality gate
        (fitness, RMSE, or a jump larger than ``max_track_jump_*``)."""
        cfg = self.config
        t0 = time.perf_counter()
        views = self.check_views(frame)
        tracked = {b: self._prev[b] for b in cfg.blocks if b in self._prev}
        rois = {b: self.rois(b, T) for b, T in tracked.items()}
        fused, ncam = self.block_points(views, rois=rois)
        t1 = time.perf_counter()
        out: dict[str, BlockEstimate] = {}
        mapping = self.rig.sim_mapping
        for b in cfg.blocks:
            tb = time.perf_counter()
            P = fused[b]
            res: RegResult | None = None
            mode = "none"
            prev = tracked.get(b)
            if prev is not None and len(P) >= cfg.min_points:
                res = self.track(b, P, prev)
                mode = "track"
                d = planar_from_T(res.T_world_block) - planar_from_T(prev)
                jump = math.hypot(d[0], d[1]) > cfg.max_track_jump_m or abs(wrap_angle(d[2])) > cfg.max_track_jump_rad
                if jump or not self._good(res):
                    res = None
            if res is None:
                if prev is not None:  # tracking failed: search the whole images again
                    fb, nb = self.block_points(views, blocks=(b,))
                    P, ncam[b] = fb[b], nb[b]
                if len(P) >= cfg.min_points:
                    res = self.initialise(b, P)
                    mode = "init"
            found = res is not None and self._good(res)
            if found:
                assert res is not None
                T = res.T_world_block
                pose2d = planar_from_T(T)
                kp = keypoints_at(b, mapping.world_to_sim_pose2d(pose2d))
                self._prev[b] = T.copy()
            else:
                T = np.full((4, 4), np.nan)
                pose2d = np.full(3, np.nan)
                kp = np.full((len(keypoints_at(b, (0, 0, 0))), 2), np.nan)
                self._prev.pop(b, None)
            out[b] = BlockEstimate(
                name=b,
                found=found,
                T_world_block=T,
                pose2d=pose2d,
                keypoints_sim=kp,
                fitness=res.fitness if res is not None else 0.0,
                rmse=res.rmse if res is not None else float("nan"),
                n_points=int(len(P)),
                n_cameras=int(ncam[b]),
                mode=mode,
                latency_ms=(time.perf_counter() - tb) * 1e3,
                points=P,
            )
        t2 = time.perf_counter()
        self.last_timing = {"segment_fuse_ms": (t1 - t0) * 1e3, "register_ms": (t2 - t1) * 1e3, "total_ms": (t2 - t0) * 1e3}
        return out


#: Registration targets by (block, scale, spacing). A process-wide cache is the right design
#: here: a target is a pure function of its key, never changed once built (its lookup grid
#: is built before it is stored), and costs ~1 s; every estimator of a process (one per
#: rig, per episode or per test) shares it. Nothing else is kept in it.
_TARGETS: dict[tuple[str, float, float], ModelTarget] = {}


def _target(name: str, scale: float, spacing: float) -> ModelTarget:
    """Registration target of a block, built once per process (see :data:`_TARGETS`)."""
    key = (name, float(scale), float(spacing))
    if key not in _TARGETS:
        t = ModelTarget(block_model(name, scale, spacing))
        t.nearest(np.zeros((1, 3)))  # build the lookup grid now, not in the first frame
        _TARGETS[key] = t
    return _TARGETS[key]
